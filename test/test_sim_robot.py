"""Live test of the simulated robot (cdpm_twin/nodes/sim_robot.py): sim_robot in its own
process over DDS, no mocks. The test process publishes approved_setpoints-shaped JointState
messages with the monitor's QoS, as the safety monitor would (the sim robot follows whoever
publishes there: it does not check the publisher), and reads measured_joint_states.

Checks: the measured state converges to the commanded positions exactly; the measured
velocities keep the speed limits in every message and the acceleration limits between every
two consecutive ticks (consecutive: the position moved by exactly v dt, the follower's own
integration law, so a message DDS dropped is never mistaken for a violation); the QoS is the
one a joint_state_broadcaster (SystemDefaultsQoS) has on this RMW; the slack-cable fault and
the noise show in the measurements, at start-up and when set at run time; a bad parameter
stops start-up with exit code 2 and the key's name on stderr. Last, the whole chain:
kinematics_node, safety_monitor and sim_robot in three processes, one pose command, the
measured cable lengths converge to the inverse kinematics of that pose.
"""
import os
import subprocess
import time

import numpy as np
import pytest

from cdpm_twin.model.actuators import centre_pose
from cdpm_twin.model.kinematics import inverse_kinematics
from cdpm_twin.model.manipulator import thesis_manipulator
from cdpm_twin.nodes.bringup import node_command
from cdpm_twin.nodes.messages import actuator_names, pose_joint_state, setpoint_message
from live_helpers import (NODE_START_TIMEOUT_S, REPO_ROOT, ProbeNode, Twin, node_env, params_path,
                          outputs_matched, read_log, spawn_node, stop_process, wait_until)
from domains import domain

# starts nodes, but nothing here depends on CPU headroom: runs in the parallel phase
# (.ci/test.sh)
pytestmark = [pytest.mark.ros, pytest.mark.timing_free]

MANIP = thesis_manipulator()
NAMES = list(actuator_names(MANIP.cable_count))
# Limits of the sim_robot under test (fast enough for short moves, slow enough to be seen).
CABLE_V, CABLE_A, STROKE_V, STROKE_A, RATE_HZ = 0.4, 1.5, 0.15, 0.8, 100.0
DT = 1.0 / RATE_HZ
LIMITS_V = np.append(np.full(8, CABLE_V), STROKE_V)
LIMITS_A = np.append(np.full(8, CABLE_A), STROKE_A)
SIM_PARAMS = ['-p', f'cable_speed_limit_mps:={CABLE_V}',
              '-p', f'cable_accel_limit_mps2:={CABLE_A}',
              '-p', f'stroke_speed_limit_mps:={STROKE_V}',
              '-p', f'stroke_accel_limit_mps2:={STROKE_A}', '-p', f'rate_hz:={RATE_HZ}']
# Domains of their own in 101..200, apart from test_nodes_live's (+0, +50) and
# test_node_runner's (+37).
DOMAIN_ID = domain(7)
SLACK_DOMAIN_ID = domain(8)
CHAIN_DOMAIN_ID = domain(9)
# A move from the centre pose (5, 5, 4.5, 0, 0, 0, 3): cables change by up to ~0.45 m, the
# stroke by 0.3 m, so several actuators reach their speed limit.
TARGET_POSE = np.array([5.6, 4.7, 4.3, 0.05, -0.03, 0.08, 3.3])


class SimProbe(ProbeNode):
    """The test's node: publishes approved_setpoints, records measured_joint_states."""

    def __init__(self, domain_id: int, name: str = 'sim_robot_probe'):
        from rclpy.parameter_client import AsyncParameterClient
        from rclpy.qos import (HistoryPolicy, QoSProfile, ReliabilityPolicy,
                               qos_profile_system_default)
        from sensor_msgs.msg import JointState

        from cdpm_twin.nodes.safety_monitor import STREAM_QOS

        super().__init__(f'{name}_{os.getpid()}', domain_id)
        self.measured = []                                  # (monotonic time, msg)
        self.setpoint_pub = self.node.create_publisher(JointState, 'approved_setpoints',
                                                       STREAM_QOS)
        # a deep reader queue: the test keeps every message it is given
        self.node.create_subscription(
            JointState, 'measured_joint_states', self._on_measured,
            QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10000,
                       reliability=ReliabilityPolicy.RELIABLE))
        # what a joint_state_broadcaster's publisher looks like on this RMW, for comparison
        self.reference_pub = self.node.create_publisher(JointState, 'sim_robot_qos_reference',
                                                        qos_profile_system_default)
        self.params = AsyncParameterClient(self.node, 'sim_robot')
        self.start_spinning()

    def _on_measured(self, msg):
        with self.lock:
            self.measured.append((time.monotonic(), msg))
            self.lock.notify_all()

    def wait_connected(self, timeout=NODE_START_TIMEOUT_S):
        wait_until(lambda: (self.setpoint_pub.get_subscription_count() >= 1
                            and self.node.count_publishers('measured_joint_states') >= 1
                            and self.latest() is not None),
                   timeout, what='sim_robot to subscribe and publish')

    def latest(self):
        with self.lock:
            return self.measured[-1][1] if self.measured else None

    def since(self, t0):
        with self.lock:
            return [m for t, m in self.measured if t >= t0]

    def wait_positions(self, predicate, timeout, what):
        """The first new message (from now) whose positions satisfy predicate."""
        with self.lock:
            seen = len(self.measured)

        def done():
            nonlocal seen
            with self.lock:
                fresh, seen = self.measured[seen:], len(self.measured)
            return next((m for _, m in fresh if predicate(np.array(m.position))), None)
        return wait_until(done, timeout, period=0.02, what=what)

    def send(self, positions, stamp=(1, 0), rates=None):
        from builtin_interfaces.msg import Time
        self.setpoint_pub.publish(setpoint_message(Time(sec=stamp[0], nanosec=stamp[1]),
                                                   'world', positions, rates))

    def set_parameters(self, **values):
        from rclpy.parameter import Parameter
        future = self.params.set_parameters([Parameter(k, value=v) for k, v in values.items()])
        wait_until(future.done, 10.0, what='set_parameters reply')
        return future.result().results


def spawn_sim_robot(folder, name, extra=(), domain_id=DOMAIN_ID):
    return spawn_node('sim_robot', params_path('sim_robot.yaml'),
                      os.path.join(str(folder), f'{name}.log'), domain_id,
                      extra_args=SIM_PARAMS + list(extra))


@pytest.fixture(scope='module')
def sim(tmp_path_factory):
    folder = tmp_path_factory.mktemp('sim_robot')
    proc = spawn_sim_robot(folder, 'sim_robot')
    probe = SimProbe(DOMAIN_ID)
    try:
        probe.wait_connected()
        yield proc, probe
    finally:
        probe.close()
        code = stop_process(proc)
        assert code == 0, read_log(proc)


def check_limits(messages):
    """Speed limits in every message, acceleration limits between consecutive ticks; the
    number of consecutive pairs found (so that a test with none can fail)."""
    q = np.array([m.position for m in messages])
    v = np.array([m.velocity for m in messages])
    assert np.all(np.abs(v) <= LIMITS_V), np.abs(v).max(axis=0)
    consecutive = 0
    for k in range(1, len(messages)):
        # one tick apart iff the positions moved by exactly this tick's v dt (q' = q + v' dt)
        if np.all(np.abs(q[k] - q[k - 1] - v[k] * DT) <= 1e-9) and np.any(v[k] != 0):
            consecutive += 1
            dv = np.abs(v[k] - v[k - 1])
            assert np.all(dv <= LIMITS_A * DT * (1 + 1e-9)), (k, dv / (LIMITS_A * DT))
    return consecutive


def test_measured_state_at_start_is_the_centre_pose_at_rest(sim):
    _, probe = sim
    msg = probe.latest()
    assert list(msg.name) == NAMES and msg.header.frame_id == ''
    assert len(msg.effort) == 0
    start = inverse_kinematics(MANIP, centre_pose(MANIP)).actuator_positions
    np.testing.assert_allclose(msg.position, start, rtol=0, atol=1e-12)
    assert list(msg.velocity) == [0.0] * 9
    # stamped now (the node's clock is the system clock)
    assert abs(msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9 - time.time()) < 5.0


def test_publisher_qos_is_the_joint_state_broadcasters(sim):
    _, probe = sim
    wait_until(lambda: probe.node.get_publishers_info_by_topic('sim_robot_qos_reference'),
               5.0, what='the reference publisher in the graph')
    reference = probe.node.get_publishers_info_by_topic('sim_robot_qos_reference')[0].qos_profile
    infos = probe.node.get_publishers_info_by_topic('measured_joint_states')
    assert len(infos) == 1
    qos = infos[0].qos_profile
    from rclpy.qos import ReliabilityPolicy
    assert qos.reliability == ReliabilityPolicy.RELIABLE
    assert (qos.reliability, qos.durability) == (reference.reliability, reference.durability)


def test_follows_a_setpoint_within_its_limits_and_holds_there(sim):
    _, probe = sim
    target = inverse_kinematics(MANIP, TARGET_POSE).actuator_positions
    start = np.array(probe.latest().position)
    assert np.abs(target - start).max() > 0.3          # a move long enough to cruise
    t0 = time.monotonic()
    # with a velocity (the monitor's q dot): the sim robot does not feed it forward
    probe.send(target, stamp=(10, 0), rates=np.full(9, 5.0))
    probe.wait_positions(lambda q: np.array_equal(q, target), 30.0,
                         'measured positions to reach the setpoint')
    time.sleep(0.3)                                     # holding there
    messages = probe.since(t0)
    consecutive = check_limits(messages)
    moving = sum(1 for m in messages if any(m.velocity))
    print(f'{len(messages)} messages, {moving} moving, {consecutive} consecutive pairs checked')
    assert consecutive >= 0.5 * moving > 20, (consecutive, moving)
    v = np.array([m.velocity for m in messages])
    # the longest cable moves cruise at the speed limit: the move really was rate limited
    assert np.abs(v[:, :8]).max() == CABLE_V
    q = np.array([m.position for m in messages])
    # no actuator ever passed the setpoint it moved toward from rest
    beyond = (q - target) * np.sign(target - start)
    assert beyond.max() <= 0.0
    held = [m for m in messages if np.array_equal(m.position, target)]
    assert len(held) > 10 and all(not any(m.velocity) for m in held[1:])


def test_unreadable_setpoints_are_ignored(sim):
    proc, probe = sim
    here = np.array(probe.latest().position)
    from sensor_msgs.msg import JointState
    bad = JointState(name=NAMES[:8], position=[1.0] * 8)        # the prismatic is missing
    probe.setpoint_pub.publish(bad)
    nan = setpoint_message(probe.latest().header.stamp, 'world', np.append(here[:8], np.nan))
    probe.setpoint_pub.publish(nan)
    wait_until(lambda: 'ignored unreadable approved_setpoints' in read_log(proc), 5.0,
               what='the warning')
    time.sleep(0.3)
    assert np.array_equal(probe.latest().position, here)


def test_slack_and_noise_set_at_run_time_change_the_measurement_only(sim):
    _, probe = sim
    here = np.array(probe.wait_positions(lambda q: True, 1.0, 'a message').position)
    assert not any(probe.latest().velocity)
    [result] = probe.set_parameters(slack_cable=2, slack_offset_m=0.1)[:1]
    assert result.successful, result.reason
    expected = here.copy()
    expected[1] += 0.1
    probe.wait_positions(lambda q: np.array_equal(q, expected), 5.0, 'cable 2 to read slack')
    # a cable this manipulator does not have is refused, naming the key
    [refused] = probe.set_parameters(slack_cable=9)
    assert not refused.successful and "'slack_cable'" in refused.reason
    # read-only parameters stay as they are
    [refused] = probe.set_parameters(cable_speed_limit_mps=3.0)
    assert not refused.successful
    probe.set_parameters(slack_cable=0, length_noise_m=0.01)
    time.sleep(0.3)
    t0 = time.monotonic()
    time.sleep(0.8)
    noisy = np.array([m.position for m in probe.since(t0)])
    assert len(noisy) > 30
    spread = (noisy - here).std(axis=0)
    assert np.all((spread > 0.005) & (spread < 0.02)), spread
    assert np.abs((noisy - here).mean(axis=0)).max() < 0.01
    # the state itself never moved: without noise it reads exactly where it was
    probe.set_parameters(length_noise_m=0.0)
    probe.wait_positions(lambda q: np.array_equal(q, here), 5.0, 'the noise to stop')
    assert not any(probe.latest().velocity)


def test_slack_cable_from_start_up_reads_the_offset(tmp_path):
    proc = spawn_sim_robot(tmp_path, 'slack', ['-p', 'slack_cable:=5', '-p',
                                               'slack_offset_m:=0.2', '-p',
                                               'initial_pose:=[5.2,5.1,4.4,0.0,0.0,0.1,2.8]'],
                           domain_id=SLACK_DOMAIN_ID)
    probe = SimProbe(SLACK_DOMAIN_ID, 'slack_probe')
    try:
        probe.wait_connected()
        start = inverse_kinematics(MANIP, [5.2, 5.1, 4.4, 0.0, 0.0, 0.1, 2.8]).actuator_positions
        expected = start.copy()
        expected[4] += 0.2
        msg = probe.latest()
        np.testing.assert_allclose(msg.position, expected, rtol=0, atol=1e-12)
        assert msg.position[4] - start[4] == pytest.approx(0.2, abs=1e-12)
        assert list(msg.velocity) == [0.0] * 9
    finally:
        probe.close()
        assert stop_process(proc) == 0, read_log(proc)


@pytest.mark.parametrize('override,key', [
    ('cable_speed_limit_mps:=-0.5', 'cable_speed_limit_mps'),
    ('stroke_accel_limit_mps2:=0.0', 'stroke_accel_limit_mps2'),
    ('rate_hz:=100', 'rate_hz'),                          # an integer for a double
    ('slack_cable:=9', 'slack_cable'),
    ('initial_pose:=[5.0,5.0,4.5,0.0,0.0,0.0]', 'initial_pose'),
    ('cable_speed_limt_mps:=0.5', 'cable_speed_limt_mps'),   # a typo
])
def test_bad_parameter_stops_start_up_naming_the_key(override, key):
    command = node_command('sim_robot', params_path('sim_robot.yaml')) + ['-p', override]
    done = subprocess.run(command, cwd=REPO_ROOT, env=node_env(DOMAIN_ID), capture_output=True,
                          text=True, timeout=60)
    assert done.returncode == 2, done.stderr
    assert f"[sim_robot] start-up failed: parameter '{key}'" in done.stderr
    assert 'Traceback' not in done.stderr


def test_chain_pose_command_gate_sim_robot(tmp_path):
    """kinematics_node -> safety_monitor -> sim_robot, three processes: one pose command and
    the measured cable lengths converge to its inverse kinematics."""
    from cdpm_twin.nodes.messages import stamp_text
    pose = np.array([5.3, 4.8, 4.3, 0.04, 0.0, -0.05, 3.1])
    stamp = (7, 123)
    twin = Twin(tmp_path, {stamp_text(stamp): {'pose': pose.tolist(), 'rate': None}},
                CHAIN_DOMAIN_ID)
    sim_proc = spawn_node('sim_robot', params_path('sim_robot.yaml'),
                          os.path.join(str(tmp_path), 'sim_robot.log'), CHAIN_DOMAIN_ID,
                          extra_args=SIM_PARAMS)
    probe = None
    try:
        twin.start()                     # the warm-up command goes through the gate too
        probe = SimProbe(CHAIN_DOMAIN_ID, 'chain_probe')
        probe.wait_connected()
        # the monitor's approved_setpoints publisher matched by sim_robot (and every other
        # subscriber): an approval published before that is lost for it (volatile), as for
        # an actuator still connecting
        twin.probe.wait_status('/safety_monitor: outputs',
                               lambda st: outputs_matched(twin.probe.node, st,
                                                          subscriber='sim_robot'),
                               timeout=NODE_START_TIMEOUT_S, since=time.monotonic())
        twin.probe.pose_pub.publish(pose_joint_state(pose, stamp))
        verdict = twin.probe.wait_verdict(stamp_text(stamp), 10.0)
        assert verdict.message == 'approved', verdict.message
        target = inverse_kinematics(MANIP, pose).actuator_positions
        msg = probe.wait_positions(lambda q: np.allclose(q, target, rtol=0, atol=1e-12), 30.0,
                                   'measured cable lengths to reach the IK of the pose')
        np.testing.assert_allclose(msg.position, target, rtol=0, atol=1e-12)
        assert sim_proc.poll() is None, read_log(sim_proc)
    finally:
        if probe is not None:
            probe.close()
        twin.close()
        assert stop_process(sim_proc) == 0, read_log(sim_proc)


def test_setpoint_subscription_has_the_monitors_publisher_qos():
    """sim_robot keeps its own copy (importing the monitor would load the compiled checks)."""
    from cdpm_twin.nodes import safety_monitor, sim_robot
    assert sim_robot.SETPOINT_QOS == safety_monitor.STREAM_QOS
    assert sim_robot.APPROVED_TOPIC == safety_monitor.APPROVED_TOPIC
    from rclpy.qos import QoSProfile
    assert sim_robot.SETPOINT_QOS != QoSProfile(depth=10)          # the comparison is real
