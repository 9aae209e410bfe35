"""Tests of cdpm_twin.model.statics: force closure and tension distribution.

Structure matrices are built here from random geometry (independently of the module):
u_i = (A_i - B_i) / |A_i - B_i|, b_i = B_i - O2, A = -[u; b x u]. Three pose families:
* 'random': frame points uniform in a 10 m box, O2 in its middle, anchors within +-1.5 m of
  O2 (mostly NOT force-closed);
* 'box': frame points near the box corners, anchors near the matching corners of a small
  box around O2 (about half force-closed);
* 'thesis': the thesis manipulator (frame points and anchors of listing 4.2, cables 5-8 raised
  by s23 in 2..4 m), platform at (5, 5, z), z in 0.5..7 m, small random rotations (mostly
  closed, not closed low down).
The references are scipy's HiGHS LPs; run with `pytest -s` to see the printed counts.
"""
import time

import numpy as np
import pytest
import scipy.linalg
import scipy.optimize
import scipy.spatial
from scipy.spatial.transform import Rotation

from cdpm_twin.model import statics

CORNERS = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)], dtype=float)
THESIS_FRAME = np.array([(10, 0, 8), (10, 10, 8), (0, 10, 8), (0, 0, 8),
                         (10, 0, 4), (10, 10, 4), (0, 10, 4), (0, 0, 4)], dtype=float)
THESIS_ANCHORS = np.array([(3, -5, 0), (3, 5, 0), (-3, 5, 0), (-3, -5, 0),
                           (5, -3, 0), (5, 3, 0), (-5, 3, 0), (-5, -3, 0)], dtype=float) / 4
WEIGHT_N = np.array([0.0, 0.0, -30.0 * 9.81])   # 30 kg platform
T_MIN = 10.0


def build(frame, anchors, o2):
    """A = -[u; b x u] (6 x m per pose) from frame points, anchors (n, m, 3) and O2 (n, 3)."""
    d = frame - anchors
    u = d / np.linalg.norm(d, axis=-1, keepdims=True)
    b = anchors - o2[:, None, :]
    return -np.concatenate([u, np.cross(b, u)], axis=-1).swapaxes(-1, -2)


def random_family(rng, n, m=8):
    frame = rng.uniform(0.0, 10.0, (n, m, 3))
    o2 = rng.uniform(3.5, 6.5, (n, 3))
    anchors = o2[:, None, :] + rng.uniform(-1.5, 1.5, (n, m, 3))
    return build(frame, anchors, o2)


def box_family(rng, n, m=8):
    """Corner-to-corner geometry; m < 8 drops random cables, m > 8 adds random ones."""
    frame = np.clip(CORNERS * 10 + rng.uniform(-1, 1, (n, 8, 3)), 0, 10)
    o2 = rng.uniform(3.5, 6.5, (n, 3))
    half = rng.uniform(0.2, 1.2, (n, 1, 3))
    anchors = o2[:, None] + np.clip((2 * CORNERS - 1) * half + rng.uniform(-0.5, 0.5, (n, 8, 3)),
                                    -1.5, 1.5)
    if m < 8:
        keep = np.argsort(rng.random((n, 8)), axis=1)[:, :m]
        frame = np.take_along_axis(frame, keep[..., None], axis=1)
        anchors = np.take_along_axis(anchors, keep[..., None], axis=1)
    elif m > 8:
        frame = np.concatenate([frame, rng.uniform(0, 10, (n, m - 8, 3))], axis=1)
        anchors = np.concatenate([anchors, o2[:, None] + rng.uniform(-1.5, 1.5, (n, m - 8, 3))],
                                 axis=1)
    return build(frame, anchors, o2)


def thesis_family(rng, n):
    s23 = rng.uniform(2.0, 4.0, n)
    z = rng.uniform(0.5, 7.0, n)
    local = np.broadcast_to(THESIS_ANCHORS, (n, 8, 3)).copy()
    local[:, 4:, 2] += s23[:, None]
    R = Rotation.from_rotvec(rng.normal(size=(n, 3)) * 0.1).as_matrix()
    o2 = np.stack([np.full(n, 5.0), np.full(n, 5.0), z], axis=-1)
    anchors = o2[:, None] + np.einsum('nij,nkj->nki', R, local)
    return build(np.broadcast_to(THESIS_FRAME, (n, 8, 3)), anchors, o2)


def gravity_wrench(rng, n):
    """Weight of 30 kg applied at a random point within 0.5 m of O2: [f; c x f]."""
    c = rng.normal(size=(n, 3))
    c *= (rng.uniform(0.0, 0.5, n) / np.linalg.norm(c, axis=1))[:, None]
    f = np.broadcast_to(WEIGHT_N, (n, 3))
    return np.concatenate([f, np.cross(c, f)], axis=-1)


@pytest.fixture(scope='module')
def poses8():
    rng = np.random.default_rng(20200601)
    n = 800
    families = {'random': random_family(rng, n), 'box': box_family(rng, n),
                'thesis': thesis_family(rng, n)}
    return families


# ----------------------------------------------------------------------------------------
# Force closure
# ----------------------------------------------------------------------------------------

def test_structure_matrix_helper_matches_test_builder():
    rng = np.random.default_rng(1)
    frame = rng.uniform(0, 10, (5, 8, 3))
    o2 = rng.uniform(3, 7, (5, 3))
    anchors = o2[:, None] + rng.uniform(-1, 1, (5, 8, 3))
    d = frame - anchors
    u = d / np.linalg.norm(d, axis=-1, keepdims=True)
    np.testing.assert_allclose(statics.structure_matrix(u, anchors - o2[:, None]),
                               build(frame, anchors, o2), atol=1e-15)


def test_exact_closure_agrees_with_lp(poses8):
    total = 0
    for name, A in poses8.items():
        start = time.perf_counter()
        fc = statics.force_closure(A)
        fast = time.perf_counter() - start
        lp = statics.force_closure_lp(A)
        disagree = np.flatnonzero(fc.closed != lp)
        print(f'\n{name}: {len(A)} poses, closed {fc.closed.sum()}, not closed '
              f'{(~fc.closed).sum()}, disagreements with LP {disagree.size}, '
              f'force_closure {fast * 1e6 / len(A):.1f} us/pose')
        assert disagree.size == 0, (name, disagree[:10], fc.margin[disagree[:10]])
        assert np.all(fc.rank == 6)
        total += len(A)
    closed = np.concatenate([statics.force_closure(A).closed for A in poses8.values()])
    assert total >= 2000
    assert closed.sum() >= 500 and (~closed).sum() >= 500


def test_margin_matches_brute_force_definition(poses8):
    """margin = max over unit lambda of min_k n_k . lambda / |n_k|, by a dense angle grid."""
    A = np.concatenate([fam[:40] for fam in poses8.values()])
    margin = statics.force_closure(A).margin
    angles = np.linspace(0, 2 * np.pi, 200001)
    lam = np.stack([np.cos(angles), np.sin(angles)])
    for A_p, got in zip(A, margin):
        N = scipy.linalg.null_space(A_p)
        rows = N / np.linalg.norm(N, axis=1, keepdims=True)
        brute = np.max(np.min(rows @ lam, axis=0))
        # the grid value is a lower bound, within ~ the grid step (3e-5 rad) of the maximum
        assert brute - 1e-12 <= got <= brute + 1e-4
    assert np.any(margin > 0) and np.any(margin < 0)
    assert np.all((margin >= -1) & (margin <= 1))


def test_margin_invariant_to_null_space_basis(poses8):
    rng = np.random.default_rng(2)
    A = np.concatenate([fam[:200] for fam in poses8.values()])
    margin = statics.force_closure(A).margin
    worst = 0.0
    for A_p, got in zip(A, margin):
        N = scipy.linalg.null_space(A_p)           # another method than the module's SVD
        phi = rng.uniform(0, 2 * np.pi)
        Q = np.array([[np.cos(phi), -np.sin(phi)], [np.sin(phi), np.cos(phi)]])
        Q = Q @ np.diag(rng.choice([-1.0, 1.0], 2))  # rotation and reflection
        for basis in (N, -N, N @ Q):
            worst = max(worst, abs(float(statics.sector_margin(basis)) - got))
            # the general-dimension method (LDP / qhull) must give the same number
            worst = max(worst, abs(statics.null_space_margin(basis) - got))
    print(f'\nworst margin change under basis change / method: {worst:.2e}')
    assert worst <= 1e-9


def test_margin_depends_only_on_null_space(poses8):
    """A -> M A (M invertible, e.g. a change of reference point) and cable permutations keep
    the margin; positive column scaling keeps the verdict (not the margin)."""
    rng = np.random.default_rng(3)
    A = np.concatenate([fam[:300] for fam in poses8.values()])
    fc = statics.force_closure(A)
    M = np.eye(6) + 0.3 * rng.normal(size=(len(A), 6, 6))
    assert np.all(np.linalg.cond(M) < 1e4)
    np.testing.assert_allclose(statics.force_closure(M @ A).margin, fc.margin, atol=1e-8)
    perm = rng.permutation(8)
    np.testing.assert_allclose(statics.force_closure(A[..., perm]).margin, fc.margin, atol=1e-12)
    scaled = A * rng.uniform(0.1, 10.0, (len(A), 1, 8))
    np.testing.assert_array_equal(statics.force_closure(scaled).closed, fc.closed)


def test_thesis_condition_is_only_necessary(poses8):
    for name, A in poses8.items():
        exact = statics.force_closure(A).closed
        thesis = statics.force_closure_thesis(A)
        # necessary: whenever the exact test says closed, eq. 2.3.3 holds
        assert not np.any(exact & ~thesis), name
        false_closed = thesis & ~exact
        rate = false_closed.sum() / max(thesis.sum(), 1)
        print(f'\n{name}: eq. 2.3.3 says closed for {thesis.sum()} poses, of which '
              f'{false_closed.sum()} ({100 * rate:.1f} %) are not force-closed')
        if name == 'random':
            assert rate > 0.5


def test_thesis_unrotated_grid():
    """Symmetric poses of the thesis manipulator (no rotation). With z + s23 = 4 the lower
    cables 5-8 are horizontal, so no cable pulls down: exactly on the closure boundary
    (margin 0), which must come out as not closed, not as +-1e-16 noise."""
    z, s23 = (g.ravel() for g in np.meshgrid(np.linspace(0.5, 7, 27), np.linspace(2, 4, 9)))
    n = z.size
    local = np.broadcast_to(THESIS_ANCHORS, (n, 8, 3)).copy()
    local[:, 4:, 2] += s23[:, None]
    o2 = np.stack([np.full(n, 5.0), np.full(n, 5.0), z], axis=-1)
    A = build(np.broadcast_to(THESIS_FRAME, (n, 8, 3)), o2[:, None] + local, o2)
    fc = statics.force_closure(A)
    np.testing.assert_array_equal(fc.closed, statics.force_closure_lp(A))
    horizontal = np.isclose(z + s23, 4.0)
    assert horizontal.sum() == 7
    assert np.all(fc.margin[horizontal] == 0.0)
    assert np.all(np.abs(fc.margin[~horizontal]) > 0.05)
    assert not np.any(fc.closed & ~statics.force_closure_thesis(A))
    w = np.concatenate([WEIGHT_N, np.zeros(3)])
    for tmax in (3000.0, 100.0):
        td = statics.distribute_tensions(A, w, T_MIN, tmax)
        np.testing.assert_array_equal(td.feasible, statics.wrench_feasible_lp(A, w, T_MIN, tmax))
        f = td.feasible
        assert np.all(_residual(A[f], td.tensions[f], np.broadcast_to(w, (f.sum(), 6))) <= 1e-9)


def test_rank_deficient_pose():
    rng = np.random.default_rng(4)
    o2 = np.array([[5.0, 5.0, 5.0]])
    frame = rng.uniform(0, 10, (1, 8, 3))
    A = build(frame, np.broadcast_to(o2[:, None], (1, 8, 3)), o2)   # all anchors at O2
    fc = statics.force_closure(A)
    assert fc.rank[0] == 3 and fc.margin[0] == -1.0 and not fc.closed[0]
    assert not statics.force_closure_lp(A)[0]
    assert not statics.force_closure_thesis(A)[0]
    # a pure force may still be balanced (point mass); a moment never
    w = np.concatenate([WEIGHT_N, np.zeros(3)])
    ok = statics.wrench_feasible_lp(A, w, 0.0, 1e5)[0]
    td = statics.distribute_tensions(A, w, 0.0, 1e5)
    assert td.method == 'closest_to_mid' and td.feasible[0] == ok
    if ok:
        assert np.max(np.abs(A[0] @ td.tensions[0] - w)) <= 1e-9
    mixed = statics.distribute_tensions(np.concatenate([A, thesis_family(rng, 1)]), w, 0.0, 1e5)
    assert mixed.method == 'barycentric+closest_to_mid'
    assert mixed.feasible[0] == ok and mixed.feasible[1]
    w_moment = w + np.array([0, 0, 0, 1.0, 0, 0])
    assert not statics.distribute_tensions(A, w_moment, 0.0, 1e5).feasible[0]
    assert not statics.wrench_feasible_lp(A, w_moment, 0.0, 1e5)[0]


# ----------------------------------------------------------------------------------------
# Tension distribution
# ----------------------------------------------------------------------------------------

def _residual(A, tau, w):
    return np.max(np.abs(np.einsum('pjm,pm->pj', A, tau) - w), axis=-1)


def test_tensions_balance_wrench_within_bounds(poses8):
    rng = np.random.default_rng(5)
    A = np.concatenate(list(poses8.values()))
    w = gravity_wrench(rng, len(A))
    start = time.perf_counter()
    td = statics.distribute_tensions(A, w, T_MIN, 3000.0)
    elapsed = time.perf_counter() - start
    assert td.method == 'barycentric'
    f = td.feasible
    tau = td.tensions[f]
    residual = _residual(A[f], tau, w[f])
    print(f'\nbarycentric: {f.sum()} of {len(A)} feasible, worst |A tau - w| '
          f'{residual.max():.2e}, worst bound violation '
          f'{max(np.max(T_MIN - tau), np.max(tau - 3000.0)):.2e} N, '
          f'{elapsed * 1e6 / len(A):.1f} us/pose')
    assert f.sum() >= 1000
    assert np.all(residual <= 1e-9)
    assert np.all(tau >= T_MIN - 1e-9) and np.all(tau <= 3000.0 + 1e-9)
    assert np.all(np.isnan(td.tensions[~f]))


def test_barycentric_is_polygon_centroid(poses8):
    """Independent construction: polygon in coordinates of scipy's null-space basis by qhull
    half-space intersection, centroid by qhull's ordering and the shoelace formula."""
    rng = np.random.default_rng(6)
    A = np.concatenate([fam[:60] for fam in poses8.values()])
    w = gravity_wrench(rng, len(A))
    td = statics.distribute_tensions(A, w, T_MIN, 3000.0)
    checked = 0
    for A_p, w_p, got, ok in zip(A, w, td.tensions, td.feasible):
        if not ok:
            continue
        N = scipy.linalg.null_space(A_p)
        tau_p = np.linalg.lstsq(A_p, w_p, rcond=None)[0]
        # half-spaces  G lam + c <= 0
        G = np.vstack([N, -N])
        c = np.concatenate([tau_p - 3000.0, T_MIN - tau_p])
        # Chebyshev centre as interior point
        res = scipy.optimize.linprog(
            [0, 0, -1], A_ub=np.hstack([G, np.linalg.norm(G, axis=1)[:, None]]), b_ub=-c,
            bounds=[(None, None)] * 2 + [(0, None)])
        if res.x[2] < 1e-3:
            continue   # sliver polygon: skip
        hs = scipy.spatial.HalfspaceIntersection(np.hstack([G, c[:, None]]), res.x[:2])
        hull = scipy.spatial.ConvexHull(hs.intersections)
        P = hs.intersections[hull.vertices]          # counter-clockwise in 2-D
        x, y = P[:, 0], P[:, 1]
        xn, yn = np.roll(x, -1), np.roll(y, -1)
        cross = x * yn - xn * y
        centroid = (np.array([np.sum((x + xn) * cross), np.sum((y + yn) * cross)])
                    / (3 * cross.sum()))
        np.testing.assert_allclose(got, tau_p + N @ centroid, atol=1e-6)
        checked += 1
    assert checked >= 50


def test_degenerate_polygons(poses8):
    """Fixing one cable's tension (tmin = tmax) makes the polygon a segment, fixing two a
    point: the barycentric method falls back to the mean of the vertices."""
    rng = np.random.default_rng(10)
    A = poses8['box'][statics.force_closure(poses8['box']).closed][:50]
    tau_star = rng.uniform(200.0, 800.0, (len(A), 8))
    w = np.einsum('pjm,pm->pj', A, tau_star)
    for fixed in (1, 2):
        tmin = np.full((len(A), 8), T_MIN)
        tmax = np.full((len(A), 8), 3000.0)
        tmin[:, :fixed] = tmax[:, :fixed] = tau_star[:, :fixed]
        td = statics.distribute_tensions(A, w, tmin, tmax)
        assert np.all(td.feasible)
        assert np.all(statics.wrench_feasible_lp(A, w, tmin, tmax))
        assert np.all(_residual(A, td.tensions, w) <= 1e-9)
        assert np.all(td.tensions >= tmin - 1e-9) and np.all(td.tensions <= tmax + 1e-9)
        if fixed == 2:
            np.testing.assert_allclose(td.tensions, tau_star, atol=1e-8)


def test_feasibility_agrees_with_lp(poses8):
    rng = np.random.default_rng(7)
    A = np.concatenate([fam[:400] for fam in poses8.values()])
    w = gravity_wrench(rng, len(A))
    tmax = rng.choice([3000.0, 300.0, 150.0, 100.0], len(A))[:, None]   # tight ones: infeasible
    td = statics.distribute_tensions(A, w, T_MIN, tmax)
    lp = statics.wrench_feasible_lp(A, w, T_MIN, tmax)
    qp = statics.distribute_tensions(A, w, T_MIN, tmax, method='closest_to_mid')
    disagree = np.flatnonzero(td.feasible != lp)
    print(f'\nfeasibility: {len(A)} poses, feasible {lp.sum()}, infeasible {(~lp).sum()}, '
          f'barycentric disagrees with LP {disagree.size}, closest_to_mid disagrees '
          f'{np.sum(qp.feasible != lp)}')
    assert len(A) >= 1000 and lp.sum() >= 200 and (~lp).sum() >= 200
    assert disagree.size == 0, disagree[:10]
    assert np.array_equal(qp.feasible, lp)
    for result in (td, qp):
        f = result.feasible
        tau = result.tensions[f]
        assert np.all(_residual(A[f], tau, w[f]) <= 1e-9)
        assert np.all(tau >= T_MIN - 1e-9) and np.all(tau <= tmax[f] + 1e-9)


def test_closest_to_mid_is_optimal(poses8):
    """Its objective |tau - mid|^2 is not beaten by SLSQP from the barycentric start."""
    rng = np.random.default_rng(8)
    A = poses8['box'][:30]
    w = gravity_wrench(rng, len(A))
    qp = statics.distribute_tensions(A, w, T_MIN, 3000.0, method='closest_to_mid')
    bary = statics.distribute_tensions(A, w, T_MIN, 3000.0)
    mid = 0.5 * (T_MIN + 3000.0)
    compared = 0
    for A_p, w_p, tau, start, ok in zip(A, w, qp.tensions, bary.tensions, qp.feasible):
        if not ok:
            continue
        res = scipy.optimize.minimize(
            lambda t: np.sum((t - mid) ** 2), start, jac=lambda t: 2 * (t - mid),
            method='SLSQP', bounds=[(T_MIN, 3000.0)] * 8,
            constraints=[{'type': 'eq', 'fun': lambda t, A_p=A_p, w_p=w_p: A_p @ t - w_p}],
            options={'ftol': 1e-12, 'maxiter': 500})
        ours = np.sum((tau - mid) ** 2)
        assert ours <= res.fun * (1 + 1e-6) + 1e-6
        compared += 1
    assert compared >= 10


@pytest.mark.parametrize('m', [7, 10])
def test_other_cable_counts(m):
    rng = np.random.default_rng(100 + m)
    A = np.concatenate([box_family(rng, 250, m), random_family(rng, 100, m)])
    fc = statics.force_closure(A)
    lp = statics.force_closure_lp(A)
    print(f'\nm = {m}: closed {fc.closed.sum()}, not closed {(~fc.closed).sum()}, '
          f'disagreements {np.sum(fc.closed != lp)}')
    assert np.array_equal(fc.closed, lp)
    assert fc.closed.sum() >= 20 and (~fc.closed).sum() >= 20
    assert np.all((fc.margin >= -1) & (fc.margin <= 1))
    w = gravity_wrench(rng, len(A))
    td = statics.distribute_tensions(A, w, T_MIN, 3000.0)
    assert td.method == 'closest_to_mid'
    f = td.feasible
    assert np.array_equal(f, statics.wrench_feasible_lp(A, w, T_MIN, 3000.0))
    assert f.sum() >= 20
    tau = td.tensions[f]
    assert np.all(_residual(A[f], tau, w[f]) <= 1e-9)
    assert np.all(tau >= T_MIN - 1e-9) and np.all(tau <= 3000.0 + 1e-9)
    with pytest.raises(ValueError, match='method'):
        statics.distribute_tensions(A[:1], w[:1], T_MIN, 3000.0, method='barycentric')


def test_null_space_margin_general_dimension():
    """m = 10 (d = 4): the LDP / qhull margin is basis-invariant and has the closure sign."""
    rng = np.random.default_rng(9)
    A = box_family(rng, 60, 10)
    fc = statics.force_closure(A)
    for A_p, got in zip(A, fc.margin):
        N = scipy.linalg.null_space(A_p)
        Q, _ = np.linalg.qr(rng.normal(size=(4, 4)))
        assert statics.null_space_margin(N @ Q) == pytest.approx(got, abs=1e-8)
    # the margin is at least the value of any unit direction (it is a maximum)
    for A_p, got in zip(A, fc.margin):
        N = scipy.linalg.null_space(A_p)
        rows = N / np.linalg.norm(N, axis=1, keepdims=True)
        lam = rng.normal(size=(4, 2000))
        lam /= np.linalg.norm(lam, axis=0)
        assert np.max(np.min(rows @ lam, axis=0)) <= got + 1e-9


# ----------------------------------------------------------------------------------------
# Shapes and bad input
# ----------------------------------------------------------------------------------------

def test_batch_shapes(poses8):
    A = poses8['thesis'][:6]
    fc = statics.force_closure(A[0])
    assert fc.margin.shape == () and fc.rank.shape == ()
    assert statics.force_closure_lp(A[0]).shape == ()
    assert statics.force_closure_thesis(A[0]).shape == ()
    grid = A.reshape(2, 3, 6, 8)
    assert statics.force_closure(grid).margin.shape == (2, 3)
    w = np.concatenate([WEIGHT_N, np.zeros(3)])
    td = statics.distribute_tensions(grid, w, T_MIN, 3000.0)
    assert td.tensions.shape == (2, 3, 8) and td.feasible.shape == (2, 3)
    np.testing.assert_array_equal(td.feasible.ravel(),
                                  statics.distribute_tensions(A, w, T_MIN, 3000.0).feasible)
    one = statics.distribute_tensions(A[0], w, np.full(8, T_MIN), 3000.0)
    assert one.tensions.shape == (8,) and one.feasible.shape == ()
    empty = statics.distribute_tensions(np.zeros((0, 6, 8)), w, T_MIN, 3000.0)
    assert empty.tensions.shape == (0, 8)
    assert statics.force_closure(np.zeros((0, 6, 8))).margin.shape == (0,)


def test_bad_input_raises(poses8):
    A = poses8['box'][0]
    w = np.concatenate([WEIGHT_N, np.zeros(3)])
    bad_A = A.copy()
    bad_A[2, 3] = np.nan
    inf_A = A.copy()
    inf_A[0, 0] = np.inf
    for func in (statics.force_closure, statics.force_closure_lp, statics.force_closure_thesis):
        with pytest.raises(ValueError, match='A: contains NaN'):
            func(bad_A)
        with pytest.raises(ValueError, match='A: contains NaN or inf'):
            func(inf_A)
        with pytest.raises(ValueError, match=r'A: expected shape \(\.\.\., 6, m\)'):
            func(A[:5])
        with pytest.raises(ValueError, match='A: expected shape'):
            func(np.ones(8))
        with pytest.raises(ValueError, match='A: expected an array'):
            func('not a matrix')
    with pytest.raises(ValueError, match='rank_tolerance'):
        statics.force_closure(A, rank_tolerance=-1.0)
    for func in (statics.distribute_tensions, statics.wrench_feasible_lp):
        with pytest.raises(ValueError, match='A: contains NaN'):
            func(bad_A, w, T_MIN, 3000.0)
        with pytest.raises(ValueError, match='wrench_external: contains NaN'):
            func(A, np.full(6, np.nan), T_MIN, 3000.0)
        with pytest.raises(ValueError, match=r'wrench_external: expected shape \(\.\.\., 6\)'):
            func(A, w[:3], T_MIN, 3000.0)
        with pytest.raises(ValueError, match='tension_min: exceeds tension_max'):
            func(A, w, 100.0, 50.0)
        with pytest.raises(ValueError, match='tension_max: contains NaN'):
            func(A, w, T_MIN, np.nan)
        with pytest.raises(ValueError, match='tension_min: expected a scalar or shape'):
            func(A, w, np.ones(7), 3000.0)
        with pytest.raises(ValueError, match='do not broadcast'):
            func(poses8['box'][:3], np.zeros((2, 6)), T_MIN, 3000.0)
    with pytest.raises(ValueError, match='method'):
        statics.distribute_tensions(A, w, T_MIN, 3000.0, method='simplex')


def test_infeasible_gives_nan(poses8):
    A = poses8['thesis'][:20]
    w = np.concatenate([WEIGHT_N, np.zeros(3)])
    td = statics.distribute_tensions(A, w, T_MIN, 11.0)   # far too weak for 294 N
    assert not np.any(td.feasible) and np.all(np.isnan(td.tensions))
    assert not np.any(statics.wrench_feasible_lp(A, w, T_MIN, 11.0))
