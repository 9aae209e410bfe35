"""The scratch arrays of one thread of the per-pose check (`fast_check`): one tuple of arrays,
W_* the index of each, allocated once per thread and reused for every pose.
"""
from __future__ import annotations

import numba
import numpy as np

from .check_layout import N_VERTICES

_JIT = dict(cache=True, fastmath=False, error_model='numpy', nogil=True)
_INLINE = dict(_JIT, inline='always')


W_CAPS, W_OFFSETS, W_UNITS, W_M, W_Q, W_T, W_C, W_SVT, W_SVR, W_D, W_SOA = range(11)
W_VX, W_VY, W_OK, W_IDX, W_ANGLE, W_LO, W_HI, W_TAU, W_COL6, W_W, W_Y, W_R, W_THETA = \
    range(11, 24)


@numba.njit(**_JIT)
def make_work(n_caps, n_pairs):
    return (np.empty((n_caps, 6)),          # capsule core segments [start, end]
            np.empty((8, 3)),               # b_i = B_i - O2
            np.empty((8, 3)),               # u_i
            np.empty((8, 6)),               # A^T, then [R; 0]
            np.empty((8, 8)),               # Q
            np.empty((7, 7)),               # T
            np.empty((8, 8)),               # Jacobi columns / Cholesky scratch
            np.empty(8),                    # sigma(T)
            np.empty(8),                    # sigma(R)
            np.empty(8),                    # Jacobi norms / QR vector
            np.empty((12, n_pairs)),        # pair end points, structure of arrays
            np.empty(N_VERTICES),           # candidate vertices x
            np.empty(N_VERTICES),           # candidate vertices y
            np.empty(N_VERTICES),           # 1.0 where a candidate is a polygon vertex
            np.empty(N_VERTICES, dtype=np.int64),   # polygon vertex indices
            np.empty(N_VERTICES),           # their angles
            np.empty(8),                    # lo
            np.empty(8),                    # hi
            np.empty(8),                    # tau
            np.empty(8),                    # column 6 of J
            np.empty(6),                    # wrench
            np.empty(6),                    # triangular-solve vector
            np.empty(6),                    # residual
            np.empty(8))                    # row angles / norms
