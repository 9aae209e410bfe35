"""The kinematics node: commands in, candidate setpoints and the pose to check out.

Subscribes `pose_command` (sensor_msgs/JointState, 7-DOF) and `pose_command_6dof`
(geometry_msgs/PoseStamped, 6-DOF; its stroke s23 resolved per `stroke_resolution`,
doc/design.md §10). A valid command is published, with its stamp, as `pose_to_check` (the
7-DOF pose, for the safety monitor) and, while subscribed, as `candidate_setpoints`
(winch_1..winch_8, prismatic; m, m/s, N). Candidates are NOT safe setpoints: only the safety
monitor's `approved_setpoints` are. A malformed command is dropped, counted and reported to
the monitor on `rejected_commands` (why: msg_docs/topics.md, Design decisions).
Topics, QoS and parameters: msg_docs/topics.md, msg_docs/kinematics_node.md.
Run:
    python -m cdpm_twin.nodes.kinematics_node --ros-args --params-file params/kinematics_node.yaml
"""
from __future__ import annotations

import collections
import sys
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

from ..model.manipulator import package_share_path
from ..analyses.redundancy import resolve_stroke
from ..kernels import fast_check
from ..kernels.fast_checker import FastChecker
from ..model.safety import thresholds_from_parameters
from .draining import RECEIVE_QOS, DrainingSubscription, status_due_s
from .gate_state import GATE_STATE_QOS, GATE_STATE_TOPIC
from .kernel_readiness import KernelReadiness
from .parameters import (StartupError, declare_table, file_parameters, frame_id_parameter,
                         manipulator_parameter)
from .node_runner import spin_node
from .messages import (REJECTION_TOPIC, MalformedCommand, PoseCommand, error_stamp,
                       parse_pose_joint_state, parse_pose_stamped, pose_message,
                       rejection_notice, screen_joint_state, screen_pose_stamped,
                       setpoint_message)

NODE_NAME = 'kinematics_node'
# /diagnostics status '<fully qualified node name>: commands' (e.g. '/ns1/kinematics_node: ...')
STATUS_SUFFIX = ': commands'
# What the node publishes (pose_to_check, candidates): reliable, deep enough for a 1 kHz
# stream to burst 100 ms. It subscribes with draining.RECEIVE_QOS (KEEP_ALL).
STREAM_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                        reliability=ReliabilityPolicy.RELIABLE)
DIAGNOSTICS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                             reliability=ReliabilityPolicy.RELIABLE)
# Rejection notices: reliable, volatile (a monitor that starts later must not reject old
# commands again), deep enough for a flood of malformed commands; what the monitor cannot
# take in time DDS reports to it as lost.
REJECTION_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                           reliability=ReliabilityPolicy.RELIABLE)
# The status is due a little before diagnostics_period_s, so that timer jitter and delivery
# never make a gap between two statuses longer than the period.
DIAGNOSTICS_TIMER_FACTOR = 0.9
# The automatic stroke moves at most this fraction of the stroke's speed limit between two
# 6-DOF commands stamped at most STROKE_RATE_WINDOW_S apart (the monitor's stream window).
STROKE_RATE_MARGIN = 0.95
STROKE_RATE_WINDOW_S = 0.5
# The monitor publishes gate_state every 0.05 s: this long without one, it is gone (reported
# within MONITOR_TIMEOUT_S + MONITOR_WATCH_PERIOD_S, < 1 s).
MONITOR_TIMEOUT_S = 0.3
MONITOR_WATCH_PERIOD_S = 0.1
# the node whose thresholds the automatic stroke keeps its margin to (safety_params_file)
MONITOR_NODE_NAME = 'safety_monitor'

# name: (default, description, bounds): nodes/parameters.py; all read-only
PARAMETERS = {
    'manipulator_file': ('', 'Manipulator geometry YAML (empty: params/thesis_manipulator.yaml)',
                         None),
    'frame_id': ('world', 'World frame CS1; commands in another frame are dropped', None),
    'diagnostics_period_s': (0.5, 'Period of the /diagnostics status [s]', (0.05, 10.0)),
    'stroke_resolution': ('automatic', "How a 6-DOF command gets its stroke: 'automatic' "
                          "(safest s23, redundancy resolution) or 'hold' (the last command's "
                          "s23, else default_stroke_m)", ('automatic', 'hold')),
    'safety_params_file': ('', 'The safety monitor\'s parameter file, whose thresholds the '
                           'automatic stroke keeps its margin to (empty: '
                           'params/safety_monitor.yaml)', None),
}
STROKE_PARAMETERS = ('default_stroke_m', 'max_stroke_step_m')


def stroke_parameters(manip) -> dict:
    """The table of the parameters whose default and range are the manipulator's stroke's;
    default_stroke_m may be changed at run time."""
    stroke_range_m = max(manip.stroke_max_m - manip.stroke_min_m, 1e-6)
    return {
        'default_stroke_m': (0.5 * (manip.stroke_min_m + manip.stroke_max_m),
                             'Stroke s23 [m] of a 6-DOF command before any 7-DOF command',
                             (manip.stroke_min_m, manip.stroke_max_m)),
        'max_stroke_step_m': (0.05, 'Largest change of the automatic stroke between '
                              'consecutive commands [m]', (1e-6, stroke_range_m)),
    }


class KinematicsNode(Node):
    """Resolves commands to 7-DOF poses and computes candidate setpoints with the model."""

    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        self._declare_parameters()
        self._last_stroke_m: float | None = None   # s23 of the last valid 7-DOF command
        self._last_stroke_stamp_s: float | None = None   # stamp of the last automatic stroke
        self._forwarded = 0
        self._dropped = collections.Counter()
        self._last_drop_reason = ''
        self._last_drop_time = -np.inf
        self._candidate_failures = 0
        self._candidates_skipped = 0               # forwarded while no one subscribed
        self._candidates_not_ready = 0             # forwarded while the kernels compiled
        self._last_kernel_state = None
        self._last_level = None
        self._last_diagnostics_time = -np.inf       # time.monotonic() of the last status
        self._pose_pub = self.create_publisher(JointState, 'pose_to_check', STREAM_QOS)
        self._candidate_pub = self.create_publisher(JointState, 'candidate_setpoints',
                                                    STREAM_QOS)
        self._diagnostics_pub = self.create_publisher(DiagnosticArray, '/diagnostics',
                                                      DIAGNOSTICS_QOS)
        self._rejection_pub = self.create_publisher(DiagnosticStatus, REJECTION_TOPIC,
                                                    REJECTION_QOS)
        self._commands = [
            DrainingSubscription(self, JointState, 'pose_command', self._on_pose_command,
                                 RECEIVE_QOS, screen=screen_joint_state,
                                 on_screened=lambda e: self._drop('pose_command',
                                                                  error_stamp(e), e),
                                 due_work=self._due_work),
            DrainingSubscription(self, PoseStamped, 'pose_command_6dof',
                                 self._on_pose_command_6dof, RECEIVE_QOS,
                                 screen=screen_pose_stamped,
                                 on_screened=lambda e: self._drop('pose_command_6dof',
                                                                  error_stamp(e), e),
                                 due_work=self._due_work)]
        # the monitor's gate_state (20 Hz): silent for MONITOR_TIMEOUT_S means it is gone
        self._gate_state_time: float | None = None
        self._gate_state_text = ''
        self.create_subscription(DiagnosticStatus, GATE_STATE_TOPIC, self._on_gate_state,
                                 GATE_STATE_QOS)
        self._diagnostics_due_s = self._diagnostics_period_s * DIAGNOSTICS_TIMER_FACTOR
        self._last_watch_time = -np.inf             # of the last look at the monitor
        self.create_timer(self._diagnostics_due_s, self._publish_diagnostics)
        self.create_timer(MONITOR_WATCH_PERIOD_S, self._watch_monitor)
        self.get_logger().info(
            f"manipulator '{self._manipulator.name}' from {self._manipulator_file}; "
            f"frame '{self._frame_id}'")

    # -- parameters ----------------------------------------------------------------------------
    def _declare_parameters(self) -> None:
        # two tables: the stroke's range and default come from the manipulator file
        values = declare_table(self, PARAMETERS, also_known=STROKE_PARAMETERS)
        self._manipulator_file, self._manipulator = manipulator_parameter(
            values['manipulator_file'])
        self._frame_id = frame_id_parameter(values['frame_id'])
        self._diagnostics_period_s = values['diagnostics_period_s']
        self._stroke_resolution = values['stroke_resolution']
        # (the first table checked the unknown keys, these among the known)
        stroke = declare_table(self, stroke_parameters(self._manipulator),
                               runtime=('default_stroke_m',), check_unknown=False)
        self._max_stroke_step_m = stroke['max_stroke_step_m']
        self._thresholds = self._monitor_thresholds(values['safety_params_file'])
        # the candidates' figures (lengths, tensions, zeta_9) with the compiled check: ~10 us;
        # from the cache it is loaded here, cold it compiles in the background (meanwhile no
        # candidates, and 6-DOF strokes from the numpy model: the monitor vetoes as not ready)
        self._fast = FastChecker(self._manipulator, self._thresholds)
        self._kernels = KernelReadiness(
            lambda: self._fast.check(np.array([5.0, 5.0, 4.5, 0.0, 0.0, 0.0, 2.0])),
            (fast_check.__file__,), self.get_logger())

    def _monitor_thresholds(self, path: str):
        """The safety monitor's thresholds, from its parameter file as the monitor of this
        namespace reads it: the automatic stroke keeps its margin to the very limits the
        monitor vetoes at (and candidates carry its figures), so both must read one file."""
        path = path or package_share_path('params', 'safety_monitor.yaml')
        monitor = self.get_namespace().rstrip('/') + '/' + MONITOR_NODE_NAME
        try:
            given = file_parameters(path, monitor)
            if not given:
                # a file keyed for another node would silently leave the default thresholds
                raise ValueError(f'{path} has no parameters for {monitor}')
            return thresholds_from_parameters(given, path)
        except (OSError, ValueError) as error:
            raise StartupError(f"parameter 'safety_params_file': {error}") from None

    # -- commands ------------------------------------------------------------------------------
    def _drop(self, topic: str, stamp, error: MalformedCommand) -> None:
        self._rejection_pub.publish(rejection_notice(topic, stamp, error.reason,
                                                     self._manipulator.name))
        self._dropped[topic] += 1
        self._last_drop_reason = f'{topic}: {error.reason}'
        self._last_drop_time = time.monotonic()
        self.get_logger().warning(
            f'dropped malformed {topic} (stamp {stamp.sec}.{stamp.nanosec:09d}): {error.reason}',
            throttle_duration_sec=1.0)
        self._publish_diagnostics(only_on_change=True)

    def _on_pose_command(self, msg: JointState) -> None:
        try:
            command = parse_pose_joint_state(msg, self._frame_id)
        except MalformedCommand as error:
            self._drop('pose_command', msg.header.stamp, error)
            return
        self._last_stroke_m = float(command.pose[6])
        self._last_stroke_stamp_s = command.stamp_s
        self._forward(command)

    def _on_pose_command_6dof(self, msg: PoseStamped) -> None:
        stroke = self._last_stroke_m
        if stroke is None:
            stroke = self.get_parameter('default_stroke_m').value
        try:
            command = parse_pose_stamped(msg, self._frame_id, stroke)
        except MalformedCommand as error:
            self._drop('pose_command_6dof', msg.header.stamp, error)
            return
        if self._stroke_resolution == 'automatic':
            # the first 6-DOF command may choose anywhere in the range; later ones move s23 by
            # at most max_stroke_step_m, and no faster than the stroke's rate limit allows
            # between the two stamps (else the monitor would veto it: rate_limit)
            step = self._max_stroke_step_m
            dt = (None if self._last_stroke_stamp_s is None
                  else command.stamp_s - self._last_stroke_stamp_s)
            if dt is not None and 0.0 < dt <= STROKE_RATE_WINDOW_S:
                step = min(step, STROKE_RATE_MARGIN * self._manipulator.stroke_speed_max_mps
                           * dt)
            self._last_stroke_stamp_s = command.stamp_s
            choice = resolve_stroke(self._manipulator, command.pose[:6], self._thresholds,
                                    previous_stroke=self._last_stroke_m,
                                    max_stroke_step_m=step,
                                    checker=self._fast if self._kernels.ready else None)
            command.pose[6] = choice.stroke
            self._last_stroke_m = float(choice.stroke)
        self._forward(command)

    def _forward(self, command: PoseCommand) -> None:
        # The pose goes out first: the monitor's check is on the critical path, candidates not.
        self._pose_pub.publish(pose_message(command))
        self._forwarded += 1
        if self._candidate_pub.get_subscription_count() == 0:
            # nobody listens: rclpy would still build and serialise the message (~50 us of a
            # ~300 us command at 1 kHz); computed again as soon as a subscriber is matched
            self._candidates_skipped += 1
            return
        if not self._kernels.ready:
            self._candidates_not_ready += 1
            return
        try:
            report = self._fast.check(command.pose)
            rates = (None if command.pose_rate is None else
                     self._fast.actuator_rates(command.pose, command.pose_rate))
            efforts = np.append(report.tensions_n, report.prismatic_force_n)
            self._candidate_pub.publish(setpoint_message(
                command.stamp_msg(), command.frame_id, report.actuator_positions, rates, efforts))
        except (ValueError, ArithmeticError, np.linalg.LinAlgError) as error:
            # e.g. coordinates so large that the model overflows: no candidate, the monitor vetoes
            self._candidate_failures += 1
            self.get_logger().warning(f'no candidate setpoints: {error}',
                                      throttle_duration_sec=1.0)

    def _on_gate_state(self, msg: DiagnosticStatus) -> None:
        self._gate_state_time = time.monotonic()
        self._gate_state_text = msg.message

    def _monitor_alive(self, now: float) -> bool:
        return (self._gate_state_time is not None
                and now - self._gate_state_time <= MONITOR_TIMEOUT_S)

    # -- diagnostics ---------------------------------------------------------------------------
    def _due_work(self) -> None:
        """What the timers do, if due: called from the command path (draining.py) after each
        command, because under a flood the EventsExecutor runs a timer only after every
        message event queued before it (measured: 1.5 s without a status at 10 kHz).
        ~0.3 us when nothing is due."""
        now = time.monotonic()
        if (now - self._last_diagnostics_time
                >= status_due_s(self._diagnostics_due_s, self._commands)):
            self._publish_diagnostics()
        elif now - self._last_watch_time >= MONITOR_WATCH_PERIOD_S:
            self._watch_monitor()

    def _watch_monitor(self) -> None:
        """A status at once when the monitor's liveness (or the kernels' state) changes."""
        self._last_watch_time = time.monotonic()
        self._publish_diagnostics(only_on_change=True)

    def _publish_diagnostics(self, only_on_change: bool = False) -> None:
        now = time.monotonic()
        monitor_alive = self._monitor_alive(now)
        recent = now - self._last_drop_time <= self._diagnostics_period_s
        level = DiagnosticStatus.WARN if recent else DiagnosticStatus.OK
        kernel_state = self._kernels.state
        if kernel_state != 'ready':
            level = (DiagnosticStatus.WARN if kernel_state == 'compiling'
                     else DiagnosticStatus.ERROR)
        if not monitor_alive:
            level = DiagnosticStatus.ERROR
        if (only_on_change and level == self._last_level
                and (kernel_state, monitor_alive) == self._last_kernel_state):
            return
        self._last_level, self._last_kernel_state = level, (kernel_state, monitor_alive)
        self._last_diagnostics_time = now
        values = {'received': sum(c.received - c.waiting - c.overload for c in self._commands),
                  'dropped_overload': sum(c.overload + c.lost for c in self._commands),
                  'lost_in_dds': sum(c.lost for c in self._commands),
                  'screened_out': sum(c.screened_out for c in self._commands),
                  'screened_work_max_ms': 1e3 * max(c.screened_work_max_s
                                                    for c in self._commands),
                  'forwarded': self._forwarded,
                  'dropped': sum(self._dropped.values()),
                  'dropped_pose_command': self._dropped['pose_command'],
                  'dropped_pose_command_6dof': self._dropped['pose_command_6dof'],
                  'candidate_failures': self._candidate_failures,
                  'candidates_not_subscribed': self._candidates_skipped,
                  'candidates_not_ready': self._candidates_not_ready,
                  'kernels': kernel_state,
                  'last_drop_reason': self._last_drop_reason,
                  'default_stroke_m': self.get_parameter('default_stroke_m').value,
                  'last_stroke_m': '' if self._last_stroke_m is None else self._last_stroke_m,
                  # matched subscriptions (the monitor, recorders): a pose published before
                  # the monitor is matched never reaches it, so a starter waits for these
                  'pose_to_check_subscribers': self._pose_pub.get_subscription_count(),
                  'candidate_setpoints_subscribers':
                      self._candidate_pub.get_subscription_count(),
                  'monitor_alive': monitor_alive,
                  'monitor_gate_state': self._gate_state_text,
                  'monitor_gate_state_age_s': '' if self._gate_state_time is None
                  else round(now - self._gate_state_time, 3)}
        status = DiagnosticStatus(
            level=level, name=self.get_fully_qualified_name() + STATUS_SUFFIX,
            hardware_id=self._manipulator.name,
            message=(self._kernels.message() if kernel_state != 'ready' else
                     ('safety monitor gone: no gate_state for '
                      f'{MONITOR_TIMEOUT_S} s' if self._gate_state_time is not None else
                      'no safety monitor: no gate_state yet') if not monitor_alive else
                     'dropping malformed commands' if recent else 'forwarding commands'),
            values=[KeyValue(key=k, value=str(v)) for k, v in values.items()])
        array = DiagnosticArray(status=[status])
        array.header.stamp = self.get_clock().now().to_msg()
        self._diagnostics_pub.publish(array)


def main(args=None) -> int:
    return spin_node(KinematicsNode, NODE_NAME, args)


if __name__ == '__main__':
    sys.exit(main())
