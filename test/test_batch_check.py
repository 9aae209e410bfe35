"""The across-poses SIMD kernel (cdpm_twin.kernels.batch_check) against the numpy reference
check_poses (every figure to 1e-12, identical verdict bits) and against the per-pose fast
kernel; odd batch sizes, the per-pose redo path, bad input.

The tests marked `simd` need the whole kernel, which compiles for minutes on its first use:
`bash .ci/test.sh -m simd` runs them (CI does, after the default run); the others check its
parts (sorting network, segment distance, sincos, generated code) and the default path."""
import itertools

import numpy as np
import pytest

from cdpm_twin.kernels import batch_check, fast_check
from cdpm_twin.kernels.fast_checker import FastChecker
from cdpm_twin.model import tolerances
from cdpm_twin.model.manipulator import thesis_manipulator
from cdpm_twin.model.safety import SafetyThresholds

from test_fast_check import (TOL, assert_agrees, close, random_poses, rigid_robot_poses,
                             thesis_poses)


@pytest.fixture(scope='module')
def manipulator():
    return thesis_manipulator()


@pytest.fixture(scope='module')
def poses():
    return np.concatenate([random_poses(2000, 20260509), random_poses(2000, 77),
                           thesis_poses()])


def simd_figures(checker, poses):
    return checker.rows_to_dict(checker.check_rows(poses, kernel='simd'))


def rows_close(simd, per_pose):
    """Every field of two row arrays to 1e-12 (tensions, zeta_9, cond relative), the
    discrete fields identical."""
    O = fast_check  # noqa: E741 - the output arrays' module, as in the kernel's names
    relative = np.zeros(simd.shape[1], dtype=bool)
    relative[[O.O_COND, O.O_ZETA, *range(O.O_TAU, O.O_TAU + 8)]] = True
    close(simd[:, ~relative], per_pose[:, ~relative])
    close(simd[:, relative], per_pose[:, relative], relative=True)
    for field in (O.O_RANK, O.O_FEASIBLE, O.O_STROKE_OK, O.O_FALLBACK, O.O_BITS):
        assert np.array_equal(simd[:, field], per_pose[:, field])


def test_sorting_network_sorts():
    """0-1 principle: a comparator network sorts every input iff it sorts all 0-1 inputs."""
    for bits in itertools.product((0, 1), repeat=8):
        v = list(bits)
        for i, j in batch_check.SORT8:
            if v[j] < v[i]:
                v[i], v[j] = v[j], v[i]
        assert v == sorted(bits)


@pytest.mark.simd
@pytest.mark.parametrize('thresholds', [
    SafetyThresholds(),
    SafetyThresholds(clearance_min_m=0.05, sigma_min_threshold=0.7,
                     force_closure_margin_min=0.2)], ids=['default', 'strict'])
def test_simd_agrees_with_check_poses(manipulator, poses, thresholds):
    checker = FastChecker(manipulator, thresholds)
    figures = simd_figures(checker, poses)
    ref = assert_agrees(manipulator, thresholds, poses, figures)
    assert ref.safe.any() and not ref.safe.all()
    assert np.all(figures['force_closure_rank'] == 6)


@pytest.mark.simd
def test_simd_equals_per_pose_kernel(manipulator, poses):
    checker = FastChecker(manipulator)
    simd = checker.check_rows(poses, kernel='simd')
    redone = checker.last_redo_count
    per_pose = checker.check_rows(poses, kernel='per_pose')
    rows_close(simd, per_pose)
    # the proofs hold for almost every random pose (the thesis trajectories, symmetric,
    # have exactly parallel null-space rows and triple points: redone per pose)
    checker.check_rows(poses[:4000], kernel='simd')
    assert checker.last_redo_count <= 40
    assert redone >= checker.last_redo_count
    # 'auto' is the per-pose kernel: the SIMD kernel is optional (minutes of compile)
    assert np.array_equal(checker.check_rows(poses), per_pose, equal_nan=True)


@pytest.mark.simd
@pytest.mark.parametrize('size', [1, 7, 9, 16, 17, 257])
def test_batch_sizes_not_a_multiple_of_the_block(manipulator, poses, size):
    checker = FastChecker(manipulator)
    whole = checker.check_rows(poses[:300], kernel='simd')
    part = checker.check_rows(poses[3:3 + size], kernel='simd')
    # lanes are independent: a pose gives the same bits in any block position
    assert np.array_equal(part, whole[3:3 + size], equal_nan=True)
    rows_close(part, checker.check_rows(poses[3:3 + size], kernel='per_pose'))


@pytest.mark.simd
def test_unconverged_jacobi_is_redone(manipulator, poses):
    """With at most one Jacobi sweep nearly every pose fails the convergence proof and is
    redone by the per-pose kernel: the figures stay right."""
    checker = FastChecker(manipulator)
    checker.sweeps = 1
    rows = checker.check_rows(poses[:500], kernel='simd')
    assert checker.last_redo_count > 400
    checker.sweeps = 8
    rows_close(rows, checker.check_rows(poses[:500], kernel='per_pose'))


@pytest.mark.simd
def test_rigid_robot():
    manip, poses = rigid_robot_poses(2000)
    checker = FastChecker(manip)
    figures = simd_figures(checker, poses)
    ref = assert_agrees(manip, SafetyThresholds(), poses, figures)
    assert ref.safe.any()
    rows_close(checker.check_rows(poses, kernel='simd'),
               checker.check_rows(poses, kernel='per_pose'))


@pytest.mark.simd
def test_external_wrench(manipulator, poses):
    wrench = np.array([30.0, -20.0, -150.0, 10.0, -5.0, 2.0])
    checker = FastChecker(manipulator, external_wrench=wrench)
    sample = poses[::3]
    assert_agrees(manipulator, SafetyThresholds(), sample, simd_figures(checker, sample),
                  external_wrench=np.broadcast_to(wrench, (len(sample), 6)))


@pytest.mark.parametrize('kernel', [pytest.param('simd', marks=pytest.mark.simd),
                                    'per_pose'])
def test_non_finite_pose_names_the_first(manipulator, poses, kernel):
    checker = FastChecker(manipulator)
    bad = poses[:100].copy()
    bad[37, 2] = np.nan
    bad[60, 5] = np.inf
    with pytest.raises(ValueError, match='first at pose 37'):
        checker.check_rows(bad, kernel=kernel)
    with pytest.raises(ValueError, match=r'37'):       # as_pose_batch's own message
        checker.check_batch(bad)


def test_unknown_kernel_is_refused(manipulator, poses):
    checker = FastChecker(manipulator)
    with pytest.raises(ValueError, match='kernel'):
        checker.check_rows(poses[:3], kernel='gpu')
    with pytest.raises(ValueError, match='kernel'):
        checker.safe_batch(poses[:3], kernel='gpu')


def test_tolerance_sanity():
    assert tolerances.PARALLEL_REDO > tolerances.PARALLEL_TOLERANCE
    assert TOL == 1e-12


def test_generated_jacobi_is_current():
    from cdpm_twin.kernels import gen_batch_kernels
    with open(gen_batch_kernels.TARGET, encoding='utf-8') as stream:
        assert stream.read() == gen_batch_kernels.source(), \
            'regenerate: python -m cdpm_twin.kernels.gen_batch_kernels'


def test_segment_distance_hard_cases():
    """batch_check.segment_distance (Ericson) against segments.segment_distance_kernel (five
    candidates) on random, nearly parallel, parallel, touching and point segments."""
    import numba
    from cdpm_twin.model.segments import segment_distance_kernel

    @numba.njit
    def both(X):
        out = np.empty((X.shape[0], 2))
        for k in range(X.shape[0]):
            a = X[k]
            out[k, 0] = segment_distance_kernel(a[0], a[1], a[2], a[3], a[4], a[5], a[6],
                                                a[7], a[8], a[9], a[10], a[11])[0]
            ux, uy, uz = a[3] - a[0], a[4] - a[1], a[5] - a[2]
            vx, vy, vz = a[9] - a[6], a[10] - a[7], a[11] - a[8]
            uu = ux * ux + uy * uy + uz * uz
            vv = vx * vx + vy * vy + vz * vz
            out[k, 1] = batch_check.segment_distance(
                a[0], a[1], a[2], ux, uy, uz, 1.0 / uu if uu > 0 else 0.0,
                a[6], a[7], a[8], vx, vy, vz, 1.0 / vv if vv > 0 else 0.0)
        return out

    rng = np.random.default_rng(1)
    n, m = 50_000, 10_000
    A = rng.uniform(-5, 5, (n, 3))
    C = rng.uniform(-5, 5, (n, 3))
    X = np.hstack([A, A + rng.normal(0, 3, (n, 3)), C, C + rng.normal(0, 3, (n, 3))])
    u = X[:, 3:6] - X[:, 0:3]
    g = slice(0, m)             # nearly parallel
    X[g, 9:12] = X[g, 6:9] + u[g] * rng.uniform(-2, 2, (m, 1)) + rng.normal(0, 1e-9, (m, 3))
    g = slice(m, 2 * m)         # parallel
    X[g, 9:12] = X[g, 6:9] + u[g] * rng.uniform(-2, 2, (m, 1))
    g = slice(2 * m, 3 * m)     # C (almost) on [A, B]
    X[g, 6:9] = X[g, 0:3] + rng.uniform(0, 1, (m, 1)) * u[g] + rng.normal(0, 1e-7, (m, 3))
    X[3 * m:3 * m + 500, 3:6] = X[3 * m:3 * m + 500, 0:3]        # point segments
    X[3 * m + 500:3 * m + 1000, 9:12] = X[3 * m + 500:3 * m + 1000, 6:9]
    X[3 * m + 1000:3 * m + 1100, 3:6] = X[3 * m + 1000:3 * m + 1100, 0:3]
    X[3 * m + 1000:3 * m + 1100, 9:12] = X[3 * m + 1000:3 * m + 1100, 6:9]
    out = both(X)
    assert np.max(np.abs(out[:, 0] - out[:, 1])) <= 1e-14


def test_sincos_within_one_ulp_of_libm():
    import numba

    @numba.njit
    def both(x):
        out = np.empty((x.shape[0], 4))
        for i in range(x.shape[0]):
            out[i, 0], out[i, 1] = batch_check.sincos(x[i])
            out[i, 2], out[i, 3] = np.sin(x[i]), np.cos(x[i])
        return out

    rng = np.random.default_rng(2)
    x = np.concatenate([rng.uniform(-4, 4, 200_000), rng.uniform(-1e5, 1e5, 200_000),
                        np.arange(-8, 9) * (np.pi / 4), [0.0, -0.0, 1e-300, 1e5, -1e5]])
    out = both(x)
    assert np.max(np.abs(out[:, :2] - out[:, 2:])) <= 2.3e-16


@pytest.mark.parametrize('kernel', [pytest.param('simd', marks=pytest.mark.simd),
                                    'per_pose'])
def test_out_buffer(manipulator, poses, kernel):
    """check_rows(out=...) fills and returns the caller's buffer (each kernel); a buffer
    of the wrong shape, dtype, layout, read-only or overlapping the poses: ValueError."""
    checker = FastChecker(manipulator)
    sample = np.ascontiguousarray(poses[:100])
    w = checker.width
    want = checker.check_rows(sample, kernel=kernel)
    out = np.full((len(sample), w), np.nan)
    assert checker.check_rows(sample, kernel=kernel, out=out) is out
    assert np.array_equal(out, want, equal_nan=True)
    read_only = np.empty((100, w))
    read_only.flags.writeable = False
    shared = np.empty(100 * w + 700)
    inside = shared[:700].reshape(100, 7)
    inside[:] = sample
    for bad in (np.empty((99, w)), np.empty((100, w), dtype=np.float32),
                np.empty((100, w + 1)), np.empty((w, 100)).T, np.empty((100, w)).tolist(),
                read_only):
        with pytest.raises(ValueError, match='out'):
            checker.check_rows(sample, out=bad)
    with pytest.raises(ValueError, match='overlaps'):
        checker.check_rows(inside, out=shared[600:600 + 100 * w].reshape(100, w))
