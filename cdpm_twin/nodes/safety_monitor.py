"""The safety monitor: the only publisher of `approved_setpoints`.

For every `pose_to_check` (sensor_msgs/JointState, the 7-DOF pose the kinematics node resolved)
it validates the message again (it trusts no input) and asks the gate for its decision
(`cdpm_twin.gate.command_gate.CommandGate`, no ROS there); this node translates messages into
calls and the decision into messages: on pass `approved_setpoints` (computed from the checked
pose, never forwarded) and a verdict OK, on failure one explicit hold and a verdict ERROR with
every reason's figures; also `clearances`, `markers`, /diagnostics and `gate_state`. Every
parameter is read-only; a bad parameter file stops start-up (exit code 2). Topics, QoS and
parameters: msg_docs/topics.md, msg_docs/safety_monitor.md.
Run:
    python -m cdpm_twin.nodes.safety_monitor --ros-args --params-file params/safety_monitor.yaml
"""
from __future__ import annotations

import collections
import math
import sys
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.exceptions import ParameterException
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from builtin_interfaces.msg import Time
from std_msgs.msg import Float64MultiArray, String
from trajectory_msgs.msg import JointTrajectory
from rclpy.qos import qos_profile_system_default
from sensor_msgs.msg import JointState
from visualization_msgs.msg import MarkerArray

from ..gate.command_gate import CommandGate, check_error_reason
from ..gate.decision import GateDecision
from ..gate.state_file import StateFile, default_state_file
from ..gate.recent_set import RecentSet
from ..gate.status import (check_signature, check_statuses, latency_status, measured_status,
                           measured_verdict, start_pose_status)
from ..kernels import fast_check, fk_kernel, motion_kernel
from ..model import forward_kinematics
from ..model.collision import collision_model
from ..model.pose import POSE_NAMES
from ..model.robot_description import urdf_description
from ..model.safety import thresholds_from_parameters
from .draining import RECEIVE_QOS, DrainingSubscription, status_due_s
from .gate_state import (ACTIVE, GATE_STATE_PERIOD_S, GATE_STATE_QOS, GATE_STATE_TOPIC,
                         HOLDING, INACTIVE, NOT_READY, START_POSE_UNKNOWN, STREAM_STALE,
                         gate_state_message, gid_hex)
from .kernel_readiness import KernelReadiness
from .markers import safety_markers
from .monitor_outputs import (diagnostic_status, hold_message, key_values, trajectory_message,
                              verdict_values)
from .parameters import StartupError, declare_table, frame_id_parameter, manipulator_parameter
from .node_runner import spin_node
from .publisher_watch import PublisherWatch
from .messages import (REJECTION_TOPIC, MalformedCommand, actuator_names, client_text,
                       error_stamp, notice_stamp, parse_pose_joint_state, parse_rejection_notice,
                       parse_setpoints, screen_joint_state, setpoint_message, stamp_text)

NODE_NAME = 'safety_monitor'
# verdicts are named by the monitor's fully qualified node name ('/ns1/safety_monitor'), its
# /diagnostics statuses '<that name>: <status>' ('/ns1/safety_monitor: collision')
APPROVED_TOPIC = 'approved_setpoints'

STREAM_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                        reliability=ReliabilityPolicy.RELIABLE)
# Latched: a late joiner gets the last verdict; `sequence` in its values shows gaps.
VERDICT_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
DIAGNOSTICS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                             reliability=ReliabilityPolicy.RELIABLE)
MARKER_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                        reliability=ReliabilityPolicy.RELIABLE)
# the URDF of the manipulator (std_msgs/String), latched as robot_state_publisher publishes it
DESCRIPTION_TOPIC = 'robot_description'
DESCRIPTION_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                             reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)

THRESHOLDS = ('clearance_min_m', 'sigma_min_threshold', 'force_closure_margin_min')
# name: (default, description, (min, max) or None). Every parameter is read-only.
PARAMETERS = {
    'manipulator_file': ('', 'Manipulator geometry YAML (empty: params/thesis_manipulator.yaml)',
                         None),
    'frame_id': ('world', 'World frame CS1; commands in another frame are rejected', None),
    'clearance_min_m': (0.0, 'Collision iff a pair clearance eps <= this [m]', (0.0, 1.0)),
    'sigma_min_threshold': (1e-3, 'Jacobian singular iff sigma_min(J) <= this', (0.0, 100.0)),
    'force_closure_margin_min': (1e-3, 'Force-closure singular iff the margin <= this',
                                 (0.0, 1.0)),
    'command_timeout_s': (0.5, 'Command stream reported stale after this [s]', (0.01, 60.0)),
    'diagnostics_period_s': (0.5, '/diagnostics published at least this often [s]',
                             (0.05, 1.0)),
    'marker_period_s': (0.1, 'Markers at most this often [s]; 0 disables them', (0.0, 60.0)),
    'marker_worst_pairs': (3, 'Closest-distance segments drawn for this many worst pairs',
                           (0, 84)),
    'marker_lifetime_s': (0.5, 'Markers expire after this [s] (at least marker_period_s), '
                          'so that a stopped monitor leaves no stale markers in RViz',
                          (0.001, 3600.0)),
    'state_file': ('', 'Last approved pose kept here (replaced atomically before each '
                   'approval) and read at start-up; empty: the per-user default '
                   '($XDG_STATE_HOME or ~/.local/state)/cdpm_twin/<node name>.json', None),
    'trajectory_time_from_start_s': (0.01, 'time_from_start of the one point of each '
                                     'approved_trajectory message [s]', (0.0, 10.0)),
    'measured_state_timeout_s': (0.25, 'A measured joint state older than this is not where '
                                 'the robot is [s]', (0.001, 10.0)),
    'start_pose_tolerance': (0.01, 'A command starts from the measured pose when the robot is '
                             'farther than this from the last approved pose (max over x y z, '
                             's23 in m and the angles in rad)', (0.0, 100.0)),
    'measured_check_period_s': (0.02, 'Forward kinematics and check of the measured state at '
                                'most this often [s] (0: every message)', (0.0, 1.0)),
    'initial_pose': (Parameter.Type.DOUBLE_ARRAY, 'Commissioning: the start pose X (7 '
                     'numbers) when there is no measured state and no valid state file; '
                     'default empty: none', None),
}
AUTOSTART_DESCRIPTION = ('Configure and activate at start-up (one command, as before the '
                         'lifecycle); false: start unconfigured and wait for change_state')
CHECKED_STAMPS_KEPT = 100_000     # 100 s of a 1 kHz stream
FOREIGN_REPORT_S = 10.0           # a short-lived rogue publisher stays reported this long


# the robot's measured joint state, as a ros2_control joint_state_broadcaster publishes it
# (SystemDefaultsQoS: reliable, transient local, depth 1 on Fast DDS)
MEASURED_TOPIC = 'measured_joint_states'
MEASURED_QOS = qos_profile_system_default


class SafetyMonitor(LifecycleNode):
    """Checks every pose_to_check and publishes approved_setpoints only for safe poses, while
    active (a managed node: msg_docs/safety_monitor.md, lifecycle)."""

    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        self._active = False                 # checking and approving (lifecycle state active)
        self._lifecycle_label = 'unconfigured'
        self._configured = False
        self._configure_error = ''           # why the last configure failed (names the key)
        self._table_values: dict | None = None
        self._table_error: StartupError | None = None
        self._status_prefix = self.get_fully_qualified_name() + ': '
        self.add_on_set_parameters_callback(self._refuse_parameter_change)
        try:
            self._autostart = self.declare_parameter(
                'autostart', True, ParameterDescriptor(description=AUTOSTART_DESCRIPTION,
                                                       read_only=True)).value
        except ParameterException as error:
            raise StartupError(f"parameter 'autostart': {error}") from None
        if not isinstance(self._autostart, bool):
            raise StartupError(f"parameter 'autostart': expected true or false, got "
                               f'{self._autostart!r}')
        if not self._autostart:
            self.get_logger().info(
                f'unconfigured (autostart false): configure and activate with '
                f'{self.get_fully_qualified_name()}/change_state')
            return
        # autostart: configure and activate now; a bad parameter stops start-up (exit 2)
        if self.trigger_configure() != TransitionCallbackReturn.SUCCESS:
            raise StartupError(self._configure_error or 'configure failed')
        if self.trigger_activate() != TransitionCallbackReturn.SUCCESS:
            raise StartupError('activate failed')

    # -- lifecycle -----------------------------------------------------------------------------
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Load and validate the parameters, the manipulator and the thresholds, load (or
        start compiling) the kernels, create the topics: -> inactive. FAILURE (back to
        unconfigured, the log names the key) on a bad parameter."""
        try:
            self._configure()
        except StartupError as error:
            self._configure_error = str(error)
            if not self._autostart:     # with autostart the start-up line says it (exit 2)
                self.get_logger().error(f'configure failed: {error}')
            return TransitionCallbackReturn.FAILURE
        self._configured, self._lifecycle_label = True, 'inactive'
        if not self._autostart:    # (with autostart, activate follows at once)
            self._publish_gate_state()
        return super().on_configure(state)

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Check commands and approve the safe ones from now on."""
        result = super().on_activate(state)     # enables the approved_* publishers
        self._active, self._lifecycle_label = True, 'active'
        self._publish_gate_state()
        self.get_logger().info('active: checking commands')
        return result

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Stop approving: the hold goes out (last approved positions, zero velocity)."""
        self._stop_approving('deactivate', 'inactive')
        return super().on_deactivate(state)

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Stop approving for good (the hold goes out if the monitor was active)."""
        if self._configured:
            self._stop_approving('shutdown', 'finalized')
        return super().on_shutdown(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Refused: the parameters are read-only, so a new configuration is a new process
        (and tearing the topics down would leave drivers with no gate_state to follow)."""
        self.get_logger().error('cleanup refused: the parameters are read-only; for a new '
                                'configuration shut the monitor down and start it again')
        return TransitionCallbackReturn.FAILURE

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        """An error in a transition (a bug): stop approving, go to finalized."""
        self.get_logger().error(f'error in a lifecycle transition from {state.label}: '
                                'nothing is approved any more')
        if self._configured:
            self._stop_approving('error', 'finalized')
        return TransitionCallbackReturn.FAILURE

    def _stop_approving(self, why: str, label: str) -> None:
        """Leave active: the hold (while the approved_* publishers are still enabled), then
        gate_state `inactive`."""
        if self._active:
            self._publish_hold(why)
        self._active, self._lifecycle_label = False, label
        self._publish_gate_state()
        self.get_logger().info(f'{label}: nothing is checked or approved')

    def _configure(self) -> None:
        """What configure does (the monitor's whole set-up; StartupError names a bad key)."""
        self._declare_parameters()
        state_file = StateFile(self._state_file, self._manipulator.name, self._frame_id)
        folder_problem = state_file.make_folder()
        if folder_problem:
            self.get_logger().error(f'state file {self._state_file}: {folder_problem}: every '
                                    'approval will be vetoed')
        self._gate = CommandGate(self._manipulator, self._thresholds, state_file,
                                 self._command_timeout_s, self._measured_timeout_s,
                                 self._start_pose_tolerance)
        # from the cache: loaded here, before subscribing (the first command is not slow);
        # cold: compiled in the background while every command is vetoed as not ready
        self._kernels = KernelReadiness(self._warm_up_kernels,
                                        (fast_check.__file__, motion_kernel.__file__,
                                         fk_kernel.__file__), self.get_logger())
        self._measured_pending = None                  # latest unprocessed measurement
        self._last_measured_process = -math.inf
        self._measured_rejected = 0
        self._last_approved_msg: JointState | None = None   # what a hold repeats
        self._hold_out = False                              # the last message out is a hold
        self._holds = 0
        self._approvals = 0
        self._last_approval_stamp = ''
        self._gate_sequence = 0
        self._gate_signature = None
        self._last_gate_time = -math.inf
        self._approved_gid = ''
        self._checked_stamps = RecentSet(CHECKED_STAMPS_KEPT)   # stamps that got a verdict
        self._verdict_key_values: dict = {}
        self._verdict_msg = DiagnosticStatus(name=self.get_fully_qualified_name(),
                                             hardware_id=self._manipulator.name)
        self._foreign_matches = 0                      # other writers ever on approved_setpoints
        self._last_foreign_time = -math.inf
        self._init_start_pose()
        self._sequence = 0                                     # verdicts published
        self._last_verdict = ''                                # 'approved', 'veto', 'rejected'
        self._counts = collections.Counter()                   # outputs not built
        self._last_marker_time = -math.inf
        self._other_publishers: list[str] = []
        self._last_signature = None
        self._last_diagnostics_time = -math.inf

        # lifecycle publishers: enabled only while active (a second guard besides
        # self._active: nothing reaches a driver from an inactive monitor but the hold)
        self._approved_pub = self.create_lifecycle_publisher(JointState, APPROVED_TOPIC,
                                                             STREAM_QOS)
        self._verdict_pub = self.create_publisher(DiagnosticStatus, 'verdict', VERDICT_QOS)
        self._clearances_pub = self.create_publisher(JointState, 'clearances', STREAM_QOS)
        self._diagnostics_pub = self.create_publisher(DiagnosticArray, '/diagnostics',
                                                      DIAGNOSTICS_QOS)
        self._marker_pub = self.create_publisher(MarkerArray, 'markers', MARKER_QOS)
        # the geometry for RViz's RobotModel, once, latched (a late viewer gets it)
        self._description_pub = self.create_publisher(String, DESCRIPTION_TOPIC,
                                                      DESCRIPTION_QOS)
        self._description_pub.publish(String(data=urdf_description(self._manipulator,
                                                                   self._frame_id)))
        self._gate_pub = self.create_publisher(DiagnosticStatus, GATE_STATE_TOPIC,
                                               GATE_STATE_QOS)
        self._measured_pose_pub = self.create_publisher(JointState, 'measured_pose',
                                                        STREAM_QOS)
        self._measured_verdict_pub = self.create_publisher(DiagnosticStatus, 'measured_verdict',
                                                           VERDICT_QOS)
        self._tracking_pub = self.create_publisher(JointState, 'tracking_error', STREAM_QOS)
        # the approved setpoints (and the holds) in the types ros2_control drivers take,
        # each built only while subscribed (msg_docs/topics.md, driver-facing outputs)
        self._trajectory_pub = self.create_lifecycle_publisher(
            JointTrajectory, 'approved_trajectory', STREAM_QOS)
        self._positions_pub = self.create_lifecycle_publisher(
            Float64MultiArray, 'approved_positions', STREAM_QOS)
        self._driver_subscribers = (0, 0)      # matched subscriptions, refreshed by the timer
        self._approved_gid = self._own_publisher_gid()
        self._publisher_watch = PublisherWatch(self, APPROVED_TOPIC)
        # the robot's measured state (as a ros2_control joint_state_broadcaster publishes it)
        self.create_subscription(JointState, MEASURED_TOPIC, self._on_measured,
                                 MEASURED_QOS)
        # takes its DDS backlog itself: commands that do not fit are counted (unchecked_overload)
        # and never approved; the next checked one is checked as the motion from the last
        # approved pose, so skipping commands skips no part of the path
        self._pose_sub = DrainingSubscription(
            self, JointState, 'pose_to_check', self._on_pose_to_check, RECEIVE_QOS,
            screen=screen_joint_state, on_screened=lambda e: self._reject(
                'pose_to_check', stamp_text(error_stamp(e)), e.reason),
            due_work=self._due_work)
        # the kinematics node's notices of malformed commands, for 'rejected' verdicts, after
        # the checks (yield_to): what does not fit is counted (rejection_notices_dropped) and
        # gets no verdict here (such a command was never forwarded, let alone approved)
        self._rejection_sub = DrainingSubscription(
            self, DiagnosticStatus, REJECTION_TOPIC, self._on_rejection_notice, RECEIVE_QOS,
            budget_s=0.01, yield_to=self._pose_sub, due_work=self._due_work)
        # One timer for staleness, the publisher watch, gate_state and the periodic
        # /diagnostics; run from the command path as well when due (_due_work).
        self._tick_s = min(self._diagnostics_period_s, self._command_timeout_s / 4.0,
                           GATE_STATE_PERIOD_S)
        self._last_tick_time = -math.inf
        self.create_timer(self._tick_s, self._on_timer)
        self.get_logger().info(
            f"manipulator '{self._manipulator.name}' from {self._manipulator_file}; frame "
            f"'{self._frame_id}'; thresholds {self._thresholds}")

    # -- parameters ----------------------------------------------------------------------------
    def _declare_parameters(self) -> None:
        # declared once (a second configure after a failed one finds them declared: the same
        # read-only values, the same verdict on them); the files they name are read again
        if self._table_error is not None:
            raise self._table_error
        if self._table_values is None:
            try:
                self._table_values = declare_table(self, PARAMETERS, also_known=('autostart',))
            except StartupError as error:
                self._table_error = error
                raise
        values = self._table_values
        self._manipulator_file, self._manipulator = manipulator_parameter(
            values['manipulator_file'])
        self._frame_id = frame_id_parameter(values['frame_id'])
        try:
            self._thresholds = thresholds_from_parameters(
                {k: values[k] for k in THRESHOLDS}, NODE_NAME)
        except ValueError as error:
            raise StartupError(str(error)) from None
        self._command_timeout_s = values['command_timeout_s']
        self._diagnostics_period_s = values['diagnostics_period_s']
        self._marker_period_s = values['marker_period_s']
        self._marker_worst_pairs = values['marker_worst_pairs']
        self._marker_lifetime_s = values['marker_lifetime_s']
        if 0.0 < self._marker_period_s and self._marker_lifetime_s < self._marker_period_s:
            raise StartupError(f"parameter 'marker_lifetime_s': {self._marker_lifetime_s} s is "
                               f'shorter than marker_period_s ({self._marker_period_s} s): the '
                               'markers would blink')
        self._pair_names = list(collision_model(self._manipulator).pair_names)
        self._state_file = values['state_file'] or default_state_file(
            self.get_fully_qualified_name())
        self._measured_timeout_s = values['measured_state_timeout_s']
        self._start_pose_tolerance = values['start_pose_tolerance']
        self._measured_period_s = values['measured_check_period_s']
        self._time_from_start_s = values['trajectory_time_from_start_s']
        initial = values['initial_pose']
        initial = [] if initial is None else list(initial)
        if initial and len(initial) != 7:
            raise StartupError("parameter 'initial_pose': expected 7 numbers (x y z phi_x "
                               f'phi_y phi_z s23, m and rad), got {len(initial)}')
        if initial and not all(math.isfinite(v) for v in initial):
            raise StartupError(f"parameter 'initial_pose': must be finite, got {initial}")
        self._initial_pose = np.array(initial, dtype=float) if initial else None

    def _init_start_pose(self) -> None:
        """The last approved pose at start-up (`CommandGate.restore`: the state file's, else
        the commissioning pose initial_pose, else unknown until a measured state arrives),
        said in the log."""
        log, gate = self.get_logger(), self._gate
        pose = gate.restore(self._initial_pose)
        if gate.restored_from == 'state_file':
            log.info(f'last approved pose from {self._state_file} (approval '
                     f'{gate.restored_stamp}): {pose.tolist()}; the first command is checked '
                     'as the motion from it unless the measured state says the robot is '
                     'elsewhere')
        elif gate.restored_from == 'initial_pose':
            log.warning(f'{gate.restore_problem}: start pose from the commissioning pose '
                        f'initial_pose: {pose.tolist()}')
        else:
            log.warning(f'{gate.restore_problem}: start pose unknown: every command is vetoed '
                        f'until a measured state arrives on {MEASURED_TOPIC} or the monitor is '
                        'commissioned with initial_pose (msg_docs/safety_monitor.md)')

    def destroy_node(self):
        if hasattr(self, '_publisher_watch'):      # configured
            self._publisher_watch.destroy()
        return super().destroy_node()

    def _warm_up_kernels(self) -> None:
        """Every kernel the monitor runs: the command check (pose and motion) and the
        forward kinematics of the measured state."""
        self._gate.checker.warm_up()
        forward_kinematics.warm_up()

    def _refuse_parameter_change(self, parameters) -> SetParametersResult:
        # Reached only if a read-only descriptor was bypassed: a second, explicit refusal.
        # (Declarations pass: configure declares the table after this callback is added.)
        changed = [p for p in parameters if self.has_parameter(p.name)]
        if not changed:
            return SetParametersResult(successful=True)
        names = ', '.join(p.name for p in changed)
        return SetParametersResult(
            successful=False,
            reason=f'safety monitor parameters ({names}) are fixed at start-up; restart the '
                   'monitor with a new parameter file to change them')

    # -- the check -----------------------------------------------------------------------------
    def _on_pose_to_check(self, msg: JointState) -> None:
        start = time.perf_counter()
        try:
            command = parse_pose_joint_state(msg, self._frame_id)
        except MalformedCommand as error:
            self._reject('pose_to_check', stamp_text(msg.header.stamp), error.reason)
            return
        stamp_msg, stamp = command.stamp_msg(), stamp_text(command.stamp)
        self._checked_stamps.add(stamp)
        if not self._active:
            self._veto_inactive(stamp)
            return
        now = time.monotonic()
        gate = self._gate
        unchecked = None if self._kernels.ready else self._kernels.not_ready_reason()
        if unchecked is None:
            try:     # the newest measurement first: it may say the robot is elsewhere
                self._process_measured(force=True)
            except Exception as error:  # noqa: BLE001 - a failed measurement is a veto
                unchecked = check_error_reason(error)
        decision = gate.check(command.pose, stamp, command.stamp_s, now, command.pose_rate,
                              unchecked_veto=unchecked)
        # before the approval is published: a restarted monitor knows it (a failed write
        # makes it a veto)
        decision = gate.persist(decision)
        if decision.approved:
            approved = setpoint_message(stamp_msg, self._frame_id, decision.positions_m,
                                        decision.rates_mps, decision.efforts_n)
            self._approved_pub.publish(approved)
            self._publish_driver_outputs(approved)
            # published: the start of the next motion (a publish that raised commits nothing)
            gate.commit(decision)
            self._last_approved_msg, self._hold_out = approved, False
            self._approvals += 1
            self._last_approval_stamp = stamp
        else:
            self._publish_hold('veto')
        latency_ms = (time.perf_counter() - start) * 1e3
        gate.record(decision, latency_ms)
        self._publish_verdict(DiagnosticStatus.OK if decision.approved else DiagnosticStatus.ERROR,
                              decision.message, verdict_values(decision, latency_ms))
        if decision.end is not None:
            self._publish_clearances(stamp_msg, decision)
            self._maybe_publish_markers(stamp_msg, decision)
        self._publish_diagnostics(only_on_change=True)
        self._publish_gate_state(only_on_change=True)

    def _veto_inactive(self, stamp: str) -> None:
        """The verdict of a command that reaches an inactive monitor: veto 'inactive',
        unchecked, nothing approved, nothing published on approved_setpoints."""
        message = (f'inactive: the monitor is {self._lifecycle_label} (lifecycle); nothing is '
                   'checked or approved until it is activated')
        self._gate.status.record_inactive_veto()
        self._publish_verdict(DiagnosticStatus.ERROR, f'veto: {message}', {
            'stamp': stamp, 'topic': 'pose_to_check', 'criteria': 'inactive',
            'reason_1.criterion': 'inactive', 'reason_1.message': message})
        self._publish_diagnostics(only_on_change=True)

    # -- the measured state --------------------------------------------------------------------
    def _on_measured(self, msg: JointState) -> None:
        try:
            measured = parse_setpoints(msg, self._manipulator.cable_count)
            if not np.all(np.isfinite(measured.positions_m)):
                raise ValueError('positions are not finite')
        except ValueError as error:
            self._measured_rejected += 1
            self.get_logger().warning(f'ignored {MEASURED_TOPIC}: {client_text(str(error), 200)}',
                                      throttle_duration_sec=1.0)
            return
        self._measured_pending = (measured, time.monotonic())
        self._process_measured()

    def _process_measured(self, force: bool = False) -> None:
        """Forward kinematics and check of the latest measurement, at most every
        measured_check_period_s (force: now, for the command about to be checked)."""
        pending = self._measured_pending
        if pending is None or not self._kernels.ready:
            return
        now = time.monotonic()
        if not force and now - self._last_measured_process < self._measured_period_s:
            return
        self._measured_pending = None
        self._last_measured_process = now
        measured, received = pending
        positions = measured.positions_m
        sample = self._gate.update_measured(positions[:-1], positions[-1], received,
                                            measured.rates_mps)
        self._publish_measured(measured.stamp, sample)

    def _publish_measured(self, stamp, sample) -> None:
        stamp_msg = Time(sec=stamp[0], nanosec=stamp[1])
        if sample.consistent:
            pose_msg = JointState(name=list(POSE_NAMES), position=sample.fk.pose.tolist())
            pose_msg.header.stamp, pose_msg.header.frame_id = stamp_msg, self._frame_id
            self._measured_pose_pub.publish(pose_msg)
        self._measured_verdict_pub.publish(diagnostic_status(
            measured_verdict(sample, self._pair_names, f'{stamp[0]}.{stamp[1]:09d}'),
            self._status_prefix, self._manipulator.name))
        if self._last_approved_msg is not None:
            error = np.asarray(self._last_approved_msg.position) - sample.positions_m
            tracking = JointState(name=list(actuator_names(self._manipulator.cable_count)),
                                  position=error.tolist())
            tracking.header.stamp, tracking.header.frame_id = stamp_msg, self._frame_id
            self._tracking_pub.publish(tracking)

    # -- hold and gate state -------------------------------------------------------------------
    def _publish_hold(self, why: str) -> None:
        """One explicit hold after an approval (`why`: veto, stale, deactivate, ...): the last
        approved positions, zero velocity (a driver that feeds velocity forward must not keep
        moving on a veto)."""
        if self._last_approved_msg is None or self._hold_out:
            return
        hold = hold_message(self._last_approved_msg, self.get_clock().now().to_msg())
        self._approved_pub.publish(hold)
        self._publish_driver_outputs(hold)
        self._hold_out = True
        self._holds += 1

    def _publish_driver_outputs(self, setpoints: JointState) -> None:
        """approved_trajectory (one point: positions, velocities, time_from_start) and
        approved_positions (the nine positions), each only while some node subscribes (the
        counts are looked up by the timer, every GATE_STATE_PERIOD_S: two C calls fewer per
        command; a subscriber that just joined misses at most that much)."""
        if self._driver_subscribers[0]:
            self._trajectory_pub.publish(trajectory_message(setpoints, self._time_from_start_s))
        if self._driver_subscribers[1]:
            self._positions_pub.publish(Float64MultiArray(data=list(setpoints.position)))

    def _gate_state(self, now: float) -> tuple[str, str]:
        if not self._active:
            return INACTIVE, (f'lifecycle state {self._lifecycle_label}: nothing is checked '
                              'or approved')
        if not self._kernels.ready:
            return NOT_READY, self._kernels.message()
        if not self._gate.start_known(now):
            return START_POSE_UNKNOWN, ('no measured state, no last approved pose, no '
                                        'commissioning pose')
        age = self._gate.status.command_age_s(now)
        if age is None or age > self._command_timeout_s:
            return STREAM_STALE, ('no command yet' if age is None else
                                  f'no command for {age:.2f} s')
        if self._hold_out or self._last_verdict != 'approved':
            return HOLDING, f'last verdict: {self._last_verdict}'
        return ACTIVE, ''

    def _publish_gate_state(self, only_on_change: bool = False) -> None:
        now = time.monotonic()
        state, reason = self._gate_state(now)
        if state == STREAM_STALE:
            self._publish_hold('stale')
        # on a change of state (not of the approval count: the periodic message carries it,
        # a gate_state per approval would double the messages of a 1 kHz stream)
        signature = (state, self._hold_out)
        if only_on_change and signature == self._gate_signature:
            return
        if not self._approved_gid:
            self._approved_gid = self._own_publisher_gid()
            if not self._approved_gid:
                return     # not yet in the graph: a gate_state without it is no gate_state
        self._gate_signature, self._last_gate_time = signature, now
        self._gate_sequence += 1
        self._gate_pub.publish(gate_state_message(
            self.get_fully_qualified_name(), self._manipulator.name, state, reason,
            self._gate_sequence, self._approvals + self._holds, self._last_approval_stamp,
            self._hold_out, self._approved_gid))

    def _own_publisher_gid(self) -> str:
        """The DDS GID of this node's approved_setpoints publisher ('' until the graph
        shows it)."""
        me = (self.get_name(), self.get_namespace())
        mine = [i for i in self.get_publishers_info_by_topic(self._approved_pub.topic_name)
                if (i.node_name, i.node_namespace) == me]
        return gid_hex(mine[0].endpoint_gid) if len(mine) == 1 else ''

    def _on_rejection_notice(self, msg: DiagnosticStatus) -> None:
        try:
            notice = parse_rejection_notice(msg)
        except MalformedCommand as error:
            self._reject(REJECTION_TOPIC, notice_stamp(msg), error.reason)
            return
        if notice.stamp in self._checked_stamps:
            # a notice can never overwrite a verdict: the kinematics node rejects a command
            # instead of forwarding it, so a notice for a checked stamp is forged (or stale)
            self._counts['rejection_notices_for_checked_commands'] += 1
            self.get_logger().warning(
                f'ignored a rejection notice for {notice.stamp}, a command already checked '
                '(forged?)', throttle_duration_sec=1.0)
            return
        self._reject(notice.topic, notice.stamp, notice.reason)

    def _reject(self, topic: str, stamp: str, reason: str) -> None:
        """Verdict 'rejected: reason' of a malformed message of `topic` stamped `stamp`
        ('sec.nanosec', empty if unknown)."""
        self._gate.status.record_rejected(topic)
        self._publish_verdict(DiagnosticStatus.ERROR, f'rejected: {reason}',
                              {'stamp': stamp, 'topic': topic, 'reason': reason})
        self.get_logger().warning(f'rejected {topic} ({stamp}): {reason}',
                                  throttle_duration_sec=1.0)
        self._publish_diagnostics(only_on_change=True)

    # -- outputs -------------------------------------------------------------------------------
    def _publish_verdict(self, level, message: str, values: dict) -> None:
        self._sequence += 1
        self._last_verdict = message.split(':')[0]
        # one message and one KeyValue per key, reused (publish serialises at once): a
        # KeyValue costs ~2.4 us to make, a verdict has 10-30 of them, 1000 verdicts a second
        cache = self._verdict_key_values
        items = []
        for key, value in (('sequence', self._sequence), *values.items()):
            kv = cache.get(key)
            if kv is None:
                kv = cache[key] = KeyValue(key=str(key))
            kv.value = value if isinstance(value, str) else (
                repr(value) if isinstance(value, float) else str(value))
            items.append(kv)
        msg = self._verdict_msg
        msg.level, msg.message, msg.values = level, message, items
        self._verdict_pub.publish(msg)

    def _publish_clearances(self, stamp, decision: GateDecision) -> None:
        if self._clearances_pub.get_subscription_count() == 0:
            # nobody listens: rclpy would still build and serialise 84 names and clearances
            # (~25 us of the callback); published again as soon as a subscriber is matched
            self._counts['clearances_not_subscribed'] += 1
            return
        msg = JointState()
        msg.header.stamp = stamp
        msg.header.frame_id = self._frame_id
        msg.name = self._pair_names
        msg.position = decision.end.clearance_m.tolist()
        self._clearances_pub.publish(msg)

    def _maybe_publish_markers(self, stamp, decision: GateDecision) -> None:
        now = time.monotonic()
        if self._marker_period_s <= 0 or now - self._last_marker_time < self._marker_period_s:
            return
        self._last_marker_time = now
        if self._marker_pub.get_subscription_count() == 0:
            # nobody listens: building the markers takes ~0.7 ms (a stall of the command
            # stream every marker_period_s); built again as soon as a subscriber is matched
            self._counts['markers_not_subscribed'] += 1
            return
        self._marker_pub.publish(safety_markers(self._manipulator, decision.pose,
                                                decision.end.clearance_m, self._frame_id, stamp,
                                                self._marker_worst_pairs,
                                                self._marker_lifetime_s))

    # -- diagnostics ---------------------------------------------------------------------------
    def _due_work(self) -> None:
        """The timer's work, if due: called from the command path (draining.py) after each
        command, because under a flood the EventsExecutor runs a timer only after every
        message event queued before it (measured: 1.3 s without a status, and so without
        gate_state, in a 10 kHz flood). ~0.3 us when nothing is due."""
        if time.monotonic() - self._last_tick_time >= self._tick_s:
            self._on_timer()

    def _on_timer(self) -> None:
        self._last_tick_time = time.monotonic()
        self._driver_subscribers = (self._trajectory_pub.get_subscription_count(),
                                    self._positions_pub.get_subscription_count())
        self._watch_publishers()
        self._process_measured()
        self._publish_gate_state(only_on_change=True)
        if time.monotonic() - self._last_gate_time >= GATE_STATE_PERIOD_S:
            self._publish_gate_state()
        self._publish_diagnostics(only_on_change=True)

    def _watch_publishers(self) -> None:
        # a writer that matched since the last look, even one already gone again (a rogue
        # that lives 30 ms is missed by a look at the graph every tick, not by DDS's count)
        new = self._publisher_watch.new_foreign_matches()
        if new:
            self._foreign_matches += new
            self._last_foreign_time = time.monotonic()
            self.get_logger().error(
                f'{new} publisher(s) other than this monitor matched '
                f'{self._approved_pub.topic_name} ({self._foreign_matches} so far): only the '
                'safety monitor may publish approved setpoints')
        infos = self.get_publishers_info_by_topic(self._approved_pub.topic_name)
        me = (self.get_name(), self.get_namespace())
        others = sorted({f'{i.node_namespace.rstrip("/")}/{i.node_name}' for i in infos
                         if (i.node_name, i.node_namespace) != me})
        if len(infos) >= 2 and not others:
            others = [f'{len(infos)} publishers']  # e.g. a second publisher in this node
        if not others and time.monotonic() - self._last_foreign_time < FOREIGN_REPORT_S:
            others = [f'{self._foreign_matches} short-lived publisher(s), gone again']
        if others and others != self._other_publishers:
            self.get_logger().error(
                f'another publisher on {self._approved_pub.topic_name}: {", ".join(others)}: '
                'only the safety monitor may publish approved setpoints')
        self._other_publishers = others

    def _statuses(self, now: float) -> list[DiagnosticStatus]:
        hw, prefix = self._manipulator.name, self._status_prefix

        def status(name, level, message, values):
            return DiagnosticStatus(level=level, name=prefix + name, message=message,
                                    hardware_id=hw, values=key_values(values))

        def gate_status(name):
            return diagnostic_status(gate_statuses[name], prefix, hw)

        snap = self._gate.snapshot(now)
        gate, gate_reason = self._gate_state(now)
        ok, warn, error = DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR
        kernel_level = {'ready': ok, 'compiling': warn}.get(self._kernels.state, error)
        counts = collections.Counter(snap.counts)
        gate_statuses = {s.name: s for s in (
            *check_statuses(snap, self._thresholds), latency_status(snap),
            start_pose_status(snap, gate == START_POSE_UNKNOWN),
            measured_status(snap, MEASURED_TOPIC, self._measured_rejected))}
        out = [status('kernels', kernel_level, self._kernels.message(), self._kernels.values())]
        out += [gate_status(n) for n in ('collision', 'singularity', 'limits')]
        out.append(status(
            'command stream', warn if snap.stream_stale else ok,
            'command stream stale' if snap.stream_stale else 'receiving commands',
            {'rate_hz': snap.rate_hz,
             'last_command_age_s': ('' if snap.last_command_age_s is None
                                    else snap.last_command_age_s),
             'command_timeout_s': self._command_timeout_s, 'checked': snap.checks,
             'received': self._pose_sub.received,
             'unchecked_overload': self._pose_sub.overload + self._pose_sub.lost,
             'lost_in_dds': self._pose_sub.lost,
             'screened_out': self._pose_sub.screened_out,
             'screened_work_max_ms': 1e3 * self._pose_sub.screened_work_max_s,
             'clearances_not_subscribed': self._counts['clearances_not_subscribed'],
             'markers_not_subscribed': self._counts['markers_not_subscribed']}))
        out.append(gate_status('check latency'))
        verdicts = {k: counts[k] for k in (
            'approved', 'vetoed', 'rejected', 'rejected_pose_command',
            'rejected_pose_command_6dof', 'rejected_pose_to_check',
            f'rejected_{REJECTION_TOPIC}')}
        verdicts['rejection_notices'] = self._rejection_sub.received
        verdicts['rejection_notices_for_checked_commands'] = \
            self._counts['rejection_notices_for_checked_commands']
        verdicts['rejection_notices_dropped'] = (self._rejection_sub.overload
                                                 + self._rejection_sub.lost)
        verdicts.update({k: v for k, v in sorted(counts.items()) if k.startswith('vetoed_')})
        out.append(status('verdicts', ok,
                          f'last verdict: {self._last_verdict}' if self._last_verdict
                          else 'no verdict yet',
                          {**verdicts, 'sequence': self._sequence}))
        out.append(gate_status('start pose'))
        out.append(gate_status('measured state'))
        out.append(status('gate', {ACTIVE: ok, HOLDING: warn, STREAM_STALE: warn,
                                   INACTIVE: warn}.get(
            gate, error), f'{gate}: {gate_reason}' if gate_reason else gate, {
            'state': gate, 'approvals': self._approvals, 'holds': self._holds,
            'approved_publisher_gid': self._approved_gid}))
        out.append(status(
            'approved_setpoints publishers', error if self._other_publishers else ok,
            ('another publisher on approved_setpoints: ' + ', '.join(self._other_publishers))
            if self._other_publishers else 'safety monitor is the only publisher',
            {'others': ', '.join(self._other_publishers),
             'foreign_publishers_matched': self._foreign_matches}))
        # Who listens (matched subscriptions per output: the actuator, recorders, viewers):
        # a message published before a subscriber is matched never reaches it (volatile
        # durability), so whoever starts a monitor waits for this before commanding it.
        outputs = {pub.topic_name.lstrip('/'): pub.get_subscription_count()
                   for pub in (self._approved_pub, self._verdict_pub, self._clearances_pub,
                               self._marker_pub)}
        out.append(status('outputs', ok, 'matched subscriptions per output topic', outputs))
        return out

    def _state_signature(self, now: float) -> tuple:
        """What the statuses' levels and messages depend on, cheap to compute on every
        command (building the statuses themselves costs ~0.3 ms)."""
        stale = self._gate.status.stream_stale(now, self._command_timeout_s)
        return (check_signature(self._gate.status.last), stale, self._last_verdict,
                tuple(self._other_publishers), self._kernels.state)

    def _publish_diagnostics(self, only_on_change: bool = False) -> None:
        now = time.monotonic()
        signature = self._state_signature(now)
        due = now - self._last_diagnostics_time >= status_due_s(self._diagnostics_period_s,
                                                                (self._pose_sub,))
        if only_on_change and not due and signature == self._last_signature:
            return
        statuses = self._statuses(now)
        self._last_signature = signature
        self._last_diagnostics_time = now
        array = DiagnosticArray(status=statuses)
        array.header.stamp = self.get_clock().now().to_msg()
        self._diagnostics_pub.publish(array)


def main(args=None) -> int:
    """Start the monitor; exit code 0 on a normal shutdown, 2 when start-up fails (one line on
    stderr naming the key, no traceback)."""
    return spin_node(SafetyMonitor, NODE_NAME, args)


if __name__ == '__main__':
    sys.exit(main())
