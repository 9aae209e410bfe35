"""`colcon build` installs every executable where `ros2 run` looks, and each one starts.

The install in its new prefix shares the numba cache that the set-up filled for the source
tree (`kernels.numba_cache` keys it on the sources, not on their path): the monitor started from
it reports ready and approves a command within seconds; the times are printed (a benchmark
figure, not asserted). With kernels missing from the cache the monitor comes up at once, says
on /diagnostics and in its verdicts that it is compiling, approves nothing meanwhile, then
approves.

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

from cdpm_twin.nodes.processes import start

# starts nodes, but nothing here depends on CPU headroom: runs in the parallel phase
# (.ci/test.sh)
pytestmark = [pytest.mark.ros, pytest.mark.timing_free]

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
NODE_EXECUTABLES = {'kinematics_node': 'kinematics_node', 'safety_monitor': 'safety_monitor',
                    'recorder': 'recorder'}
ALL_EXECUTABLES = ('kinematics_node', 'safety_monitor', 'recorder', 'replay', 'bringup',
                   'twin_container', 'sim_robot', 'winch_driver', 'cdpm-twin')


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
    # no warm-up of its own: the install shares the set-up's numba cache (keyed on sources)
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
                   'params/safety_monitor.yaml', 'msg_docs/topics.md', 'msg_docs/launch.md',
                   'launch/cdpm_twin.launch.xml'):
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
    proc = start(args, env=env, cwd=tmp_path, stdout=subprocess.PIPE)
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
    proc = start([ros2_run_lookup(env, 'bringup'), '--bag-dir', str(tmp_path / 'bag')]
                 + (['--composed'] if composed else []),
                 env=env, cwd=tmp_path, stdout=subprocess.PIPE)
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


def _installed_digest(env, cwd, module: str):
    """(file, source digest) of the dotted module `module` as the install imports it."""
    code = (f'import importlib\nfrom cdpm_twin.kernels import numba_cache\n'
            f'm = importlib.import_module({module!r})\n'
            'print(m.__file__, numba_cache.source_digest(m.__file__))')
    return subprocess.run([sys.executable, '-c', code], env=env, cwd=cwd, capture_output=True,
                          text=True, check=True, timeout=60).stdout.split()


def test_install_shares_the_source_trees_kernel_cache(install):
    from cdpm_twin.analyses import motion
    from cdpm_twin.kernels import fast_check, numba_cache
    work, env = install
    for module in (fast_check, motion):
        path, digest = _installed_digest(env, work, module.__name__)
        assert path.startswith(str(work / 'install')), path
        assert digest == numba_cache.source_digest(module.__file__)


class _MonitorProbe:
    """A probe node in the test process: sends pose_to_check, records the monitor's
    /diagnostics 'kernels' statuses, verdicts and approved setpoints (monotonic times)."""

    def __init__(self):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
        from rclpy.executors import SingleThreadedExecutor
        from sensor_msgs.msg import JointState

        from cdpm_twin.nodes.safety_monitor import DIAGNOSTICS_QOS, STREAM_QOS, VERDICT_QOS
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node('readiness_probe', context=self.context)
        self.kernel_statuses, self.verdicts, self.approved = [], [], []
        self.pub = self.node.create_publisher(JointState, 'pose_to_check', STREAM_QOS)
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diagnostics,
                                      DIAGNOSTICS_QOS)
        self.node.create_subscription(DiagnosticStatus, 'verdict',
                                      lambda m: self.verdicts.append((time.monotonic(), m)),
                                      VERDICT_QOS)
        self.node.create_subscription(JointState, 'approved_setpoints',
                                      lambda m: self.approved.append((time.monotonic(), m)),
                                      STREAM_QOS)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.sent = 0

    def _on_diagnostics(self, array):
        for status in array.status:
            if status.name.endswith('safety_monitor: kernels'):
                values = {kv.key: kv.value for kv in status.values}
                self.kernel_statuses.append((time.monotonic(), values['state'], status))

    def spin_until(self, predicate, timeout, proc, what):
        deadline = time.monotonic() + timeout
        while not predicate():
            assert proc.poll() is None, f'the monitor exited ({proc.returncode}) before {what}'
            assert time.monotonic() < deadline, f'timed out after {timeout} s: {what}'
            self.executor.spin_once(timeout_sec=0.05)

    def send(self, pose=(5.0, 5.0, 5.0, 0.0, 0.0, 0.0, 3.0)):
        from sensor_msgs.msg import JointState

        from cdpm_twin.model.pose import POSE_NAMES
        self.sent += 1
        msg = JointState(name=list(POSE_NAMES), position=list(pose))
        msg.header.frame_id = 'world'
        msg.header.stamp.sec, msg.header.stamp.nanosec = 1000 + self.sent, 0
        self.pub.publish(msg)
        return f'{1000 + self.sent}.000000000'

    def verdict(self, stamp):
        for _t, v in self.verdicts:
            values = {kv.key: kv.value for kv in v.values}
            if values.get('stamp') == stamp:
                return v, values
        return None

    def close(self):
        import rclpy
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def _start_monitor(env, tmp_path, extra_env=None):
    full = dict(env, **(extra_env or {}))
    started = time.monotonic()
    # commissioned (msg_docs/safety_monitor.md): else it knows no start pose and vetoes all
    from cdpm_twin.nodes.bringup import commissioning_parameters
    params = commissioning_parameters((5.0, 5.0, 5.0, 0.0, 0.0, 0.0, 3.0),
                                      str(tmp_path / 'state.json'))
    proc = start([ros2_run_lookup(env, 'safety_monitor'), '--ros-args']
                 + [w for k, v in params.items() for w in ('-p', f'{k}:={v}')],
                 str(tmp_path / 'monitor.log'), env=full, cwd=tmp_path, log_mode='w')
    return proc, started


def _stop(proc, tmp_path):
    proc.terminate()
    try:
        proc.wait(timeout=15)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
    return (tmp_path / 'monitor.log').read_text(errors='replace')


@pytest.mark.ros
def test_monitor_from_a_new_prefix_is_ready_and_approves(install, tmp_path):
    _work, env = install
    probe = _MonitorProbe()
    proc, started = _start_monitor(env, tmp_path)
    try:
        probe.spin_until(lambda: probe.kernel_statuses, 60, proc, 'a kernels status')
        first_status_s = probe.kernel_statuses[0][0] - started
        assert probe.kernel_statuses[0][1] == 'ready', probe.kernel_statuses[0][2]
        probe.spin_until(lambda: probe.pub.get_subscription_count() >= 1, 30, proc,
                         'the monitor subscribing to pose_to_check')
        stamp = probe.send()
        probe.spin_until(lambda: probe.verdict(stamp), 10, proc, 'the verdict')
        verdict, values = probe.verdict(stamp)
        assert verdict.message == 'approved', (verdict.message, values)
        probe.spin_until(lambda: probe.approved, 10, proc, 'approved_setpoints')
        first_approval_s = probe.approved[0][0] - started
    finally:
        probe.close()
        log = _stop(proc, tmp_path)
    assert 'loaded from the cache' in log, log[-2000:]
    print(f'\nsafety_monitor from a new install prefix: first status {first_status_s:.2f} s, '
          f'first approval {first_approval_s:.2f} s after start')


def _cache_without_the_motion_kernels(tmp_path) -> str:
    """A CDPM_TWIN_CACHE_DIR holding a copy of the set-up's kernel cache without the motion
    check's kernels (and without the batch kernels, which the monitor does not use).

    The monitor then compiles the motion kernels (about half of a cold start's minute) and
    loads the rest: the same path as from an empty cache (one kernel module missing is a cold
    start: compile in the background, say so, approve nothing until ready) at half the CPU."""
    from cdpm_twin.kernels.numba_cache import cache_root
    source = cache_root()
    copy_root = tmp_path / 'partly_cold_cache'

    def left_out(folder, names):
        if os.path.abspath(folder) != os.path.abspath(source):
            return []
        return [n for n in names if n.startswith(('motion', 'batch_check', '_batch_generated'))]

    shutil.copytree(source, copy_root / os.path.basename(source), ignore=left_out)
    return str(copy_root)


@pytest.mark.ros
def test_monitor_with_kernels_missing_from_the_cache_says_it_compiles_and_approves_nothing(
        install, tmp_path):
    _work, env = install
    probe = _MonitorProbe()
    proc, started = _start_monitor(env, tmp_path,
                                   {'CDPM_TWIN_CACHE_DIR': _cache_without_the_motion_kernels(
                                       tmp_path)})
    try:
        probe.spin_until(lambda: probe.kernel_statuses, 60, proc, 'a kernels status')
        first_status_s = probe.kernel_statuses[0][0] - started
        _t, state, status = probe.kernel_statuses[0]
        assert state == 'compiling' and 'compiling numba kernels' in status.message, status
        probe.spin_until(lambda: probe.pub.get_subscription_count() >= 1, 30, proc,
                         'the monitor subscribing to pose_to_check')
        early = probe.send()
        probe.spin_until(lambda: probe.verdict(early), 30, proc, 'the verdict while compiling')
        verdict, values = probe.verdict(early)
        # the compile takes tens of seconds: the command came while it ran
        assert values.get('criteria') == 'not_ready', values
        assert verdict.message.startswith('veto: compiling numba kernels'), verdict.message
        assert not probe.approved
        probe.spin_until(lambda: probe.kernel_statuses[-1][1] != 'compiling', 600, proc,
                         'the end of the compile')
        assert probe.kernel_statuses[-1][1] == 'ready', probe.kernel_statuses[-1][2]
        ready_s = probe.kernel_statuses[-1][0] - started
        stamp = probe.send()
        probe.spin_until(lambda: probe.verdict(stamp), 10, proc, 'the verdict when ready')
        assert probe.verdict(stamp)[0].message == 'approved'
    finally:
        probe.close()
        log = _stop(proc, tmp_path)
    assert 'compiling numba kernels' in log and 'compiled in' in log, log[-2000:]
    print(f'\nsafety_monitor without its motion kernels in the cache: first status '
          f'{first_status_s:.2f} s, '
          f'ready (compiled) {ready_s:.1f} s after start')
