"""Statics of the cable-driven platform: force closure and tension distribution.

Conventions (doc/design.md §3, §5): u_i = (A_i - B_i) / |A_i - B_i| points from the platform
anchor toward the frame, b_i = B_i - O2 (m), A = -[u_i ; b_i x u_i] (6, m); a wrench is
[force (N); moment about O2 (N m)] in the world frame CS1, equilibrium w_ext = A tau, tau >= 0
the tensions (N). Every function takes a batch (A of shape (..., 6, m); (6, m) gives 0-d
results); m = 8 has vectorised fast paths, other m per-pose solvers (NNLS / qhull / LP).
Entry points: `force_closure` (the exact test and its margin), `distribute_tensions`, and the
references `force_closure_lp`, `wrench_feasible_lp` and `force_closure_thesis` (necessary
only, erratum 1).
"""
from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from .tolerances import (CONSTRAINT_TOLERANCE, DEGENERATE_AREA_TOLERANCE, LDP_INFEASIBLE_RESIDUAL,
                         LDP_POLISH_TOLERANCE, LP_CLOSURE_THRESHOLD, MARGIN_NOISE,
                         PARALLEL_TOLERANCE, RANK_TOLERANCE, THESIS_ZERO, WRENCH_RANGE_TOLERANCE,
                         ZERO_ROW_TOLERANCE)

# scipy.optimize and scipy.spatial are imported where used (NNLS fallback, LP references,
# hull of eq. 2.3.3): at module level they were ~1 s of every node's start-up

WRENCH_DIM = 6

# Poses per chunk in the vectorised polygon code: bounds the (chunk, 112, 8) work arrays to a
# few tens of MB.
_POLYGON_CHUNK = 4096


# ----------------------------------------------------------------------------------------
# Results
# ----------------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class ForceClosure:
    """Force-closure verdict of a batch of poses.

    margin: (...) float, dimensionless, in [-1, 1]; > 0 iff force-closed. For rank-6 poses it
        is max over unit lambda of min_k (n_k . lambda) / |n_k|, n_k the rows of an orthonormal
        null-space basis N of A (a zero row counts as the value 0). It depends only on null(A),
        not on the basis. m = 8: cos(W / 2), W the angular width of the smallest sector holding
        all row directions. Rank < 6 or m <= 6 (no redundancy): -1. Values within rounding
        noise of 0 are returned as exactly 0 (see `force_closure`).
    rank: (...) int, numerical rank of A (relative tolerance, see `force_closure`).
    """

    margin: np.ndarray
    rank: np.ndarray

    @property
    def closed(self) -> np.ndarray:
        """(...) bool: force-closed (margin > 0)."""
        return np.asarray(self.margin > 0)


@dataclasses.dataclass(frozen=True)
class TensionDistribution:
    """Cable tensions that balance an external wrench.

    tensions: (..., m) N; NaN where infeasible.
    feasible: (...) bool: tension_min <= tau <= tension_max and A tau = w_ext were achieved.
    method: 'barycentric' (Mikelsons, m = 8 and rank 6), 'closest_to_mid' (least-distance QP),
        or 'barycentric+closest_to_mid' when a batch needed both.
    """

    tensions: np.ndarray
    feasible: np.ndarray
    method: str


# ----------------------------------------------------------------------------------------
# Input checks
# ----------------------------------------------------------------------------------------

def _float_array(value: Any, name: str) -> np.ndarray:
    try:
        array = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(
            f'{name}: expected an array of numbers, got {type(value).__name__}') from None
    if not np.all(np.isfinite(array)):
        raise ValueError(f'{name}: contains NaN or inf')
    return array


def _check_structure_matrix(A: Any, name: str = 'A') -> np.ndarray:
    array = _float_array(A, name)
    if array.ndim < 2 or array.shape[-2] != WRENCH_DIM or array.shape[-1] < 1:
        raise ValueError(f'{name}: expected shape (..., 6, m) with m >= 1, got {array.shape}')
    return array


def _check_tolerance(value: Any, name: str) -> float:
    try:
        tol = float(value)
    except (TypeError, ValueError):
        raise ValueError(f'{name}: expected a number, got {value!r}') from None
    if not np.isfinite(tol) or tol <= 0 or tol >= 1:
        raise ValueError(f'{name}: must be finite and in (0, 1), got {value!r}')
    return tol


def _check_wrench_problem(A, wrench_external, tension_min, tension_max):
    """Validated float arrays broadcast to a common batch: A (P, 6, m), w (P, 6),
    tmin/tmax (P, m), and the batch shape."""
    A = _check_structure_matrix(A)
    m = A.shape[-1]
    w = _float_array(wrench_external, 'wrench_external')
    if w.ndim < 1 or w.shape[-1] != WRENCH_DIM:
        raise ValueError(f'wrench_external: expected shape (..., 6), got {w.shape}')
    bounds = []
    for name, value in (('tension_min', tension_min), ('tension_max', tension_max)):
        t = _float_array(value, name)
        if t.ndim == 0:
            t = np.full(m, float(t))
        if t.shape[-1] not in (1, m):
            raise ValueError(f'{name}: expected a scalar or shape (..., {m}), got {t.shape}')
        t = np.broadcast_to(t, t.shape[:-1] + (m,))
        bounds.append(t)
    tmin, tmax = bounds
    try:
        batch = np.broadcast_shapes(A.shape[:-2], w.shape[:-1], tmin.shape[:-1], tmax.shape[:-1])
    except ValueError:
        raise ValueError(
            f'A {A.shape}, wrench_external {w.shape}, tension_min {tmin.shape} and tension_max '
            f'{tmax.shape} do not broadcast to one batch') from None
    if np.any(tmin > tmax):
        raise ValueError('tension_min: exceeds tension_max for some cable')
    count = int(np.prod(batch))
    A = np.broadcast_to(A, batch + A.shape[-2:]).reshape(count, WRENCH_DIM, m)
    w = np.broadcast_to(w, batch + (WRENCH_DIM,)).reshape(count, WRENCH_DIM)
    tmin = np.broadcast_to(tmin, batch + (m,)).reshape(count, m)
    tmax = np.broadcast_to(tmax, batch + (m,)).reshape(count, m)
    return A, w, tmin, tmax, batch


# ----------------------------------------------------------------------------------------
# Linear algebra helpers
# ----------------------------------------------------------------------------------------

def structure_matrix(unit_vectors: Any, anchor_offsets: Any) -> np.ndarray:
    """A = -[u; b x u] (thesis eq. 3.3.10), shape (..., 6, m).

    unit_vectors: (..., m, 3) u_i, unit, from anchor B_i toward frame point A_i (world frame).
    anchor_offsets: (..., m, 3) b_i = B_i - O2 (m, world frame).
    """
    u = _float_array(unit_vectors, 'unit_vectors')
    b = _float_array(anchor_offsets, 'anchor_offsets')
    if u.ndim < 2 or u.shape[-1] != 3:
        raise ValueError(f'unit_vectors: expected shape (..., m, 3), got {u.shape}')
    if b.ndim < 2 or b.shape[-1] != 3:
        raise ValueError(f'anchor_offsets: expected shape (..., m, 3), got {b.shape}')
    u, b = np.broadcast_arrays(u, b)
    return -np.concatenate([u, np.cross(b, u)], axis=-1).swapaxes(-1, -2)


def _rank(singular_values: np.ndarray, rank_tolerance: float) -> np.ndarray:
    """Numerical rank: singular values above rank_tolerance * the largest one (relative,
    because A's force rows are dimensionless and its moment rows are in metres)."""
    s_max = singular_values[..., :1]
    return np.sum(singular_values > rank_tolerance * s_max, axis=-1) * (s_max[..., 0] > 0)


def _svd_batch(A: np.ndarray):
    """Full SVD of (P, 6, m): U (P, 6, 6), s (P, min(6, m)), Vh (P, m, m)."""
    return np.linalg.svd(A, full_matrices=True)


def _pseudo_inverse_rank6(U, s, Vh):
    """A^+ of rank-6 (P, 6, m) matrices from their SVD: (P, m, 6)."""
    return np.einsum('pkm,pk,pjk->pmj', Vh[:, :WRENCH_DIM, :], 1.0 / s, U)


# ----------------------------------------------------------------------------------------
# Force closure
# ----------------------------------------------------------------------------------------

def sector_margin(N: Any) -> np.ndarray:
    """Force-closure margin of a 2-D null space, vectorised: (..., m, 2) -> (...).

    N: a basis of null(A) whose m rows n_k are the cables' null-space directions (any basis
    gives the right sign; an orthonormal one gives the basis-invariant value). Returns
    max over unit lambda of min_k (n_k . lambda) / |n_k| = -cos(G / 2) = cos(W / 2), where G
    is the largest circular gap between consecutive row angles and W = 2 pi - G the width of
    the smallest sector holding every row direction. Rows with |n_k| below 1e-10 of the
    largest row count as the value 0, so they cap the margin at 0.
    """
    N = np.asarray(N, dtype=float)
    x, y = N[..., 0], N[..., 1]
    norm = np.hypot(x, y)
    zero = norm <= ZERO_ROW_TOLERANCE * np.max(norm, axis=-1, keepdims=True)
    theta = np.arctan2(y, x)
    # A zero row has no direction; give it the angle of the longest row so it opens no gap.
    reference = np.take_along_axis(theta, np.argmax(norm, axis=-1)[..., None], axis=-1)
    theta = np.sort(np.where(zero, reference, theta), axis=-1)
    wrap = theta[..., 0] + 2.0 * np.pi - theta[..., -1]
    gap = np.maximum(np.max(np.diff(theta, axis=-1), axis=-1, initial=0.0), wrap)
    margin = -np.cos(0.5 * gap)
    return np.where(np.any(zero, axis=-1), np.minimum(margin, 0.0), margin)


def _least_distance(G: np.ndarray, h: np.ndarray):
    """Least-distance programming (Lawson & Hanson, ch. 23): min |x| s.t. G x >= h.

    Solved exactly with one NNLS: u = argmin_{u >= 0} |[G^T; h^T] u - e|, r = residual;
    r = 0 means infeasible, else x = -r[:n] / r[n]. Returns (x or None).
    """
    n = G.shape[1]
    if np.all(h <= 0):
        return np.zeros(n)
    scale = float(np.max(np.abs(h)))
    E = np.vstack([G.T, h[None, :] / scale])
    f = np.zeros(n + 1)
    f[n] = 1.0
    import scipy.optimize
    u, rnorm = scipy.optimize.nnls(E, f, maxiter=50 * (G.shape[0] + n + 1))
    if rnorm <= LDP_INFEASIBLE_RESIDUAL:
        return None
    r = E @ u - f
    x = -r[:n] / r[n]
    # Polish on the active set (u_j > 0): the optimum is the minimum-norm solution of
    # G_J x = h_J; this removes the error amplified by dividing by the small r[n].
    active = u > 0
    if np.any(active):
        polished = np.linalg.lstsq(G[active], h[active] / scale, rcond=None)[0]
        if np.all(G @ polished >= h / scale - LDP_POLISH_TOLERANCE * max(1.0, float(np.linalg.norm(polished)))):
            x = polished
    return x * scale


def null_space_margin(N: Any) -> float:
    """Force-closure margin of one null space of any dimension d: (m, d) -> float.

    Same quantity as `sector_margin`: max over unit lambda of min_k (n_k . lambda) / |n_k|,
    i.e. the signed distance of the origin from the convex hull C of the unit row directions
    n_k / |n_k|:
    * origin outside C (closed): margin = 1 / min{|lambda| : n_hat lambda >= 1} > 0, computed by
      least-distance programming (`_least_distance`, one NNLS);
    * origin inside C: margin = -(distance from the origin to the boundary of C), the largest
      qhull facet offset (<= 0); 0 when C is not full-dimensional (the origin is then on its
      boundary).
    d = 1: +1 when all rows share a strict sign, -1 when both signs occur. Zero rows (below
    1e-10 of the longest) count as the value 0 and cap the margin at 0. d = 0: -1.
    """
    N = np.asarray(N, dtype=float)
    if N.ndim != 2:
        raise ValueError(f'N: expected shape (m, d), got {N.shape}')
    if N.shape[1] == 0 or N.shape[0] == 0:
        return -1.0
    norm = np.linalg.norm(N, axis=1)
    zero = norm <= ZERO_ROW_TOLERANCE * np.max(norm)
    directions = N[~zero] / norm[~zero, None]
    cap = 0.0 if np.any(zero) else 1.0
    if N.shape[1] == 1:
        signs = np.sign(directions[:, 0])
        margin = 1.0 if (np.all(signs > 0) or np.all(signs < 0)) else -1.0
        return min(margin, cap)
    lam = _least_distance(directions, np.ones(directions.shape[0]))
    if lam is not None:
        # The objective at the LDP direction: a certified lower bound, equal to the maximum
        # up to rounding.
        value = float(np.min(directions @ lam)) / float(np.linalg.norm(lam))
        if value > 0:
            return min(value, cap)
    try:
        import scipy.spatial
        hull = scipy.spatial.ConvexHull(directions)
    except scipy.spatial.QhullError:
        return 0.0  # C lower-dimensional: the origin (in C) lies on its boundary
    # qhull facets: normal . x + offset <= 0 inside, |normal| = 1; origin inside => offset <= 0.
    return min(float(np.max(hull.equations[:, -1])), 0.0)


def _closure_margin_d1(null_vectors: np.ndarray) -> np.ndarray:
    """m = 7, rank 6, vectorised: (P, 7) null vectors -> margin in {-1, 0, 1}."""
    norm = np.abs(null_vectors)
    zero = norm <= ZERO_ROW_TOLERANCE * np.max(norm, axis=-1, keepdims=True)
    positive = np.all((null_vectors > 0) | zero, axis=-1)
    negative = np.all((null_vectors < 0) | zero, axis=-1)
    margin = np.where(positive | negative, 1.0, -1.0)
    return np.where(np.any(zero, axis=-1), np.minimum(margin, 0.0), margin)


def force_closure(A: Any, rank_tolerance: float = RANK_TOLERANCE) -> ForceClosure:
    """Exact force-closure test of structure matrices A (..., 6, m).

    A pose is force-closed iff rank(A) = 6 and some tau > 0 (every component) has A tau = 0:
    the cables can then resist any external wrench. The rank counts singular values above
    rank_tolerance times the largest (relative). With N an orthonormal basis of null(A) from
    the same batched SVD, the margin (see `ForceClosure`) is computed by:
    * m = 8 (null space 2-D): `sector_margin`, fully vectorised;
    * m = 7 (null space 1-D): +1 if the null vector has one strict sign, -1 otherwise;
    * m >= 9: `null_space_margin` per pose (least-distance NNLS; qhull when not closed).
    Rank < 6 (or m <= 6): margin = -1. Margins with |margin| <= 1e-12 sigma_1 / sigma_6 are
    rounding noise of the null-space basis and are returned as exactly 0 (not closed): exact
    boundary poses, such as the thesis manipulator unrotated with its lower cables
    horizontal, would otherwise flip on the last bit.
    """
    A = _check_structure_matrix(A)
    tol = _check_tolerance(rank_tolerance, 'rank_tolerance')
    batch, m = A.shape[:-2], A.shape[-1]
    flat = A.reshape(-1, WRENCH_DIM, m)
    count = flat.shape[0]
    margin = np.full(count, -1.0)
    rank = np.zeros(count, dtype=int)
    if count:
        _U, s, Vh = _svd_batch(flat)
        rank = _rank(s, tol)
        full = rank == WRENCH_DIM
        if m == 8:
            null_rows = Vh[:, WRENCH_DIM:, :].swapaxes(-1, -2)   # (P, 8, 2)
            margin = np.where(full, sector_margin(null_rows), -1.0)
        elif m == 7:
            margin = np.where(full, _closure_margin_d1(Vh[:, WRENCH_DIM, :]), -1.0)
        elif m > 8:
            for p in np.flatnonzero(full):
                margin[p] = null_space_margin(Vh[p, WRENCH_DIM:, :].T)
        if m > WRENCH_DIM:
            # Exact-boundary poses (e.g. the thesis manipulator unrotated with cables 5-8
            # horizontal, margin exactly 0) come out as +-1e-16: treat margins within the
            # null-space rounding error (~ eps * condition number) as 0, i.e. not closed.
            condition = s[:, 0] / np.where(full, s[:, WRENCH_DIM - 1], 1.0)
            noise = MARGIN_NOISE * condition
            margin = np.where(full & (np.abs(margin) <= noise), 0.0, margin)
    return ForceClosure(margin=margin.reshape(batch), rank=rank.reshape(batch))


def force_closure_lp(A: Any, rank_tolerance: float = RANK_TOLERANCE) -> np.ndarray:
    """Reference force-closure test, one HiGHS LP per pose (slow): (..., 6, m) -> (...) bool.

    Closed iff rank(A) = 6 (np.linalg.matrix_rank, singular values above rank_tolerance times
    the largest) and the LP  max t  s.t.  A tau = 0, sum(tau) = 1, tau_k >= t  (tau, t free)
    is feasible with optimum t > 1e-12 (`LP_CLOSURE_THRESHOLD`). Raises RuntimeError if
    HiGHS reports anything but optimal or infeasible.
    """
    A = _check_structure_matrix(A)
    tol = _check_tolerance(rank_tolerance, 'rank_tolerance')
    batch, m = A.shape[:-2], A.shape[-1]
    flat = A.reshape(-1, WRENCH_DIM, m)
    closed = np.zeros(flat.shape[0], dtype=bool)
    c = np.zeros(m + 1)
    c[-1] = -1.0                                   # maximise t
    a_ub = np.hstack([-np.eye(m), np.ones((m, 1))])  # t - tau_k <= 0
    import scipy.optimize
    b_ub = np.zeros(m)
    b_eq = np.zeros(WRENCH_DIM + 1)
    b_eq[-1] = 1.0
    for p, A_p in enumerate(flat):
        s_max = np.linalg.norm(A_p, 2)
        if s_max == 0 or np.linalg.matrix_rank(A_p, tol=tol * s_max) < WRENCH_DIM:
            continue
        a_eq = np.zeros((WRENCH_DIM + 1, m + 1))
        a_eq[:WRENCH_DIM, :m] = A_p
        a_eq[WRENCH_DIM, :m] = 1.0
        result = scipy.optimize.linprog(c, A_ub=a_ub, b_ub=b_ub, A_eq=a_eq, b_eq=b_eq,
                                        bounds=[(None, None)] * (m + 1), method='highs')
        if result.status == 2:
            continue
        if result.status != 0:
            raise RuntimeError(f'force_closure_lp: pose {p}: HiGHS: {result.message}')
        closed[p] = -result.fun > LP_CLOSURE_THRESHOLD
    return closed.reshape(batch)


def force_closure_thesis(A: Any, rank_tolerance: float = RANK_TOLERANCE) -> np.ndarray:
    """The thesis's eq. 2.3.3, kept for comparison: (..., 6, m) -> (...) bool.

    True iff rank(A) = 6 and every ROW of A has a strictly negative and a strictly positive
    entry (entries below 1e-12 of the largest |entry| of their row count as 0). It is only
    NECESSARY for force closure (erratum 1): a row a_i with a_i . tau = 0 for some tau > 0
    must have both signs, but both signs in every row do not give a common tau.
    Do not use it as a closure test.
    """
    A = _check_structure_matrix(A)
    tol = _check_tolerance(rank_tolerance, 'rank_tolerance')
    if A.size == 0:
        return np.zeros(A.shape[:-2], dtype=bool)
    rank = _rank(np.linalg.svd(A, compute_uv=False), tol)
    # rounding noise must not create a sign: entries tiny against their row count as 0
    row_scale = np.max(np.abs(A), axis=-1, keepdims=True)
    A = np.where(np.abs(A) <= THESIS_ZERO * row_scale, 0.0, A)
    mixed = np.all((A.min(axis=-1) < 0) & (A.max(axis=-1) > 0), axis=-1)
    return np.asarray((rank == WRENCH_DIM) & mixed)


# ----------------------------------------------------------------------------------------
# Tension distribution
# ----------------------------------------------------------------------------------------

def _slab_pairs(m: int):
    """Row pairs (a, b), a < b, each with its 4 bound choices: index arrays (4 C(m,2),) of
    rows a, b and flags 'upper bound of a', 'upper bound of b'. m = 8: 112 candidate vertices
    (the 120 pairs of 16 lines minus the 8 parallel pairs lo_k / hi_k)."""
    a, b = np.triu_indices(m, k=1)
    a, b = np.repeat(a, 4), np.repeat(b, 4)
    upper_a = np.tile([False, False, True, True], a.size // 4)
    upper_b = np.tile([False, True, False, True], a.size // 4)
    return a, b, upper_a, upper_b


_SLAB_PAIRS_8 = _slab_pairs(8)


def _pair_vertices(N: np.ndarray, lo: np.ndarray, hi: np.ndarray):
    """Candidate vertices of the polygon {v : lo <= N v <= hi}: the intersections of every
    pair of boundary lines n_a . v = c_a, n_b . v = c_b (c = lo or hi), by Cramer's rule.

    N (P, m, 2), lo, hi (P, m) -> vertices (P, Q, 2) and a mask (P, Q) of non-parallel pairs.
    """
    a, b, upper_a, upper_b = _SLAB_PAIRS_8 if N.shape[1] == 8 else _slab_pairs(N.shape[1])
    na, nb = N[:, a], N[:, b]
    ca = np.where(upper_a, hi[:, a], lo[:, a])
    cb = np.where(upper_b, hi[:, b], lo[:, b])
    det = na[..., 0] * nb[..., 1] - na[..., 1] * nb[..., 0]
    scale = np.hypot(na[..., 0], na[..., 1]) * np.hypot(nb[..., 0], nb[..., 1])
    ok = np.abs(det) > PARALLEL_TOLERANCE * scale
    det = np.where(ok, det, 1.0)
    vx = (ca * nb[..., 1] - cb * na[..., 1]) / det
    vy = (na[..., 0] * cb - nb[..., 0] * ca) / det
    return np.stack([vx, vy], axis=-1), ok


def _inside_slabs(N, V, lo, hi, tol):
    """(P, Q) mask: lo - tol <= N v <= hi + tol for every row, V (P, Q, 2), tol (P,)."""
    values = (N[:, None, :, 0] * V[:, :, None, 0]
              + N[:, None, :, 1] * V[:, :, None, 1])               # (P, Q, m)
    t = tol[:, None, None]
    inside = (values >= lo[:, None, :] - t) & (values <= hi[:, None, :] + t)
    return np.all(inside, axis=-1)


def _polygon_centroid(V: np.ndarray, valid: np.ndarray):
    """Area centroid of convex polygons given by unordered (possibly repeated) vertices.

    V (P, Q, 2), valid (P, Q) -> centroid (P, 2), any (P,). Vertices are sorted by angle around
    their mean and the shoelace formula is applied; invalid slots are replaced by the first
    sorted vertex, which adds only zero-length edges. A degenerate polygon (a point or a
    segment: |2 area| <= 1e-12 extent^2) gives the mean of its vertices.
    """
    count = np.sum(valid, axis=-1)
    mean = np.sum(np.where(valid[..., None], V, 0.0), axis=1) / np.maximum(count, 1)[:, None]
    rel = np.where(valid[..., None], V - mean[:, None, :], 0.0)
    angle = np.where(valid, np.arctan2(rel[..., 1], rel[..., 0]), np.inf)
    order = np.argsort(angle, axis=-1)
    rel = np.take_along_axis(rel, order[..., None], axis=1)
    valid_sorted = np.take_along_axis(valid, order, axis=1)
    rel = np.where(valid_sorted[..., None], rel, rel[:, :1, :])
    nxt = np.roll(rel, -1, axis=1)
    cross = rel[..., 0] * nxt[..., 1] - nxt[..., 0] * rel[..., 1]
    area2 = np.sum(cross, axis=-1)
    extent2 = np.max(np.sum(rel * rel, axis=-1), axis=-1)
    degenerate = np.abs(area2) <= DEGENERATE_AREA_TOLERANCE * extent2
    safe = np.where(degenerate, 1.0, 3.0 * area2)
    cx = np.sum((rel[..., 0] + nxt[..., 0]) * cross, axis=-1) / safe
    cy = np.sum((rel[..., 1] + nxt[..., 1]) * cross, axis=-1) / safe
    offset = np.where(degenerate[:, None], 0.0, np.stack([cx, cy], axis=-1))
    return mean + offset, count > 0


def _barycentric_chunk(A, w, tmin, tmax, U, s, Vh):
    """Mikelsons' barycentric tensions for rank-6, m = 8 poses (thesis eq. 2.2.2):
    tau = A^+ w + N lambda, lambda the area centroid of the feasible polygon
    {lambda : tmin - A^+ w <= N lambda <= tmax - A^+ w} (16 half-planes)."""
    pinv = _pseudo_inverse_rank6(U, s, Vh)                     # (P, 8, 6)
    N = Vh[:, WRENCH_DIM:, :].swapaxes(-1, -2)                 # (P, 8, 2), orthonormal
    tau_p = np.einsum('pmj,pj->pm', pinv, w)
    lo, hi = tmin - tau_p, tmax - tau_p
    tol = CONSTRAINT_TOLERANCE * np.maximum(
        1.0, np.maximum(np.max(np.abs(lo), axis=-1), np.max(np.abs(hi), axis=-1)))
    V, ok = _pair_vertices(N, lo, hi)
    valid = ok & _inside_slabs(N, V, lo, hi, tol)
    centroid, feasible = _polygon_centroid(V, valid)
    tau = tau_p + np.einsum('pmc,pc->pm', N, centroid)
    # One step of iterative refinement: the correction A^+ r is ~1e-13 N and restores
    # A tau = w to rounding level without moving tau off the polygon.
    tau = tau + np.einsum('pmj,pj->pm', pinv, w - np.einsum('pjm,pm->pj', A, tau))
    return tau, feasible


def _closest_to_mid(A_p, w_p, tmin_p, tmax_p, tol_rank):
    """One pose, any m and rank: tau minimising |tau - (tmin + tmax) / 2| subject to
    A tau = w, tmin <= tau <= tmax. With tau = A^+ w + N lambda (N orthonormal null basis)
    this is min |lambda - lambda_0| s.t. bounds, a least-distance problem solved exactly by
    one NNLS (`_least_distance`). Returns tau (m,) or None when infeasible."""
    m = A_p.shape[1]
    U, s, Vh = np.linalg.svd(A_p, full_matrices=True)
    r = int(_rank(s[None, :], tol_rank)[0])
    pinv = Vh[:r].T @ (U[:, :r].T / s[:r, None])
    tau_p = pinv @ w_p
    scale = max(1.0, float(np.max(np.abs(w_p))))
    if np.linalg.norm(A_p @ tau_p - w_p) > WRENCH_RANGE_TOLERANCE * scale:
        return None   # w not in the range of A: no tensions at all balance it
    N = Vh[r:].T                                   # (m, m - r)
    mid = 0.5 * (tmin_p + tmax_p)
    G = np.vstack([N, -N])
    h = np.concatenate([tmax_p - tau_p, tau_p - tmin_p])
    tol = CONSTRAINT_TOLERANCE * max(1.0, float(np.max(np.abs(h))))
    if N.shape[1] == 0:
        tau = tau_p
    else:
        lam0 = N.T @ (mid - tau_p)
        # mu = lambda - lambda_0:  G mu <= h - G lambda_0  <=>  (-G) mu >= G lambda_0 - h
        mu = _least_distance(-G, G @ lam0 - h)
        if mu is None:
            return None
        tau = tau_p + N @ (lam0 + mu)
        tau = tau + pinv @ (w_p - A_p @ tau)
    if np.any(tau < tmin_p - tol) or np.any(tau > tmax_p + tol):
        return None
    return tau


def distribute_tensions(A: Any, wrench_external: Any, tension_min: Any, tension_max: Any,
                        rank_tolerance: float = RANK_TOLERANCE, method: str = 'auto') -> TensionDistribution:
    """Cable tensions tau (N) with A tau = w_ext and tension_min <= tau <= tension_max.

    A: (..., 6, m) structure matrices; wrench_external: (..., 6) [N; N m about O2], world frame;
    tension_min, tension_max: scalars or (..., m) in N; all broadcast to one batch.
    method:
    * 'barycentric' (default for m = 8 and rank 6, vectorised): Mikelsons' approach (thesis
      eq. 2.2.2): tau = A^+ w + N lambda; the feasible lambda form a convex polygon of 16
      half-planes; its vertices are the pairwise line intersections satisfying every
      constraint (tolerance 1e-9 max(1 N, |bounds - A^+ w|)), and tau is taken at the area
      centroid (shoelace; a degenerate point or segment uses the mean of its vertices).
    * 'closest_to_mid' (default otherwise, per pose): the tau nearest (Euclidean) to
      (tmin + tmax) / 2, by least-distance programming (one NNLS, exact active set).
    * 'auto': 'barycentric' where it applies, 'closest_to_mid' elsewhere.
    Infeasible poses have feasible False and NaN tensions. Rank uses rank_tolerance relative
    to the largest singular value.
    """
    if method not in ('auto', 'barycentric', 'closest_to_mid'):
        raise ValueError(
            f"method: expected 'auto', 'barycentric' or 'closest_to_mid', got {method!r}")
    A, w, tmin, tmax, batch = _check_wrench_problem(A, wrench_external, tension_min, tension_max)
    tol_rank = _check_tolerance(rank_tolerance, 'rank_tolerance')
    count, m = A.shape[0], A.shape[-1]
    tensions = np.full((count, m), np.nan)
    feasible = np.zeros(count, dtype=bool)
    used = set()
    fast = np.zeros(count, dtype=bool)
    if m == 8 and method != 'closest_to_mid':
        for start in range(0, count, _POLYGON_CHUNK):
            part = slice(start, start + _POLYGON_CHUNK)
            U, s, Vh = _svd_batch(A[part])
            full = _rank(s, tol_rank) == WRENCH_DIM
            if not np.any(full):
                continue
            idx = np.flatnonzero(full) + start
            tau, ok = _barycentric_chunk(A[idx], w[idx], tmin[idx], tmax[idx],
                                         U[full], s[full], Vh[full])
            tensions[idx] = np.where(ok[:, None], tau, np.nan)
            feasible[idx] = ok
            fast[idx] = True
        if np.any(fast):
            used.add('barycentric')
    elif method == 'barycentric':
        raise ValueError(f"method: 'barycentric' needs m = 8 cables, got m = {m}")
    rest = np.flatnonzero(~fast)
    if method == 'barycentric' and rest.size:
        raise ValueError("method: 'barycentric' needs rank(A) = 6 for every pose")
    for p in rest:
        tau = _closest_to_mid(A[p], w[p], tmin[p], tmax[p], tol_rank)
        if tau is not None:
            tensions[p] = tau
            feasible[p] = True
    if rest.size:
        used.add('closest_to_mid')
    name = '+'.join(n for n in ('barycentric', 'closest_to_mid') if n in used) or 'barycentric'
    return TensionDistribution(tensions=tensions.reshape(batch + (m,)),
                               feasible=feasible.reshape(batch), method=name)


def wrench_feasible_lp(A: Any, wrench_external: Any, tension_min: Any,
                       tension_max: Any) -> np.ndarray:
    """Reference wrench feasibility, one HiGHS LP per pose (slow): (...) bool.

    Feasible iff some tau with tension_min <= tau <= tension_max has A tau = w_ext (LP with a
    zero objective; HiGHS's default feasibility tolerance 1e-7). Same arguments and
    broadcasting as `distribute_tensions`. Raises RuntimeError if HiGHS reports anything but
    optimal or infeasible.
    """
    A, w, tmin, tmax, batch = _check_wrench_problem(A, wrench_external, tension_min, tension_max)
    m = A.shape[-1]
    feasible = np.zeros(A.shape[0], dtype=bool)
    import scipy.optimize
    c = np.zeros(m)
    for p in range(A.shape[0]):
        result = scipy.optimize.linprog(c, A_eq=A[p], b_eq=w[p],
                                        bounds=list(zip(tmin[p], tmax[p])), method='highs')
        if result.status not in (0, 2):
            raise RuntimeError(f'wrench_feasible_lp: pose {p}: HiGHS: {result.message}')
        feasible[p] = result.status == 0
    return feasible.reshape(batch)
