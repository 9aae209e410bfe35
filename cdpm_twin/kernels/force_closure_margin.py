"""The force-closure margin of a 2-D null space, compiled (numba): `statics.sector_margin` of
the null-space rows n_k (8 rows, two coordinates each), used by `fast_check` (rows of Q from
the QR of A^T) and `motion_figures` (rows of V from the SVD of A): the margin does not depend
on which orthonormal basis of the null space gives the rows.
"""
from __future__ import annotations

import math

import numba

from ..model.tolerances import ZERO_ROW_TOLERANCE

_JIT = dict(cache=True, fastmath=False, error_model='numpy', nogil=True)
_INLINE = dict(_JIT, inline='always')


@numba.njit(**_INLINE)
def sort_ascending(values, n):
    """values[:n] sorted in place (insertion sort: a few values; np.sort compiles slowly)."""
    for j in range(1, n):
        key = values[j]
        i = j - 1
        while i >= 0 and values[i] > key:
            values[i + 1] = values[i]
            i -= 1
        values[i + 1] = key


@numba.njit(**_INLINE)
def largest_gap(theta, n):
    """(gap, start) of the largest gap between neighbouring angles theta[:n] (rad, sorted
    ascending) on the circle: the gap and the angle it starts at, the first one on ties in
    the order theta[1] - theta[0], ..., theta[n-1] - theta[n-2], then the wrap-around (as
    np.argmax over np.diff(theta, append=theta[0] + 2 pi) in `motion_bounds`)."""
    gap = theta[1] - theta[0]
    start = theta[0]
    for k in range(1, n - 1):
        if theta[k + 1] - theta[k] > gap:
            gap = theta[k + 1] - theta[k]
            start = theta[k]
    if theta[0] + 2.0 * math.pi - theta[n - 1] > gap:
        gap = theta[0] + 2.0 * math.pi - theta[n - 1]
        start = theta[n - 1]
    return gap, start


@numba.njit(**_JIT)
def sector_margin(Q, theta):
    """statics.sector_margin of the null-space rows n_k = Q[k, 6:8]; theta (8,) scratch.
    (Row norms compared squared: only the 1e-10 zero-row test uses them.)"""
    norm2_max = 0.0
    k_max = 0
    for k in range(8):
        nrm2 = Q[k, 6] * Q[k, 6] + Q[k, 7] * Q[k, 7]
        if nrm2 > norm2_max:
            norm2_max = nrm2
            k_max = k
    reference = math.atan2(Q[k_max, 7], Q[k_max, 6])
    any_zero = False
    for k in range(8):
        if Q[k, 6] * Q[k, 6] + Q[k, 7] * Q[k, 7] <= ZERO_ROW_TOLERANCE ** 2 * norm2_max:
            any_zero = True
            theta[k] = reference
        else:
            theta[k] = math.atan2(Q[k, 7], Q[k, 6])
    sort_ascending(theta, 8)
    gap, _start = largest_gap(theta, 8)
    margin = -math.cos(0.5 * gap)
    if any_zero:
        margin = min(margin, 0.0)
    return margin
