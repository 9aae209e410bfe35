"""bringup as a supervisor, with real processes over DDS: a recorder that dies is restarted
into a new bag folder while the gate runs on; a gate process that dies stops the suite; the
ROS arguments reach every child (namespace, parameter files under it, commissioning)."""
import os
import re
import shutil
import signal
import subprocess
import sys
import threading

import pytest

from live_helpers import REPO_ROOT, WARMUP_POSE, Probe, wait_until

# starts nodes, but nothing here depends on CPU headroom: runs in the parallel phase
# (.ci/test.sh)
pytestmark = [pytest.mark.ros, pytest.mark.timing_free]

POSE_ARGS = [str(v) for v in WARMUP_POSE]


class Bringup:
    """`python -m cdpm_twin.nodes.bringup ...` with its output collected line by line."""

    def __init__(self, tmp_path, *args):
        from cdpm_twin.nodes.processes import node_environment, start
        # its own state files
        env = node_environment(extra={'XDG_STATE_HOME': str(tmp_path / 'state')})
        self.proc = start([sys.executable, '-m', 'cdpm_twin.nodes.bringup', *args],
                          env=env, cwd=tmp_path, stdout=subprocess.PIPE, text=True)
        self.lines = []
        self.reader = threading.Thread(target=self._read, daemon=True)
        self.reader.start()

    def _read(self):
        for line in self.proc.stdout:
            self.lines.append(line.rstrip('\n'))

    def output(self) -> str:
        return '\n'.join(self.lines)

    def line(self, pattern: str, timeout: float = 30.0):
        """The first output line that matches `pattern` (a regular expression)."""
        def found():
            assert self.proc.poll() is None or any(re.search(pattern, x) for x in self.lines), \
                f'bringup exited ({self.proc.returncode}):\n{self.output()[-3000:]}'
            return next((re.search(pattern, x) for x in self.lines if re.search(pattern, x)),
                        None)
        return wait_until(found, timeout, 0.05, f'a line {pattern!r}')

    def pids(self) -> dict:
        started = self.line(r'^bringup: started ').string
        return {name: int(pid) for name, pid in re.findall(r'(\w+) \(pid (\d+)\)', started)}

    def stop(self, timeout: float = 40.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
        try:
            self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self.reader.join(timeout=5)
        return self.proc.returncode


def alive(pid: int) -> bool:
    """The process exists and is not a zombie."""
    try:
        with open(f'/proc/{pid}/stat') as stat:
            return stat.read().rsplit(')', 1)[1].split()[0] != 'Z'
    except FileNotFoundError:
        return False


def recorder_gids(probe: Probe, namespace: str = '/') -> set:
    """The GIDs of the /rosout writers of nodes named recorder: one per recorder process."""
    return {bytes(i.endpoint_gid) for i in probe.node.get_publishers_info_by_topic('/rosout')
            if i.node_name == 'recorder' and i.node_namespace == namespace}


def approves(probe: Probe, stamp) -> bool:
    """The gate answers: a command sent now gets its verdict (approved, from WARMUP_POSE)."""
    from cdpm_twin.nodes.messages import pose_joint_state, stamp_text
    from live_helpers import verdict_values
    # sent again (later stamps) until one gets through: a command published before the
    # kinematics node and the monitor are matched all the way is lost (volatile)
    for attempt in range(20):
        sent = (stamp[0], stamp[1] + 1000 * attempt)
        probe.pose_pub.publish(pose_joint_state(WARMUP_POSE, sent))
        try:
            verdict = probe.wait_verdict(stamp_text(sent), 1.0)
        except TimeoutError:
            continue
        assert verdict.message == 'approved', (verdict.message, verdict_values(verdict))
        return True
    raise AssertionError(f'no verdict for a command stamped {stamp} in 20 tries')


@pytest.mark.ros
def test_a_killed_recorder_is_restarted_into_a_new_bag_and_the_gate_runs_on(tmp_path):
    bag = tmp_path / 'bag'
    bringup = Bringup(tmp_path, '--bag-dir', str(bag), '--initial-pose', *POSE_ARGS)
    probe = Probe(f'bringup_probe_{os.getpid()}')
    try:
        pids = bringup.pids()
        assert set(pids) == {'recorder', 'safety_monitor', 'kinematics_node'}, pids
        probe.wait_discovery()
        assert approves(probe, (10, 1))
        wait_until(lambda: recorder_gids(probe), 30, what='the recorder in the graph')
        old_recorders = recorder_gids(probe)

        os.kill(pids['recorder'], signal.SIGKILL)
        bringup.line(rf'^bringup: recorder \(pid {pids["recorder"]}\) exited with code -9')
        new_pid = int(bringup.line(r'^bringup: restarted recorder \(pid (\d+)\)').group(1))
        assert new_pid != pids['recorder']
        # a new recorder process in the graph, recording into the folder next to the old one
        wait_until(lambda: recorder_gids(probe) - old_recorders, 30,
                   what='a new recorder in the graph')
        wait_until(lambda: (tmp_path / 'bag_1' / 'metadata.yaml').exists()
                   or any((tmp_path / 'bag_1').glob('*.mcap')), 30, what='the new bag')
        # the gate never stopped: same processes, still answering
        for name in ('safety_monitor', 'kinematics_node'):
            assert alive(pids[name]), f'{name} died:\n{bringup.output()[-3000:]}'
        assert approves(probe, (10, 2))
        assert bringup.proc.poll() is None
    finally:
        probe.close()
        code = bringup.stop()
    text = bringup.output()
    assert code == 0, text[-3000:]
    assert 'the gate is broken' not in text
    stopped = bringup.line(r'^bringup: stopped ').string
    assert 'kinematics_node (0)' in stopped and 'safety_monitor (0)' in stopped, stopped
    assert 'recorder (0)' in stopped, stopped     # the restarted one, stopped cleanly
    assert (tmp_path / 'bag_1' / 'metadata.yaml').exists()
    assert bag.exists()      # the killed recorder's bag is kept (bag recover can close it)


@pytest.mark.ros
@pytest.mark.parametrize('composed', [False, True], ids=['separate', 'composed'])
def test_a_killed_gate_process_stops_the_suite(tmp_path, composed):
    gate = 'twin_container' if composed else 'safety_monitor'
    bringup = Bringup(tmp_path, '--bag-dir', str(tmp_path / 'bag'), '--initial-pose', *POSE_ARGS,
                      *(['--composed'] if composed else []))
    try:
        pids = bringup.pids()
        probe = Probe(f'bringup_probe_{os.getpid()}')
        try:
            probe.wait_discovery()     # everything up before the kill
        finally:
            probe.close()
        os.kill(pids[gate], signal.SIGKILL)
        bringup.proc.wait(timeout=40)
    finally:
        code = bringup.stop()
    text = bringup.output()
    assert code == 1, text[-3000:]
    assert re.search(rf'^bringup: {gate} \(pid {pids[gate]}\) exited with code -9 \(SIGKILL\): '
                     r'the gate is broken', text, re.M), text[-3000:]
    assert 'restarted' not in text
    for name, pid in pids.items():
        assert not alive(pid), f'{name} still runs'
    stopped = bringup.line(r'^bringup: stopped ').string
    assert 'recorder (0)' in stopped, stopped          # the rest stopped cleanly
    if not composed:
        assert 'kinematics_node (0)' in stopped, stopped


def _get_parameters(probe: Probe, node: str, names):
    from rcl_interfaces.srv import GetParameters
    from rclpy.parameter import parameter_value_to_python
    client = probe.node.create_client(GetParameters, f'{node}/get_parameters')
    try:
        assert client.wait_for_service(timeout_sec=20), f'{node}/get_parameters'
        future = client.call_async(GetParameters.Request(names=list(names)))
        wait_until(future.done, 10, what=f'the parameters of {node}')
        return [parameter_value_to_python(v) for v in future.result().values]
    finally:
        probe.node.destroy_client(client)


@pytest.mark.ros
@pytest.mark.parametrize('composed', [False, True], ids=['separate', 'composed'])
def test_ros_args_reach_every_child_under_a_namespace(tmp_path, composed):
    # a params dir whose monitor file differs from the built-in defaults: it must still
    # apply when the nodes run under a namespace (the files are keyed /**/<node>)
    params = tmp_path / 'params'
    shutil.copytree(os.path.join(REPO_ROOT, 'params'), params)
    monitor_file = params / 'safety_monitor.yaml'
    text = monitor_file.read_text()
    assert 'command_timeout_s: 0.5 ' in text
    monitor_file.write_text(text.replace('command_timeout_s: 0.5 ', 'command_timeout_s: 0.7 '))
    # a passed-through parameter file, keyed for any namespace as the shipped ones are
    overrides = tmp_path / 'overrides.yaml'
    overrides.write_text('/**/kinematics_node:\n  ros__parameters:\n    max_stroke_step_m: 0.04\n')
    bringup = Bringup(tmp_path, '--params-dir', str(params), '--bag-dir', str(tmp_path / 'bag'),
                      '--initial-pose', *POSE_ARGS, *(['--composed'] if composed else []),
                      '--ros-args', '-r', '__ns:=/twin_a', '--params-file', str(overrides))
    probe = Probe(f'bringup_probe_{os.getpid()}')
    try:
        bringup.pids()
        wanted = {('kinematics_node', '/twin_a'), ('safety_monitor', '/twin_a'),
                  ('recorder', '/twin_a')}
        wait_until(lambda: wanted <= set(probe.node.get_node_names_and_namespaces()), 30,
                   what='the nodes under /twin_a')
        assert not {n for n, ns in probe.node.get_node_names_and_namespaces()
                    if ns == '/' and n in {'kinematics_node', 'safety_monitor', 'recorder'}}
        timeout, pose = _get_parameters(probe, '/twin_a/safety_monitor',
                                        ['command_timeout_s', 'initial_pose'])
        assert timeout == 0.7                      # --params-dir, under the namespace
        assert list(pose) == WARMUP_POSE           # --initial-pose (composed: --node-param)
        step, = _get_parameters(probe, '/twin_a/kinematics_node', ['max_stroke_step_m'])
        assert step == 0.04                        # the passed-through --params-file
        # the topics are the namespace's: the monitor's verdicts on /twin_a/verdict
        wait_until(lambda: probe.node.count_publishers('/twin_a/verdict') >= 1
                   and probe.node.count_publishers('/twin_a/approved_setpoints') >= 1, 30,
                   what='/twin_a topics')
        assert probe.node.count_publishers('/verdict') == 0
    finally:
        probe.close()
        code = bringup.stop()
    assert code == 0, bringup.output()[-3000:]
