"""Helpers of the reliability tests (fuzz, faults, load, several hosts, security).

Everything here runs real rclpy nodes in separate processes over DDS; nothing is mocked.

- `module_domain(k)`: a ROS domain of its own per test module (201..232), so that a node
  killed with SIGKILL in one module (its participant stays in the graph until its lease runs
  out) is never seen by another module, nor by the session's other tests (domains 1..200).
- `stream_pose(k)`, `stream_stamp(k, code)`: the command stream of the load and fault tests:
  a slow, smooth loop of safe poses around the centre of the thesis workspace, one pose per
  index k; the stamp encodes k and a per-run code, so every message maps back to its command.
- the streamer process (`python test/reliability_helpers.py stream ...`): publishes the stream
  at a fixed rate on pose_command (or pose_to_check) and writes its progress (index k against
  wall-clock time) and a summary to a JSON-lines file.
- the approved-setpoints recorder process (`python test/reliability_helpers.py record ...`):
  a plain subscriber of approved_setpoints that writes every message it gets (stamp,
  positions, velocities, efforts, arrival time) to a JSON-lines file, and the number of
  publishers on the topic whenever it changes. It checks nothing itself, so that it keeps up
  with 1 kHz; `verify_approved` checks the rows afterwards against the model (batched
  `check_poses`: every approved pose must be safe, and the setpoints must be its inverse
  kinematics to 1e-12 m).
- `LightProbe`: the test process's own node (own context): publishers for every command topic
  and subscribers of /diagnostics and, optionally, `verdict` (deep queue) only, so that it
  does not drown in 1 kHz clearances and candidates.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import signal
import subprocess
import sys
import time

from live_helpers import (NODE_START_TIMEOUT_S, ProbeNode,  # noqa: E402,F401 - shared
                          read_jsonl, rejections_connected, wait_until)

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TEST_DIR = os.path.dirname(os.path.abspath(__file__))
for _path in (REPO_ROOT, TEST_DIR):
    if _path not in sys.path:
        sys.path.insert(0, _path)

IK_TOLERANCE_M = 1e-12
STREAM_BASE_SEC = 100_000
LONG = os.environ.get('CDPM_TWIN_LONG') == '1'
MONITOR_STATUS = '/safety_monitor: '
KINEMATICS_STATUS = '/kinematics_node: commands'


def module_domain(k: int) -> int:
    """The domain id of test module k (0..9): slot 10 + k of the process's block
    (test/domains.py)."""
    from domains import domain
    return domain(10 + k)


# -- the command stream ---------------------------------------------------------------------------
STREAM_CENTRE = (5.0, 5.0, 4.2, 0.0, 0.0, 0.0, 3.0)
STREAM_PERIOD = 20_000        # poses per loop (20 s at 1 kHz)


def stream_pose(k):
    """Pose k of the command stream (7,) or poses (n, 7) for an index array: a slow loop
    (radius 0.3 m in x-y, +-0.1 m in z, +-0.05 rad in phi_x, +-0.3 m in s23), safe everywhere
    and between consecutive indices (steps below 0.1 mm at 1 kHz)."""
    import numpy as np
    k = np.asarray(k, dtype=float)
    a = 2.0 * math.pi * k / STREAM_PERIOD
    x0, y0, z0, _, _, _, s0 = STREAM_CENTRE
    pose = np.stack([x0 + 0.3 * np.cos(a), y0 + 0.3 * np.sin(a), z0 + 0.1 * np.sin(2 * a),
                     0.05 * np.sin(a), np.zeros_like(a), np.zeros_like(a),
                     s0 + 0.3 * np.sin(3 * a)], axis=-1)
    return pose


def stream_stamp(k: int, code: int) -> tuple[int, int]:
    """(sec, nanosec) of command k of run `code` (0 <= code < 1_000_000)."""
    return STREAM_BASE_SEC + k // 1000, (k % 1000) * 1_000_000 + code


def stamp_key(stamp) -> str:
    sec, nanosec = stamp
    return f'{int(sec)}.{int(nanosec):09d}'


def stream_index(key: str) -> tuple[int, int]:
    """(k, code) of a stream stamp text 'sec.nanosec'."""
    sec, nanosec = key.split('.')
    sec, nanosec = int(sec), int(nanosec)
    return (sec - STREAM_BASE_SEC) * 1000 + nanosec // 1_000_000, nanosec % 1_000_000


# -- subprocesses (over the package's one spawner, nodes/processes.py) -------------------------
def env_for(domain_id: int | None = None, extra: dict | None = None) -> dict:
    """The environment of a process of these tests (nodes/processes.node_environment)."""
    from cdpm_twin.nodes.processes import node_environment
    return node_environment(domain_id=domain_id, extra=extra)


def spawn(args, log_path: str, domain_id: int | None = None, env_extra: dict | None = None,
          prefix=()) -> subprocess.Popen:
    """`[*prefix, sys.executable, *args]` with the inherited environment, in its own process
    group; output appended to log_path."""
    from cdpm_twin.nodes.processes import start
    return start([*prefix, sys.executable, *args], log_path, env=env_for(domain_id, env_extra),
                 cwd=REPO_ROOT)


def spawn_monitor(params_file: str, log_path: str, domain_id=None, parameters=None,
                  env_extra=None, prefix=(), commission: bool = True):
    """The monitor in its own process; commissioned the documented way (WARMUP_POSE and a
    state file beside its log) unless `commission` is false or `parameters` name the state
    file."""
    from cdpm_twin.nodes.processes import node_command
    parameters = dict(parameters or {})
    if commission and 'state_file' not in parameters:
        from cdpm_twin.nodes.bringup import commissioning_parameters
        parameters = {**commissioning_parameters(
            WARMUP_POSE, os.path.splitext(log_path)[0] + '.state.json'), **parameters}
    command = node_command('safety_monitor', params_file, parameters)
    return spawn(command[1:], log_path, domain_id, env_extra, prefix)


def spawn_kinematics(params_file: str, log_path: str, domain_id=None, parameters=None,
                     env_extra=None, prefix=()):
    from cdpm_twin.nodes.processes import node_command
    command = node_command('kinematics_node', params_file, parameters)
    return spawn(command[1:], log_path, domain_id, env_extra, prefix)


def spawn_streamer(out_path: str, log_path: str, rate_hz: float, duration_s: float, code: int,
                   domain_id=None, start_k: int = 0, topic: str = 'pose_command',
                   wait_subscribers: int = 1, env_extra=None, prefix=()):
    return spawn([os.path.abspath(__file__), 'stream', '--out', out_path, '--rate',
                  str(rate_hz), '--duration', str(duration_s), '--code', str(code),
                  '--start-k', str(start_k), '--topic', topic,
                  '--wait-subscribers', str(wait_subscribers)],
                 log_path, domain_id, env_extra, prefix)


def spawn_approved_recorder(out_path: str, log_path: str, domain_id=None, env_extra=None,
                            prefix=(), also=()):
    """The approved_setpoints recorder; `also`: further JointState topics to record (their
    rows carry 'topic')."""
    return spawn([os.path.abspath(__file__), 'record', '--out', out_path, '--also',
                  ','.join(also)], log_path, domain_id, env_extra, prefix)


def stop(proc: subprocess.Popen | None, timeout: float = 10.0) -> int | None:
    """SIGINT, then SIGKILL after `timeout`; the exit code (nodes/processes.stop)."""
    from cdpm_twin.nodes.processes import stop as stop_process
    return stop_process(proc, timeout)


def kill9(proc: subprocess.Popen) -> None:
    """SIGKILL to the process (only: a fault test kills exactly one process), and wait."""
    proc.send_signal(signal.SIGKILL)
    proc.wait()


def read_log(proc) -> str:
    try:
        with open(proc.log_path, encoding='utf-8', errors='replace') as stream:
            return stream.read()
    except OSError:
        return ''


def is_hold(positions, velocities, previous_positions) -> bool:
    """A message on approved_setpoints is the monitor's hold (msg_docs/topics.md) when it
    repeats the previous message's positions exactly with zero velocity: nothing new to
    check (the positions were checked when they were approved)."""
    return (previous_positions is not None and list(positions) == list(previous_positions)
            and len(velocities) == len(positions) and all(v == 0.0 for v in velocities))


def approved_rows(path: str, topic: str | None = None, holds: bool = False) -> list[dict]:
    """Rows of approved_setpoints (topic None; without the holds unless `holds`) or of
    another recorded topic."""
    return [r for r in read_jsonl(path) if 'stamp' in r and r.get('topic') == topic
            and (holds or not r.get('hold'))]


def wait_ready(path: str, timeout: float = NODE_START_TIMEOUT_S, what: str = 'recorder'):
    return wait_until(lambda: any(r.get('ready') for r in read_jsonl(path)), timeout,
                      what=f'{what} to be ready')


# -- checking what was approved ------------------------------------------------------------------
def verify_approved(rows: list[dict], commanded: dict, manipulator=None, thresholds=None,
                    rates: dict | None = None) -> list[str]:
    """Problems of approved-setpoint rows (from the recorder process).

    commanded: stamp text -> pose (7,) of every well-formed command that was sent (an approval
    of any other stamp is a problem). Every approved pose must be safe per check_poses with
    `thresholds` (default: params/safety_monitor.yaml's), its positions the inverse kinematics
    to 1e-12 m and its efforts the model's tensions / zeta_9.
    """
    import numpy as np

    from cdpm_twin.model.kinematics import actuator_rates
    from cdpm_twin.model.manipulator import thesis_manipulator
    from cdpm_twin.model.safety import check_poses, load_thresholds
    from cdpm_twin.nodes.messages import actuator_names

    manipulator = manipulator or thesis_manipulator()
    thresholds = thresholds or load_thresholds(os.path.join(REPO_ROOT, 'params',
                                                            'safety_monitor.yaml'))
    names = list(actuator_names(manipulator.cable_count))
    problems, known, poses = [], [], []
    for row in rows:
        if row.get('names') is not None and row['names'] != names:
            problems.append(f"{row['stamp']}: names {row['names']}")
        if row.get('hold'):
            continue          # an exact repeat of the approval before it, at zero velocity
        if row['stamp'] not in commanded:
            problems.append(f"{row['stamp']}: approved, but no well-formed command had it")
            continue
        known.append(row)
        poses.append(commanded[row['stamp']])
    if not known:
        return problems
    poses = np.array(poses, dtype=float)
    report = check_poses(manipulator, poses, thresholds)
    positions = np.array([r['p'] for r in known], dtype=float)
    if positions.shape != report.actuator_positions.shape:
        return problems + [f'setpoint positions of shape {positions.shape}']
    error = np.max(np.abs(positions - report.actuator_positions), axis=-1)
    efforts_model = np.concatenate([report.tensions_n, report.prismatic_force_n[:, None]], -1)
    for i, row in enumerate(known):
        if not bool(report.safe[i]):
            problems.append(f"{row['stamp']}: approved an unsafe pose {poses[i].tolist()}: "
                            + '; '.join(r['message'] for r in report.reasons(i)))
        if not error[i] <= IK_TOLERANCE_M:
            problems.append(f"{row['stamp']}: positions differ from the IK by {error[i]:g} m")
        effort = np.array(row.get('e') or [], dtype=float)
        if effort.shape != efforts_model[i].shape or not np.allclose(
                effort, efforts_model[i], rtol=1e-9, atol=1e-9):
            problems.append(f"{row['stamp']}: efforts differ from the model")
        if rates is not None and row['stamp'] in rates:
            rate = rates[row['stamp']]
            if rate is None:
                if row.get('v'):
                    problems.append(f"{row['stamp']}: velocity given for a command without")
            elif not row.get('v'):
                problems.append(f"{row['stamp']}: velocity missing")
            else:
                qdot = actuator_rates(manipulator, poses[i], np.asarray(rate, dtype=float))
                if not np.allclose(row['v'], qdot, rtol=1e-9, atol=1e-12):
                    problems.append(f"{row['stamp']}: velocities differ from the model")
    return problems


# -- the test process's probe --------------------------------------------------------------------
class LightProbe(ProbeNode):
    """A node in the test process (own context): command publishers; subscribers of
    /diagnostics (depth 100) and optionally verdict (transient local, depth 10000)."""

    def __init__(self, name: str, domain_id: int | None = None, verdicts: bool = True):
        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
        from geometry_msgs.msg import PoseStamped
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import JointState

        from cdpm_twin.nodes.safety_monitor import STREAM_QOS

        super().__init__(name, domain_id)
        self.verdicts: list = []
        self._verdict_by_stamp: dict = {}     # stamp text -> the latest verdict for it
        self.diagnostics: list = []
        self.pose_pub = self.node.create_publisher(JointState, 'pose_command', STREAM_QOS)
        self.pose6_pub = self.node.create_publisher(PoseStamped, 'pose_command_6dof',
                                                    STREAM_QOS)
        self.check_pub = self.node.create_publisher(JointState, 'pose_to_check', STREAM_QOS)
        deep = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                          reliability=ReliabilityPolicy.RELIABLE)
        self.node.create_subscription(DiagnosticArray, '/diagnostics',
                                      self._store(self.diagnostics), deep)
        if verdicts:
            latched = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10000,
                                 reliability=ReliabilityPolicy.RELIABLE,
                                 durability=DurabilityPolicy.TRANSIENT_LOCAL)
            self.node.create_subscription(DiagnosticStatus, 'verdict', self._store_verdict,
                                          latched)
        self.start_spinning()

    def _store_verdict(self, msg):
        stamp = next((kv.value for kv in msg.values if kv.key == 'stamp'), None)
        with self.lock:
            self.verdicts.append((time.monotonic(), msg))
            if stamp is not None:
                self._verdict_by_stamp[stamp] = msg
            self.lock.notify_all()

    def statuses(self, name: str, since: float = 0.0) -> list[tuple[float, object]]:
        """(arrival time, status) of every /diagnostics status called `name`."""
        with self.lock:
            return [(t, s) for t, array in self.diagnostics if t >= since
                    for s in array.status if s.name == name]

    def status_stamps(self, name: str, since: float = 0.0) -> list[float]:
        """Header stamps (s, the publishing node's clock) of the /diagnostics arrays that
        carry a status called `name`, of those that arrived at or after `since`."""
        with self.lock:
            return [a.header.stamp.sec + 1e-9 * a.header.stamp.nanosec
                    for t, a in self.diagnostics
                    if t >= since and any(s.name == name for s in a.status)]

    def latest_status(self, name: str, since: float = 0.0):
        found = self.statuses(name, since)
        return found[-1][1] if found else None

    def wait_status(self, name: str, predicate=lambda s: True, timeout: float = 5.0,
                    since: float = 0.0):
        def found():
            for t, array in reversed(self.diagnostics):
                if t < since:
                    return None
                for status in array.status:
                    if status.name == name and predicate(status):
                        return status
            return None
        return self.wait_for(found, timeout, f'status {name!r}')

    def verdict_for(self, key: str):
        """The latest verdict for stamp text `key`, or None (a dict look-up: a fuzz run of
        100,000 commands must not scan every verdict per command)."""
        with self.lock:
            return self._verdict_by_stamp.get(key)

    def wait_verdict(self, key: str, timeout: float = 5.0):
        return self.wait_for(lambda: self.verdict_for(key), timeout, f'verdict for {key}')


def values(status) -> dict:
    """The key/values of a DiagnosticStatus as a dict."""
    return {kv.key: kv.value for kv in status.values}


def diagnostics_gaps(times: list[float], start: float, end: float) -> float:
    """The longest interval without a message in [start, end] (s)."""
    points = [start] + sorted(t for t in times if start <= t <= end) + [end]
    return max(b - a for a, b in zip(points, points[1:]))


# -- /dev/shm -----------------------------------------------------------------------------------
SHM_DIR = '/dev/shm'


def shm_files() -> set[str]:
    """Fast DDS shared-memory files (segments, their `_el` lock files, port files)."""
    try:
        return {n for n in os.listdir(SHM_DIR) if 'fastrtps' in n}
    except OSError:
        return set()


def stale_shm_segments() -> list[str]:
    """Segments whose owner is dead: Fast DDS keeps an flock on `<segment>_el` while the
    segment's process lives (what `fastdds shm clean` tests); a lock that can be taken means
    the owner is gone. Only segments with such a lock file are considered."""
    import fcntl
    stale = []
    for name in sorted(shm_files()):
        if not name.endswith('_el'):
            continue
        path = os.path.join(SHM_DIR, name)
        try:
            fd = os.open(path, os.O_RDWR)
        except OSError:
            continue
        try:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                continue            # held: the owner lives
            fcntl.flock(fd, fcntl.LOCK_UN)
            stale.append(name[:-3])
        finally:
            os.close(fd)
    return stale


# -- the streamer process ------------------------------------------------------------------------
def streamer_main(options) -> int:
    import rclpy
    from rclpy.executors import ExternalShutdownException

    from cdpm_twin.nodes.messages import pose_joint_state
    from cdpm_twin.nodes.safety_monitor import STREAM_QOS
    from sensor_msgs.msg import JointState

    out = open(options.out, 'a', encoding='utf-8')

    def note(entry):
        out.write(json.dumps(entry) + '\n')
        out.flush()

    # SIGINT (processes.stop) and SIGTERM only ask the loop to stop: a KeyboardInterrupt (or
    # rclpy's handler shutting the context down) right after a publish returned, before the
    # count, left a published command out of 'sent' (an approval "no command had", seen once)
    from rclpy.signals import SignalHandlerOptions
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    stopping = []
    signal.signal(signal.SIGTERM, lambda *_: stopping.append(1))
    signal.signal(signal.SIGINT, lambda *_: stopping.append(1))
    node = rclpy.create_node(f'streamer_{os.getpid()}')
    pub = node.create_publisher(JointState, options.topic, STREAM_QOS)
    sent = 0
    k = options.start_k
    try:
        deadline = time.monotonic() + 30.0
        while pub.get_subscription_count() < options.wait_subscribers and not stopping:
            if time.monotonic() > deadline:
                note({'error': 'no subscriber'})
                return 1
            time.sleep(0.01)
        time.sleep(0.2)
        poses = stream_pose(range(options.start_k,
                                  options.start_k + int(options.rate * options.duration) + 1))
        msg = pose_joint_state(poses[0], stream_stamp(k, options.code))
        t0 = time.monotonic()
        note({'start': True, 't': time.time(), 'k': k})
        last_note = t0
        period = 1.0 / options.rate
        total = len(poses)
        while sent < total and not stopping:
            now = time.monotonic()
            due = min(total, int((now - t0) / period) + 1)
            if sent >= due:
                wait = t0 + sent * period - now
                if wait > 2e-4:
                    time.sleep(wait - 1e-4)
                continue
            while sent < due:
                msg.header.stamp.sec, msg.header.stamp.nanosec = stream_stamp(k, options.code)
                msg.position = poses[sent].tolist()
                pub.publish(msg)
                sent += 1
                k += 1
            if now - last_note >= 0.05:
                last_note = now
                note({'k': k, 'sent': sent, 't': time.time()})
        elapsed = time.monotonic() - t0
        note({'done': True, 'sent': sent, 'first_k': options.start_k, 'last_k': k - 1,
              'elapsed_s': elapsed, 'rate_hz': sent / elapsed if elapsed > 0 else 0.0,
              't': time.time(), 'interrupted': bool(stopping)})
        if not stopping:
            # let reliable delivery finish before the writer goes away: what a writer had not
            # delivered when it is destroyed is lost with no one to report it
            from rclpy.duration import Duration
            acked = pub.wait_for_all_acked(Duration(seconds=10.0))
            note({'all_acked': bool(acked), 't': time.time()})
            time.sleep(0.2)
    except (KeyboardInterrupt, ExternalShutdownException):
        note({'done': True, 'interrupted': True, 'sent': sent, 'first_k': options.start_k,
              'last_k': k - 1, 't': time.time()})
    finally:
        out.close()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


# -- the approved-setpoints recorder process -----------------------------------------------------
def recorder_main(options) -> int:
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState

    out = open(options.out, 'a', encoding='utf-8')
    buffer: list[str] = []

    last_positions = {}

    def on_message(topic):
        def callback(msg):
            stamp = msg.header.stamp
            row = {'stamp': f'{stamp.sec}.{stamp.nanosec:09d}', 'names': list(msg.name),
                   'p': list(msg.position), 'v': list(msg.velocity), 'e': list(msg.effort),
                   't': time.time()}
            if topic != options.topic:
                row['topic'] = topic
            elif is_hold(row['p'], row['v'], last_positions.get(topic)):
                row['hold'] = True
            last_positions[topic] = row['p']
            buffer.append(json.dumps(row))
        return callback

    rclpy.init()
    node = rclpy.create_node(f'approved_recorder_{os.getpid()}')
    # deep (the twin's RECEIVE_QOS): this plain subscriber falls behind a flood's approvals
    # for a while, and a full KEEP_LAST reader would drop the oldest silently
    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100_000,
                     reliability=ReliabilityPolicy.RELIABLE)
    sub = node.create_subscription(JointState, options.topic, on_message(options.topic), qos)
    # what the twin's writer overwrote before this slow subscriber acknowledged it (DDS reports
    # it as lost): written as {'lost': total} rows, so that a test can tell it from a gap
    from rclpy.event_handler import QoSSubscriptionEventType
    from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
    with sub.handle:
        lost_event = _rclpy.EventHandle(sub.handle,
                                        QoSSubscriptionEventType.RCL_SUBSCRIPTION_MESSAGE_LOST)
    lost_total = 0
    for topic in filter(None, options.also.split(',')):
        node.create_subscription(JointState, topic, on_message(topic), qos)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    publishers = -1
    last_flush = time.monotonic()
    stopping = []
    signal.signal(signal.SIGTERM, lambda *_: stopping.append(1))
    try:
        while rclpy.ok() and not stopping:
            executor.spin_once(timeout_sec=0.01)
            now = time.monotonic()
            if now - last_flush >= 0.05:
                last_flush = now
                count = sub.get_publisher_count()
                if count != publishers:
                    publishers = count
                    buffer.append(json.dumps({'publishers': count, 't': time.time()}))
                    if count >= 1:
                        buffer.append(json.dumps({'ready': True, 't': time.time()}))
                with lost_event:
                    info = lost_event.take_event()
                if info is not None and int(info.total_count) > lost_total:
                    lost_total = int(info.total_count)
                    buffer.append(json.dumps({'lost': lost_total, 't': time.time()}))
                if buffer:
                    out.write('\n'.join(buffer) + '\n')
                    out.flush()
                    buffer.clear()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if buffer:
            out.write('\n'.join(buffer) + '\n')
        out.close()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


# -- the trajectory publisher process -----------------------------------------------------------
WARMUP_POSE = (5.0, 5.0, 4.0, 0.0, 0.0, 0.0, 3.0)


def trajectory_main(options) -> int:
    """Publish warm-up commands (stamp (0, n), WARMUP_POSE) every 0.2 s until `go_file`
    exists, then thesis trajectory `name` step by step (stamp (step, code)), then exit."""
    import rclpy

    from cdpm_twin.analyses.trajectory import thesis_trajectory
    from cdpm_twin.nodes.messages import pose_joint_state
    from cdpm_twin.nodes.safety_monitor import STREAM_QOS
    from sensor_msgs.msg import JointState

    rclpy.init()
    node = rclpy.create_node(f'trajectory_{os.getpid()}')
    pub = node.create_publisher(JointState, 'pose_command', STREAM_QOS)
    try:
        n = 0
        deadline = time.monotonic() + options.timeout
        while not os.path.exists(options.go_file):
            if time.monotonic() > deadline:
                print('no go file', flush=True)
                return 1
            n += 1
            pub.publish(pose_joint_state(WARMUP_POSE, (0, n)))
            time.sleep(0.2)
        for step, pose in enumerate(thesis_trajectory(options.name).poses(), start=1):
            pub.publish(pose_joint_state(pose, (step, options.code)))
            time.sleep(options.interval)
        print(f'published trajectory {options.name}', flush=True)
        time.sleep(1.0)
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def spawn_trajectory(name: str, code: int, go_file: str, log_path: str, domain_id=None,
                     interval_s: float = 0.02, env_extra=None, prefix=()):
    return spawn([os.path.abspath(__file__), 'trajectory', '--name', name, '--code', str(code),
                  '--go-file', go_file, '--interval', str(interval_s)], log_path, domain_id,
                 env_extra, prefix)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description='reliability test processes')
    sub = parser.add_subparsers(dest='command', required=True)
    stream = sub.add_parser('stream', help='publish the command stream at a fixed rate')
    stream.add_argument('--out', required=True)
    stream.add_argument('--rate', type=float, required=True)
    stream.add_argument('--duration', type=float, required=True)
    stream.add_argument('--code', type=int, required=True)
    stream.add_argument('--start-k', type=int, default=0)
    stream.add_argument('--topic', default='pose_command')
    stream.add_argument('--wait-subscribers', type=int, default=1)
    record = sub.add_parser('record', help='record approved_setpoints')
    record.add_argument('--out', required=True)
    record.add_argument('--topic', default='approved_setpoints')
    record.add_argument('--also', default='',
                        help='comma-separated further JointState topics (rows get "topic")')
    trajectory = sub.add_parser('trajectory', help='publish a thesis trajectory')
    trajectory.add_argument('--name', required=True)
    trajectory.add_argument('--code', type=int, required=True)
    trajectory.add_argument('--go-file', required=True)
    trajectory.add_argument('--interval', type=float, default=0.02)
    trajectory.add_argument('--timeout', type=float, default=60.0)
    options = parser.parse_args(argv)
    if options.command == 'trajectory':
        return trajectory_main(options)
    if options.command == 'stream':
        return streamer_main(options)
    return recorder_main(options)


if __name__ == '__main__':
    sys.exit(main())
