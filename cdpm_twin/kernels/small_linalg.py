"""Small dense linear algebra of the per-pose check, compiled (numba): the Householder QR of
A^T (8 x 6), the one-sided Jacobi SVD of up to 8 columns (singular values only, as
`numpy.linalg.svd`'s, test_fast_check.py) and a Cholesky test of T^T T - s^2 I (a proof of
sigma_min(T) > s). Used by `fast_check`; the SIMD batch kernel has its own lane-wise forms
(`_batch_generated`).
"""
from __future__ import annotations

import math

import numba

from ..model.tolerances import JACOBI_MAX_SWEEPS, JACOBI_TOLERANCE2

_JIT = dict(cache=True, fastmath=False, error_model='numpy', nogil=True)
_INLINE = dict(_JIT, inline='always')


@numba.njit(**_JIT)
def householder_qr_8x6(M, Q, v):
    """In place: M (8, 6) becomes [R; 0] (R upper triangular in M[:6]); Q (8, 8) orthogonal
    with M_in = Q [R; 0]; v (8,) scratch."""
    for i in range(8):
        for j in range(8):
            Q[i, j] = 0.0
        Q[i, i] = 1.0
    for k in range(6):
        below = 0.0
        for i in range(k + 1, 8):
            below += M[i, k] * M[i, k]
        norm2 = M[k, k] * M[k, k] + below
        if norm2 == 0.0:
            continue
        norm = math.sqrt(norm2)
        alpha = -norm if M[k, k] >= 0.0 else norm
        v[k] = M[k, k] - alpha
        for i in range(k + 1, 8):
            v[i] = M[i, k]
        vv = v[k] * v[k] + below
        if vv == 0.0:
            continue
        beta = 2.0 / vv
        M[k, k] = alpha
        for i in range(k + 1, 8):
            M[i, k] = 0.0
        for j in range(k + 1, 6):
            dot = 0.0
            for i in range(k, 8):
                dot += v[i] * M[i, j]
            dot *= beta
            for i in range(k, 8):
                M[i, j] -= dot * v[i]
        for i in range(8):
            dot = 0.0
            for j in range(k, 8):
                dot += Q[i, j] * v[j]
            dot *= beta
            for j in range(k, 8):
                Q[i, j] -= dot * v[j]


@numba.njit(**_INLINE)
def jacobi_rotation(alpha, beta, gamma):
    """(c, s, t) of the Jacobi rotation that orthogonalises two columns with squared norms
    alpha, beta and inner product gamma; the identity (1, 0, 0) when they are orthogonal to
    |cos| <= 1e-15. Branch-free, so that the three rotations of a round overlap."""
    rotate = gamma * gamma > JACOBI_TOLERANCE2 * (alpha * beta)
    g = gamma if rotate else 1.0
    zeta = (beta - alpha) / (2.0 * g)
    t = 1.0 / (abs(zeta) + math.sqrt(1.0 + zeta * zeta))
    t = (-t if zeta < 0.0 else t) if rotate else 0.0
    c = 1.0 / math.sqrt(1.0 + t * t)
    return c, c * t, t, rotate


@numba.njit(**_INLINE)
def rotate_pair(C, p, q, c, s):
    for i in range(8):
        xp = C[p, i]
        xq = C[q, i]
        C[p, i] = c * xp - s * xq
        C[q, i] = s * xp + c * xq


@numba.njit(**_INLINE)
def dot8(C, p, q):
    acc = 0.0
    for i in range(8):
        acc += C[p, i] * C[q, i]
    return acc


@numba.njit(**_JIT)
def jacobi_singular_values(C, ncols, order, d, sv):
    """One-sided Jacobi on the columns C[0:ncols] (each column stored as a row of 8, zero
    padded) until every pair has |cos| <= 1e-15; singular values (the final column norms)
    into sv[:ncols], descending; d (8,) scratch. `order` lists the pairs in rounds of three
    disjoint pairs (round robin), processed together: their rotations are independent."""
    for sweep in range(JACOBI_MAX_SWEEPS):
        for j in range(ncols):
            d[j] = dot8(C, j, j)
        rotated = False
        for r in range(order.shape[0] // 3):
            p0, q0 = order[3 * r, 0], order[3 * r, 1]
            p1, q1 = order[3 * r + 1, 0], order[3 * r + 1, 1]
            p2, q2 = order[3 * r + 2, 0], order[3 * r + 2, 1]
            g0 = dot8(C, p0, q0)
            g1 = dot8(C, p1, q1)
            g2 = dot8(C, p2, q2)
            c0, s0, t0, r0 = jacobi_rotation(d[p0], d[q0], g0)
            c1, s1, t1, r1 = jacobi_rotation(d[p1], d[q1], g1)
            c2, s2, t2, r2 = jacobi_rotation(d[p2], d[q2], g2)
            if r0:
                rotate_pair(C, p0, q0, c0, s0)
                d[p0] -= t0 * g0
                d[q0] += t0 * g0
            if r1:
                rotate_pair(C, p1, q1, c1, s1)
                d[p1] -= t1 * g1
                d[q1] += t1 * g1
            if r2:
                rotate_pair(C, p2, q2, c2, s2)
                d[p2] -= t2 * g2
                d[q2] += t2 * g2
            rotated = rotated or r0 or r1 or r2
        if not rotated:
            break
    for j in range(ncols):
        sv[j] = math.sqrt(dot8(C, j, j))
    for j in range(1, ncols):
        key = sv[j]
        i = j - 1
        while i >= 0 and sv[i] < key:
            sv[i + 1] = sv[i]
            i -= 1
        sv[i + 1] = key


@numba.njit(**_JIT)
def load_columns(X, n, C):
    """C[j, :n] = column j of X (n x n), zero padded to 8."""
    for j in range(8):
        for i in range(8):
            C[j, i] = X[i, j] if (i < n and j < n) else 0.0


@numba.njit(**_JIT)
def gram_minus_shift_is_pd(T, shift2, G):
    """True when T^T T - shift2 I (T 7 x 7 upper triangular) is positive definite, i.e. a
    Cholesky factorisation succeeds; G (8, 8) scratch."""
    for i in range(7):
        for j in range(i + 1):
            acc = 0.0
            for k in range(j + 1):
                acc += T[k, i] * T[k, j]
            G[i, j] = acc
        G[i, i] -= shift2
    for j in range(7):
        diag = G[j, j]
        for k in range(j):
            diag -= G[j, k] * G[j, k]
        if not diag > 0.0:
            return False
        diag = math.sqrt(diag)
        G[j, j] = diag
        for i in range(j + 1, 7):
            acc = G[i, j]
            for k in range(j):
                acc -= G[i, k] * G[j, k]
            G[i, j] = acc / diag
    return True
