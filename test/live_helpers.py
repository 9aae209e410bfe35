"""Helpers of the live tests: real nodes in separate processes over DDS, no mocks.

- `spawn_node`: kinematics_node / safety_monitor as `sys.executable -m cdpm_twin.nodes.<name>
  --ros-args --params-file ...`, started by the package's one spawner (nodes/processes.py:
  own process group, output to a log; the environment, with
  ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST from conftest.py, is inherited; only ROS_DOMAIN_ID
  may be set per test module).
- `Probe`: the test process's own rclpy node (own context and domain) that publishes commands
  and records verdicts, clearances, /diagnostics and candidate setpoints.
- the recorder: a third process (`python test/live_helpers.py record ...`) subscribed to
  approved_setpoints. It checks every message it gets against the model (the pose commanded
  with that stamp must be safe per check_poses, and the setpoints must equal the model's
  inverse kinematics to 1e-12) and appends one JSON line per message to a file.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import threading
import time

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if REPO_ROOT not in sys.path:
    sys.path.insert(0, REPO_ROOT)

PARAMS_DIR = os.path.join(REPO_ROOT, 'params')
IK_TOLERANCE_M = 1e-12


def params_path(name: str) -> str:
    return os.path.join(PARAMS_DIR, name)


def node_env(domain_id: int | None = None) -> dict:
    """The environment of a node process of a test (nodes/processes.node_environment)."""
    from cdpm_twin.nodes.processes import node_environment
    return node_environment(domain_id=domain_id)


def commissioning_args(log_path: str, pose=None) -> list[str]:
    """`-p` arguments that commission a monitor the documented way: `initial_pose` (default
    WARMUP_POSE, where every test starts) and a state file of its own beside its log (a test
    never inherits another test's last approved pose)."""
    from cdpm_twin.nodes.bringup import commissioning_parameters
    params = commissioning_parameters(WARMUP_POSE if pose is None else pose,
                                      os.path.splitext(log_path)[0] + '.state.json')
    return [word for key, value in params.items() for word in ('-p', f'{key}:={value}')]


def spawn_node(module: str, params_file, log_path: str, domain_id: int | None = None,
               extra_args=(), commission: bool = True) -> subprocess.Popen:
    """Start cdpm_twin.nodes.<module> with a parameter file (or a list of them, e.g. for
    twin_container); output goes to log_path. A monitor (alone or in the container) is
    commissioned (`commissioning_args`) unless `commission` is false or extra_args set the
    state file."""
    from cdpm_twin.nodes.processes import node_command, start
    command = node_command(module, params_file) + list(extra_args)
    if commission and module in ('safety_monitor', 'twin_container') and \
            not any(str(a).startswith('state_file:=') for a in extra_args):
        words = commissioning_args(log_path)
        if module == 'twin_container':
            # the monitor's parameters, not the kinematics node's (which refuses keys it
            # does not know): --node-param, before --ros-args, as bringup --composed does
            words = [w for pair in zip(words[::2], words[1::2])
                     for w in ('--node-param', f'safety_monitor:{pair[1]}')]
            at = command.index('--ros-args')
            command[at:at] = words
        else:
            command += words
    return start(command, log_path, env=node_env(domain_id), cwd=REPO_ROOT, log_mode='w')


def spawn_recorder(out_path: str, expected_path: str, log_path: str,
                   domain_id: int | None = None,
                   params_file: str | None = None) -> subprocess.Popen:
    from cdpm_twin.nodes.processes import start
    command = [sys.executable, os.path.abspath(__file__), 'record', '--out', out_path,
               '--expected', expected_path, '--params-file',
               params_file or params_path('safety_monitor.yaml')]
    return start(command, log_path, env=node_env(domain_id), cwd=REPO_ROOT, log_mode='w')


def stop_process(proc: subprocess.Popen, timeout: float = 5.0) -> int:
    """SIGINT, then SIGKILL after `timeout`; the exit code (nodes/processes.stop)."""
    from cdpm_twin.nodes.processes import stop
    return stop(proc, timeout)


def read_log(proc) -> str:
    with open(proc.log_path, encoding='utf-8', errors='replace') as stream:
        return stream.read()


def read_jsonl(path: str) -> list[dict]:
    if not os.path.exists(path):
        return []
    with open(path, encoding='utf-8') as stream:
        lines = stream.read().splitlines()
    out = []
    for line in lines:
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            pass   # a line being written
    return out


# How long a test waits for nodes it has just started to be discovered and to answer. A start
# is a wait, not a figure: in the parallel phase of .ci/test.sh the other worker may be
# compiling kernels or starting four processes of its own on the same two cores, and a start
# that took over 20 s there has been seen (the figures of a start are bench's, not a test's).
NODE_START_TIMEOUT_S = 60.0


def log_tails(processes, chars: int = 1500) -> str:
    """The end of each (name, process) pair's log and whether it still runs, for an error."""
    parts = []
    for name, proc in processes:
        state = 'running' if proc.poll() is None else f'exited with {proc.returncode}'
        try:
            text = read_log(proc)[-chars:]
        except OSError as error:
            text = f'(no log: {error})'
        parts.append(f'--- {name} ({state}), end of its log:\n{text}')
    return '\n'.join(parts)


def wait_until(predicate, timeout: float, period: float = 0.01, what: str = 'condition'):
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise TimeoutError(f'timed out after {timeout} s waiting for {what}')
        time.sleep(period)


class ProbeNode:
    """A node of the test process in an rclpy context of its own (its own domain), spun by a
    thread: a subclass creates its endpoints, then calls `start_spinning`. Received messages
    are kept as (monotonic time, msg) under `lock`, a Condition that `wait_for` waits on."""

    def __init__(self, name: str, domain_id: int | None = None, namespace: str | None = None):
        import rclpy
        from rclpy.context import Context
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        # in `namespace`, the relative topics are that suite's (/diagnostics is absolute)
        self.node = rclpy.create_node(name, context=self.context, namespace=namespace)
        self.lock = threading.Condition()
        self.executor = self.thread = None

    def start_spinning(self) -> None:
        from rclpy.executors import SingleThreadedExecutor
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self):
        from rclpy.executors import ExternalShutdownException
        try:
            self.executor.spin()
        except (ExternalShutdownException, Exception):  # noqa: BLE001 - shutting down
            pass

    def _store(self, target):
        """A callback that appends (monotonic time, msg) to `target` and wakes waiters."""
        def callback(msg):
            with self.lock:
                target.append((time.monotonic(), msg))
                self.lock.notify_all()
        return callback

    def close(self):
        import rclpy
        try:
            if self.executor is not None:
                self.executor.shutdown(timeout_sec=1.0)
            self.node.destroy_node()
        finally:
            rclpy.try_shutdown(context=self.context)
            if self.thread is not None:
                self.thread.join(timeout=2.0)

    def wait_for(self, predicate, timeout: float = 5.0, what: str = 'condition'):
        """predicate()'s first true value, checked whenever a message arrives (TimeoutError
        after `timeout` s)."""
        deadline = time.monotonic() + timeout
        with self.lock:
            while True:
                value = predicate()
                if value:
                    return value
                left = deadline - time.monotonic()
                if left <= 0:
                    raise TimeoutError(f'timed out after {timeout} s waiting for {what}')
                self.lock.wait(min(left, 0.05))


class Probe(ProbeNode):
    """The test process's node: publishes commands, records what the twin publishes."""

    def __init__(self, name: str = 'test_probe', domain_id: int | None = None,
                 namespace: str | None = None):
        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
        from geometry_msgs.msg import PoseStamped
        from sensor_msgs.msg import JointState

        from visualization_msgs.msg import MarkerArray

        from cdpm_twin.nodes.safety_monitor import (DIAGNOSTICS_QOS, MARKER_QOS, STREAM_QOS,
                                                    VERDICT_QOS)

        super().__init__(name, domain_id, namespace)
        self.verdicts = []
        self.clearances = []
        self.diagnostics = []
        self.candidates = []
        self.pose_pub = self.node.create_publisher(JointState, 'pose_command', STREAM_QOS)
        self.pose6_pub = self.node.create_publisher(PoseStamped, 'pose_command_6dof', STREAM_QOS)
        self.check_pub = self.node.create_publisher(JointState, 'pose_to_check', STREAM_QOS)
        self.node.create_subscription(DiagnosticStatus, 'verdict', self._store(self.verdicts),
                                      VERDICT_QOS)
        self.node.create_subscription(JointState, 'clearances', self._store(self.clearances),
                                      STREAM_QOS)
        self.node.create_subscription(DiagnosticArray, '/diagnostics',
                                      self._store(self.diagnostics), DIAGNOSTICS_QOS)
        self.node.create_subscription(JointState, 'candidate_setpoints',
                                      self._store(self.candidates), STREAM_QOS)
        self.markers = []
        self.node.create_subscription(MarkerArray, 'markers', self._store(self.markers),
                                      MARKER_QOS)
        from cdpm_twin.nodes.gate_state import GATE_STATE_QOS, GATE_STATE_TOPIC
        self.approved, self.gate_states, self.measured_verdicts = [], [], []
        self.node.create_subscription(JointState, 'approved_setpoints',
                                      self._store(self.approved), STREAM_QOS)
        self.node.create_subscription(DiagnosticStatus, GATE_STATE_TOPIC,
                                      self._store(self.gate_states), GATE_STATE_QOS)
        self.node.create_subscription(DiagnosticStatus, 'measured_verdict',
                                      self._store(self.measured_verdicts), VERDICT_QOS)
        self.rejection_pub = self.node.create_publisher(DiagnosticStatus, 'rejected_commands',
                                                        STREAM_QOS)
        self.start_spinning()

    # -- waiting -------------------------------------------------------------------------------
    def wait_discovery(self, timeout: float = NODE_START_TIMEOUT_S):
        """Until the kinematics node subscribes to the commands, the monitor to the poses to
        check and the rejection notices, and both publish what the probe records; a timeout
        names the endpoints still missing."""
        def endpoints():
            return {'pose_command readers': self.pose_pub.get_subscription_count(),
                    'pose_command_6dof readers': self.pose6_pub.get_subscription_count(),
                    'pose_to_check readers': self.check_pub.get_subscription_count(),
                    'rejection notices matched': int(rejections_connected(self.node)),
                    'verdict writers': self.node.count_publishers('verdict'),
                    'clearances writers': self.node.count_publishers('clearances'),
                    'candidate_setpoints writers':
                        self.node.count_publishers('candidate_setpoints')}
        try:
            wait_until(lambda: min(endpoints().values()) >= 1, timeout,
                       what='discovery of kinematics_node and safety_monitor')
        except TimeoutError as error:
            missing = [name for name, count in endpoints().items() if count < 1]
            raise TimeoutError(f'{error}; still missing: {", ".join(missing)}') from None

    def gate(self, since: float = 0.0):
        """The newest gate_state (parsed) received at or after `since`, or None."""
        from cdpm_twin.nodes.gate_state import parse_gate_state
        if self.gate_states and self.gate_states[-1][0] >= since:
            return parse_gate_state(self.gate_states[-1][1])
        return None

    def wait_gate(self, predicate, timeout: float = 5.0, since: float = 0.0):
        """The first newest gate_state that satisfies `predicate` (TimeoutError if none)."""
        def found():
            gate = self.gate(since)
            return gate if gate is not None and predicate(gate) else None
        return self.wait_for(found, timeout, 'gate_state')

    def verdict_for(self, stamp: str):
        for _, v in reversed(self.verdicts):
            if verdict_values(v).get('stamp') == stamp:
                return v
        return None

    def wait_verdict(self, stamp: str, timeout: float = 5.0):
        return self.wait_for(lambda: self.verdict_for(stamp), timeout, f'verdict for {stamp}')

    def latest_status(self, name: str, since: float = 0.0):
        for t, array in reversed(self.diagnostics):
            if t < since:
                break
            for status in array.status:
                if status.name == name:
                    return status
        return None

    def wait_status(self, name: str, predicate, timeout: float = 5.0, since: float = 0.0):
        def found():
            for t, array in reversed(self.diagnostics):
                if t < since:
                    return None
                for status in array.status:
                    if status.name == name and predicate(status):
                        return status
            return None
        return self.wait_for(found, timeout, f'status {name!r}')


def rejections_connected(node) -> bool:
    """The kinematics node publishes rejection notices and the monitor subscribes to them."""
    from cdpm_twin.nodes.messages import REJECTION_TOPIC
    return (node.count_publishers(REJECTION_TOPIC) >= 1
            and node.count_subscribers(REJECTION_TOPIC) >= 1)


def verdict_values(status) -> dict:
    return {kv.key: kv.value for kv in status.values}


def outputs_matched(node, outputs_status, topic: str = 'approved_setpoints',
                    subscriber: str | None = None) -> bool:
    """The monitor's 'outputs' status reports `topic` matched by every subscriber the graph
    (seen from `node`) lists, `subscriber` (a node name) among them: a volatile message
    published before that is lost for the late ones."""
    subscribers = node.get_subscriptions_info_by_topic('/' + topic.lstrip('/'))
    if not subscribers or (subscriber is not None
                           and not any(info.node_name == subscriber for info in subscribers)):
        return False
    return int(status_values(outputs_status)[topic]) >= len(subscribers)


def status_values(status) -> dict:
    return verdict_values(status)


# -- the recorder process ------------------------------------------------------------------------
def recorder_main(argv) -> int:
    parser = argparse.ArgumentParser(description='record and check approved_setpoints')
    parser.add_argument('command', choices=['record'])
    parser.add_argument('--out', required=True)
    parser.add_argument('--expected', required=True,
                        help='JSON: stamp "sec.nanosec" -> {"pose": [7], "rate": [7] or null}')
    parser.add_argument('--params-file', required=True, help="the monitor's parameter file")
    options = parser.parse_args(argv)

    import numpy as np
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from sensor_msgs.msg import JointState

    from cdpm_twin.model.kinematics import actuator_rates, inverse_kinematics
    from cdpm_twin.model.manipulator import thesis_manipulator
    from cdpm_twin.model.safety import check_poses, load_thresholds
    from cdpm_twin.nodes.messages import actuator_names, parse_setpoints, stamp_text
    # a deep reader queue: this recorder checks each message with numpy (~1 ms) and falls
    # behind a burst; a KEEP_LAST 100 reader would drop the oldest silently (msg_docs/topics.md)
    from cdpm_twin.nodes.draining import RECEIVE_QOS

    with open(options.expected, encoding='utf-8') as stream:
        expected = json.load(stream)
    manip = thesis_manipulator()
    thresholds = load_thresholds(options.params_file)
    names = list(actuator_names(manip.cable_count))
    out = open(options.out, 'a', encoding='utf-8')

    def check(msg) -> list[str]:
        problems = []
        if list(msg.name) != names:
            problems.append(f'names {list(msg.name)}')
        sp = parse_setpoints(msg, manip.cable_count)
        key = stamp_text(sp.stamp)
        if key not in expected:
            return problems + [f'no command was sent with stamp {key}']
        pose = np.array(expected[key]['pose'])
        report = check_poses(manip, pose, thresholds)
        if not bool(report.safe):
            problems.append('approved an unsafe pose: '
                            + '; '.join(r['message'] for r in report.reasons()))
        ik = inverse_kinematics(manip, pose).actuator_positions
        error = float(np.max(np.abs(sp.positions_m - ik)))
        if not error <= IK_TOLERANCE_M:
            problems.append(f'positions differ from the IK by {error:g} m')
        rate = expected[key].get('rate')
        if rate is None:
            if sp.rates_mps is not None:
                problems.append('velocity given for a command without velocity')
        elif sp.rates_mps is None:
            problems.append('velocity missing')
        else:
            qdot = actuator_rates(manip, pose, np.array(rate))
            error = float(np.max(np.abs(sp.rates_mps - qdot)))
            if not error <= IK_TOLERANCE_M:
                problems.append(f'velocities differ from the model by {error:g} m/s')
        efforts = np.append(report.tensions_n, report.prismatic_force_n)
        if sp.efforts_n is None or not np.allclose(sp.efforts_n, efforts, rtol=1e-9, atol=1e-9):
            problems.append('efforts differ from the model tensions / zeta_9')
        return problems

    previous = {'positions': None}

    def on_message(msg):
        # the monitor's hold: the previous positions again, zero velocity (nothing new)
        hold = (previous['positions'] == list(msg.position) and len(msg.velocity) == len(
            msg.position) and all(v == 0.0 for v in msg.velocity))
        previous['positions'] = list(msg.position)
        try:
            problems = [] if hold else check(msg)
        except Exception as error:  # noqa: BLE001 - a malformed message is a finding
            problems = [f'unreadable setpoints: {error}']
        row = {'stamp': stamp_text(msg.header.stamp), 'ok': not problems,
               'problems': problems, 'received': time.time(), 'position': list(msg.position)}
        if hold:
            row['hold'] = True
        out.write(json.dumps(row) + '\n')
        out.flush()

    rclpy.init()
    node = rclpy.create_node('approved_setpoints_recorder')
    sub = node.create_subscription(JointState, 'approved_setpoints', on_message, RECEIVE_QOS)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    ready_written = False
    try:
        while rclpy.ok():
            executor.spin_once(timeout_sec=0.05)
            if not ready_written and sub.get_publisher_count() >= 1:
                ready_written = True
                out.write(json.dumps({'ready': True}) + '\n')
                out.flush()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        out.close()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(recorder_main(sys.argv[1:]))


# -- a running twin: both nodes, the recorder and a probe ----------------------------------------
WARMUP_STAMP = (0, 999)
WARMUP_POSE = [5.0, 5.0, 4.0, 0.0, 0.0, 0.0, 3.0]


class Twin:
    """kinematics_node + safety_monitor + recorder subprocesses and a Probe, in one domain.

    expected: stamp text -> {'pose': [7], 'rate': [7] or None} of every command the test will
    send that may be approved (the recorder flags any other approved stamp). composed: both
    nodes in one twin_container process (then `kinematics` and `monitor` are that process).
    """

    def __init__(self, folder, expected: dict, domain_id: int | None = None,
                 monitor_params: str | None = None, kinematics_params: str | None = None,
                 composed: bool = False):
        from cdpm_twin.nodes.messages import stamp_text
        self.folder = str(folder)
        self.domain_id = domain_id
        expected = dict(expected)
        expected[stamp_text(WARMUP_STAMP)] = {'pose': WARMUP_POSE, 'rate': None}
        self.expected_path = os.path.join(self.folder, 'expected.json')
        with open(self.expected_path, 'w', encoding='utf-8') as stream:
            json.dump(expected, stream)
        self.approved_path = os.path.join(self.folder, 'approved.jsonl')
        self.monitor_params = monitor_params or params_path('safety_monitor.yaml')
        kinematics_params = kinematics_params or params_path('kinematics_node.yaml')
        if composed:
            self.kinematics = self.monitor = spawn_node(
                'twin_container', [kinematics_params, self.monitor_params],
                os.path.join(self.folder, 'twin_container.log'), domain_id)
        else:
            self.kinematics = spawn_node('kinematics_node', kinematics_params,
                                         os.path.join(self.folder, 'kinematics_node.log'),
                                         domain_id)
            self.monitor = spawn_node('safety_monitor', self.monitor_params,
                                      os.path.join(self.folder, 'safety_monitor.log'),
                                      domain_id)
        self.recorder = spawn_recorder(self.approved_path, self.expected_path,
                                       os.path.join(self.folder, 'recorder.log'), domain_id,
                                       self.monitor_params)
        self.probe = Probe(f'probe_{os.getpid()}', domain_id)

    def start(self, timeout: float = NODE_START_TIMEOUT_S):
        """Wait for discovery, then for one command to go the whole way (command ->
        kinematics -> monitor -> verdict, clearances and the recorder): the proof that every
        endpoint is matched, whatever stale endpoints the graph still lists. A timeout names
        what was missing and carries the end of each node's log."""
        try:
            return self._start(timeout)
        except TimeoutError as error:
            raise TimeoutError(f'{error}\n{log_tails(self.processes())}') from None

    def processes(self):
        """(name, process) of the twin's node processes."""
        if self.kinematics is self.monitor:
            return (('twin_container', self.monitor), ('recorder', self.recorder))
        return (('kinematics_node', self.kinematics), ('safety_monitor', self.monitor),
                ('recorder', self.recorder))

    def _start(self, timeout: float):
        from cdpm_twin.nodes.messages import pose_joint_state, stamp_text
        self.probe.wait_discovery(timeout)
        wait_until(lambda: any(r.get('ready') for r in read_jsonl(self.approved_path)),
                   timeout, what='the recorder to see the monitor')
        key = stamp_text(WARMUP_STAMP)
        deadline = time.monotonic() + timeout
        while True:
            self.assert_alive()
            self.probe.pose_pub.publish(pose_joint_state(WARMUP_POSE, WARMUP_STAMP))
            try:
                self.probe.wait_verdict(key, 0.5)
                wait_until(lambda: self.approved(key), 0.5, what='warm-up approval')
                self.probe.wait_for(lambda: any(stamp_text(m.header.stamp) == key
                                                for _, m in self.probe.clearances), 0.5)
                break
            except TimeoutError:
                if time.monotonic() > deadline:
                    raise
        return self

    def approved(self, key: str | None = None, code: int | None = None) -> list[dict]:
        """The recorder's entries (all, of one stamp, or of one nanosec code)."""
        rows = [r for r in read_jsonl(self.approved_path) if 'stamp' in r and not r.get('hold')]
        if key is not None:
            rows = [r for r in rows if r['stamp'] == key]
        if code is not None:
            rows = [r for r in rows if int(r['stamp'].split('.')[1]) == code]
        return rows

    def assert_alive(self):
        for name, proc in self.processes():
            if proc.poll() is not None:
                raise AssertionError(f'{name} exited with {proc.returncode}:\n{read_log(proc)}')

    def close(self):
        self.probe.close()
        for proc in (self.kinematics, self.monitor, self.recorder):
            stop_process(proc)
