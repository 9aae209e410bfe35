"""The numba fast path (cdpm_twin.kernels.fast_check) against the numpy reference check_poses:
every figure to 1e-12, identical verdict bits."""
import copy

import numpy as np
import pytest
import yaml

from cdpm_twin.analyses.trajectory import thesis_trajectory
from cdpm_twin.kernels import body_pose, check_layout, fast_check, small_linalg
from cdpm_twin.kernels.fast_checker import FastChecker
from cdpm_twin.model import statics
from cdpm_twin.model.kinematics import inverse_kinematics
from cdpm_twin.model.manipulator import (load_manipulator, manipulator_from_dict,
                                         package_share_path, ros_parameters,
                                         thesis_manipulator)
from cdpm_twin.model.safety import CRITERIA, SafetyThresholds, check_poses

TOL = 1e-12


def random_poses(count, seed):
    """Positions in [3, 7]^2 x [1, 6] m, angles +-0.6 rad, s23 in [2, 4] m."""
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.uniform(3, 7, (count, 2)), rng.uniform(1, 6, count),
                            rng.uniform(-0.6, 0.6, (count, 3)), rng.uniform(2, 4, count)])


def thesis_poses():
    return np.concatenate([thesis_trajectory(name).poses() for name in 'abcd'])


@pytest.fixture(scope='module')
def manipulator():
    return thesis_manipulator()


@pytest.fixture(scope='module')
def poses():
    return np.concatenate([random_poses(2000, 20260509), thesis_poses()])


def close(actual, expected, tol=TOL, relative=False):
    """|a - b| <= tol (or tol * max(1, |b|)), NaN only where the other is NaN."""
    actual, expected = np.asarray(actual, float), np.asarray(expected, float)
    assert actual.shape == expected.shape
    nan_a, nan_e = np.isnan(actual), np.isnan(expected)
    assert np.array_equal(nan_a, nan_e), 'NaN pattern differs'
    scale = np.maximum(1.0, np.abs(expected)) if relative else 1.0
    err = np.where(nan_e, 0.0, np.abs(actual - expected) / scale)
    both_inf = np.isinf(actual) & np.isinf(expected) & (np.sign(actual) == np.sign(expected))
    err = np.where(both_inf, 0.0, err)
    worst = np.unravel_index(np.argmax(err), err.shape) if err.size else ()
    assert np.all(err <= tol), f'max error {np.max(err):.3g} at {worst}'


def assert_agrees(manip, thr, poses, figures, external_wrench=None):
    ref = check_poses(manip, poses, thr, external_wrench=external_wrench)
    close(figures['q'], ref.actuator_positions)
    close(figures['clearance_m'], ref.clearances.clearance_m)
    close(figures['min_clearance_m'], ref.min_clearance_m)
    close(figures['sigma_min'], ref.sigma_min)
    # cond(J) relative; at an exact singularity (sigma_min ~ 1e-16 sigma_max, rounding noise
    # in both) only "numerically singular" is comparable
    cond, ref_cond = figures['condition_number'], ref.condition_number
    regular = ref_cond < 1e12
    close(cond[regular] / ref_cond[regular], np.ones(np.count_nonzero(regular)))
    assert np.all(cond[~regular] > 1e12)
    close(figures['force_closure_margin'], ref.force_closure_margin)
    close(figures['tensions_n'], ref.tensions_n, relative=True)
    close(figures['prismatic_force_n'], ref.prismatic_force_n, relative=True)
    assert np.array_equal(figures['wrench_feasible'], ref.wrench_feasible)
    assert np.array_equal(figures['stroke_within'], ref.stroke_within)
    assert np.array_equal(figures['cable_length_within'], ref.cable_length_within)
    for criterion in CRITERIA:
        assert np.array_equal(figures[criterion], ref.failed(criterion)), criterion
    assert np.array_equal(figures['safe'], ref.safe)
    bits = sum(ref.failed(c).astype(int) << k for k, c in enumerate(CRITERIA))
    assert np.array_equal(figures['verdict_bits'], bits)
    return ref


def test_pair_tables_mirror_statics():
    """The kernels' tension-polygon pairs are statics' (their tolerances: test_tolerances.py,
    which checks that fast_check's and statics' are both tolerances.py's own objects)."""
    a, b, upper_a, upper_b = statics._slab_pairs(8)
    assert np.array_equal(np.repeat(check_layout.PAIR_A, 4), a)
    assert np.array_equal(np.repeat(check_layout.PAIR_B, 4), b)
    assert np.array_equal(np.tile([False, False, True, True], 28), upper_a)
    assert np.array_equal(np.tile([False, True, False, True], 28), upper_b)


@pytest.mark.parametrize('thresholds', [
    SafetyThresholds(),
    SafetyThresholds(clearance_min_m=0.05, sigma_min_threshold=0.7,
                     force_closure_margin_min=0.2)], ids=['default', 'strict'])
def test_batch_agrees_with_check_poses(manipulator, poses, thresholds):
    checker = FastChecker(manipulator, thresholds)
    figures = checker.check_batch(poses)
    ref = assert_agrees(manipulator, thresholds, poses, figures)
    # the sample exercises the criteria both ways (sigma_min(J) is in [0.42, 1.02] here: the
    # default threshold 1e-3 is never reached, the strict one splits the sample)
    for criterion in CRITERIA[1:]:
        if criterion == 'jacobian_singular' and thresholds.sigma_min_threshold < 0.1:
            continue
        flags = ref.failed(criterion)
        assert flags.any() and not flags.all(), criterion
    assert ref.safe.any() and not ref.safe.all()
    assert np.array_equal(checker.safe_batch(poses), ref.safe)
    assert not figures['reference_fallback'].any()
    assert np.all(figures['force_closure_rank'] == 6)


def test_single_pose_equals_batch_row(manipulator, poses):
    checker = FastChecker(manipulator)
    # bit for bit with the per-pose loop (the SIMD kernel: test_batch_check.py)
    rows = checker.check_rows(poses[::50], kernel='per_pose')
    for pose, row in zip(poses[::50], rows):
        result = checker.check(pose)
        assert np.array_equal(result.row, row, equal_nan=True)
        assert result.safe == (result.verdict_bits == 0) == checker.safe(pose)
        assert result.failed == tuple(c for c in CRITERIA if getattr(result, {
            'limit': 'limit_violation'}.get(c, c)))
    ref = check_poses(manipulator, poses[7])
    result = checker.check(poses[7])
    close(result.actuator_positions, ref.actuator_positions)
    close(result.clearance_m, ref.clearances.clearance_m)
    assert result.sigma_min == pytest.approx(float(ref.sigma_min), abs=TOL)


def test_batch_shapes_and_threads(manipulator, poses):
    checker = FastChecker(manipulator)
    sample = poses[:600].reshape(20, 30, 7)
    figures = checker.check_batch(sample)
    assert figures['q'].shape == (20, 30, 9)
    assert figures['clearance_m'].shape == (20, 30, 84)
    assert figures['sigma_min'].shape == (20, 30)
    assert checker.safe_batch(sample).shape == (20, 30)
    flat = checker.check_rows(poses[:600])
    assert np.array_equal(flat.reshape(20, 30, -1)[..., fast_check.O_SIGMA],
                          figures['sigma_min'])
    # the parallel kernels (batches above 512 poses, more than one numba thread) agree
    import numba
    threads = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        serial = checker.check_rows(poses)
        serial_safe = checker.safe_batch(poses)
        numba.set_num_threads(max(2, threads) if numba.config.NUMBA_NUM_THREADS > 1 else 1)
        parallel = checker.check_rows(poses)
        assert np.array_equal(serial, parallel, equal_nan=True)
        assert np.array_equal(serial_safe, checker.safe_batch(poses))
    finally:
        numba.set_num_threads(threads)


def test_external_wrench(manipulator, poses):
    wrench = np.array([30.0, -20.0, -150.0, 10.0, -5.0, 2.0])
    checker = FastChecker(manipulator, external_wrench=wrench)
    sample = poses[::4]
    figures = checker.check_batch(sample)
    assert_agrees(manipulator, SafetyThresholds(), sample, figures,
                  external_wrench=np.broadcast_to(wrench, (len(sample), 6)))


def rigid_robot_poses(count, seed=7):
    """The rigid 8-cable robot (params/rigid_8cable_robot.yaml) and poses (count, 7) in its
    frame: x in [1.5, 4.5], y in [1, 3], z in [0.5, 2.5] m, angles +-0.4 rad, s23 = 0.3 m."""
    manip = load_manipulator(package_share_path('params', 'rigid_8cable_robot.yaml'))
    rng = np.random.default_rng(seed)
    poses = np.column_stack([rng.uniform(1.5, 4.5, count), rng.uniform(1, 3, count),
                             rng.uniform(0.5, 2.5, count), rng.uniform(-0.4, 0.4, (count, 3)),
                             np.full(count, 0.3)])
    return manip, poses


def test_rigid_robot():
    manip, poses = rigid_robot_poses(500)
    checker = FastChecker(manip)
    ref = assert_agrees(manip, SafetyThresholds(), poses, checker.check_batch(poses))
    assert ref.safe.any()
    assert np.array_equal(checker.safe_batch(poses), ref.safe)


def test_actuator_rates_agree_with_numpy(manipulator, poses):
    """Compiled q dot against kinematics.actuator_rates (dq/dX @ X dot, numpy) and against
    central differences of the cable lengths, on random poses and rates."""
    from cdpm_twin.model.kinematics import actuator_rates, inverse_kinematics
    checker = FastChecker(manipulator)
    rng = np.random.default_rng(11)
    rates = rng.normal(0.0, 0.5, poses.shape)
    fast = np.array([checker.actuator_rates(p, r) for p, r in zip(poses, rates)])
    close(fast, actuator_rates(manipulator, poses, rates))
    h = 1e-6
    sample, sample_rates = poses[::50], rates[::50]
    plus = inverse_kinematics(manipulator, sample + h * sample_rates).actuator_positions
    minus = inverse_kinematics(manipulator, sample - h * sample_rates).actuator_positions
    assert np.max(np.abs(fast[::50] - (plus - minus) / (2 * h))) <= 1e-6
    with pytest.raises(ValueError):
        checker.actuator_rates(poses[0], rates[0][:6])


def test_rank_deficient_structure_matrix_uses_reference():
    """All cables vertical: rank(A) = 3 < 6, the numpy NNLS path gives the tensions."""
    with open(package_share_path('params', 'thesis_manipulator.yaml'), encoding='utf-8') as f:
        params = copy.deepcopy(ros_parameters(yaml.safe_load(f))['manipulator'])
    stroke = 3.0
    for i in range(1, 9):
        anchor = np.array(params['platform_anchors'][f'cable_{i}'], dtype=float)
        if params['anchor_body'][i - 1] == 3:
            anchor = anchor + stroke * np.array(params['prismatic']['axis'])
        params['frame_points'][f'cable_{i}'] = (anchor + [0.0, 0.0, 6.0]).tolist()
    manip = manipulator_from_dict(params)
    poses = np.array([[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, stroke],
                      [0.1, 0.0, 0.2, 0.0, 0.0, 0.0, stroke]])
    checker = FastChecker(manip)
    figures = checker.check_batch(poses)
    assert figures['reference_fallback'][0] and figures['force_closure_rank'][0] == 3
    assert_agrees(manip, SafetyThresholds(), poses, figures)
    assert np.array_equal(checker.safe_batch(poses), check_poses(manip, poses).safe)
    single = checker.check(poses[0])
    assert single.reference_fallback and single.force_closure_singular


def test_jacobi_singular_values_near_singularity():
    """sigma_min keeps an absolute error of a few 1e-16 sigma_max up to cond 1e13 (relative
    error ~1e-16 cond), like LAPACK; eig(J^T J) would lose it at cond ~1e8."""
    rng = np.random.default_rng(3)
    C = np.zeros((8, 8))
    d = np.empty(8)
    sv = np.empty(8)
    for cond in (1e2, 1e6, 1e10, 1e13):
        for _ in range(20):
            u, _r = np.linalg.qr(rng.normal(size=(7, 7)))
            v, _r = np.linalg.qr(rng.normal(size=(7, 7)))
            sigma = np.geomspace(3.0, 3.0 / cond, 7)
            t = np.linalg.qr(u @ np.diag(sigma) @ v.T)[1]     # upper triangular, like T
            small_linalg.load_columns(t, 7, C)
            small_linalg.jacobi_singular_values(C, 7, check_layout.ORDER_7, d, sv)
            exact = np.linalg.svd(t, compute_uv=False)
            assert np.max(np.abs(sv[:7] - exact)) <= 2e-15 * exact[0]
            assert abs(sv[6] - sigma[-1]) <= 4e-15 * sigma[0]


def test_body_pose_equals_the_reference_kinematics(manipulator):
    """body_pose (the rotation and anchor offsets every per-pose kernel builds its capsules
    and matrices from) against kinematics.inverse_kinematics, at random poses."""
    rng = np.random.default_rng(5)
    poses = np.column_stack([rng.uniform(2, 8, (50, 3)), rng.uniform(-0.6, 0.6, (50, 3)),
                             rng.uniform(1.5, 2.5, 50)])
    kin = inverse_kinematics(manipulator, poses)
    axis = manipulator.prismatic_axis
    for pose, offsets, rot in zip(poses, kin.anchor_offsets_m, kin.rotation):
        r = body_pose.body_rotation(pose, *axis)
        assert np.allclose(np.reshape(r[:9], (3, 3)), rot, rtol=0, atol=1e-15)
        assert np.allclose(r[9:], rot @ axis, rtol=0, atol=1e-15)
        for k in range(manipulator.cable_count):
            b = body_pose.anchor_offset(
                *manipulator.anchors_local_m[k], float(manipulator.upper_mask[k]), pose[6],
                *axis, r)
            assert np.allclose(b, offsets[k], rtol=0, atol=1e-14)


def test_bad_input(manipulator):
    checker = FastChecker(manipulator)
    with pytest.raises(ValueError):
        checker.check([5, 5, 4, 0, 0, np.nan, 3])
    with pytest.raises(ValueError):
        checker.check([5, 5, 4, 0, 0, 3])
    with pytest.raises(ValueError):
        checker.check_batch(np.array([[5, 5, 4, 0, 0, 0, 3], [5, 5, np.inf, 0, 0, 0, 3]]))
    with pytest.raises(ValueError):
        checker.safe_batch(np.array([[5, 5, 4, 0, 0, 0, np.nan]]))
    with pytest.raises(ValueError):
        FastChecker(manipulator, external_wrench=[1.0, 2.0])


def test_needs_eight_cables():
    with open(package_share_path('params', 'thesis_manipulator.yaml'), encoding='utf-8') as f:
        params = copy.deepcopy(ros_parameters(yaml.safe_load(f))['manipulator'])
    del params['frame_points']['cable_8']
    del params['platform_anchors']['cable_8']
    params['anchor_body'] = params['anchor_body'][:7]
    with pytest.raises(ValueError, match='m = 8'):
        FastChecker(manipulator_from_dict(params))
