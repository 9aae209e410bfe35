"""The kinematics node resolves the stroke of 6-DOF commands (geometry_msgs/PoseStamped):
the 6-DOF part of thesis trajectory a (the descent from z = 4.5 to 0.5 at (5, 5), no s23)
goes through the live suite and every command is approved, with a continuous stroke."""
import os

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from cdpm_twin.analyses.redundancy import resolve_stroke
from cdpm_twin.analyses.trajectory import load_trajectory
from cdpm_twin.model.manipulator import package_share_path, thesis_manipulator
from cdpm_twin.model.safety import check_poses, load_thresholds
from cdpm_twin.nodes.messages import stamp_text

from live_helpers import WARMUP_POSE, Twin
from domains import domain

# starts nodes, but nothing here depends on CPU headroom: runs in the parallel phase
# (.ci/test.sh)
pytestmark = [pytest.mark.ros, pytest.mark.timing_free]

DOMAIN_ID = domain(1)
MAX_STEP_M = 0.05          # params/kinematics_node.yaml
HERE = os.path.dirname(os.path.abspath(__file__))


def descent():
    poses = load_trajectory(os.path.join(HERE, 'data', 'thesis_a_6dof.yaml')).poses()
    assert np.isnan(poses[:, 6]).all() and len(poses) == 201
    return poses[:, :6]


def expected_strokes(poses6):
    """What the online resolver picks, command after command, from the warm-up's s23."""
    manip = thesis_manipulator()
    thresholds = load_thresholds(package_share_path('params', 'safety_monitor.yaml'))
    previous, strokes = WARMUP_POSE[6], []
    for pose in poses6:
        previous = resolve_stroke(manip, pose, thresholds, previous_stroke=previous,
                                  max_stroke_step_m=MAX_STEP_M).stroke
        strokes.append(previous)
    return np.array(strokes)


def stamp(k):
    """Commands 1 s apart by their stamps: the automatic stroke may move 0.05 m per command,
    which the monitor's stroke rate limit (2.5 m/s) allows at up to 50 commands/s."""
    return (4000 + k, 1)


@pytest.fixture(scope='module')
def run(tmp_path_factory):
    poses6 = descent()
    strokes = expected_strokes(poses6)
    expected = {stamp_text(stamp(k)): {'pose': list(poses6[k]) + [float(strokes[k])],
                                       'rate': None} for k in range(len(poses6))}
    twin = Twin(tmp_path_factory.mktemp('auto_stroke'), expected, DOMAIN_ID)
    try:
        twin.start()
        from geometry_msgs.msg import PoseStamped
        verdicts = []
        for k, pose in enumerate(poses6):
            msg = PoseStamped()
            msg.header.frame_id = 'world'
            msg.header.stamp.sec, msg.header.stamp.nanosec = stamp(k)
            msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = map(float, pose[:3])
            q = Rotation.from_euler('XYZ', pose[3:6]).as_quat()   # R = Rx Ry Rz; x, y, z, w
            (msg.pose.orientation.x, msg.pose.orientation.y, msg.pose.orientation.z,
             msg.pose.orientation.w) = map(float, q)
            twin.probe.pose6_pub.publish(msg)
            verdicts.append(twin.probe.wait_verdict(stamp_text(stamp(k)), timeout=10.0))
        twin.assert_alive()
        import time
        time.sleep(0.5)
        yield poses6, strokes, verdicts, twin
    finally:
        twin.close()


def test_a_safe_stroke_exists_and_is_found_at_every_step(run):
    poses6, strokes, verdicts, twin = run
    assert [v.message for v in verdicts] == ['approved'] * 201
    sent = {stamp_text(stamp(k)) for k in range(201)}
    rows = {r['stamp']: r for r in twin.approved() if r['stamp'] in sent}
    assert len(rows) == 201 and all(r['ok'] for r in rows.values()), \
        [r['problems'] for r in rows.values() if not r['ok']][:3]
    live = np.array([rows[stamp_text(stamp(k))]['position'][8] for k in range(201)])
    assert np.allclose(live, strokes, atol=1e-9)
    # independent of the resolver: every chosen pose is safe by the check itself
    assert check_poses(thesis_manipulator(), np.column_stack([poses6, live])).safe.all()


def test_the_stroke_is_continuous_and_extends_below_the_lower_frame_plane(run):
    _poses6, strokes, _verdicts, _twin = run
    steps = np.abs(np.diff(np.concatenate([[WARMUP_POSE[6]], strokes])))
    assert steps.max() <= MAX_STEP_M + 1e-12
    # at z = 0.5 a fixed s23 = 2 is force-closure singular (thesis b); the resolver extends
    assert strokes[-1] > 3.5
