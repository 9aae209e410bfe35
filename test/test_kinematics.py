"""Inverse kinematics and both Jacobians against finite differences and the thesis's setup."""
import numpy as np
import pytest

from cdpm_twin.model.kinematics import (actuator_rates, inverse_kinematics, jacobian_pose,
                                        jacobian_twist, structure_matrix)
from cdpm_twin.model.manipulator import thesis_manipulator
from cdpm_twin.model.pose import euler_rate_matrix, quaternion_to_euler_xyz, rotation_matrix

MANIP = thesis_manipulator()


def random_poses(rng, count):
    return np.column_stack([
        rng.uniform(3, 7, count), rng.uniform(3, 7, count), rng.uniform(1, 6, count),
        rng.uniform(-0.6, 0.6, (count, 3)), rng.uniform(2, 4, count)])


def test_thesis_start_pose_lengths_by_hand():
    # X_1 of simulations a/b: platform at (5, 5, 4.5), s23 = 2; cable 1 from (10, 0, 8) to
    # (5.75, 3.75, 4.5), cable 5 from (10, 0, 4) to (6.25, 4.25, 6.5)
    kin = inverse_kinematics(MANIP, [5, 5, 4.5, 0, 0, 0, 2])
    assert kin.cable_lengths_m[0] == pytest.approx(np.sqrt(4.25**2 + 3.75**2 + 3.5**2), abs=1e-12)
    assert kin.cable_lengths_m[4] == pytest.approx(np.sqrt(3.75**2 + 4.25**2 + 2.5**2), abs=1e-12)
    assert kin.actuator_positions[8] == 2.0


def test_rotation_is_rx_ry_rz():
    def rx(a): return np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    def ry(a): return np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    def rz(a): return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    phi = np.array([0.3, -0.7, 1.1])
    assert np.allclose(rotation_matrix(phi), rx(0.3) @ ry(-0.7) @ rz(1.1), atol=1e-15)


def test_pose_jacobian_matches_finite_differences():
    rng = np.random.default_rng(1)
    poses = random_poses(rng, 200)
    jac = jacobian_pose(MANIP, poses)
    h = 1e-6
    worst = 0.0
    for k in range(7):
        step = np.zeros(7)
        step[k] = h
        qp = inverse_kinematics(MANIP, poses + step).actuator_positions
        qm = inverse_kinematics(MANIP, poses - step).actuator_positions
        worst = max(worst, np.max(np.abs((qp - qm) / (2 * h) - jac[..., k])))
    print(f'dq/dX vs central differences: largest error {worst:.2e}')
    assert worst <= 1e-6


def test_twist_jacobian_matches_finite_differences_of_a_rotation():
    # move along a twist [v, omega, sdot]: R(t) = expm(t [omega]x) R0, O2(t) = O2 + t v
    rng = np.random.default_rng(2)
    poses = random_poses(rng, 100)
    twists = rng.normal(size=(100, 7))
    jac = jacobian_twist(MANIP, poses)
    predicted = np.einsum('nij,nj->ni', jac, twists)
    h = 1e-6
    from scipy.spatial.transform import Rotation

    def moved(t):
        out = poses.copy()
        out[:, 0:3] += t * twists[:, 0:3]
        rot = Rotation.from_rotvec(t * twists[:, 3:6]).as_matrix() @ rotation_matrix(poses[:, 3:6])
        # back to Rx Ry Rz angles (scipy's intrinsic 'XYZ' is Rx Ry Rz)
        out[:, 3:6] = Rotation.from_matrix(rot).as_euler('XYZ')
        out[:, 6] += t * twists[:, 6]
        return inverse_kinematics(MANIP, out).actuator_positions

    numeric = (moved(h) - moved(-h)) / (2 * h)
    worst = np.max(np.abs(numeric - predicted))
    print(f'J (twist) vs central differences along a twist: largest error {worst:.2e}')
    assert worst <= 1e-6


def test_jacobians_differ_by_the_euler_rate_matrix():
    pose = np.array([5, 5, 5, 0.3, 0.4, 0.2, 3.0])
    expected = jacobian_twist(MANIP, pose).copy()
    expected[:, 3:6] = expected[:, 3:6] @ euler_rate_matrix(pose[3:6])
    assert np.allclose(jacobian_pose(MANIP, pose), expected, atol=1e-15)
    assert not np.allclose(jacobian_pose(MANIP, pose), jacobian_twist(MANIP, pose))
    level = np.array([5, 5, 5, 0.0, 0.0, 0.7, 3.0])   # E = I when phi_x = phi_y = 0
    assert np.allclose(jacobian_pose(MANIP, level), jacobian_twist(MANIP, level), atol=1e-15)


def test_actuator_rates_single_and_batch():
    rng = np.random.default_rng(3)
    poses = random_poses(rng, 5)
    rates = rng.normal(size=(5, 7))
    batch = actuator_rates(MANIP, poses, rates)
    for k in range(5):
        assert np.allclose(actuator_rates(MANIP, poses[k], rates[k]), batch[k], atol=1e-14)


def test_structure_matrix_is_thesis_sign_and_rows_1_8_of_j_are_its_transpose():
    rng = np.random.default_rng(4)
    poses = random_poses(rng, 10)
    a = structure_matrix(MANIP, poses)
    j = jacobian_twist(MANIP, poses)
    # J rows 1..8 [-u, -(b x u)] equal A^T (the kinetostatic duality), columns v and omega
    assert np.allclose(np.swapaxes(a, -1, -2), j[:, :8, :6], atol=1e-15)


def test_quaternion_round_trip():
    rng = np.random.default_rng(5)
    from scipy.spatial.transform import Rotation
    phi = rng.uniform(-1.2, 1.2, (50, 3))
    quat = Rotation.from_matrix(rotation_matrix(phi)).as_quat()   # x, y, z, w
    assert np.allclose(quaternion_to_euler_xyz(quat), phi, atol=1e-12)


@pytest.mark.parametrize('bad', [
    [5, 5, 5, 0, 0, 0],
    [5, 5, np.nan, 0, 0, 0, 2],
    [5, 5, np.inf, 0, 0, 0, 2],
    'not a pose',
    np.zeros((3, 8)),
])
def test_bad_poses_raise_value_error(bad):
    with pytest.raises(ValueError, match='poses'):
        inverse_kinematics(MANIP, bad)
