"""Tests of cdpm_twin.model.segments against independent references.

References:
  * brute force: for both directions, the distance from a point of one segment to the other
    segment (exact 1-D projection) is minimised over the point's parameter by a grid and a
    vectorised golden-section search down to a bracket below 1e-16, together with the grid
    values and the four endpoint-to-segment distances. The squared distance is convex in
    (xi_i, xi_j), so its partial minimum over xi_j is convex in xi_i and the grid minimum
    brackets a minimiser; the search converges to the global minimum.
  * python-fcl: the distance of two capsules of radius 0 (spheres for zero-length segments).
"""
import time

import fcl
import numba
import numpy as np
import pytest

from cdpm_twin.model.segments import (SegmentProximity, segment_distance,
                                      segment_distance_kernel, segment_proximity)

CASES_PER_KIND = 1100
BRUTE_FORCE_TOLERANCE_M = 1e-9      # the requirement
FCL_TOLERANCE_M = 1e-12              # measured: about 7e-14 m
FCL_NEAR_PARALLEL_TOLERANCE_M = 1e-6  # measured: about 3e-7 m (fcl's own error)
GOLDEN = (np.sqrt(5.0) - 1.0) / 2.0


# ---------------------------------------------------------------------------------------------
# case generation


def _unit(rng, n):
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def _perpendicular(rng, u):
    p = np.cross(u, rng.normal(size=u.shape))
    return p / np.linalg.norm(p, axis=1, keepdims=True)


def _column(x):
    return x[:, np.newaxis]


def _generate(seed=20200601):
    """dict kind -> (A_i, B_i, A_j, B_j, scale), each (n, 3) / (n,); scales 0.01 m .. 100 m."""
    rng = np.random.default_rng(seed)
    n = CASES_PER_KIND

    def scales():
        return 10.0 ** rng.uniform(-2.0, 2.0, n)

    def origins(scale):
        # Mostly near the segments' own scale; a fifth far from the origin (up to 100 m), as a
        # small capsule of the manipulator would be in the world frame.
        o = _column(scale) * rng.uniform(-1.0, 1.0, (n, 3))
        far = rng.random(n) < 0.2
        o[far] = rng.uniform(-100.0, 100.0, (far.sum(), 3))
        return o

    def lengths(scale):
        return _column(scale * rng.uniform(0.05, 1.0, n))

    def maybe_swap(a_i, b_i, a_j, b_j):
        """Randomly reverse either segment and swap the roles of i and j."""
        r = rng.random((3, n, 1)) < 0.5
        a_i, b_i = np.where(r[0], b_i, a_i), np.where(r[0], a_i, b_i)
        a_j, b_j = np.where(r[1], b_j, a_j), np.where(r[1], a_j, b_j)
        return (np.where(r[2], a_j, a_i), np.where(r[2], b_j, b_i),
                np.where(r[2], a_i, a_j), np.where(r[2], b_i, b_j))

    cases = {}

    s = scales()
    o = origins(s)
    cases['general'] = (*(o + _column(s) * rng.uniform(-1, 1, (n, 3)) for _ in range(4)), s)

    for kind, sign in (('parallel', 1.0), ('anti_parallel', -1.0)):
        s = scales()
        a_i = origins(s)
        u = _unit(rng, n)
        p = _perpendicular(rng, u)
        l1, l2 = lengths(s), lengths(s)
        b_i = a_i + l1 * u
        a_j = a_i + _column(s) * (_column(rng.uniform(-1.5, 1.5, n)) * u
                                  + _column(rng.uniform(0.0, 1.0, n)) * p)
        cases[kind] = (a_i, b_i, a_j, a_j + sign * l2 * u, s)

    s = scales()
    a_i = origins(s)
    u = _unit(rng, n)
    l1, l2 = lengths(s), lengths(s)
    a_j = a_i + _column(rng.uniform(0.0, 1.0, n)) * l1 * u      # A_j inside s_i
    cases['collinear_overlapping'] = (
        *maybe_swap(a_i, a_i + l1 * u, a_j,
                    a_j + np.where(rng.random((n, 1)) < 0.5, 1, -1) * l2 * u),
        s)

    s = scales()
    a_i = origins(s)
    u = _unit(rng, n)
    l1, l2 = lengths(s), lengths(s)
    gap = _column(s * 10.0 ** rng.uniform(-3.0, 0.0, n))
    a_j = a_i + l1 * u + gap * u
    cases['collinear_disjoint'] = (*maybe_swap(a_i, a_i + l1 * u, a_j, a_j + l2 * u), s)

    s = scales()
    x = origins(s)
    u, w = _unit(rng, n), _unit(rng, n)
    l1, l2 = lengths(s), lengths(s)
    f1, f2 = rng.uniform(0.0, 1.0, (2, n, 1))
    # A tenth are T-junctions or shared endpoints (the common point is an endpoint).
    f1[rng.random(n) < 0.1] = 0.0
    f2[rng.random(n) < 0.1] = 1.0
    cases['crossing'] = (x - f1 * l1 * u, x + (1 - f1) * l1 * u,
                         x - f2 * l2 * w, x + (1 - f2) * l2 * w, s)

    s = scales()
    o = origins(s)
    a_i, b_i, a_j = (o + _column(s) * rng.uniform(-1, 1, (n, 3)) for _ in range(3))
    cases['one_zero_length'] = (*maybe_swap(a_i, b_i, a_j, a_j.copy()), s)

    s = scales()
    o = origins(s)
    a_i, a_j = (o + _column(s) * rng.uniform(-1, 1, (n, 3)) for _ in range(2))
    cases['both_zero_length'] = (a_i, a_i.copy(), a_j, a_j.copy(), s)

    def near_parallel_directions():
        theta = _column(10.0 ** rng.uniform(-9.0, -6.0, n))
        u = _unit(rng, n)
        w = np.cos(theta) * u + np.sin(theta) * _perpendicular(rng, u)
        return u, w / np.linalg.norm(w, axis=1, keepdims=True)

    s = scales()
    a_i = origins(s)
    u, w = near_parallel_directions()
    p = _perpendicular(rng, u)
    l1, l2 = lengths(s), lengths(s)
    # Offsets along the segments anywhere in [-1.5, 1.5] scale; sideways from 1e-9 to 1 scale.
    a_j = a_i + _column(s) * (_column(rng.uniform(-1.5, 1.5, n)) * u
                              + _column(10.0 ** rng.uniform(-9.0, 0.0, n)) * p)
    cases['near_parallel'] = (*maybe_swap(a_i, a_i + l1 * u, a_j, a_j + l2 * w), s)

    # The hardest: nearly parallel and crossing inside both segments (distance 0), where the
    # endpoints are a distance of order angle * length away from the other segment.
    s = scales()
    x = origins(s)
    u, w = near_parallel_directions()
    l1, l2 = lengths(s), lengths(s)
    f1, f2 = rng.uniform(0.05, 0.95, (2, n, 1))
    cases['near_parallel_crossing'] = (
        *maybe_swap(x - f1 * l1 * u, x + (1 - f1) * l1 * u,
                    x - f2 * l2 * w, x + (1 - f2) * l2 * w),
        s)
    return cases


@pytest.fixture(scope='module')
def cases():
    """kind -> (A_i, B_i, A_j, B_j, scale) and 'all' -> the concatenation plus kind labels."""
    by_kind = _generate()
    kinds = np.concatenate([[k] * len(v[4]) for k, v in by_kind.items()])
    stacked = tuple(np.concatenate([v[c] for v in by_kind.values()]) for c in range(5))
    return by_kind, stacked, kinds


# ---------------------------------------------------------------------------------------------
# brute-force reference (independent code: einsum, linalg.norm, golden section)


def _point_to_segment(p, a, b):
    """Distance (m) from points p (..., 3) to segments [a, b] (..., 3)."""
    v = b - a
    vv = np.einsum('...k,...k->...', v, v)
    dot = np.einsum('...k,...k->...', p - a, v)
    t = np.clip(np.divide(dot, vv, out=np.zeros_like(dot), where=vv > 0), 0.0, 1.0)
    return np.linalg.norm(p - (a + t[..., np.newaxis] * v), axis=-1)


def _brute_force_one_direction(a_i, b_i, a_j, b_j, grid=32, iterations=80):
    """min over xi of distance(a_i + xi (b_i - a_i), s_j): grid, then golden section."""
    v = b_i - a_i

    def f(xi):
        return _point_to_segment(a_i + xi[:, np.newaxis] * v, a_j, b_j)

    xs = np.linspace(0.0, 1.0, grid + 1)
    points = a_i[:, np.newaxis] + xs[np.newaxis, :, np.newaxis] * v[:, np.newaxis]
    values = _point_to_segment(points, a_j[:, np.newaxis], b_j[:, np.newaxis])
    k = np.argmin(values, axis=1)
    best = values[np.arange(len(k)), k]
    lo, hi = xs[np.maximum(k - 1, 0)], xs[np.minimum(k + 1, grid)]
    c, d = hi - GOLDEN * (hi - lo), lo + GOLDEN * (hi - lo)
    fc, fd = f(c), f(d)
    for _ in range(iterations):   # (0.618^80) * 1/16 < 1e-17: below the spacing of doubles
        left = fc < fd            # the minimum is in [lo, d]
        hi = np.where(left, d, hi)
        lo = np.where(left, lo, c)
        new = np.where(left, hi - GOLDEN * (hi - lo), lo + GOLDEN * (hi - lo))
        fnew = f(new)
        c, d, fc, fd = (np.where(left, new, d), np.where(left, c, new),
                        np.where(left, fnew, fd), np.where(left, fc, fnew))
        best = np.minimum(best, fnew)
    return np.minimum(best, np.minimum(fc, fd))


def brute_force_distance(a_i, b_i, a_j, b_j):
    endpoints = np.min([_point_to_segment(a_i, a_j, b_j), _point_to_segment(b_i, a_j, b_j),
                        _point_to_segment(a_j, a_i, b_i), _point_to_segment(b_j, a_i, b_i)],
                       axis=0)
    return np.minimum.reduce([endpoints,
                              _brute_force_one_direction(a_i, b_i, a_j, b_j),
                              _brute_force_one_direction(a_j, b_j, a_i, b_i)])


def test_brute_force_reference_sanity():
    """The reference itself on hand-computed cases."""
    a = np.array([[0., 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0]])
    b = np.array([[1., 0, 0], [1, 0, 0], [1, 0, 0], [0, 0, 0]])
    c = np.array([[0.5, -1, 2], [2, 0, 0], [0.3, 1, 0], [3, 4, 0]])
    d = np.array([[0.5, 1, 2], [3, 0, 0], [0.7, 1, 0], [3, 4, 0]])
    np.testing.assert_allclose(brute_force_distance(a, b, c, d), [2, 1, 1, 5], atol=1e-14)


# ---------------------------------------------------------------------------------------------
# 1. accuracy against brute force and fcl


def test_against_brute_force(cases):
    by_kind, (a_i, b_i, a_j, b_j, scale), kinds = cases
    assert len(scale) >= 10_000
    t0 = time.perf_counter()
    got = segment_proximity(a_i, b_i, a_j, b_j)
    elapsed = time.perf_counter() - t0
    ref = brute_force_distance(a_i, b_i, a_j, b_j)
    error = np.abs(got.distance - ref)
    print(f'\n{len(scale)} cases, segment_proximity {elapsed * 1e3:.1f} ms; '
          f'largest |distance - brute force| = {error.max():.3e} m')
    for kind in by_kind:
        m = kinds == kind
        print(f'  {kind:24s} max error {error[m].max():.3e} m   '
              '(relative to coordinate size '
              f'{np.max(error[m] / _size(a_i, b_i, a_j, b_j)[m]):.2e})')
    assert error.max() <= BRUTE_FORCE_TOLERANCE_M
    # Far tighter in practice: a few ulps of the coordinates; keeps regressions visible.
    assert np.all(error <= 1e-13 * _size(a_i, b_i, a_j, b_j))
    # The distance-only path is the same computation.
    np.testing.assert_array_equal(segment_distance(a_i, b_i, a_j, b_j), got.distance)


def _size(*points):
    """Largest coordinate magnitude per case (m), at least 1e-2 m."""
    return np.maximum(np.max([np.abs(p).max(axis=-1) for p in points], axis=0), 1e-2)


def _fcl_object(a, b):
    v = b - a
    length = float(np.linalg.norm(v))
    if length == 0.0:
        return fcl.CollisionObject(fcl.Sphere(0.0), fcl.Transform(np.eye(3), a))
    z = v / length
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    rotation = np.column_stack([x, np.cross(z, x), z])   # capsule axis is the local z axis
    return fcl.CollisionObject(fcl.Capsule(0.0, length), fcl.Transform(rotation, (a + b) / 2))


def test_against_fcl(cases):
    """fcl's capsule-capsule distance, 100 cases of every kind. fcl is exact to ~1e-13 m except
    for nearly parallel segments, where it loses accuracy (measured up to ~3e-7 m, always too
    large: it returns a valid but not closest pair); there it is only an upper bound."""
    by_kind, (a_i, b_i, a_j, b_j, _scale), kinds = cases
    rng = np.random.default_rng(7)
    chosen = np.concatenate([rng.choice(np.flatnonzero(kinds == kind), size=1000 // len(by_kind),
                                        replace=False) for kind in by_kind])
    got = segment_distance(a_i[chosen], b_i[chosen], a_j[chosen], b_j[chosen])
    request = fcl.DistanceRequest()
    theirs = np.empty(len(chosen))
    for n, k in enumerate(chosen):
        result = fcl.DistanceResult()
        theirs[n] = fcl.distance(_fcl_object(a_i[k], b_i[k]), _fcl_object(a_j[k], b_j[k]),
                                 request, result)
    # fcl reports touching (distance 0) capsules as in collision, with a distance <= 0.
    theirs = np.maximum(theirs, 0.0)
    error = np.abs(got - theirs)
    near_parallel = np.char.startswith(kinds[chosen], 'near_parallel')
    print(f'\nfcl (radius-0 capsules), {len(chosen)} cases: largest |distance - fcl| = '
          f'{error[~near_parallel].max():.3e} m, nearly parallel ones '
          f'{error[near_parallel].max():.3e} m')
    assert error[~near_parallel].max() <= FCL_TOLERANCE_M
    assert error[near_parallel].max() <= FCL_NEAR_PARALLEL_TOLERANCE_M
    assert np.all(got <= theirs + 1e-12)


# ---------------------------------------------------------------------------------------------
# 2. consistency of the outputs


def test_consistency(cases):
    by_kind, (a_i, b_i, a_j, b_j, scale), kinds = cases
    got = segment_proximity(a_i, b_i, a_j, b_j)
    assert isinstance(got, SegmentProximity)
    assert got.distance.shape == got.xi_i.shape == got.xi_j.shape == scale.shape
    assert got.closest_i.shape == got.closest_j.shape == got.vector.shape == a_i.shape
    for array in (got.distance, got.xi_i, got.xi_j, got.closest_i, got.closest_j):
        assert array.dtype == np.float64 and not array.flags.writeable
    assert np.all((got.xi_i >= 0) & (got.xi_i <= 1) & (got.xi_j >= 0) & (got.xi_j <= 1))
    size = _size(a_i, b_i, a_j, b_j)[:, np.newaxis]
    assert np.all(np.abs(got.closest_i - (a_i + got.xi_i[:, None] * (b_i - a_i))) <= 1e-15 * size)
    assert np.all(np.abs(got.closest_j - (a_j + got.xi_j[:, None] * (b_j - a_j))) <= 1e-15 * size)
    np.testing.assert_allclose(np.linalg.norm(got.vector, axis=-1), got.distance,
                               rtol=1e-14, atol=1e-300)
    assert np.all(got.distance >= 0)
    # Exactly (up to rounding of the inputs) zero for crossing and collinear overlapping ones.
    for kind in ('crossing', 'near_parallel_crossing', 'collinear_overlapping'):
        m = kinds == kind
        assert np.all(got.distance[m] <= 1e-13 * size[m, 0]), kind
    # Both zero-length: the distance of the two points.
    m = kinds == 'both_zero_length'
    np.testing.assert_allclose(got.distance[m], np.linalg.norm(a_j[m] - a_i[m], axis=-1),
                               rtol=1e-15)


def test_symmetries(cases):
    """Swapping the segments, or reversing one, leaves the distance unchanged; swapping flips
    the vector."""
    _by_kind, (a_i, b_i, a_j, b_j, _scale), _kinds = cases
    d = segment_distance(a_i, b_i, a_j, b_j)
    size = _size(a_i, b_i, a_j, b_j)
    for other in (segment_distance(a_j, b_j, a_i, b_i), segment_distance(b_i, a_i, a_j, b_j),
                  segment_distance(a_i, b_i, b_j, a_j)):
        assert np.all(np.abs(other - d) <= 1e-13 * size)


def test_hand_cases():
    pts = segment_proximity
    # Skew perpendicular: closest points in the interior.
    r = pts([0, 0, 0], [2, 0, 0], [1, -1, 3], [1, 1, 3])
    assert r.distance == 3.0 and r.xi_i == 0.5 and r.xi_j == 0.5
    np.testing.assert_array_equal(r.vector, [0, 0, 3])
    # Parallel overlapping: distance 1, a valid pair.
    r = pts([0, 0, 0], [4, 0, 0], [1, 1, 0], [2, 1, 0])
    assert r.distance == 1.0
    np.testing.assert_allclose(r.vector, [0, 1, 0])
    # Collinear disjoint.
    r = pts([0, 0, 0], [1, 0, 0], [3, 0, 0], [2, 0, 0])
    assert (r.distance, r.xi_i, r.xi_j) == (1.0, 1.0, 1.0)
    # Crossing: the common point.
    r = pts([-1, 0, 0], [1, 0, 0], [0, -2, 0], [0, 2, 0])
    assert r.distance == 0.0
    np.testing.assert_array_equal(r.closest_i, [0, 0, 0])
    # Zero-length against segment and against zero-length.
    r = pts([5, 5, 0], [5, 5, 0], [0, 0, 0], [10, 0, 0])
    assert (r.distance, r.xi_i, r.xi_j) == (5.0, 0.0, 0.5)
    r = pts([1, 2, 3], [1, 2, 3], [1, 2, 5], [1, 2, 5])
    assert (r.distance, r.xi_i, r.xi_j) == (2.0, 0.0, 0.0)
    # One segment against a batch by broadcasting; plain lists and ints accepted.
    r = pts([0, 0, 0], [1, 0, 0], [[0, 1, 0], [0, 2, 0], [5, 0, 0]],
            [[1, 1, 0], [1, 2, 0], [6, 0, 0]])
    np.testing.assert_array_equal(r.distance, [1, 2, 4])
    # Leading batch dimensions are kept.
    p = np.random.default_rng(3).normal(size=(4, 2, 5, 3))
    r = pts(*p)
    assert r.distance.shape == (2, 5) and r.closest_j.shape == (2, 5, 3)
    np.testing.assert_allclose(r.distance, brute_force_distance(*(x.reshape(-1, 3) for x in p))
                               .reshape(2, 5), atol=1e-14)


# ---------------------------------------------------------------------------------------------
# 3. numba kernel


@numba.njit(cache=False)
def _kernel_batch(a_i, b_i, a_j, b_j):
    """Calls the kernel from other numba code, as the collision model will."""
    n = a_i.shape[0]
    out = np.empty((n, 3))
    for k in range(n):
        out[k, 0], out[k, 1], out[k, 2] = segment_distance_kernel(
            a_i[k, 0], a_i[k, 1], a_i[k, 2], b_i[k, 0], b_i[k, 1], b_i[k, 2],
            a_j[k, 0], a_j[k, 1], a_j[k, 2], b_j[k, 0], b_j[k, 1], b_j[k, 2])
    return out


def test_numba_kernel_matches_numpy(cases):
    _by_kind, (a_i, b_i, a_j, b_j, _scale), _kinds = cases
    got = segment_proximity(a_i, b_i, a_j, b_j)
    kernel = _kernel_batch(a_i, b_i, a_j, b_j)
    for column, name in zip(kernel.T, ('distance', 'xi_i', 'xi_j')):
        difference = np.abs(column - getattr(got, name))
        print(f'\nnumba vs numpy largest |difference| in {name}: {difference.max():.3e}')
        assert difference.max() <= 1e-12, name
    # Also callable directly from Python.
    for k in range(0, len(a_i), 997):
        d, s, t = segment_distance_kernel(*a_i[k], *b_i[k], *a_j[k], *b_j[k])
        assert abs(d - got.distance[k]) <= 1e-12
        assert abs(s - got.xi_i[k]) <= 1e-12 and abs(t - got.xi_j[k]) <= 1e-12


def test_compiled_squared_distance_matches_numpy(cases):
    """kernels.segment_distance (the branch-free form every per-pose kernel uses for the
    clearances) against the numpy reference, on the same cases: its square root equals the
    reference distance."""
    from cdpm_twin.kernels.segment_distance import segment_squared_distance
    _by_kind, (a_i, b_i, a_j, b_j, _scale), _kinds = cases
    got = segment_proximity(a_i, b_i, a_j, b_j)
    squared = _squared_batch(segment_squared_distance, a_i, b_i, a_j, b_j)
    assert np.max(np.abs(np.sqrt(squared) - got.distance)) <= 1e-12


def _squared_batch(function, a_i, b_i, a_j, b_j):
    out = np.empty(len(a_i))
    for k in range(len(a_i)):
        out[k] = function(*a_i[k], *b_i[k], *a_j[k], *b_j[k])
    return out


# ---------------------------------------------------------------------------------------------
# 4. bad input


GOOD = ([0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [1.0, 1.0, 0.0])


@pytest.mark.parametrize('function', [segment_proximity, segment_distance])
@pytest.mark.parametrize('position', range(4))
@pytest.mark.parametrize('bad, message', [
    ([0.0, np.nan, 0.0], 'contains NaN or inf'),
    ([np.inf, 0.0, 0.0], 'contains NaN or inf'),
    ([[0.0, 0.0, 0.0], [0.0, -np.inf, 0.0]], 'contains NaN or inf'),
    ([0.0, 0.0], r'shape \(\.\.\., 3\), got shape \(2,\)'),
    ([0.0, 0.0, 0.0, 0.0], r'shape \(\.\.\., 3\), got shape \(4,\)'),
    (np.zeros((3, 2)), r'shape \(\.\.\., 3\), got shape \(3, 2\)'),
    (1.0, r'shape \(\.\.\., 3\), got shape \(\)'),
    (['a', 'b', 'c'], 'must be real numbers'),
    ([1j, 0, 0], 'must be real numbers'),
    ([[0.0, 0.0, 0.0], [1.0, 0.0]], 'not an array of points'),
])
def test_bad_input(function, position, bad, message):
    args = list(GOOD)
    args[position] = bad
    name = ('start_i', 'end_i', 'start_j', 'end_j')[position]
    with pytest.raises(ValueError, match=f'{function.__name__}: {name} .*{message}'):
        function(*args)


def test_not_broadcastable():
    with pytest.raises(ValueError, match='segment_proximity: shapes are not broadcastable: '
                       r'start_i \(2, 3\), end_i \(3,\), start_j \(4, 3\), end_j \(3,\)'):
        segment_proximity(np.zeros((2, 3)), GOOD[1], np.zeros((4, 3)), GOOD[3])
