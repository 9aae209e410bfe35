"""Exact minimum distance between two line segments (the cores of two capsules), vectorised.

The clearance of capsules i and j is eps_ij = delta_ij - (rho_i + rho_j), delta_ij the
minimum distance of the two core segments (thesis section 3.5, with erratum 6). Points are in
metres, all four in one common frame (any frame: the result does not depend on it); the
segment parameters xi_i, xi_j in [0, 1] are dimensionless. `segment_distance` is the
vectorised entry point; `segment_distance_kernel` is the same algorithm as a scalar numba
function, with the same operation order, for use inside other numba code. Notation, method
and accuracy: doc/design.md §4.1 (test/test_segments.py).
"""
from __future__ import annotations

import dataclasses

import numba
import numpy as np

__all__ = [
    'SegmentProximity',
    'segment_proximity',
    'segment_distance',
    'segment_distance_kernel',
]

_ARG_NAMES = ('start_i', 'end_i', 'start_j', 'end_j')


@dataclasses.dataclass(frozen=True, eq=False)
class SegmentProximity:
    """Closest points of two segments s_i = [A_i, B_i] and s_j = [A_j, B_j] (thesis 3.5).

    All arrays are read-only, float64, with the broadcast leading shape `...` of the inputs;
    lengths in metres in the common frame of the inputs.

    distance:  (...)    delta_ij = |P_j - P_i| >= 0, m
    xi_i:      (...)    in [0, 1], P_i = A_i + xi_i (B_i - A_i)
    xi_j:      (...)    in [0, 1], P_j = A_j + xi_j (B_j - A_j)
    closest_i: (..., 3) P_i, m
    closest_j: (..., 3) P_j, m
    """

    distance: np.ndarray
    xi_i: np.ndarray
    xi_j: np.ndarray
    closest_i: np.ndarray
    closest_j: np.ndarray

    @property
    def vector(self) -> np.ndarray:
        """(..., 3) d_ij = P_j - P_i (from s_i to s_j), m; |vector| == distance."""
        return self.closest_j - self.closest_i


# ---------------------------------------------------------------------------------------------
# input checking


def _as_points(function: str, name: str, value) -> np.ndarray:
    """`value` as a float64 array of shape (..., 3), or ValueError naming the argument."""
    try:
        array = np.asarray(value)
    except Exception as error:  # ragged nested lists and the like
        raise ValueError(f'{function}: {name} is not an array of points ({error})') from None
    if array.dtype.kind not in 'fiuO':
        raise ValueError(
            f'{function}: {name} must be real numbers, got dtype {array.dtype}')
    try:
        array = array.astype(np.float64, copy=False)
    except (TypeError, ValueError) as error:
        raise ValueError(f'{function}: {name} must be real numbers ({error})') from None
    if array.ndim == 0 or array.shape[-1] != 3:
        raise ValueError(
            f'{function}: {name} must have shape (..., 3), got shape {array.shape}')
    if not np.all(np.isfinite(array)):
        raise ValueError(f'{function}: {name} contains NaN or inf')
    return array


def _checked(function: str, points) -> list[np.ndarray]:
    """The four inputs converted and broadcast to one shape (..., 3)."""
    arrays = [_as_points(function, name, value) for name, value in zip(_ARG_NAMES, points)]
    try:
        shape = np.broadcast_shapes(*(a.shape for a in arrays))
    except ValueError:
        shapes = ', '.join(f'{n} {a.shape}' for n, a in zip(_ARG_NAMES, arrays))
        raise ValueError(f'{function}: shapes are not broadcastable: {shapes}') from None
    return [np.broadcast_to(a, shape) for a in arrays]


# ---------------------------------------------------------------------------------------------
# numpy path. Dot and cross products are written out component by component, in the same order
# as in the numba kernel below, so that both give bit-identical results (numpy's sum/einsum may
# reorder the additions).


def _project(px, py, pz, cx, cy, cz, vx, vy, vz, vv):
    """Parameter in [0, 1] of the point of segment [C, C + v] closest to P; 0 if v == 0."""
    dot = (px - cx) * vx + (py - cy) * vy + (pz - cz) * vz
    positive = vv > 0.0
    return np.clip(np.where(positive, dot / np.where(positive, vv, 1.0), 0.0), 0.0, 1.0)


def _solve(start_i, end_i, start_j, end_j):
    """(xi_i, xi_j) of the closest pair, arrays of the broadcast leading shape."""
    ax, ay, az = start_i[..., 0], start_i[..., 1], start_i[..., 2]
    cx, cy, cz = start_j[..., 0], start_j[..., 1], start_j[..., 2]
    ux, uy, uz = end_i[..., 0] - ax, end_i[..., 1] - ay, end_i[..., 2] - az      # v_i
    vx, vy, vz = end_j[..., 0] - cx, end_j[..., 1] - cy, end_j[..., 2] - cz      # v_j
    wx, wy, wz = cx - ax, cy - ay, cz - az                                       # a_ij
    uu = ux * ux + uy * uy + uz * uz
    vv = vx * vx + vy * vy + vz * vz

    def on_i(s):
        return ax + s * ux, ay + s * uy, az + s * uz

    def on_j(t):
        return cx + t * vx, cy + t * vy, cz + t * vz

    def squared(s, t):
        pix, piy, piz = on_i(s)
        pjx, pjy, pjz = on_j(t)
        dx, dy, dz = pjx - pix, pjy - piy, pjz - piz
        return dx * dx + dy * dy + dz * dz

    zero = np.zeros_like(uu)
    one = np.ones_like(uu)
    # Candidates 1-4: an endpoint of one segment against the other segment.
    t1 = _project(*on_i(zero), cx, cy, cz, vx, vy, vz, vv)
    t2 = _project(*on_i(one), cx, cy, cz, vx, vy, vz, vv)
    s3 = _project(*on_j(zero), ax, ay, az, ux, uy, uz, uu)
    s4 = _project(*on_j(one), ax, ay, az, ux, uy, uz, uu)
    # Candidate 5: common perpendicular, xi_i = ((a_ij x v_j) . n) / |n|^2, n = v_i x v_j.
    nx, ny, nz = uy * vz - uz * vy, uz * vx - ux * vz, ux * vy - uy * vx
    mx, my, mz = wy * vz - wz * vy, wz * vx - wx * vz, wx * vy - wy * vx
    nn = nx * nx + ny * ny + nz * nz
    mn = mx * nx + my * ny + mz * nz
    positive = nn > 0.0
    with np.errstate(over='ignore'):  # a huge ratio (almost parallel) is clamped anyway
        s5 = np.clip(np.where(positive, mn / np.where(positive, nn, 1.0), 0.0), 0.0, 1.0)
    t5 = _project(*on_i(s5), cx, cy, cz, vx, vy, vz, vv)
    s5 = _project(*on_j(t5), ax, ay, az, ux, uy, uz, uu)

    s_all = np.stack([zero, one, s3, s4, s5])
    t_all = np.stack([t1, t2, zero, one, t5])
    d_all = np.stack([squared(s, t) for s, t in zip(s_all, t_all)])
    best = np.argmin(d_all, axis=0)[np.newaxis]  # first minimum, as in the kernel
    xi_i = np.take_along_axis(s_all, best, axis=0)[0]
    xi_j = np.take_along_axis(t_all, best, axis=0)[0]
    return xi_i, xi_j


def _frozen(array: np.ndarray) -> np.ndarray:
    array = np.array(array, dtype=np.float64, order='C')  # own copy, never a view
    array.setflags(write=False)
    return array


def segment_proximity(start_i, end_i, start_j, end_j) -> SegmentProximity:
    """Minimum distance and closest points of segments s_i = [A_i, B_i], s_j = [A_j, B_j].

    start_i, end_i, start_j, end_j: A_i, B_i, A_j, B_j, array-likes of shape (..., 3) that
    broadcast together (e.g. one (3,) segment against an (n, 3) batch), converted to float64;
    metres, all in one common frame. Zero-length segments (A == B) are allowed.

    Returns a `SegmentProximity` with leading shape the broadcast shape `...`. Fully
    vectorised (no Python loop over the batch). When several closest pairs exist (parallel
    overlapping segments) one valid pair is returned.

    Raises ValueError (before computing anything) if an input is not real, has a last
    dimension other than 3, contains NaN or inf, or the shapes do not broadcast.
    """
    start_i, end_i, start_j, end_j = _checked('segment_proximity', (start_i, end_i, start_j, end_j))
    xi_i, xi_j = _solve(start_i, end_i, start_j, end_j)
    closest_i = start_i + xi_i[..., np.newaxis] * (end_i - start_i)
    closest_j = start_j + xi_j[..., np.newaxis] * (end_j - start_j)
    d = closest_j - closest_i
    # Same summation order as in _solve, so this equals the selected candidate's distance.
    distance = np.sqrt(d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1] + d[..., 2] * d[..., 2])
    return SegmentProximity(
        distance=_frozen(distance), xi_i=_frozen(xi_i), xi_j=_frozen(xi_j),
        closest_i=_frozen(closest_i), closest_j=_frozen(closest_j))


def segment_distance(start_i, end_i, start_j, end_j) -> np.ndarray:
    """delta_ij only (m), shape `...`: same inputs, semantics and errors as segment_proximity
    and bit-identical to its `distance`; skips building the closest-point arrays."""
    start_i, end_i, start_j, end_j = _checked('segment_distance', (start_i, end_i, start_j, end_j))
    xi_i, xi_j = _solve(start_i, end_i, start_j, end_j)
    d = (start_j + xi_j[..., np.newaxis] * (end_j - start_j)
         - (start_i + xi_i[..., np.newaxis] * (end_i - start_i)))
    return np.sqrt(d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1] + d[..., 2] * d[..., 2])


# ---------------------------------------------------------------------------------------------
# numba path: the same algorithm on scalars, for other numba code (inlined there).


@numba.njit(cache=False, fastmath=False, inline='always', error_model='numpy')
def _project_kernel(px, py, pz, cx, cy, cz, vx, vy, vz, vv):
    dot = (px - cx) * vx + (py - cy) * vy + (pz - cz) * vz
    t = dot / vv if vv > 0.0 else 0.0
    return min(max(t, 0.0), 1.0)


@numba.njit(cache=False, fastmath=False, inline='always', error_model='numpy')
def _squared_kernel(ax, ay, az, ux, uy, uz, cx, cy, cz, vx, vy, vz, s, t):
    dx = (cx + t * vx) - (ax + s * ux)
    dy = (cy + t * vy) - (ay + s * uy)
    dz = (cz + t * vz) - (az + s * uz)
    return dx * dx + dy * dy + dz * dz


@numba.njit(cache=False, fastmath=False, inline='always', error_model='numpy')
def segment_distance_kernel(ax, ay, az, bx, by, bz, cx, cy, cz, dx, dy, dz):
    """Scalar numba kernel: (distance, xi_i, xi_j) of segments [A, B] (= s_i) and [C, D]
    (= s_j), coordinates in metres in one common frame; the same algorithm and operation
    order as `segment_proximity`, so the results agree with it to the last bit in practice
    (tested to 1e-12). Inputs must be finite; nothing is checked here (speed).
    P_i = A + xi_i (B - A), P_j = C + xi_j (D - C), distance = |P_j - P_i|."""
    ux, uy, uz = bx - ax, by - ay, bz - az
    vx, vy, vz = dx - cx, dy - cy, dz - cz
    wx, wy, wz = cx - ax, cy - ay, cz - az
    uu = ux * ux + uy * uy + uz * uz
    vv = vx * vx + vy * vy + vz * vz

    # candidate 1: xi_i = 0
    best_s = 0.0
    best_t = _project_kernel(ax + 0.0 * ux, ay + 0.0 * uy, az + 0.0 * uz,
                             cx, cy, cz, vx, vy, vz, vv)
    best = _squared_kernel(ax, ay, az, ux, uy, uz, cx, cy, cz, vx, vy, vz, best_s, best_t)
    # candidate 2: xi_i = 1
    t = _project_kernel(ax + 1.0 * ux, ay + 1.0 * uy, az + 1.0 * uz,
                        cx, cy, cz, vx, vy, vz, vv)
    q = _squared_kernel(ax, ay, az, ux, uy, uz, cx, cy, cz, vx, vy, vz, 1.0, t)
    if q < best:
        best, best_s, best_t = q, 1.0, t
    # candidate 3: xi_j = 0
    s = _project_kernel(cx + 0.0 * vx, cy + 0.0 * vy, cz + 0.0 * vz,
                        ax, ay, az, ux, uy, uz, uu)
    q = _squared_kernel(ax, ay, az, ux, uy, uz, cx, cy, cz, vx, vy, vz, s, 0.0)
    if q < best:
        best, best_s, best_t = q, s, 0.0
    # candidate 4: xi_j = 1
    s = _project_kernel(cx + 1.0 * vx, cy + 1.0 * vy, cz + 1.0 * vz,
                        ax, ay, az, ux, uy, uz, uu)
    q = _squared_kernel(ax, ay, az, ux, uy, uz, cx, cy, cz, vx, vy, vz, s, 1.0)
    if q < best:
        best, best_s, best_t = q, s, 1.0
    # candidate 5: common perpendicular, then two exact projections
    nx, ny, nz = uy * vz - uz * vy, uz * vx - ux * vz, ux * vy - uy * vx
    mx, my, mz = wy * vz - wz * vy, wz * vx - wx * vz, wx * vy - wy * vx
    nn = nx * nx + ny * ny + nz * nz
    mn = mx * nx + my * ny + mz * nz
    s = mn / nn if nn > 0.0 else 0.0
    s = min(max(s, 0.0), 1.0)
    t = _project_kernel(ax + s * ux, ay + s * uy, az + s * uz, cx, cy, cz, vx, vy, vz, vv)
    s = _project_kernel(cx + t * vx, cy + t * vy, cz + t * vz, ax, ay, az, ux, uy, uz, uu)
    q = _squared_kernel(ax, ay, az, ux, uy, uz, cx, cy, cz, vx, vy, vz, s, t)
    if q < best:
        best, best_s, best_t = q, s, t
    return np.sqrt(best), best_s, best_t
