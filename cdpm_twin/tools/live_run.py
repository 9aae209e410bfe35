"""One thesis trajectory through the live node suite, as the main job and the bag regression
test run it: `run_trajectory` starts a kinematics node and a safety monitor (separate
processes), waits until the suite is connected and the gate knows where the robot is, homes
the robot (or commissions the monitor), replays the trajectory's pose commands from its
command bag with their recorded timing, and returns what a `Listener` (a node of the caller's
rclpy context) heard: verdicts, approved setpoints, clearances, measured state, tracking error.
"""
from __future__ import annotations

import dataclasses
import os
import threading
import time

import numpy as np

from ..model.manipulator import package_share_path

STAMP_KEY = 'stamp'   # the verdict's KeyValue with the command stamp 'sec.nanosec'
# /diagnostics statuses are named '<fully qualified node name>: <status>' (msg_docs/topics.md);
# the main job's nodes share the suite's namespace (the root unless remapped)
MONITOR_OUTPUTS_STATUS = '/safety_monitor: outputs'
KINEMATICS_STATUS = '/kinematics_node: commands'


def stamp_ns(stamp) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def command_steps(bag_path: str) -> dict[int, tuple[int, list[float]]]:
    """Map command stamp (ns) -> (1-based step, pose) for the pose commands of a bag."""
    from ..bag_io.reader import read_bag_messages
    from ..model.pose import POSE_NAMES
    steps = {}
    for _topic, _type, _t, msg in read_bag_messages(bag_path, ['pose_command']):
        order = {n: i for i, n in enumerate(msg.name)}
        pose = [float(msg.position[order[n]]) for n in POSE_NAMES]
        steps[stamp_ns(msg.header.stamp)] = (len(steps) + 1, pose)
    return steps


@dataclasses.dataclass
class LiveRun:
    """What a listener saw of one trajectory's replay."""

    trajectory: str
    commands: int = 0
    approved_steps: list = dataclasses.field(default_factory=list)
    vetoed: dict = dataclasses.field(default_factory=dict)      # step -> message
    rejected: dict = dataclasses.field(default_factory=dict)    # step -> message
    min_clearance: dict = dataclasses.field(default_factory=dict)  # step -> m
    homed: bool = False                    # the robot reached the first pose before the replay
    measured: int = 0                      # measured states the monitor processed (verdicts)
    measured_inconsistent: int = 0         # ... whose forward kinematics failed
    measured_unsafe: int = 0               # ... whose pose is unsafe
    tracking_error_max_m: float = float('nan')   # max |approved - measured| over actuators
    tracking_error_rms_m: float = float('nan')
    final_tracking_error_m: float = float('nan')  # after the replay, once the robot settled
    # by command stamp (ns): approved (position, velocity, effort), verdict (level, message),
    # clearances (84 values, m)
    outputs: dict = dataclasses.field(default_factory=dict, repr=False)

    def summary(self) -> dict:
        first = min(self.vetoed) if self.vetoed else None
        return {'trajectory': self.trajectory, 'commands': self.commands,
                'approved': len(self.approved_steps), 'vetoed': len(self.vetoed),
                'rejected': len(self.rejected),
                'first_veto_step': first,
                'first_veto_reason': self.vetoed.get(first) if first else None,
                'vetoed_steps': _ranges(sorted(self.vetoed)), 'homed': self.homed,
                'measured': self.measured, 'measured_inconsistent': self.measured_inconsistent,
                'measured_unsafe': self.measured_unsafe,
                'tracking_error_max_m': self.tracking_error_max_m,
                'tracking_error_rms_m': self.tracking_error_rms_m,
                'final_tracking_error_m': self.final_tracking_error_m}


def _ranges(steps: list[int]) -> list[list[int]]:
    out = []
    for s in steps:
        if out and s == out[-1][1] + 1:
            out[-1][1] = s
        else:
            out.append([s, s])
    return out


class Listener:
    """An rclpy node that collects verdicts, approved setpoints and clearances by stamp."""

    def __init__(self, context):
        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import JointState
        import rclpy
        self.node = rclpy.create_node('main_job_listener', context=context)
        qos = QoSProfile(depth=5000, reliability=ReliabilityPolicy.RELIABLE)
        self.lock = threading.Lock()
        self.verdicts, self.approved, self.clearances = {}, {}, {}
        self.monitor_outputs: dict[str, int] | None = None   # the monitor's 'outputs' status
        self.pose_to_check_subscribers: int | None = None    # from the kinematics node's status
        self.node.create_subscription(DiagnosticStatus, 'verdict', self._on_verdict, qos)
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diagnostics,
                                      QoSProfile(depth=100,
                                                 reliability=ReliabilityPolicy.RELIABLE))
        self.node.create_subscription(JointState, 'approved_setpoints', self._on_approved, qos)
        self.node.create_subscription(JointState, 'clearances', self._on_clearances, qos)
        from rclpy.qos import qos_profile_system_default

        from ..nodes.gate_state import GATE_STATE_QOS, GATE_STATE_TOPIC
        self.gate_state: str | None = None
        self.measured_positions: list | None = None      # the sim robot's last measurement
        self.tracking: list = []                         # max |error| per tracking_error msg
        self.measured_verdicts: list = []                # (level, fk_status) per message
        self.node.create_subscription(DiagnosticStatus, GATE_STATE_TOPIC, self._on_gate,
                                      GATE_STATE_QOS)
        self.node.create_subscription(JointState, 'measured_joint_states', self._on_measured,
                                      qos_profile_system_default)
        self.node.create_subscription(JointState, 'tracking_error', self._on_tracking, qos)
        self.node.create_subscription(DiagnosticStatus, 'measured_verdict',
                                      self._on_measured_verdict, qos)

    def _on_gate(self, msg):
        with self.lock:
            self.gate_state = {kv.key: kv.value for kv in msg.values}.get('state')

    def _on_measured(self, msg):
        with self.lock:
            self.measured_positions = (list(msg.name), list(msg.position))

    def _on_tracking(self, msg):
        with self.lock:
            self.tracking.append(float(np.max(np.abs(msg.position))) if msg.position else 0.0)

    def _on_measured_verdict(self, msg):
        values = {kv.key: kv.value for kv in msg.values}
        level = int.from_bytes(msg.level, 'little') if isinstance(msg.level, bytes) \
            else int(msg.level)
        with self.lock:
            self.measured_verdicts.append((level, values.get('fk_status', '')))

    def _stamp_of(self, status) -> int | None:
        for kv in status.values:
            if kv.key == STAMP_KEY:
                sec, _, nsec = kv.value.partition('.')
                try:
                    return int(sec) * 1_000_000_000 + int(nsec or 0)
                except ValueError:
                    return None
        return None

    def _on_verdict(self, msg):
        stamp = self._stamp_of(msg)
        with self.lock:
            self.verdicts[stamp] = (int.from_bytes(msg.level, 'little')
                                    if isinstance(msg.level, bytes) else int(msg.level),
                                    msg.message)

    def _on_approved(self, msg):
        with self.lock:
            self.approved[stamp_ns(msg.header.stamp)] = (list(msg.position), list(msg.velocity),
                                                         list(msg.effort))

    def _on_diagnostics(self, msg):
        for status in msg.status:
            if status.name == KINEMATICS_STATUS:
                values = {kv.key: kv.value for kv in status.values}
                try:
                    matched = int(values['pose_to_check_subscribers'])
                except (KeyError, ValueError):
                    continue
                with self.lock:
                    self.pose_to_check_subscribers = matched
            if status.name == MONITOR_OUTPUTS_STATUS:
                try:
                    counts = {kv.key: int(kv.value) for kv in status.values}
                except ValueError:
                    continue
                with self.lock:
                    self.monitor_outputs = counts

    def _on_clearances(self, msg):
        with self.lock:
            self.clearances[stamp_ns(msg.header.stamp)] = list(msg.position)

    def reset(self):
        with self.lock:
            self.verdicts, self.approved, self.clearances = {}, {}, {}
            self.tracking, self.measured_verdicts = [], []

    def measured_error(self, positions) -> float:
        """max |measured - positions| (m) over the actuators, inf before a measurement."""
        from ..nodes.messages import actuator_names
        with self.lock:
            measured = self.measured_positions
        if measured is None:
            return float('inf')
        names, values = measured
        order = [names.index(n) for n in actuator_names(len(positions) - 1)]
        return float(np.max(np.abs(np.asarray(values)[order] - np.asarray(positions))))


def wait_for_matched_outputs(listener: Listener, topics: tuple[str, ...],
                             timeout_s: float = 10.0) -> bool:
    """Wait until the (freshly started) monitor reports, in its 'outputs' status, every
    subscription of `topics` in the graph as matched (the listener's and the recorder's):
    what it publishes before that never reaches a subscriber still being matched. False
    (and a line on stdout) when that takes longer than timeout_s."""
    deadline = time.monotonic() + timeout_s
    outputs = None
    while time.monotonic() < deadline:
        with listener.lock:
            outputs = listener.monitor_outputs
        if outputs is not None and all(
                outputs.get(t, 0) >= listener.node.count_subscribers(t) for t in topics):
            return True
        time.sleep(0.05)
    print(f'main job: the monitor did not report every subscriber of {", ".join(topics)} '
          f'as matched within {timeout_s} s (last report {outputs}); going on')
    return False


def wait_for_matched_pose_to_check(listener: Listener, timeout_s: float = 10.0) -> bool:
    """Wait until the (freshly started) kinematics node reports its pose_to_check publisher
    matched with every pose_to_check subscription in the graph (the monitor's, the
    recorder's): a pose it forwards before that never reaches the monitor, and the command
    would get no verdict. False (and a line on stdout) after timeout_s."""
    deadline = time.monotonic() + timeout_s
    matched = None
    while time.monotonic() < deadline:
        with listener.lock:
            matched = listener.pose_to_check_subscribers
        if matched is not None and matched >= listener.node.count_subscribers('pose_to_check'):
            return True
        time.sleep(0.05)
    print(f'main job: the kinematics node did not report every pose_to_check subscriber as '
          f'matched within {timeout_s} s (last report {matched}); going on')
    return False


def wait_for_graph(node, subscriptions: dict[str, int], timeout_s: float = 30.0) -> None:
    """Wait until each topic has at least the given number of subscriptions."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if all(node.count_subscribers(t) >= n for t, n in subscriptions.items()):
            return
        time.sleep(0.05)
    raise RuntimeError(f'the suite did not come up within {timeout_s} s: '
                       + ', '.join(f'{t}: {node.count_subscribers(t)}' for t in subscriptions))


HOMING_TOLERANCE_M = 1e-3     # the robot is at the first pose when every actuator is this close
HOMING_TIMEOUT_S = 30.0


def wait_until(predicate, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.02)
    return False


def home(publisher, listener: Listener, pose, manipulator) -> bool:
    """Move the robot to `pose` through the gate as an operator would: first to its
    orientation and position at the stroke it has now, then to its stroke (a straight line
    that changes the stroke while the platform is tilted can pass through a collision: the
    end of trajectory c to the start of d does, and the gate refuses it)."""
    from ..nodes.messages import actuator_names
    with listener.lock:
        measured = listener.measured_positions
    steps = [list(pose)]
    if measured is not None:
        names, values = measured
        stroke = values[names.index(actuator_names(manipulator.cable_count)[-1])]
        if abs(stroke - pose[6]) > HOMING_TOLERANCE_M:
            steps.insert(0, list(pose[:6]) + [stroke])
    return all(move_to(publisher, listener, step, manipulator) for step in steps)


def move_to(publisher, listener: Listener, pose, manipulator) -> bool:
    """Command `pose` through the gate (one pose_command) and wait until the simulated robot
    measures its inverse kinematics to HOMING_TOLERANCE_M; False (and a line) otherwise."""
    from ..model.kinematics import inverse_kinematics
    from ..nodes.messages import pose_joint_state
    time.sleep(0.6)      # a new stream each: no implied speed from the move before
    now = time.time_ns()
    stamp = (now // 1_000_000_000, now % 1_000_000_000)
    publisher.publish(pose_joint_state(pose, stamp))
    key = stamp[0] * 1_000_000_000 + stamp[1]
    if not wait_until(lambda: key in listener.verdicts, 10.0) or \
            key not in listener.approved:
        print(f'main job: homing to {list(pose)} not approved '
              f'({listener.verdicts.get(key)}); replaying from where the robot is')
        return False
    lengths = inverse_kinematics(manipulator, np.asarray(pose)).cable_lengths_m
    target = np.append(np.asarray(lengths), pose[6])
    if not wait_until(lambda: listener.measured_error(target) <= HOMING_TOLERANCE_M,
                      HOMING_TIMEOUT_S):
        print(f'main job: the robot did not reach the first pose within {HOMING_TIMEOUT_S} s '
              f'(error {listener.measured_error(target):.3g} m); going on')
        return False
    return True


def run_trajectory(name: str, bag_path: str, context, listener: Listener, out_dir: str,
                   rate_factor: float, commission: bool = False,
                   command_subscribers: int = 2) -> LiveRun:
    """Replay the trajectory's command bag through a fresh kinematics node + safety monitor.

    With a (simulated) robot publishing its measured state, the robot is first homed to the
    trajectory's first pose through the gate; with `commission` (no robot: the regression
    test, the bag maker) the monitor is commissioned at that pose instead (initial_pose).
    command_subscribers: the pose_command subscribers the replay waits for (the kinematics
    node and, in the main job, the recorder)."""
    import rclpy
    from ..bag_io.replay import replay_bag
    from ..nodes.bringup import start_node, stop_nodes
    params = package_share_path('params')
    logs = os.path.join(out_dir, 'logs')
    os.makedirs(logs, exist_ok=True)
    with listener.lock:
        listener.monitor_outputs = None        # the previous trajectory's nodes'
        listener.pose_to_check_subscribers = None
    state_file = os.path.join(out_dir, 'state', f'safety_monitor_{name}.json')
    os.makedirs(os.path.dirname(state_file), exist_ok=True)
    steps = command_steps(bag_path)
    first_pose = min(steps.values())[1]
    # without commissioning the monitor learns where the robot is from its measured state
    from ..nodes.bringup import commissioning_parameters
    monitor_parameters = (commissioning_parameters(first_pose, state_file) if commission
                          else {'state_file': state_file})
    monitor = start_node('safety_monitor', os.path.join(params, 'safety_monitor.yaml'),
                         monitor_parameters,
                         log_path=os.path.join(logs, f'safety_monitor_{name}.log'))
    kinematics = start_node('kinematics_node', os.path.join(params, 'kinematics_node.yaml'),
                            log_path=os.path.join(logs, f'kinematics_node_{name}.log'))
    publisher_node = rclpy.create_node(f'main_job_replay_{name}', context=context)
    try:
        # kinematics subscribes pose_command, the monitor pose_to_check, and our listener
        # the monitor's outputs: all matched before the first command
        wait_for_graph(publisher_node, {'pose_command': 1, 'pose_to_check': 1,
                                        'rejected_commands': 1})
        deadline = time.monotonic() + 30
        while listener.node.count_publishers('verdict') < 1 and time.monotonic() < deadline:
            time.sleep(0.05)
        wait_for_matched_outputs(listener, ('approved_setpoints', 'verdict', 'clearances'))
        wait_for_matched_pose_to_check(listener)
        not_known = (None, 'start_pose_unknown', 'not_ready')
        if not wait_until(lambda: listener.gate_state not in not_known, 10.0):
            print(f'main job: the monitor did not learn where the robot is within 10 s '
                  f'(gate_state {listener.gate_state}); going on')
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import JointState

        from ..model.manipulator import thesis_manipulator
        homing = publisher_node.create_publisher(
            JointState, 'pose_command', QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                                                   reliability=ReliabilityPolicy.RELIABLE))
        wait_until(lambda: homing.get_subscription_count() >= 1, 10.0)
        homed = commission or home(homing, listener, first_pose, thesis_manipulator())
        # a pause longer than the monitor's command_timeout_s: the replay is a new stream
        time.sleep(0.6)
        listener.reset()
        # kinematics node and recorder (the monitor hears of malformed commands from the
        # kinematics node's rejected_commands)
        replay_bag(publisher_node, bag_path, ['pose_command'], rate_factor=rate_factor,
                   wait_for_subscribers=command_subscribers, wait_timeout_s=20.0)
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline:
            with listener.lock:
                seen = sum(1 for s in listener.verdicts if s in steps)
            if seen >= len(steps):
                break
            time.sleep(0.05)
        time.sleep(0.3)
        run = LiveRun(name, commands=len(steps), homed=homed)
        with listener.lock:
            run.measured = len(listener.measured_verdicts)
            run.measured_inconsistent = sum(1 for _l, fk in listener.measured_verdicts
                                            if fk != 'converged')
            run.measured_unsafe = sum(1 for level, fk in listener.measured_verdicts
                                      if fk == 'converged' and level != 0)
            if listener.tracking:
                errors = np.asarray(listener.tracking)
                run.tracking_error_max_m = float(errors.max())
                run.tracking_error_rms_m = float(np.sqrt(np.mean(errors ** 2)))
            for stamp, (step, _pose) in steps.items():
                if stamp in listener.approved:
                    run.approved_steps.append(step)
                verdict = listener.verdicts.get(stamp)
                if verdict is not None and verdict[0] != 0:
                    target = run.rejected if verdict[1].startswith('rejected') else run.vetoed
                    target[step] = verdict[1]
                if listener.clearances.get(stamp):
                    run.min_clearance[step] = min(listener.clearances[stamp])
            run.outputs = {'approved': dict(listener.approved),
                           'verdicts': dict(listener.verdicts),
                           'clearances': dict(listener.clearances)}
        run.approved_steps.sort()
        last = max((s for s in steps if s in run.outputs['approved']), default=None)
        if last is not None and not commission:      # a robot to follow the last approval
            target = run.outputs['approved'][last][0]
            wait_until(lambda: listener.measured_error(target) <= HOMING_TOLERANCE_M, 10.0)
            run.final_tracking_error_m = listener.measured_error(target)
        return run
    finally:
        publisher_node.destroy_node()
        stop_nodes([kinematics, monitor])
