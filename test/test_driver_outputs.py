"""The driver-facing outputs of the safety monitor, with real processes: a subscriber of
trajectory_msgs/JointTrajectory on `approved_trajectory` (as a joint_trajectory_controller
takes it) and of std_msgs/Float64MultiArray on `approved_positions` (as a
forward_command_controller takes it) receives exactly the approved setpoints and the hold,
in the order and with the values of `approved_setpoints`."""
import time

import numpy as np
import pytest

from live_helpers import Probe
from test_fail_safe_gate import COMMISSION, STEP_95, Monitor, send, wait_monitor
from domains import per_test_domain

# starts nodes, but nothing here depends on CPU headroom: runs in the parallel phase
# (.ci/test.sh)
pytestmark = [pytest.mark.ros, pytest.mark.timing_free]


@pytest.fixture
def probe(request):
    domain = per_test_domain(request.node.name)
    p = Probe('driver_output_probe', domain_id=domain)
    p.domain = domain
    from std_msgs.msg import Float64MultiArray
    from trajectory_msgs.msg import JointTrajectory

    from cdpm_twin.nodes.safety_monitor import STREAM_QOS
    p.trajectories, p.positions = [], []
    p.node.create_subscription(JointTrajectory, 'approved_trajectory',
                               p._store(p.trajectories), STREAM_QOS)
    p.node.create_subscription(Float64MultiArray, 'approved_positions',
                               p._store(p.positions), STREAM_QOS)
    yield p
    p.close()


def test_trajectory_and_position_outputs_carry_the_approvals_and_the_hold(probe, tmp_path):
    monitor = Monitor(tmp_path, tmp_path / 'state', probe.domain,
                      ['-p', 'initial_pose:=[5.0, 5.0, 5.0, 0.0, 0.0, 0.0, 4.0]'])
    try:
        wait_monitor(probe)
        probe.wait_for(lambda: probe.node.count_publishers('approved_trajectory') >= 1
                       and probe.node.count_publishers('approved_positions') >= 1, 10.0,
                       'the driver-facing publishers')
        time.sleep(0.5)      # matched both ways before the first approval
        rate = np.array([0.02, 0.0, 0.0, 0.01, 0.0, 0.0, 0.0])
        for k in range(5):
            pose = COMMISSION + [0.001 * k, 0, 0, 0.0005 * k, 0, 0, 0]
            assert send(probe, pose, (90, k * 10_000_000), rate=rate).message == 'approved'
        assert send(probe, STEP_95, (90, 60_000_000)).message.startswith('veto')
        probe.wait_for(lambda: len(probe.approved) >= 6 and len(probe.trajectories) >= 6
                       and len(probe.positions) >= 6, 5.0, 'five approvals and the hold')
        time.sleep(0.3)
        approved = [m for _t, m in probe.approved]
        assert len(approved) == len(probe.trajectories) == len(probe.positions) == 6
        assert list(approved[-1].velocity) == [0.0] * 9       # the hold
        for setpoint, (_t, trajectory), (_u, positions) in zip(approved, probe.trajectories,
                                                               probe.positions):
            assert list(trajectory.joint_names) == list(setpoint.name)
            assert len(trajectory.points) == 1
            point = trajectory.points[0]
            assert list(point.positions) == list(setpoint.position)
            assert list(point.velocities) == list(setpoint.velocity)
            assert point.time_from_start.sec == 0 and point.time_from_start.nanosec == 10_000_000
            assert list(positions.data) == list(setpoint.position)
    finally:
        monitor.stop()
