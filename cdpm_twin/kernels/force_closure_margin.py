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
    for j in range(1, 8):
        key = theta[j]
        i = j - 1
        while i >= 0 and theta[i] > key:
            theta[i + 1] = theta[i]
            i -= 1
        theta[i + 1] = key
    gap = theta[0] + 2.0 * math.pi - theta[7]
    for k in range(7):
        gap = max(gap, theta[k + 1] - theta[k])
    margin = -math.cos(0.5 * gap)
    if any_zero:
        margin = min(margin, 0.0)
    return margin
