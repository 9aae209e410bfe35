"""`colcon build` installs every executable where `ros2 run` looks, and each one starts.

ros2cli is not on PyPI, so the test makes ros2 run's own lookup: ament_index_python's
get_package_prefix('cdpm_twin') on an AMENT_PREFIX_PATH that holds the colcon install, then
<prefix>/lib/cdpm_twin/<executable>.
"""
import os
import shutil
import subprocess
import sys
import time

import pytest

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
NODE_EXECUTABLES = {'kinematics_node': 'kinematics_node', 'safety_monitor': 'safety_monitor',
                    'recorder': 'recorder'}
ALL_EXECUTABLES = ('kinematics_node', 'safety_monitor', 'recorder', 'replay', 'bringup',
                   'twin_container', 'sim_robot', 'cdpm-twin')


@pytest.fixture(scope='module')
def install(tmp_path_factory):
    work = tmp_path_factory.mktemp('colcon')
    colcon = os.path.join(os.path.dirname(sys.executable), 'colcon')
    out = subprocess.run(
        [colcon, 'build', '--base-paths', REPO, '--build-base', str(work / 'build'),
         '--install-base', str(work / 'install')],
        cwd=work, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stdout + out.stderr
    # what a user does: source the install's setup script (it sets AMENT_PREFIX_PATH and
    # PYTHONPATH), from a folder without the source tree on the path
    base = dict(os.environ)
    base.pop('PYTHONPATH', None)
    dump = subprocess.run(
        ['bash', '-c', f'source {work / "install" / "setup.bash"} && env -0'], cwd=work, env=base,
        capture_output=True, timeout=60, check=True).stdout
    env = dict(item.split('=', 1) for item in dump.decode().split('\0') if '=' in item)
    assert str(work / 'install') in env.get('AMENT_PREFIX_PATH', '')
    # the installed copy has a numba cache of its own: fill it once, as the set-up scripts do
    # (the nodes' kernels: the batch kernels take minutes and no executable here needs them)
    subprocess.run([sys.executable, '-m', 'cdpm_twin.tools.warm_up', '--nodes'], env=env,
                   cwd=work, check=True, timeout=300, capture_output=True)
    return work, env


def ros2_run_lookup(env, executable):
    """What `ros2 run cdpm_twin <executable>` resolves to."""
    code = ('from ament_index_python.packages import get_package_prefix\n'
            "print(get_package_prefix('cdpm_twin'))")
    prefix = subprocess.run([sys.executable, '-c', code], env=env, capture_output=True,
                            text=True, check=True, timeout=60).stdout.strip()
    return os.path.join(prefix, 'lib', 'cdpm_twin', executable)


def test_every_executable_is_installed_where_ros2_run_looks(install):
    work, env = install
    for exe in ALL_EXECUTABLES:
        path = ros2_run_lookup(env, exe)
        assert path.startswith(str(work / 'install')), path
        assert os.access(path, os.X_OK), path
    share = work / 'install' / 'cdpm_twin' / 'share' / 'cdpm_twin'
    for needed in ('package.xml', 'params/thesis_manipulator.yaml',
                   'params/safety_monitor.yaml', 'msg_docs/topics.md'):
        assert (share / needed).exists(), needed


def test_offline_tool_runs_from_the_install(install, tmp_path):
    _work, env = install
    out = subprocess.run([ros2_run_lookup(env, 'cdpm-twin'), 'check', '--pose', '5', '5', '5',
                          '0', '0', '0', '3', '--json'], env=env, cwd=tmp_path,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert '"safe": true' in out.stdout


@pytest.mark.parametrize('exe,node_name', sorted(NODE_EXECUTABLES.items()))
def test_each_node_starts_from_the_install(install, tmp_path, exe, node_name):
    import rclpy
    _work, env = install
    args = [ros2_run_lookup(env, exe)]
    if exe == 'recorder':
        args += ['--ros-args', '-p', f'output_dir:={tmp_path / "bag"}']
    proc = subprocess.Popen(args, env=env, cwd=tmp_path, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT)
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        node = rclpy.create_node('colcon_probe', context=context)
        deadline = time.monotonic() + 30
        seen = False
        while time.monotonic() < deadline and not seen and proc.poll() is None:
            seen = node_name in node.get_node_names()
            time.sleep(0.2)
        assert seen, f'{exe} never appeared in the ROS graph; exit {proc.poll()}'
        node.destroy_node()
    finally:
        rclpy.shutdown(context=context)
        proc.terminate()
        try:
            output, _ = proc.communicate(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            output, _ = proc.communicate()
    assert proc.returncode in (0, -15, 143), output.decode(errors='replace')[-2000:]


@pytest.mark.parametrize('composed', [False, True], ids=['separate', 'composed'])
def test_bringup_starts_the_whole_suite_and_stops_it_cleanly(install, tmp_path, composed):
    import signal

    import rclpy
    _work, env = install
    proc = subprocess.Popen([ros2_run_lookup(env, 'bringup'), '--bag-dir', str(tmp_path / 'bag')]
                            + (['--composed'] if composed else []),
                            env=env, cwd=tmp_path, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT)
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        node = rclpy.create_node('bringup_probe', context=context)
        wanted = {'kinematics_node', 'safety_monitor', 'recorder'}
        deadline = time.monotonic() + 40
        while time.monotonic() < deadline and not wanted <= set(node.get_node_names()):
            assert proc.poll() is None, proc.stdout.read().decode(errors='replace')
            time.sleep(0.2)
        assert wanted <= set(node.get_node_names())
        node.destroy_node()
    finally:
        rclpy.shutdown(context=context)
        proc.send_signal(signal.SIGINT)
        output, _ = proc.communicate(timeout=40)
    text = output.decode(errors='replace')
    assert proc.returncode == 0, text[-3000:]
    assert 'bringup: stopped' in text
    started = next(line for line in text.splitlines() if line.startswith('bringup: started'))
    # composed: two processes (recorder, twin_container), else three
    assert started.count('(pid ') == (2 if composed else 3), started
    assert ('twin_container' in started) == composed, started
    # the recorder closed its bag: a metadata.yaml with the final counts
    assert (tmp_path / 'bag' / 'metadata.yaml').exists()
