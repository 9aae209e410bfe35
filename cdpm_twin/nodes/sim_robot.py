"""The simulated robot: follows `approved_setpoints`, publishes `measured_joint_states`.

It stands in for the real machine's ros2_control stack: 8 winches (cable lengths, m) and the
prismatic joint (stroke s23, m), each an `actuators.ActuatorFollower` toward the latest
setpoint on `setpoints_topic` (approved_setpoints, or a winch driver's output); its state is
published every 1/rate_hz s as a joint_state_broadcaster would (names winch_1..winch_8,
prismatic). It starts at rest at the inverse kinematics of `initial_pose`, and can inject
measurement faults (noise, a slack cable) for the forward kinematics' consistency check.
Topics, QoS, parameters and behaviour: msg_docs/sim_robot.md.
Run:
    python -m cdpm_twin.nodes.sim_robot --ros-args --params-file params/sim_robot.yaml
"""
from __future__ import annotations

import math
import sys

import numpy as np
from rcl_interfaces.msg import SetParametersResult
from rclpy.exceptions import InvalidTopicNameException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy, qos_profile_system_default
from sensor_msgs.msg import JointState

from ..model.actuators import ActuatorFollower, centre_pose
from ..model.kinematics import inverse_kinematics
from .messages import actuator_names, parse_setpoints
from .parameters import StartupError, declare_table, manipulator_parameter
from .node_runner import spin_node

NODE_NAME = 'sim_robot'
MEASURED_TOPIC = 'measured_joint_states'
# What ros2_control's joint_state_broadcaster uses for joint_states: rclcpp::SystemDefaultsQoS
# (joint_state_broadcaster.cpp, on_configure). Every policy is the RMW's own default; with
# Fast DDS (this project's RMW) that is reliable, transient local, keep last 1 — so a
# consumer written against this topic matches the real broadcaster alike.
MEASURED_QOS = qos_profile_system_default
APPROVED_TOPIC = 'approved_setpoints'
# The monitor's publisher QoS for approved_setpoints (safety_monitor.STREAM_QOS, not imported:
# that module loads the compiled checks): reliable, volatile, keep last 100.
SETPOINT_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                          reliability=ReliabilityPolicy.RELIABLE)

# Parameters that may change at run time (fault injection); all others are read-only.
RUNTIME = ('length_noise_m', 'slack_cable', 'slack_offset_m')
# name: (default, description, (min, max) or None)
PARAMETERS = {
    'manipulator_file': ('', 'Manipulator geometry YAML (empty: params/thesis_manipulator.yaml)',
                         None),
    'initial_pose': (Parameter.Type.DOUBLE_ARRAY, 'Start pose X = [x y z phi_x phi_y phi_z '
                     's23] (m, rad): the actuators start at rest at its inverse kinematics; '
                     "empty: the manipulator's centre pose", None),
    'setpoints_topic': (APPROVED_TOPIC, 'The setpoints followed: approved_setpoints, or a '
                        "winch driver's output (command -> gate -> driver -> robot)", None),
    'rate_hz': (100.0, 'Simulation step and measured_joint_states rate [Hz]', (1.0, 1000.0)),
    # defaults: the shipped manipulators' rate_limits (what the monitor lets through)
    'cable_speed_limit_mps': (2.5, 'Speed limit of each winch (cable length rate) [m/s]',
                              (1e-6, 100.0)),
    'cable_accel_limit_mps2': (20.0, 'Acceleration limit of each winch [m/s^2]',
                               (1e-6, 1000.0)),
    'stroke_speed_limit_mps': (2.5, 'Speed limit of the prismatic joint [m/s]', (1e-6, 100.0)),
    'stroke_accel_limit_mps2': (20.0, 'Acceleration limit of the prismatic joint [m/s^2]',
                                (1e-6, 1000.0)),
    'length_noise_m': (0.0, 'Standard deviation of Gaussian noise on every measured position '
                       '[m]; 0: none', (0.0, 1.0)),
    'noise_seed': (0, 'Seed of the measurement noise', (0, 2**31 - 1)),
    'slack_cable': (0, 'Fault: cable 1..m measured slack_offset_m too long; 0: none',
                    (0, 64)),
    'slack_offset_m': (0.05, 'How much longer the slack cable reads [m]', (0.0, 10.0)),
}


class SimRobot(Node):
    """The simulated winches and prismatic joint, driven by approved_setpoints."""

    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        self._declare_parameters()
        self.add_on_set_parameters_callback(self._check_parameter_change)
        self.add_post_set_parameters_callback(self._apply_parameter_change)
        m = self._manipulator.cable_count
        self._names = list(actuator_names(m))
        self._follower = ActuatorFollower(
            self._initial_positions,
            np.append(np.full(m, self._values['cable_speed_limit_mps']),
                      self._values['stroke_speed_limit_mps']),
            np.append(np.full(m, self._values['cable_accel_limit_mps2']),
                      self._values['stroke_accel_limit_mps2']),
            1.0 / self._values['rate_hz'])
        self._rng = np.random.default_rng(self._values['noise_seed'])
        self._received = 0
        self._ignored = 0
        self._measured_pub = self.create_publisher(JointState, MEASURED_TOPIC, MEASURED_QOS)
        try:
            self._setpoints_topic = self.create_subscription(
                JointState, self._values['setpoints_topic'], self._on_setpoints,
                SETPOINT_QOS).topic_name
        except InvalidTopicNameException as error:
            raise StartupError(f"parameter 'setpoints_topic': {error}") from None
        # Simulated time advances one fixed dt per tick: the limits hold exactly whatever the
        # timer's jitter; a process that falls behind makes the robot slower, never faster.
        self.create_timer(self._follower.dt, self._on_tick)
        self.get_logger().info(
            f"manipulator '{self._manipulator.name}' from {self._manipulator_file}; start at "
            f'q = {self._initial_positions.tolist()} (pose {self._initial_pose.tolist()}); '
            f"{self._values['rate_hz']} Hz; following {self._setpoints_topic}")

    # -- parameters ----------------------------------------------------------------------------
    def _declare_parameters(self) -> None:
        values = declare_table(self, PARAMETERS, runtime=RUNTIME)
        self._values = values
        if not values['setpoints_topic']:
            raise StartupError("parameter 'setpoints_topic': must not be empty")
        self._manipulator_file, self._manipulator = manipulator_parameter(
            values['manipulator_file'])
        manip = self._manipulator
        problem = self._slack_problem(values['slack_cable'])
        if problem:
            raise StartupError(f"parameter 'slack_cable': {problem}")
        initial = values['initial_pose']
        initial = [] if initial is None else list(initial)
        if initial and len(initial) != 7:
            raise StartupError("parameter 'initial_pose': expected 7 numbers (x y z phi_x "
                               f'phi_y phi_z s23, m and rad), got {len(initial)}')
        if initial and not all(math.isfinite(v) for v in initial):
            raise StartupError(f"parameter 'initial_pose': must be finite, got {initial}")
        pose = np.array(initial, dtype=float) if initial else centre_pose(manip)
        # The robot cannot start where it cannot be: outside the stroke or cable-length range.
        if not manip.stroke_min_m <= pose[6] <= manip.stroke_max_m:
            raise StartupError(f"parameter 'initial_pose': s23 = {pose[6]} m is outside the "
                               f'stroke range [{manip.stroke_min_m}, {manip.stroke_max_m}] m')
        positions = inverse_kinematics(manip, pose).actuator_positions
        lengths = positions[:-1]
        outside = np.flatnonzero((lengths < manip.cable_length_min_m)
                                 | (lengths > manip.cable_length_max_m))
        if outside.size:
            i = int(outside[0])
            raise StartupError(
                f"parameter 'initial_pose': cable {i + 1} would be {lengths[i]} m long, "
                f'outside [{manip.cable_length_min_m}, {manip.cable_length_max_m}] m')
        self._initial_pose = pose
        self._initial_positions = positions
        self._noise_m = values['length_noise_m']
        self._slack_cable = values['slack_cable']
        self._slack_offset_m = values['slack_offset_m']

    def _slack_problem(self, cable: int) -> str:
        m = self._manipulator.cable_count
        return '' if 0 <= cable <= m else f'must be 0 (none) or a cable 1..{m}, got {cable}'

    def _check_parameter_change(self, parameters) -> SetParametersResult:
        # Ranges and read-only are checked by rclpy before this; what is left is the cable
        # count of this manipulator.
        for parameter in parameters:
            if parameter.name == 'slack_cable':
                problem = self._slack_problem(parameter.value)
                if problem:
                    return SetParametersResult(successful=False,
                                               reason=f"parameter 'slack_cable': {problem}")
        return SetParametersResult(successful=True)

    def _apply_parameter_change(self, parameters) -> None:
        for parameter in parameters:
            if parameter.name == 'length_noise_m':
                self._noise_m = parameter.value
            elif parameter.name == 'slack_cable':
                self._slack_cable = parameter.value
            elif parameter.name == 'slack_offset_m':
                self._slack_offset_m = parameter.value
        self.get_logger().info(
            f'measurement faults: noise {self._noise_m} m, slack cable {self._slack_cable} '
            f'(+{self._slack_offset_m} m)')

    # -- setpoints and ticks -------------------------------------------------------------------
    def _on_setpoints(self, msg: JointState) -> None:
        self._received += 1
        try:
            setpoints = parse_setpoints(msg, self._manipulator.cable_count)
            self._follower.set_target(setpoints.positions_m)
        except ValueError as error:
            self._ignored += 1
            self.get_logger().warning(
                f"ignored unreadable {self._values['setpoints_topic']} ({self._ignored} so far): "
                f'{error}',
                throttle_duration_sec=1.0)

    def measured_positions(self) -> np.ndarray:
        """What the encoders read (m): the simulated positions with the faults applied."""
        measured = self._follower.positions.copy()
        if self._noise_m > 0:
            measured += self._rng.normal(0.0, self._noise_m, measured.size)
        if self._slack_cable:
            measured[self._slack_cable - 1] += self._slack_offset_m
        return measured

    def _on_tick(self) -> None:
        self._follower.step()
        msg = JointState()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.header.frame_id = ''          # as joint_state_broadcaster with no frame_id set
        msg.name = self._names
        msg.position = self.measured_positions().tolist()
        msg.velocity = self._follower.velocities.tolist()
        self._measured_pub.publish(msg)


def main(args=None) -> int:
    """Start the simulated robot; exit code 0 on a normal shutdown, 2 when start-up fails
    (one line on stderr naming the key, no traceback)."""
    return spin_node(SimRobot, NODE_NAME, args)


if __name__ == '__main__':
    sys.exit(main())
