"""Forward kinematics against the inverse kinematics (round trip over both shipped
manipulators' workspaces) and against scipy.optimize.least_squares (an independent solver with
its own finite-difference Jacobian); failures must be reported, never guessed."""
import numpy as np
import pytest
from scipy.optimize import least_squares

from cdpm_twin.analyses.workspace import default_bounds
from cdpm_twin.model import forward_kinematics as fk
from cdpm_twin.model.kinematics import inverse_kinematics
from cdpm_twin.model.manipulator import load_manipulator, package_share_path

MANIPULATOR_FILES = ('thesis_manipulator.yaml', 'rigid_8cable_robot.yaml')
ROUND_TRIP_POSES = 10_000
ROUND_TRIP_TOLERANCE = 1e-9      # m and rad


@pytest.fixture(scope='module', params=MANIPULATOR_FILES)
def manip(request):
    return load_manipulator(package_share_path('params', request.param))


def workspace_poses(manip, rng, count):
    """Poses (count, 7): O2 inside the inner 80 % of the frame's box (workspace.default_bounds:
    footprint of the frame points, floor to the highest frame point), each angle within
    +-0.3 rad, the stroke within its range."""
    bounds = np.array(default_bounds(manip))
    low = bounds[:, 0] + 0.1 * (bounds[:, 1] - bounds[:, 0])
    high = bounds[:, 1] - 0.1 * (bounds[:, 1] - bounds[:, 0])
    return np.column_stack([
        rng.uniform(low, high, (count, 3)), rng.uniform(-0.3, 0.3, (count, 3)),
        rng.uniform(manip.stroke_min_m, manip.stroke_max_m, count)])


def perturbed(rng, poses):
    """Warm starts 1-5 cm off in each position coordinate and 0.02 rad off in each angle."""
    starts = poses.copy()
    signs = rng.choice([-1.0, 1.0], (len(poses), 6))
    starts[:, 0:3] += signs[:, :3] * rng.uniform(0.01, 0.05, (len(poses), 3))
    starts[:, 3:6] += signs[:, 3:] * 0.02
    return starts


def lengths_of(manip, poses):
    return inverse_kinematics(manip, poses).cable_lengths_m


def test_round_trip_over_the_workspace(manip):
    rng = np.random.default_rng(7)
    poses = workspace_poses(manip, rng, ROUND_TRIP_POSES)
    solve = fk.solve_batch(manip, lengths_of(manip, poses), poses[:, 6], perturbed(rng, poses))
    error = np.abs(solve.poses - poses)
    worst = int(np.argmax(error.max(axis=1)))
    print(f'{manip.name}: {ROUND_TRIP_POSES} poses, largest pose error {error.max():.2e} '
          f'(position {error[:, :3].max():.2e} m, angle {error[:, 3:6].max():.2e} rad), '
          f'largest residual {solve.residual_max_m.max():.2e} m, sigma_min >= '
          f'{solve.sigma_min.min():.3g}, iterations {np.bincount(solve.iterations).tolist()}')
    assert solve.converged.all()
    assert not solve.stagnated.any()
    assert error.max() <= ROUND_TRIP_TOLERANCE, (poses[worst], solve.poses[worst])
    assert solve.residual_max_m.max() <= ROUND_TRIP_TOLERANCE
    # the stroke is the measured one, untouched
    assert np.array_equal(solve.poses[:, 6], poses[:, 6])


def test_single_call_matches_the_pose_and_says_converged(manip):
    rng = np.random.default_rng(8)
    poses = workspace_poses(manip, rng, 50)
    starts = perturbed(rng, poses)
    lengths = lengths_of(manip, poses)
    for pose, start, length in zip(poses, starts, lengths):
        result = fk.forward_kinematics(manip, length, pose[6], start)
        assert result.status == fk.STATUS_CONVERGED and result.ok and result.converged
        assert result.reason.startswith('converged')
        assert result.starts_tried == 1
        assert np.max(np.abs(result.pose - pose)) <= ROUND_TRIP_TOLERANCE
        assert result.residual_max_m <= ROUND_TRIP_TOLERANCE
        assert result.residual_rms_m <= result.residual_max_m
        assert result.sigma_min > fk.SINGULAR_SIGMA_MIN
        assert 1 <= result.iterations <= 10


def test_without_a_start_the_fallback_starts_find_the_pose(manip):
    rng = np.random.default_rng(9)
    poses = workspace_poses(manip, rng, 30)
    found = 0
    for pose, length in zip(poses, lengths_of(manip, poses)):
        result = fk.forward_kinematics(manip, length, pose[6])
        # a cold start may end at another pose only if it says so; a 'converged' is the pose
        if result.ok:
            found += 1
            assert np.max(np.abs(result.pose - pose)) <= ROUND_TRIP_TOLERANCE
        else:
            assert result.status in (fk.STATUS_INCONSISTENT, fk.STATUS_DID_NOT_CONVERGE)
    print(f'{manip.name}: cold start found {found} of {len(poses)} poses')
    assert found == len(poses)


def test_matches_scipy_least_squares(manip):
    """An independent solver (scipy's MINPACK Levenberg-Marquardt with a finite-difference
    Jacobian) from the same starts: the same pose for consistent lengths, and the same
    least-squares minimum for lengths with a cable 0.2 m too long."""
    rng = np.random.default_rng(10)
    poses = workspace_poses(manip, rng, 40)
    starts = perturbed(rng, poses)
    slack_worst = 0.0
    for k, (pose, start) in enumerate(zip(poses, starts)):
        lengths = lengths_of(manip, pose)
        if k % 2:
            lengths = lengths + 0.2 * np.eye(manip.cable_count)[k % manip.cable_count]

        def residual(x6, pose=pose, lengths=lengths):
            return lengths_of(manip, np.r_[x6, pose[6]]) - lengths

        ref = least_squares(residual, start[:6], method='lm', xtol=1e-15, ftol=1e-15,
                            gtol=1e-15)
        assert ref.success
        ours = fk.solve_batch(manip, lengths[None], pose[6:7], start[None])
        assert ours.converged[0] and not ours.stagnated[0]
        ours_x = ours.poses[0, :6]
        ref_cost = np.sum(ref.fun ** 2)
        assert np.sum(ours.residuals_m ** 2) == pytest.approx(ref_cost, rel=1e-9, abs=1e-24)
        assert np.allclose(ours.residuals_m[0], -ref.fun, atol=1e-7)
        result = fk.forward_kinematics(manip, lengths, pose[6], start)
        if k % 2:
            slack_worst = max(slack_worst, np.max(np.abs(ours_x - ref.x)))
            # a least-squares minimum with a residual is flat: the sum of squares agrees to
            # 1e-9, the pose of either solver only to ~1e-6 (scipy's Jacobian is numerical)
            assert np.max(np.abs(ours_x - ref.x)) <= 1e-5
            assert result.status == fk.STATUS_INCONSISTENT and result.converged
            # with the fallback starts it may find a lower minimum, never a higher one
            assert result.residual_rms_m ** 2 * manip.cable_count <= ref_cost * (1 + 1e-9)
        else:
            assert np.max(np.abs(ours_x - ref.x)) <= 1e-9
            assert np.max(np.abs(ref.x - pose[:6])) <= 1e-9
            assert result.ok and np.max(np.abs(result.pose - pose)) <= ROUND_TRIP_TOLERANCE
    print(f'{manip.name}: slack-cable minimum vs scipy: largest pose difference '
          f'{slack_worst:.2e}')


def a_pose(manip):
    bounds = np.array(default_bounds(manip))
    centre = bounds.mean(axis=1)
    return np.r_[centre, 0.1, -0.05, 0.15, 0.5 * (manip.stroke_min_m + manip.stroke_max_m)]


@pytest.mark.parametrize('case', ['all_x3', 'one_cable_2m_long'])
def test_lengths_no_pose_produces_are_inconsistent(manip, case):
    pose = a_pose(manip)
    lengths = lengths_of(manip, pose)
    if case == 'all_x3':
        bad = 3.0 * lengths
    else:                    # slack: the winch paid out 2 m the cable does not span
        bad = lengths + 2.0 * np.eye(manip.cable_count)[2]
    for start in (pose, None):
        result = fk.forward_kinematics(manip, bad, pose[6], start)
        print(f'{manip.name} {case} start {"warm" if start is not None else "none"}: '
              f'{result.reason}')
        assert result.status == fk.STATUS_INCONSISTENT and not result.ok
        assert result.converged             # the least-squares minimum itself was found
        assert result.reason.startswith('inconsistent lengths')
        assert result.residual_max_m > fk.RESIDUAL_TOLERANCE_M
        # the residual figure is the real one at the returned pose
        assert np.allclose(result.residuals_m, bad - lengths_of(manip, result.pose), atol=1e-12)
        assert result.residual_max_m == pytest.approx(np.max(np.abs(result.residuals_m)))
        if case == 'one_cable_2m_long':
            assert result.residual_max_m > 0.1
        # a warm start that ends inconsistent also tries the fallback starts
        assert result.starts_tried == (4 if start is not None else 3)


def test_small_length_error_is_within_tolerance_and_a_larger_one_is_not(manip):
    pose = a_pose(manip)
    lengths = lengths_of(manip, pose)
    bump = np.eye(manip.cable_count)[0]
    small = fk.forward_kinematics(manip, lengths + 1e-5 * bump, pose[6], pose)
    assert small.ok and 0 < small.residual_max_m < 1e-5
    large = fk.forward_kinematics(manip, lengths + 0.05 * bump, pose[6], pose)
    assert large.status == fk.STATUS_INCONSISTENT
    # a tighter tolerance turns the small one into an inconsistency too
    strict = fk.forward_kinematics(manip, lengths + 1e-5 * bump, pose[6], pose,
                                   residual_tolerance_m=1e-7)
    assert strict.status == fk.STATUS_INCONSISTENT


@pytest.mark.parametrize('bad', ['nan_length', 'inf_length', 'negative_length', 'zero_length',
                                 'seven_lengths', 'nine_lengths', 'nan_stroke',
                                 'stroke_out_of_range', 'nan_start', 'short_start', 'text'])
def test_invalid_input(manip, bad):
    pose = a_pose(manip)
    lengths = lengths_of(manip, pose)
    stroke, start = pose[6], pose
    if bad == 'nan_length':
        lengths[3] = np.nan
    elif bad == 'inf_length':
        lengths[3] = np.inf
    elif bad == 'negative_length':
        lengths[3] = -1.0
    elif bad == 'zero_length':
        lengths[3] = 0.0
    elif bad == 'seven_lengths':
        lengths = lengths[:7]
    elif bad == 'nine_lengths':
        lengths = np.r_[lengths, 1.0]
    elif bad == 'nan_stroke':
        stroke = np.nan
    elif bad == 'stroke_out_of_range':
        stroke = manip.stroke_max_m + 0.1
    elif bad == 'nan_start':
        start = np.r_[pose[:6], np.nan]
    elif bad == 'short_start':
        start = pose[:6]
    elif bad == 'text':
        lengths = ['a'] * manip.cable_count
    result = fk.forward_kinematics(manip, lengths, stroke, start)
    print(result.reason)
    assert result.status == fk.STATUS_INVALID and not result.ok and not result.converged
    assert result.reason.startswith('invalid input: ')
    assert np.isnan(result.pose).all() and result.iterations == 0


def test_iteration_cap_from_a_far_start_does_not_converge(manip):
    pose = a_pose(manip)
    lengths = lengths_of(manip, pose)
    far = fk.fallback_starts(manip, pose[6])[0]
    far[3:6] = [-0.3, 0.3, -0.3]
    result = fk.forward_kinematics(manip, lengths, pose[6], far, max_iterations=1)
    print(result.reason)
    assert result.status == fk.STATUS_DID_NOT_CONVERGE and not result.converged
    assert 'iteration cap' in result.reason and result.iterations == 1
    assert not result.ok
    # the residual figure is that of the last iterate, not of the true pose
    assert result.residual_max_m > 1e-3
    # with the default cap the same start finds the pose
    assert np.max(np.abs(fk.forward_kinematics(manip, lengths, pose[6], far).pose - pose)) \
        <= ROUND_TRIP_TOLERANCE


def test_singular_jacobian_is_reported():
    """A manipulator whose cables all run parallel cannot see a sideways motion: sigma_min 0."""
    base = load_manipulator(package_share_path('params', 'rigid_8cable_robot.yaml'))
    import dataclasses
    # every frame point straight above its anchor at the pose below: the 8 cables are
    # vertical, so no length changes to first order for a sideways move or a yaw
    pose = np.array([3.0, 2.0, 1.0, 0.0, 0.0, 0.0, 0.3])
    anchors = inverse_kinematics(base, pose).anchors_m
    frame = anchors + np.array([0.0, 0.0, 1.5])
    frame.setflags(write=False)
    vertical = dataclasses.replace(base, frame_points_m=frame)
    lengths = lengths_of(vertical, pose)
    # from 1 cm too high: z is observed and found again, x, y and yaw are not
    result = fk.forward_kinematics(vertical, lengths, pose[6], pose + [0, 0, 0.01, 0, 0, 0, 0])
    print(result.reason)
    assert result.sigma_min < fk.SINGULAR_SIGMA_MIN
    assert result.status == fk.STATUS_SINGULAR and not result.ok


def test_stroke_is_taken_as_measured():
    manip = load_manipulator(package_share_path('params', 'thesis_manipulator.yaml'))
    pose = a_pose(manip)
    lengths = lengths_of(manip, pose)
    # the same cable lengths with another stroke: the upper anchors sit elsewhere, so either
    # another pose reproduces them or none does, but never the original with a changed s23
    result = fk.forward_kinematics(manip, lengths, pose[6] + 0.5, pose)
    assert result.pose[6] == pose[6] + 0.5
    if result.ok:
        assert np.allclose(lengths_of(manip, result.pose), lengths, atol=1e-9)
    assert np.max(np.abs(result.pose[:6] - pose[:6])) > 1e-3


def test_canonical_angles_keep_the_rotation():
    from cdpm_twin.model.pose import rotation_matrix
    rng = np.random.default_rng(11)
    phi = rng.uniform(-10, 10, (2000, 3))
    canon = fk.canonical_angles(phi)
    assert np.allclose(rotation_matrix(canon), rotation_matrix(phi), atol=1e-12)
    assert np.all(np.abs(canon[:, 1]) <= np.pi / 2)
    assert np.all((canon[:, [0, 2]] >= -np.pi) & (canon[:, [0, 2]] < np.pi))
    inside = np.array([[0.2, -0.3, 0.1], [-3.0, 1.5, 3.1]])
    assert np.allclose(fk.canonical_angles(inside), inside, atol=1e-15)


# The compiled single-start kernel (fk_kernel.solve_one, what forward_kinematics runs) against
# the numpy reference solve_batch, start by start.
KERNEL_TOLERANCE = 1e-12         # m and rad: the two differ by round-off only
# ... at a least-squares minimum with a residual the iteration stops on the gradient test (the
# cosine of r and range(J) <= 1e-7), reached linearly, not quadratically: where it stops is
# round-off: the pose agrees to ~1e-11 (measured up to 6e-11 with a cable 0.2 m slack)
MINIMUM_TOLERANCE = 1e-9


def kernel_cases(manip, rng, count):
    """(lengths, stroke, start, consistent) cases: warm starts, far and cold starts, a start
    with the angles 2 pi off (the kernel's canonical angles), lengths with a slack cable."""
    poses = workspace_poses(manip, rng, count)
    starts = perturbed(rng, poses)
    lengths = lengths_of(manip, poses)
    cases = [(lengths[k], poses[k, 6], starts[k], True) for k in range(count)]
    for k in range(0, count, 10):
        cold = fk.fallback_starts(manip, poses[k, 6])[k % 3]
        cases.append((lengths[k], poses[k, 6], cold, True))
        cases.append((lengths[k], poses[k, 6], starts[k] + [0, 0, 0, 2 * np.pi, 0, -2 * np.pi, 0],
                      True))
        slack = lengths[k] + 0.2 * np.eye(manip.cable_count)[k % manip.cable_count]
        cases.append((slack, poses[k, 6], starts[k], False))
    return cases


def assert_same_solve(ours, ref, consistent):
    pose, residuals, sigma, its, converged, stagnated, rms, worst, cable = ours
    r_pose, r_residuals, r_sigma, r_its, r_converged, r_stagnated, r_rms, r_worst, _ = ref
    assert (converged, stagnated) == (r_converged, r_stagnated)
    # at a minimum with a residual the iteration ends by the gradient test, whose figure is
    # round-off itself: the iteration count may differ by one there, the minimum not
    if consistent:
        assert its == r_its
    else:
        assert abs(its - r_its) <= 1
    tolerance = KERNEL_TOLERANCE if consistent else MINIMUM_TOLERANCE
    assert np.max(np.abs(pose - r_pose)) <= tolerance
    assert np.max(np.abs(residuals - r_residuals)) <= tolerance
    assert abs(sigma - r_sigma) <= tolerance * max(1.0, r_sigma)
    assert abs(rms - r_rms) <= tolerance and abs(worst - r_worst) <= tolerance
    assert worst == np.max(np.abs(residuals)) and abs(residuals[cable]) == worst


def test_kernel_matches_the_numpy_reference(manip):
    rng = np.random.default_rng(12)
    cases = kernel_cases(manip, rng, 300)
    worst = {True: 0.0, False: 0.0}
    for lengths, stroke, start, consistent in cases:
        lengths, start = np.array(lengths), np.array(start)
        ours = fk._solve_start(manip, lengths, stroke, start, fk.MAX_ITERATIONS)
        ref = fk._solve_start_numpy(manip, lengths, stroke, start, fk.MAX_ITERATIONS)
        assert_same_solve(ours, ref, consistent)
        worst[consistent] = max(worst[consistent], float(np.max(np.abs(ours[0] - ref[0]))))
        # the pose is the canonical one, the stroke the measured one
        assert np.array_equal(ours[0][3:6], fk.canonical_angles(ours[0][3:6]))
        assert ours[0][6] == stroke
        # capped: the same last iterate
        for cap in (0, 1, 2):
            assert_same_solve(fk._solve_start(manip, lengths, stroke, start, cap),
                              fk._solve_start_numpy(manip, lengths, stroke, start, cap), True)
    print(f'{manip.name}: kernel vs numpy over {len(cases)} solves: largest pose difference '
          f'{worst[True]:.2e} (consistent lengths), {worst[False]:.2e} (a cable slack)')


def test_results_match_those_of_the_numpy_path(manip):
    """forward_kinematics with the kernel and with solve_batch behind it: the same statuses,
    starts, iterations and figures, over every kind of case of the tests above."""
    pose = a_pose(manip)
    lengths = lengths_of(manip, pose)
    far = fk.fallback_starts(manip, pose[6])[0]
    far[3:6] = [-0.3, 0.3, -0.3]
    bump = np.eye(manip.cable_count)[0]
    calls = [((lengths, pose[6], pose + [0.03, -0.02, 0.01, 0.02, -0.02, 0.02, 0]), {}),
             ((lengths, pose[6]), {}),
             ((3.0 * lengths, pose[6], pose), {}), ((3.0 * lengths, pose[6]), {}),
             ((lengths + 2.0 * np.eye(manip.cable_count)[2], pose[6], pose), {}),
             ((lengths + 1e-5 * bump, pose[6], pose), {}),
             ((lengths + 1e-5 * bump, pose[6], pose), {'residual_tolerance_m': 1e-7}),
             ((lengths, pose[6], far), {'max_iterations': 1}),
             ((lengths, pose[6], far), {}),
             ((lengths, pose[6] + 0.5, pose), {}),
             ((lengths[:7], pose[6], pose), {})]
    ours = [fk.forward_kinematics(manip, *args, **kwargs) for args, kwargs in calls]

    def reference(lengths, stroke, start=None, residual_tolerance_m=fk.RESIDUAL_TOLERANCE_M,
                  max_iterations=fk.MAX_ITERATIONS):
        return fk._forward_kinematics(manip, lengths, stroke, start, residual_tolerance_m,
                                      max_iterations, fk._solve_start_numpy)
    refs = [reference(*args, **kwargs) for args, kwargs in calls]
    for a, b in zip(ours, refs):
        assert (a.status, a.converged, a.starts_tried) == (b.status, b.converged, b.starts_tried)
        # the status and why; the figures after it differ in round-off (1e-15 m residuals)
        assert a.reason.split(';')[0].split(': r')[0] == b.reason.split(';')[0].split(': r')[0]
        if a.status == fk.STATUS_INVALID:
            continue
        if a.status == fk.STATUS_INCONSISTENT:
            # a flat minimum (all lengths x3: residuals ~2 m, ~85 iterations) is where the
            # round-off decides which iterate passes the gradient test: the same sum of
            # squares, the pose to the bound of the comparison with scipy above
            assert a.residual_rms_m == pytest.approx(b.residual_rms_m, rel=1e-9)
            assert np.max(np.abs(a.pose - b.pose)) <= 1e-5
            continue
        assert a.iterations == b.iterations
        tolerance = KERNEL_TOLERANCE
        assert np.max(np.abs(a.pose - b.pose)) <= tolerance
        assert np.max(np.abs(a.residuals_m - b.residuals_m)) <= tolerance
        assert abs(a.sigma_min - b.sigma_min) <= tolerance * max(1.0, b.sigma_min)


def test_kernel_reports_the_singular_jacobian_as_numpy_does():
    base = load_manipulator(package_share_path('params', 'rigid_8cable_robot.yaml'))
    import dataclasses
    pose = np.array([3.0, 2.0, 1.0, 0.0, 0.0, 0.0, 0.3])
    frame = inverse_kinematics(base, pose).anchors_m + np.array([0.0, 0.0, 1.5])
    frame.setflags(write=False)
    vertical = dataclasses.replace(base, frame_points_m=frame)
    lengths = lengths_of(vertical, pose)
    start = pose + [0, 0, 0.01, 0, 0, 0, 0]
    ours = fk._solve_start(vertical, lengths, pose[6], start, fk.MAX_ITERATIONS)
    ref = fk._solve_start_numpy(vertical, lengths, pose[6], start, fk.MAX_ITERATIONS)
    assert ours[2] < fk.SINGULAR_SIGMA_MIN and ref[2] < fk.SINGULAR_SIGMA_MIN
    assert ours[3:6] == ref[3:6]
    assert np.max(np.abs(ours[0] - ref[0])) <= KERNEL_TOLERANCE


def test_any_array_layout_runs_the_one_compiled_kernel(manip):
    """Read-only, strided, list and int inputs are copied to what the kernel takes, so no
    second signature compiles in the monitor's command thread."""
    from cdpm_twin.kernels import fk_kernel
    pose = a_pose(manip)
    lengths = lengths_of(manip, pose)
    fk.forward_kinematics(manip, lengths, pose[6], pose)
    signatures = len(fk_kernel.solve_one.signatures)
    frozen = lengths.copy()
    frozen.setflags(write=False)
    strided = np.repeat(lengths, 2)[::2]
    for given in (frozen, strided, lengths.tolist()):
        result = fk.forward_kinematics(manip, given, pose[6], tuple(pose))
        assert result.ok and np.max(np.abs(result.pose - pose)) <= ROUND_TRIP_TOLERANCE
    assert len(fk_kernel.solve_one.signatures) == signatures == 1
