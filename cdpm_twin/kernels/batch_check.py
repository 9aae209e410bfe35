"""The full safety check of `fast_check`, vectorised ACROSS poses: blocks of `LANES` poses.

`check_rows_simd(poses, geo, segs, pairs, rsum, rows, redo, sweeps, upto)` fills the same
packed rows (`fast_check.ROW_FIELDS`) as `fast_check.check_many` for poses (P, 7) [x, y, z in
m, CS1; phi_x, phi_y, phi_z in rad; s23 in m], branch-free with the poses innermost so that
LLVM emits AVX2/AVX-512 code. It is optional (`FastChecker.check_rows(kernel='simd')`),
compiled on first use (minutes, EXPECTED_COMPILE) and then cached. A pose whose result it
cannot prove equal to the per-pose kernel's is marked in `redo` for the caller to recompute.
Design, the proofs per stage and the measured agreement: doc/design.md §7.1
(test/test_batch_check.py holds every figure to 1e-12).
"""
from __future__ import annotations

import math

import numba
import numpy as np

from ..model.tolerances import (BOUND_SLACK, CONSTRAINT_TOLERANCE, DEGENERATE_REDO,
                                JACOBI_TOLERANCE2, MARGIN_NOISE, PARALLEL_REDO, RANK_TOLERANCE,
                                ZERO_ROW_TOLERANCE)
from ._batch_generated import LANES as _GENERATED_LANES
from ._batch_generated import (apply_q1, fma, jacobi_sweep, jacobi_sweep_first,
                               jacobi_unconverged, qr_triangle)
from .check_layout import (BIT_COLLISION, BIT_FORCE_CLOSURE, BIT_JACOBIAN, BIT_LIMIT,
                           BIT_WRENCH, G_AXIS, G_COLUMN, G_COM2, G_COM3, G_EXT, G_FRAME,
                           G_GRAV, G_LMAX, G_LMIN, G_LOCAL, G_MASS2, G_MASS3, G_SMAX, G_SMIN,
                           G_THR_CLEAR, G_THR_FC, G_THR_SIGMA, G_TMAX, G_TMIN, G_UPPER, O_BITS,
                           O_CLEAR, O_COND, O_FALLBACK, O_FEASIBLE, O_LENGTH_OK, O_MARGIN,
                           O_MIN_CLEAR, O_Q, O_RANK, O_SIGMA, O_STROKE_OK, O_TAU, O_ZETA,
                           ORDER_7)

__all__ = ['LANES', 'DEFAULT_SWEEPS', 'EXPECTED_COMPILE', 'check_rows_simd']

# what a cold compile of check_rows_simd takes on the 2-core reference machine (the
# benchmark page); quoted on stderr at the first use
EXPECTED_COMPILE = 'about 4-7 min and 3 GB of memory'

# Poses per block. 16: LLVM vectorises the lane loops (4 x ymm); with 8 it unrolls them
# completely first and the SLP vectoriser then gives up (measured).
LANES = 16
# Jacobi sweeps for sigma(J), at least (measured on 20,000 random poses: after 5 sweeps 2.5 %
# would still rotate, but all except 1 are proven converged by the bound of `_jacobi`; after
# 4 sweeps only 85 % are, which would leave 92 % of the blocks sweeping a 5th time anyway)
MIN_SWEEPS = 5
# ... and further sweeps, block by block, while some pose of the block would still rotate,
# up to DEFAULT_SWEEPS in all (FastChecker.sweeps); a pose not converged then is redone.
DEFAULT_SWEEPS = 8

# fastmath off: 'contract' (FMA) gave -5 % time with the same agreement, but LLVM fuses
# differently in the prange variant, so serial and parallel results differed in the last
# bits (test_fast_check.test_batch_shapes_and_threads wants them identical). The fused
# multiply-adds are explicit instead (`fma`): the same operations in both variants.
_JIT = dict(cache=True, fastmath=False, error_model='numpy', boundscheck=False, nogil=True)
_L = LANES
assert _GENERATED_LANES == LANES
_INLINE = dict(_JIT, inline='always')

# Sorting network for 8 keys (19 comparators, Knuth 5.3.4), checked by the 0-1 principle
# in test_batch_check.py.
SORT8 = np.array([(0, 2), (1, 3), (4, 6), (5, 7), (0, 4), (1, 5), (2, 6), (3, 7),
                  (0, 1), (2, 3), (4, 5), (6, 7), (2, 4), (3, 5), (1, 4), (3, 6),
                  (1, 2), (3, 4), (5, 6)], dtype=np.int64)

# Stage numbers (for `upto`, the per-stage cost measurement of the benchmark).
STAGE_KINEMATICS, STAGE_CLEARANCE, STAGE_QR, STAGE_JACOBI, STAGE_MARGIN, STAGE_TENSION, \
    STAGE_OUTPUT = range(1, 8)


# ---------------------------------------------------------------------------------------------
# Work arrays of one block (last index: the pose of the block).

@numba.njit(**_INLINE)
def _make_block(n_caps, n_pairs, width):
    f = np.empty
    return (f((7, _L)),            # 0 poses of the block
            f((12, _L)),           # 1 R (row-major) and R u23
            f((n_caps, 8, _L)),    # 2 capsules: start (3), direction (3), |u|^2, 1/|u|^2
            f((8, 3, _L)),         # 3 b_i
            f((8, 3, _L)),         # 4 u_i
            f((8, 6, _L)),         # 5 A^T, then [R; 0]
            f((8, 8, _L)),         # 6 Q
            f((8, _L)),            # 7 column 6 of J / Householder vector
            f((7, 8, _L)),         # 8 Jacobi columns of T
            f((8, _L)),            # 9 Jacobi squared norms
            f((16, _L)),           # 10 lane scalars
            f((width, _L)),        # 11 the rows of the block, transposed
            f((8, 3, _L)),         # 12 null rows: x, y, sort key
            f((6, _L)),            # 13 wrench
            f((8, _L)),            # 14 tensions
            f((16, 5, _L)),        # 15 polygon edges: start (2), end (2), valid
            f((8, 8, _L)),         # 16 1 / det(n_k, n_j)
            f((8, _L)),            # 17 lo
            f((8, _L)),            # 18 hi
            f((8, _L)),            # 19 redo flags (1.0 = redo per pose) and misc
            f((7, 8, _L)))         # 20 Householder vectors V[k, k:8], betas V[6, :6]


# sin and cos without libm calls (which LLVM cannot vectorise here): fdlibm's kernels on
# [-pi/4, pi/4] after a three-part Cody-Waite reduction by pi/2; within 1 ulp of libm for
# |x| <= 1e5 rad (measured on 8e6 angles); larger angles are redone per pose.
_S1, _S2, _S3 = -1.66666666666666324348e-01, 8.33333333332248946124e-03, \
    -1.98412698298579493134e-04
_S4, _S5, _S6 = 2.75573137070700676789e-06, -2.50507602534068634195e-08, \
    1.58969099521155010221e-10
_C1, _C2, _C3 = 4.16666666666666019037e-02, -1.38888888888741095749e-03, \
    2.48015872894767294178e-05
_C4, _C5, _C6 = -2.75573143513906633035e-07, 2.08757232129817482790e-09, \
    -1.13596475577881948265e-11
_PIO2_1, _PIO2_2, _PIO2_3 = 1.57079632673412561417e+00, 6.07710050630396597660e-11, \
    2.02226624871116645580e-21
SINCOS_LIMIT = 1e5


@numba.njit(**_INLINE)
def sincos(x):
    """(sin x, cos x), x in rad, |x| <= SINCOS_LIMIT; branch-free."""
    n = math.floor(x * 0.63661977236758134308 + 0.5)
    r = ((x - n * _PIO2_1) - n * _PIO2_2) - n * _PIO2_3
    z = r * r
    s = r + r * z * (_S1 + z * (_S2 + z * (_S3 + z * (_S4 + z * (_S5 + z * _S6)))))
    hz = 0.5 * z
    w = 1.0 - hz
    c = w + (((1.0 - w) - hz) +
             z * z * (_C1 + z * (_C2 + z * (_C3 + z * (_C4 + z * (_C5 + z * _C6))))))
    q = n - 4.0 * math.floor(n * 0.25)
    sn = s if q == 0.0 else (c if q == 1.0 else (-s if q == 2.0 else -c))
    cs = c if q == 0.0 else (-s if q == 1.0 else (-c if q == 2.0 else s))
    return sn, cs


# ---------------------------------------------------------------------------------------------
# Stages

@numba.njit(**_INLINE)
def _kinematics(P, geo, segs, rot, caps, offs, units, M, col6, RT, redo):
    """IK (q, limit flags) into RT, capsule segments, b_i, u_i, A^T, column 6 of J."""
    for l in range(_L):
        a, b, c = P[3, l], P[4, l], P[5, l]
        large = max(abs(a), max(abs(b), abs(c))) > SINCOS_LIMIT
        redo[l] = 1.0 if large else redo[l]
        sx, cx = sincos(a)
        sy, cy = sincos(b)
        sz, cz = sincos(c)
        rot[0, l] = cy * cz
        rot[1, l] = -cy * sz
        rot[2, l] = sy
        rot[3, l] = cx * sz + sx * sy * cz
        rot[4, l] = cx * cz - sx * sy * sz
        rot[5, l] = -sx * cy
        rot[6, l] = sx * sz - cx * sy * cz
        rot[7, l] = sx * cz + cx * sy * sz
        rot[8, l] = cx * cy
    ax23, ay23, az23 = geo[G_AXIS], geo[G_AXIS + 1], geo[G_AXIS + 2]
    for l in range(_L):
        rot[9, l] = rot[0, l] * ax23 + rot[1, l] * ay23 + rot[2, l] * az23
        rot[10, l] = rot[3, l] * ax23 + rot[4, l] * ay23 + rot[5, l] * az23
        rot[11, l] = rot[6, l] * ax23 + rot[7, l] * ay23 + rot[8, l] * az23
    lmin, lmax = geo[G_LMIN], geo[G_LMAX]
    for k in range(8):
        up = geo[G_UPPER + k]
        l0x, l0y, l0z = geo[G_LOCAL + 3 * k], geo[G_LOCAL + 3 * k + 1], geo[G_LOCAL + 3 * k + 2]
        fx, fy, fz = geo[G_FRAME + 3 * k], geo[G_FRAME + 3 * k + 1], geo[G_FRAME + 3 * k + 2]
        for l in range(_L):
            s23 = P[6, l]
            lx = l0x + s23 * ax23 * up
            ly = l0y + s23 * ay23 * up
            lz = l0z + s23 * az23 * up
            bx = rot[0, l] * lx + rot[1, l] * ly + rot[2, l] * lz
            by = rot[3, l] * lx + rot[4, l] * ly + rot[5, l] * lz
            bz = rot[6, l] * lx + rot[7, l] * ly + rot[8, l] * lz
            offs[k, 0, l] = bx
            offs[k, 1, l] = by
            offs[k, 2, l] = bz
            px, py, pz = P[0, l] + bx, P[1, l] + by, P[2, l] + bz      # anchor B_k
            vx, vy, vz = fx - px, fy - py, fz - pz
            length = math.sqrt(vx * vx + vy * vy + vz * vz)
            inv = 1.0 / (length if length > 0.0 else 1.0)
            inv = inv if length > 0.0 else 0.0
            ux, uy, uz = vx * inv, vy * inv, vz * inv
            units[k, 0, l] = ux
            units[k, 1, l] = uy
            units[k, 2, l] = uz
            RT[O_Q + k, l] = length
            RT[O_LENGTH_OK + k, l] = 1.0 if (length >= lmin and length <= lmax) else 0.0
            caps[k, 0, l] = fx                  # cable k: frame point -> anchor
            caps[k, 1, l] = fy
            caps[k, 2, l] = fz
            caps[k, 3, l] = px - fx
            caps[k, 4, l] = py - fy
            caps[k, 5, l] = pz - fz
            M[k, 0, l] = -ux                    # row k of A^T: -[u; b x u]
            M[k, 1, l] = -uy
            M[k, 2, l] = -uz
            M[k, 3, l] = -(by * uz - bz * uy)
            M[k, 4, l] = -(bz * ux - bx * uz)
            M[k, 5, l] = -(bx * uy - by * ux)
            col6[k, l] = -(ux * rot[9, l] + uy * rot[10, l] + uz * rot[11, l]) * up
    smin, smax = geo[G_SMIN], geo[G_SMAX]
    for l in range(_L):
        s23 = P[6, l]
        RT[O_Q + 8, l] = s23
        RT[O_STROKE_OK, l] = 1.0 if (s23 >= smin and s23 <= smax) else 0.0
    nseg = segs.shape[0]
    for s in range(nseg):       # platform segments between anchors a -> b
        a, b = segs[s, 0], segs[s, 1]
        for l in range(_L):
            for c in range(3):
                start = caps[a, c, l] + caps[a, 3 + c, l]
                caps[8 + s, c, l] = start
                caps[8 + s, 3 + c, l] = (caps[b, c, l] + caps[b, 3 + c, l]) - start
    col = geo[G_COLUMN]
    last = 8 + nseg
    for l in range(_L):         # the column: O2 -> O2 + L u23
        caps[last, 0, l] = P[0, l]
        caps[last, 1, l] = P[1, l]
        caps[last, 2, l] = P[2, l]
        caps[last, 3, l] = col * rot[9, l]
        caps[last, 4, l] = col * rot[10, l]
        caps[last, 5, l] = col * rot[11, l]
    for c in range(last + 1):
        for l in range(_L):
            ux, uy, uz = caps[c, 3, l], caps[c, 4, l], caps[c, 5, l]
            uu = ux * ux + uy * uy + uz * uz
            caps[c, 6, l] = uu
            caps[c, 7, l] = 1.0 / (uu if uu > 0.0 else 1.0) if uu > 0.0 else 0.0


@numba.njit(**_INLINE)
def segment_distance(ax, ay, az, ux, uy, uz, iuu, cx, cy, cz, vx, vy, vz, ivv):
    """Distance (m) of the segments A + s u and C + t v, s, t in [0, 1]; iuu = 1 / |u|^2
    (0 for a point), ivv likewise. Ericson's closest points (Real-Time Collision
    Detection 5.1.9): s of the closest points of the two lines, clamped; t from s; if t
    was clamped, s again from t. Branch-free: ~55 flops and one division against ~110 for
    the five candidates of segments.segment_distance_kernel. The line parameter is
    s = ((w x v) . (u x v)) / |u x v|^2 (w = C - A), the cross products computed directly:
    no cancellation for nearly parallel segments (agreement with the five-candidate kernel
    ~4e-15 also for parallel, touching and point segments; test_batch_check.py)."""
    wx, wy, wz = cx - ax, cy - ay, cz - az
    uv = fma(uz, vz, fma(uy, vy, ux * vx))
    wv = fma(wz, vz, fma(wy, vy, wx * vx))
    wu = fma(wz, uz, fma(wy, uy, wx * ux))
    nx, ny, nz = fma(uy, vz, -(uz * vy)), fma(uz, vx, -(ux * vz)), fma(ux, vy, -(uy * vx))
    mx, my, mz = fma(wy, vz, -(wz * vy)), fma(wz, vx, -(wx * vz)), fma(wx, vy, -(wy * vx))
    nn = fma(nz, nz, fma(ny, ny, nx * nx))
    pos = nn > 0.0
    s = fma(mz, nz, fma(my, ny, mx * nx)) / (nn if pos else 1.0)
    s = min(max(s if pos else 0.0, 0.0), 1.0)
    t = fma(s, uv, -wv) * ivv
    tc = min(max(t, 0.0), 1.0)
    s2 = min(max(fma(tc, uv, wu) * iuu, 0.0), 1.0)
    s = s2 if (t != tc or ivv == 0.0) else s
    dx, dy, dz = fma(-s, ux, fma(tc, vx, wx)), fma(-s, uy, fma(tc, vy, wy)), \
        fma(-s, uz, fma(tc, vz, wz))
    return math.sqrt(fma(dz, dz, fma(dy, dy, dx * dx)))


@numba.njit(**_INLINE)
def _clearances(caps, pairs, rsum, RT, tmp):
    """eps of every pair (segment distance minus radius sum, m) into RT, and the smallest."""
    n = pairs.shape[0]
    for p in range(n):
        i = pairs[p, 0]
        j = pairs[p, 1]
        r = rsum[p]
        for l in range(_L):
            RT[O_CLEAR + p, l] = segment_distance(
                caps[i, 0, l], caps[i, 1, l], caps[i, 2, l], caps[i, 3, l], caps[i, 4, l],
                caps[i, 5, l], caps[i, 7, l], caps[j, 0, l], caps[j, 1, l], caps[j, 2, l],
                caps[j, 3, l], caps[j, 4, l], caps[j, 5, l], caps[j, 7, l]) - r
    for l in range(_L):
        tmp[l] = np.inf
    for p in range(n):
        for l in range(_L):
            tmp[l] = min(tmp[l], RT[O_CLEAR + p, l])
    for l in range(_L):
        RT[O_MIN_CLEAR, l] = tmp[l]


@numba.njit(**_INLINE)
def _jacobi(C, d, S, order, sweeps, redo, RT):
    """One-sided Jacobi on the 7 columns of T in round-robin order: MIN_SWEEPS sweeps,
    then a test per pose, and, while some pose of the block is not converged, one more
    sweep (of the unconverged poses only) and test, at most `sweeps` sweeps in all; a pose
    still not converged is redone. sigma_min, cond into RT; S[3], S[4] = sigma_7(T),
    sigma_1(T): the smallest and the largest column norm.

    Converged (jacobi_unconverged): every pair |cos| <= 1e-15 (the per-pose kernel's
    test: a sweep would not rotate), or a proof that the extreme column norms are the
    extreme singular values of the rotated columns C to JACOBI_BOUND. With G = C^T C,
    d_i its diagonal (squared column norms), i the smallest: the Rayleigh quotient d_i of
    e_i bounds lambda_1(G) <= d_i, and Kato-Temple gives lambda_1 >= d_i - |r_i|^2 /
    (beta - d_i), r_i the off-diagonal of column i of G, for any beta <= lambda_2(G) above
    d_i; beta = min over j != i of (d_j - sum_k |g_jk|): Gershgorin on G without row and
    column i, whose smallest eigenvalue is <= lambda_2(G) (Cauchy interlacing). Likewise
    for the largest. The test asks |r|^2 <= JACOBI_BOUND (gap d) for both with the gap
    reduced by 1e-13 d_max (more than the rounding of the computed G, ~50 eps d_max):
    sigma_min and sigma_max then are within ~7e-15 (relative) of those of C, whose
    own error (the rotations' rounding) is that of the per-pose kernel. A converged pose
    no longer rotates (`live` = S[5]), so its figures do not depend on its block."""
    # MIN_SWEEPS sweeps; then, while some pose of the block would still rotate, one more,
    # up to `sweeps` in all. A sweep in which no pose rotates is the identity, so skipping it
    # for the whole block changes no bit: a pose's figures do not depend on its block.
    for l in range(_L):
        S[5, l] = 1.0           # live lanes
    done = min(MIN_SWEEPS, sweeps)
    for sweep in range(done):
        if sweep == 0:
            jacobi_sweep_first(C, S[5])
        else:
            jacobi_sweep(C, S[5])
    jacobi_unconverged(C, S[5])
    while done < sweeps:
        pending = 0.0
        for l in range(_L):
            pending += S[5, l]
        if pending == 0.0:
            break
        jacobi_sweep(C, S[5])
        jacobi_unconverged(C, S[5])
        done += 1
    for l in range(_L):
        redo[l] = 1.0 if S[5, l] != 0.0 else redo[l]
    for l in range(_L):
        S[3, l] = np.inf
        S[4, l] = 0.0
    for j in range(7):
        for l in range(_L):
            S[1, l] = 0.0
        for i in range(7):
            for l in range(_L):
                S[1, l] = fma(C[j, i, l], C[j, i, l], S[1, l])
        for l in range(_L):
            sv = math.sqrt(S[1, l])
            S[3, l] = min(S[3, l], sv)
            S[4, l] = max(S[4, l], sv)
    for l in range(_L):
        low = S[3, l]
        RT[O_SIGMA, l] = low
        RT[O_COND, l] = S[4, l] / (low if low > 0.0 else 1.0) if low > 0.0 else np.inf


@numba.njit(**_INLINE)
def _pseudo_angle(x, y):
    """A monotone stand-in for the angle of (x, y) in [0, 2 pi): values in [0, 4), with
    d(value)/d(angle) in [1/pi, 2/pi] (well conditioned, one division, no atan2)."""
    den = abs(x) + abs(y)
    r = y / (den if den > 0.0 else 1.0)
    return (r if y >= 0.0 else 4.0 + r) if x >= 0.0 else 2.0 - r


@numba.njit(**_INLINE)
def _margin(Q, U, nrm, S, redo, RT):
    """Force-closure sector margin (statics.sector_margin) of the null rows n_k = Q[k, 6:8],
    and rank(A) = 6 from the bounds S[3] <= sigma_6(A), S[4] >= sigma_1(A). Row directions
    sorted by a sorting network on pseudo-angles; the largest circular gap G compared by the
    pseudo-angle of (cos, sin) of each gap; -cos(G/2) = -+|a + b| / 2 from the unit vectors
    a, b bounding it (absolute error ~1e-16 also near G = pi). Redo: rank or noise band not
    decided by the bounds, or a zero row."""
    for l in range(_L):
        S[5, l] = 0.0
    for k in range(8):
        for l in range(_L):
            n2 = Q[k, 6, l] * Q[k, 6, l] + Q[k, 7, l] * Q[k, 7, l]
            nrm[k, l] = n2
            S[5, l] = max(S[5, l], n2)
    for k in range(8):
        for l in range(_L):
            n2 = nrm[k, l]
            zero = n2 <= ZERO_ROW_TOLERANCE ** 2 * S[5, l]
            redo[l] = 1.0 if zero else redo[l]
            n = math.sqrt(n2)
            nrm[k, l] = n
            inv = 1.0 / (n if n > 0.0 else 1.0)
            x = Q[k, 6, l] * inv
            y = Q[k, 7, l] * inv
            U[k, 0, l] = x
            U[k, 1, l] = y
            U[k, 2, l] = _pseudo_angle(x, y)
    for c in range(SORT8.shape[0]):
        i = SORT8[c, 0]
        j = SORT8[c, 1]
        for l in range(_L):
            ki, kj = U[i, 2, l], U[j, 2, l]
            swap = kj < ki
            xi, yi, xj, yj = U[i, 0, l], U[i, 1, l], U[j, 0, l], U[j, 1, l]
            U[i, 2, l] = kj if swap else ki
            U[j, 2, l] = ki if swap else kj
            U[i, 0, l] = xj if swap else xi
            U[j, 0, l] = xi if swap else xj
            U[i, 1, l] = yj if swap else yi
            U[j, 1, l] = yi if swap else yj
    for l in range(_L):
        S[6, l] = -1.0
    for m in range(8):
        a = m
        b = (m + 1) % 8
        wrap = 4.0 if m == 7 else 0.0
        for l in range(_L):
            ax, ay, bx, by = U[a, 0, l], U[a, 1, l], U[b, 0, l], U[b, 1, l]
            dot = ax * bx + ay * by
            cross = ax * by - ay * bx
            # directions equal to rounding may be sorted either way: a gap of about zero,
            # not of about 2 pi (sorted keys less than 0.5 apart: the gap is < pi / 2)
            near = U[b, 2, l] + wrap - U[a, 2, l] < 0.5
            cross = max(cross, 0.0) if near else cross
            gap = _pseudo_angle(dot, cross)
            larger = gap > S[6, l]
            S[6, l] = gap if larger else S[6, l]
            S[7, l] = ax + bx if larger else S[7, l]
            S[8, l] = ay + by if larger else S[8, l]
    for l in range(_L):
        half = 0.5 * math.sqrt(S[7, l] * S[7, l] + S[8, l] * S[8, l])     # |cos(G / 2)|
        margin = half if S[6, l] > 2.0 else -half
        lower7, upper1 = S[3, l], S[4, l]
        rank6 = lower7 > RANK_TOLERANCE * upper1 * (1.0 + BOUND_SLACK)
        noise = abs(margin) <= MARGIN_NOISE * (upper1 / (lower7 if rank6 else 1.0)) * \
            (1.0 + BOUND_SLACK)
        redo[l] = redo[l] if (rank6 and not noise) else 1.0
        RT[O_MARGIN, l] = margin
        RT[O_RANK, l] = 6.0
        RT[O_FALLBACK, l] = 0.0


@numba.njit(**_INLINE)
def _pinv(M, V, rhs, S, out, accumulate):
    """out (+)= A^+ rhs = Q1 R^-T rhs per pose (R in M[:6]; Q1 y = H_0 (... (H_5 [y; 0])),
    the reflectors in V, `apply_q1`); S[10:16] scratch."""
    for i in range(6):
        for l in range(_L):
            S[10 + i, l] = rhs[i, l]
        for j in range(i):
            for l in range(_L):
                S[10 + i, l] = fma(-M[j, i, l], S[10 + j, l], S[10 + i, l])
        for l in range(_L):
            S[10 + i, l] = S[10 + i, l] / M[i, i, l]
    apply_q1(V, S, out, accumulate)


@numba.njit(**_INLINE)
def _load(P, geo, rot, w, S):
    """Gravity wrench about O2 plus the external one into w (6), N and N m; the weight of
    body 3 into S[0:3] (loads.gravity_wrenches)."""
    gx, gy, gz = geo[G_GRAV], geo[G_GRAV + 1], geo[G_GRAV + 2]
    m2, m3 = geo[G_MASS2], geo[G_MASS3]
    c2x, c2y, c2z = geo[G_COM2], geo[G_COM2 + 1], geo[G_COM2 + 2]
    c3x, c3y, c3z = geo[G_COM3], geo[G_COM3 + 1], geo[G_COM3 + 2]
    f2x, f2y, f2z = m2 * gx, m2 * gy, m2 * gz
    f3x, f3y, f3z = m3 * gx, m3 * gy, m3 * gz
    for l in range(_L):
        r00, r01, r02 = rot[0, l], rot[1, l], rot[2, l]
        r10, r11, r12 = rot[3, l], rot[4, l], rot[5, l]
        r20, r21, r22 = rot[6, l], rot[7, l], rot[8, l]
        a2x = r00 * c2x + r01 * c2y + r02 * c2z
        a2y = r10 * c2x + r11 * c2y + r12 * c2z
        a2z = r20 * c2x + r21 * c2y + r22 * c2z
        x, y, z, s23 = P[0, l], P[1, l], P[2, l], P[6, l]
        a3x = ((x + s23 * rot[9, l]) - x) + (r00 * c3x + r01 * c3y + r02 * c3z)
        a3y = ((y + s23 * rot[10, l]) - y) + (r10 * c3x + r11 * c3y + r12 * c3z)
        a3z = ((z + s23 * rot[11, l]) - z) + (r20 * c3x + r21 * c3y + r22 * c3z)
        w[0, l] = (f2x + f3x) + geo[G_EXT]
        w[1, l] = (f2y + f3y) + geo[G_EXT + 1]
        w[2, l] = (f2z + f3z) + geo[G_EXT + 2]
        w[3, l] = ((a2y * f2z - a2z * f2y) + (a3y * f3z - a3z * f3y)) + geo[G_EXT + 3]
        w[4, l] = ((a2z * f2x - a2x * f2z) + (a3z * f3x - a3x * f3z)) + geo[G_EXT + 4]
        w[5, l] = ((a2x * f2y - a2y * f2x) + (a3x * f3y - a3y * f3x)) + geo[G_EXT + 5]
        S[0, l] = f3x
        S[1, l] = f3y
        S[2, l] = f3z


@numba.njit(**_INLINE)
def _tension(P, geo, rot, M, Q, V, offs, units, w, tau, lo, hi, invd, E, nrm, S, redo, RT):
    """Barycentric tensions (statics._barycentric_chunk) and zeta_9 into RT. The polygon
    {lambda : lo <= N lambda <= hi} in the null-space plane (N = Q[:, 6:8]), its edges by
    1-D clipping of each boundary line, its area centroid by Green's theorem; see the
    module docstring for when a pose is redone."""
    _load(P, geo, rot, w, S)
    _pinv(M, V, w, S, tau, False)
    tmin, tmax = geo[G_TMIN], geo[G_TMAX]
    for l in range(_L):
        S[3, l] = 1.0
    for k in range(8):
        for l in range(_L):
            lo[k, l] = tmin - tau[k, l]
            hi[k, l] = tmax - tau[k, l]
            S[3, l] = max(S[3, l], max(abs(lo[k, l]), abs(hi[k, l])))
    for l in range(_L):
        S[3, l] = 2.0 * (CONSTRAINT_TOLERANCE * S[3, l])      # 2 tol: the redo band
    for k in range(8):
        for j in range(k + 1, 8):
            for l in range(_L):
                det = fma(Q[k, 6, l], Q[j, 7, l], -(Q[k, 7, l] * Q[j, 6, l]))   # n_k x n_j
                parallel = abs(det) <= PARALLEL_REDO * (nrm[k, l] * nrm[j, l])
                redo[l] = 1.0 if parallel else redo[l]
                inv = 1.0 / (det if not parallel else 1.0)
                invd[k, j, l] = inv
                invd[j, k, l] = -inv
    for l in range(_L):
        S[4, l] = 0.0       # endpoints summed: x, y, count
        S[5, l] = 0.0
        S[6, l] = 0.0
    for k in range(8):
        for side in range(2):
            line = 2 * k + side
            for l in range(_L):
                n2 = nrm[k, l] * nrm[k, l]
                S[7, l] = (hi[k, l] if side else lo[k, l]) / n2     # p0 = e0 n_k
                S[8, l] = -np.inf      # largest lower end, and the second largest
                S[9, l] = -np.inf
                S[10, l] = np.inf      # smallest upper end, and the second smallest
                S[11, l] = np.inf
                S[12, l] = 0.0         # |det| of the constraints giving them
                S[13, l] = 0.0
            for j in range(8):
                if j == k:
                    continue
                for l in range(_L):
                    # along p0 + t d, d = (-n_k1, n_k0): n_j . p = e0 (n_j . n_k) + t det
                    e = S[7, l] * fma(Q[k, 7, l], Q[j, 7, l], Q[k, 6, l] * Q[j, 6, l])
                    inv = invd[k, j, l]
                    ta = (lo[j, l] - e) * inv
                    tb = (hi[j, l] - e) * inv
                    tl = min(ta, tb)
                    th = max(ta, tb)
                    absdet = abs(fma(Q[k, 6, l], Q[j, 7, l], -(Q[k, 7, l] * Q[j, 6, l])))
                    m1 = S[8, l]
                    S[9, l] = max(S[9, l], min(m1, tl))
                    S[12, l] = absdet if tl > m1 else S[12, l]
                    S[8, l] = max(m1, tl)
                    u1 = S[10, l]
                    S[11, l] = min(S[11, l], max(u1, th))
                    S[13, l] = absdet if th < u1 else S[13, l]
                    S[10, l] = min(u1, th)
            for l in range(_L):
                m1, m2, u1, u2 = S[8, l], S[9, l], S[10, l], S[11, l]
                d1, e1 = S[12, l], S[13, l]
                band = S[3, l]
                edge = m1 < u1
                # a candidate vertex outside the exact polygon by less than 2 tol: numpy's
                # tolerance may keep it -> redo per pose
                near = ((m1 - m2) * d1 <= band or (u2 - u1) * e1 <= band) if edge else \
                    (m1 - u1) * (d1 * e1) <= band * (d1 + e1)
                redo[l] = 1.0 if near else redo[l]
                e0 = S[7, l]
                nx, ny = Q[k, 6, l], Q[k, 7, l]
                ta = m1 if side else u1        # counter-clockwise: hi edges along +d
                tb = u1 if side else m1
                ta = ta if edge else 0.0
                tb = tb if edge else 0.0
                E[line, 0, l] = e0 * nx - ta * ny
                E[line, 1, l] = e0 * ny + ta * nx
                E[line, 2, l] = e0 * nx - tb * ny
                E[line, 3, l] = e0 * ny + tb * nx
                E[line, 4, l] = 1.0 if edge else 0.0
                S[4, l] += (E[line, 0, l] + E[line, 2, l]) if edge else 0.0
                S[5, l] += (E[line, 1, l] + E[line, 3, l]) if edge else 0.0
                S[6, l] += 2.0 if edge else 0.0
    for l in range(_L):
        count = S[6, l]
        S[4, l] = S[4, l] / (count if count > 0.0 else 1.0)      # mean of the vertices
        S[5, l] = S[5, l] / (count if count > 0.0 else 1.0)
        S[7, l] = 0.0       # 2 area, first moments, extent^2
        S[8, l] = 0.0
        S[9, l] = 0.0
        S[10, l] = 0.0
    for line in range(16):
        for l in range(_L):
            valid = E[line, 4, l] != 0.0
            ax, ay = E[line, 0, l] - S[4, l], E[line, 1, l] - S[5, l]
            bx, by = E[line, 2, l] - S[4, l], E[line, 3, l] - S[5, l]
            cross = ax * by - bx * ay
            cross = cross if valid else 0.0
            S[7, l] += cross
            S[8, l] += (ax + bx) * cross
            S[9, l] += (ay + by) * cross
            S[10, l] = max(S[10, l], ax * ax + ay * ay) if valid else S[10, l]
    for l in range(_L):
        feasible = S[6, l] > 0.0
        area2 = S[7, l]
        degenerate = not abs(area2) > DEGENERATE_REDO * S[10, l]
        redo[l] = 1.0 if (feasible and degenerate) else redo[l]
        den = 3.0 * area2 if not degenerate else 1.0
        S[11, l] = S[4, l] + S[8, l] / den if not degenerate else S[4, l]
        S[12, l] = S[5, l] + S[9, l] / den if not degenerate else S[5, l]
        S[3, l] = 1.0 if feasible else 0.0     # (the band is no longer needed)
    for k in range(8):
        for l in range(_L):
            tau[k, l] += Q[k, 6, l] * S[11, l] + Q[k, 7, l] * S[12, l]
    # one step of iterative refinement: tau += A^+ (w - A tau)
    for l in range(_L):
        r0, r1, r2, r3, r4, r5 = w[0, l], w[1, l], w[2, l], w[3, l], w[4, l], w[5, l]
        for k in range(8):
            ux, uy, uz = units[k, 0, l], units[k, 1, l], units[k, 2, l]
            bx, by, bz = offs[k, 0, l], offs[k, 1, l], offs[k, 2, l]
            t = tau[k, l]
            r0 += ux * t
            r1 += uy * t
            r2 += uz * t
            r3 += (by * uz - bz * uy) * t
            r4 += (bz * ux - bx * uz) * t
            r5 += (bx * uy - by * ux) * t
        lo[0, l] = r0
        lo[1, l] = r1
        lo[2, l] = r2
        lo[3, l] = r3
        lo[4, l] = r4
        lo[5, l] = r5
    _pinv(M, V, lo, S, tau, True)
    for l in range(_L):
        S[4, l] = 0.0
        S[5, l] = 0.0
        S[6, l] = 0.0
    for k in range(8):
        up = geo[G_UPPER + k] != 0.0
        for l in range(_L):
            t = tau[k, l]
            S[4, l] += t * units[k, 0, l] if up else 0.0
            S[5, l] += t * units[k, 1, l] if up else 0.0
            S[6, l] += t * units[k, 2, l] if up else 0.0
    for l in range(_L):
        feasible = S[3, l] != 0.0
        zeta = (S[4, l] + S[0, l]) * rot[9, l] + (S[5, l] + S[1, l]) * rot[10, l] + \
            (S[6, l] + S[2, l]) * rot[11, l]
        RT[O_ZETA, l] = zeta if feasible else np.nan
        RT[O_FEASIBLE, l] = 1.0 if feasible else 0.0
    for k in range(8):
        for l in range(_L):
            RT[O_TAU + k, l] = tau[k, l] if S[3, l] != 0.0 else np.nan


@numba.njit(**_INLINE)
def _verdict(geo, RT, S):
    """Verdict bits (safety.CRITERIA order) into RT."""
    thr_clear, thr_sigma, thr_fc = geo[G_THR_CLEAR], geo[G_THR_SIGMA], geo[G_THR_FC]
    for l in range(_L):
        S[0, l] = RT[O_STROKE_OK, l]
    for k in range(8):
        for l in range(_L):
            S[0, l] = min(S[0, l], RT[O_LENGTH_OK + k, l])
    for l in range(_L):
        bits = (BIT_LIMIT if S[0, l] == 0.0 else 0) + \
            (BIT_COLLISION if RT[O_MIN_CLEAR, l] <= thr_clear else 0) + \
            (BIT_JACOBIAN if not RT[O_SIGMA, l] > thr_sigma else 0) + \
            (BIT_FORCE_CLOSURE if not RT[O_MARGIN, l] > thr_fc else 0) + \
            (BIT_WRENCH if RT[O_FEASIBLE, l] == 0.0 else 0)
        RT[O_BITS, l] = bits


@numba.njit(**_JIT)
def _simd_range(poses, geo, segs, pairs, rsum, rows, redo_out, sweeps, upto, first, stop):
    """Poses first..stop-1 into rows, blocks of LANES; redo_out[p] = 1 where pose p must be
    redone by the per-pose kernel. Poses must be finite."""
    n_caps = 9 + segs.shape[0]
    blk = _make_block(n_caps, pairs.shape[0], rows.shape[1])
    P, rot, caps, offs, units, M, Q, col6, C, d, S, RT, U, w, tau, E, invd, lo, hi, misc, \
        V = blk
    redo = misc[0]
    width = rows.shape[1]
    nredo = 0
    for start in range(first, stop, _L):
        n = min(_L, stop - start)
        for i in range(7):
            for l in range(_L):
                P[i, l] = poses[min(start + l, stop - 1), i]     # pad with the last pose
        for l in range(_L):
            redo[l] = 0.0
        _kinematics(P, geo, segs, rot, caps, offs, units, M, col6, RT, redo)
        if upto >= STAGE_CLEARANCE:
            _clearances(caps, pairs, rsum, RT, S[0])
        if upto >= STAGE_QR:
            qr_triangle(M, Q, V, col6, C, redo)
        if upto >= STAGE_JACOBI:
            _jacobi(C, d, S, ORDER_7, sweeps, redo, RT)
        if upto >= STAGE_MARGIN:
            _margin(Q, U, d, S, redo, RT)
        if upto >= STAGE_TENSION:
            _tension(P, geo, rot, M, Q, V, offs, units, w, tau, lo, hi, invd, E, d, S, redo,
                     RT)
        if upto >= STAGE_OUTPUT:
            _verdict(geo, RT, S)
            for l in range(n):
                for f in range(width):
                    rows[start + l, f] = RT[f, l]
        for l in range(n):
            redo_out[start + l] = 1 if redo[l] != 0.0 else 0
            nredo += 1 if redo[l] != 0.0 else 0
    return nredo


@numba.njit(**_JIT)
def _first_bad(poses):
    for p in range(poses.shape[0]):
        for i in range(7):
            if not math.isfinite(poses[p, i]):
                return p
    return -1


@numba.njit(**_JIT)
def check_rows_simd(poses, geo, segs, pairs, rsum, rows, redo_out, sweeps, upto):
    """Poses (P, 7) into rows (P, W) in blocks of LANES, one thread. Returns (index of the
    first non-finite pose or -1, number of poses to redo); redo_out (P,) uint8 marks those
    (their rows hold this kernel's figures; the caller recomputes them with
    fast_check.check_many). `upto` < 7 stops after that stage (cost measurement only)."""
    bad = _first_bad(poses)
    if bad >= 0:
        return bad, 0
    return -1, _simd_range(poses, geo, segs, pairs, rsum, rows, redo_out, sweeps, upto, 0,
                           poses.shape[0])
