"""The kernels of the full safety check of `safety.check_poses`, compiled with numba: the
stages of one pose and the entry kernels (`check_one`, `check_one_with_motion_figures`,
`safe_one`, `rates_one`; the batch loops `check_many`, `safe_many` and their threaded
variants).

`kernels.fast_checker.FastChecker` is the Python object that packs a manipulator for them and
calls them; numpy stays the reference (test/test_fast_check.py holds the two to 1e-12). The
concepts the stages are built from have a module each (`body_pose`, `segment_distance`,
`small_linalg`, `force_closure_margin`, `tensions`, the scratch arrays `check_work`, the
result `fast_result`). How the figures are computed and what is not ported:
doc/design.md §7.1; timings: doc/benchmarks.md.
"""
from __future__ import annotations

import math

import numba
import numpy as np

from ..model.tolerances import BOUND_SLACK, GRAM_SHIFT_SLACK, MARGIN_NOISE, RANK_TOLERANCE
from .body_pose import anchor_offset, body_rotation
from .check_layout import (BIT_COLLISION, BIT_FORCE_CLOSURE, BIT_JACOBIAN, BIT_LIMIT, BIT_WRENCH,
                           G_AXIS, G_COLUMN, G_FRAME, G_LMAX, G_LMIN, G_LOCAL, G_SMAX, G_SMIN,
                           G_THR_CLEAR, G_THR_FC, G_THR_SIGMA, G_UPPER, ORDER_6, ORDER_7, O_BITS,
                           O_CLEAR, O_FALLBACK, O_FEASIBLE, O_LENGTH_OK, O_MARGIN, O_MIN_CLEAR,
                           O_Q, O_RANK, O_SIGMA, O_STROKE_OK, O_TAU, O_ZETA, O_COND, ROW_FIELDS)
from .check_work import (W_C, W_CAPS, W_COL6, W_D, W_M, W_OFFSETS, W_Q, W_SOA, W_SVR, W_SVT,
                         W_T, W_TAU, W_THETA, W_UNITS, W_W, W_Y, make_work)
from .force_closure_margin import sector_margin
from .motion_layout import RAW_MARGIN, RAW_NU, RAW_SIGMA1, RAW_SIGMA6, RAW_SIGMA_MIN
from .segment_distance import pair_clearances
from .small_linalg import (gram_minus_shift_is_pd, householder_qr_8x6, jacobi_singular_values,
                           load_columns)
from .tensions import apply_pinv, gravity_wrench, refine_tensions, tension_polygon

__all__ = ['CHUNK_POSES', 'ROW_FIELDS', 'check_one', 'check_one_with_motion_figures', 'check_many',
           'safe_many', 'safe_one', 'rates_one']

_JIT = dict(cache=True, fastmath=False, error_model='numpy', nogil=True)
_INLINE = dict(_JIT, inline='always')


# ---------------------------------------------------------------------------------------------
# The stages of one pose.

@numba.njit(**_JIT)
def _kinematics(pose, geo, segs, work, row):
    """IK into row (q, limit flags), capsule segments, b_i, u_i, A^T, column 6 of J.
    Returns R (row-major, 9 values) and R u23 as a 12-tuple."""
    caps, offsets, units, M, col6 = work[W_CAPS], work[W_OFFSETS], work[W_UNITS], \
        work[W_M], work[W_COL6]
    x, y, z = pose[0], pose[1], pose[2]
    s23 = pose[6]
    rot = body_rotation(pose, geo[G_AXIS], geo[G_AXIS + 1], geo[G_AXIS + 2])
    r00, r01, r02, r10, r11, r12, r20, r21, r22, awx, awy, awz = rot
    lmin, lmax = geo[G_LMIN], geo[G_LMAX]
    for k in range(8):
        up = geo[G_UPPER + k]
        bx, by, bz = anchor_offset(geo[G_LOCAL + 3 * k], geo[G_LOCAL + 3 * k + 1],
                                   geo[G_LOCAL + 3 * k + 2], up, s23, geo[G_AXIS],
                                   geo[G_AXIS + 1], geo[G_AXIS + 2], rot)
        offsets[k, 0] = bx
        offsets[k, 1] = by
        offsets[k, 2] = bz
        px, py, pz = x + bx, y + by, z + bz                  # anchor B_k
        fx, fy, fz = geo[G_FRAME + 3 * k], geo[G_FRAME + 3 * k + 1], geo[G_FRAME + 3 * k + 2]
        vx, vy, vz = fx - px, fy - py, fz - pz
        length = math.sqrt(vx * vx + vy * vy + vz * vz)
        ux, uy, uz = 0.0, 0.0, 0.0
        if length > 0.0:
            ux, uy, uz = vx / length, vy / length, vz / length
        units[k, 0] = ux
        units[k, 1] = uy
        units[k, 2] = uz
        row[O_Q + k] = length
        row[O_LENGTH_OK + k] = 1.0 if (length >= lmin and length <= lmax) else 0.0
        caps[k, 0] = fx
        caps[k, 1] = fy
        caps[k, 2] = fz
        caps[k, 3] = px
        caps[k, 4] = py
        caps[k, 5] = pz
        M[k, 0] = -ux                                       # row k of A^T: -[u; b x u]
        M[k, 1] = -uy
        M[k, 2] = -uz
        M[k, 3] = -(by * uz - bz * uy)
        M[k, 4] = -(bz * ux - bx * uz)
        M[k, 5] = -(bx * uy - by * ux)
        col6[k] = -(ux * awx + uy * awy + uz * awz) * up
    row[O_Q + 8] = s23
    row[O_STROKE_OK] = 1.0 if (s23 >= geo[G_SMIN] and s23 <= geo[G_SMAX]) else 0.0
    nseg = segs.shape[0]
    for s in range(nseg):
        a, b = segs[s, 0], segs[s, 1]
        for c in range(3):
            caps[8 + s, c] = caps[a, 3 + c]
            caps[8 + s, 3 + c] = caps[b, 3 + c]
    col = geo[G_COLUMN]
    last = 8 + nseg
    caps[last, 0] = x
    caps[last, 1] = y
    caps[last, 2] = z
    caps[last, 3] = x + col * awx
    caps[last, 4] = y + col * awy
    caps[last, 5] = z + col * awz
    return rot


@numba.njit(**_JIT)
def _factorise(work):
    """QR of A^T and the triangle T with sigma(T) = sigma(J)."""
    M, Q, T, col6 = work[W_M], work[W_Q], work[W_T], work[W_COL6]
    householder_qr_8x6(M, Q, work[W_D])
    for i in range(7):
        for j in range(7):
            T[i, j] = M[i, j] if (i < 6 and j < 6 and j >= i) else 0.0
    tail = 1.0
    for j in range(8):
        d = 0.0
        for k in range(8):
            d += Q[k, j] * col6[k]
        if j < 6:
            T[j, 6] = d
        else:
            tail += d * d
    T[6, 6] = math.sqrt(tail)


@numba.njit(**_JIT)
def _sigma_r(work):
    """sigma(R) = sigma(A) into work[W_SVR] (exact path)."""
    C = work[W_C]
    load_columns(work[W_M], 6, C)
    jacobi_singular_values(C, 6, ORDER_6, work[W_D], work[W_SVR])


@numba.njit(**_JIT)
def _rank_and_margin(work, lower7, upper1):
    """(rank of A, force-closure margin) as statics.force_closure. lower7 / upper1: a lower
    bound on sigma_7(T) and an upper bound on sigma_1(T) (they bound sigma_6(A) from below,
    sigma_1(A) from above); R's own singular values are computed only if the bounds leave
    the rank or the noise band undecided."""
    svr = work[W_SVR]
    exact = False
    if lower7 > RANK_TOLERANCE * upper1 * (1.0 + BOUND_SLACK):
        rank = 6
    else:
        _sigma_r(work)
        exact = True
        rank = 0
        if svr[0] > 0.0:
            for i in range(6):
                if svr[i] > RANK_TOLERANCE * svr[0]:
                    rank += 1
    if rank != 6:
        return rank, -1.0
    margin = sector_margin(work[W_Q], work[W_THETA])
    if not exact and abs(margin) <= MARGIN_NOISE * (upper1 / lower7) * (1.0 + BOUND_SLACK):
        _sigma_r(work)
        exact = True
    if exact and abs(margin) <= MARGIN_NOISE * (svr[0] / svr[5]):
        margin = 0.0
    return rank, margin


@numba.njit(**_JIT)
def _check_into(pose, geo, segs, pairs, rsum, row, work):
    """Every figure of one pose into `row` (layout O_*): 0, or -1 for a non-finite pose."""
    for i in range(7):
        if not math.isfinite(pose[i]):
            return -1
    rot = _kinematics(pose, geo, segs, work, row)
    pair_clearances(work[W_CAPS], pairs, rsum, work[W_SOA], row)
    _factorise(work)
    svt = work[W_SVT]
    load_columns(work[W_T], 7, work[W_C])
    jacobi_singular_values(work[W_C], 7, ORDER_7, work[W_D], svt)
    row[O_SIGMA] = svt[6]
    row[O_COND] = svt[0] / svt[6] if svt[6] > 0.0 else np.inf
    rank, margin = _rank_and_margin(work, svt[6], svt[0])
    row[O_RANK] = rank
    row[O_MARGIN] = margin
    f3x, f3y, f3z = gravity_wrench(pose, geo, rot, work[W_W])
    feasible = False
    if rank == 6:
        tau = work[W_TAU]
        apply_pinv(work[W_M], work[W_Q], work[W_W], work[W_Y], tau, False)
        if tension_polygon(work, geo, True) > 0:
            feasible = True
            refine_tensions(work)
    units = work[W_UNITS]
    if feasible:
        tau = work[W_TAU]
        fx, fy, fz = 0.0, 0.0, 0.0
        for k in range(8):
            row[O_TAU + k] = tau[k]
            if geo[G_UPPER + k] != 0.0:
                fx += tau[k] * units[k, 0]
                fy += tau[k] * units[k, 1]
                fz += tau[k] * units[k, 2]
        row[O_ZETA] = (fx + f3x) * rot[9] + (fy + f3y) * rot[10] + (fz + f3z) * rot[11]
    else:
        for k in range(8):
            row[O_TAU + k] = np.nan
        row[O_ZETA] = np.nan
    row[O_FEASIBLE] = 1.0 if feasible else 0.0
    row[O_FALLBACK] = 0.0 if rank == 6 else 1.0
    bits = 0
    limit = row[O_STROKE_OK] == 0.0
    for k in range(8):
        limit = limit or row[O_LENGTH_OK + k] == 0.0
    if limit:
        bits |= BIT_LIMIT
    if row[O_MIN_CLEAR] <= geo[G_THR_CLEAR]:
        bits |= BIT_COLLISION
    if not row[O_SIGMA] > geo[G_THR_SIGMA]:
        bits |= BIT_JACOBIAN
    if not margin > geo[G_THR_FC]:
        bits |= BIT_FORCE_CLOSURE
    if not feasible:
        bits |= BIT_WRENCH
    row[O_BITS] = bits
    return 0


@numba.njit(**_JIT)
def _safe_into(pose, geo, segs, pairs, rsum, row, work):
    """The verdict only, cheapest criteria first, stopping at the first failure: 1 safe,
    0 unsafe, -1 non-finite pose, 2 undecided here (rank(A) < 6 with a force-closure
    threshold below -1: the caller asks check_poses). Same decisions as `_check_into`."""
    for i in range(7):
        if not math.isfinite(pose[i]):
            return -1
    rot = _kinematics(pose, geo, segs, work, row)
    if row[O_STROKE_OK] == 0.0:
        return 0
    for k in range(8):
        if row[O_LENGTH_OK + k] == 0.0:
            return 0
    _factorise(work)
    # sigma_min(J) > t: a Cholesky of T^T T - s^2 I proves it, with s^2 = (t (1 + slack))^2
    # plus a bound on the rounding of T^T T (1e-14 |T|_F^2 >> 7 eps |T|_F^2); t is then a
    # lower bound on sigma_7(T). Otherwise Jacobi decides, as in the full check.
    T = work[W_T]
    thr = geo[G_THR_SIGMA]
    frob2 = 0.0
    for i in range(7):
        for j in range(i, 7):
            frob2 += T[i, j] * T[i, j]
    upper1 = math.sqrt(frob2) * (1.0 + BOUND_SLACK)      # >= sigma_1(T)
    shift2 = (thr * (1.0 + BOUND_SLACK)) ** 2 + GRAM_SHIFT_SLACK * frob2
    if thr > 0.0 and gram_minus_shift_is_pd(T, shift2, work[W_C]):
        lower7 = thr
    else:
        svt = work[W_SVT]
        load_columns(T, 7, work[W_C])
        jacobi_singular_values(work[W_C], 7, ORDER_7, work[W_D], svt)
        if not svt[6] > thr:
            return 0
        lower7 = svt[6]
        upper1 = svt[0]
    rank, margin = _rank_and_margin(work, lower7, upper1)
    if not margin > geo[G_THR_FC]:
        return 0
    if rank != 6:
        return 2
    gravity_wrench(pose, geo, rot, work[W_W])
    apply_pinv(work[W_M], work[W_Q], work[W_W], work[W_Y], work[W_TAU], False)
    if tension_polygon(work, geo, False) == 0:
        return 0
    pair_clearances(work[W_CAPS], pairs, rsum, work[W_SOA], row)
    if row[O_MIN_CLEAR] <= geo[G_THR_CLEAR]:
        return 0
    return 1


@numba.njit(**_JIT)
def check_one(pose, geo, segs, pairs, rsum, row):
    """One pose (7,) into row (O_CLEAR + n_pairs,); see `_check_into`."""
    work = make_work(9 + segs.shape[0], pairs.shape[0])
    return _check_into(pose, geo, segs, pairs, rsum, row, work)


@numba.njit(**_JIT)
def _motion_figures_into(row, work, n_pairs, raw):
    """The motion check's raw figures of the pose just checked into raw (layout
    `motion_layout`: eps (P), L (8), sigma_min(J), margin, sigma_6(A), sigma_1(A), nu), from
    its row and scratch arrays: what `motion_figures._nb_raw` computes with LAPACK, here
    without a second evaluation (doc/design.md §8.4). Only invariants of A and J are passed
    on (singular values, margin, the smallest null-space row norm), no factor of either."""
    for q in range(n_pairs):
        raw[q] = row[O_CLEAR + q]
    for k in range(8):
        raw[n_pairs + k] = row[O_Q + k]
    base = n_pairs + 8
    raw[base + RAW_SIGMA_MIN] = row[O_SIGMA]
    raw[base + RAW_MARGIN] = row[O_MARGIN]
    # sigma(A) = sigma(R) exactly: the check itself may have bounded them only
    _sigma_r(work)
    svr = work[W_SVR]
    raw[base + RAW_SIGMA6] = svr[5]
    raw[base + RAW_SIGMA1] = svr[0]
    nu = 0.0                    # rank < 6: as `motion_figures._nb_force_closure`
    if row[O_RANK] == 6:
        Q = work[W_Q]           # Q[:, 6:8]: an orthonormal basis of null(A)
        nu = np.inf
        for k in range(8):
            nu = min(nu, math.sqrt(Q[k, 6] * Q[k, 6] + Q[k, 7] * Q[k, 7]))
    raw[base + RAW_NU] = nu


@numba.njit(**_JIT)
def check_one_with_motion_figures(pose, geo, segs, pairs, rsum, row, raw):
    """`check_one`, and from the same evaluation the motion check's raw figures of the pose
    into raw (`_motion_figures_into`); 0, or -1 for a non-finite pose (raw untouched)."""
    work = make_work(9 + segs.shape[0], pairs.shape[0])
    status = _check_into(pose, geo, segs, pairs, rsum, row, work)
    if status == 0:
        _motion_figures_into(row, work, pairs.shape[0], raw)
    return status


CHUNK_POSES = 256      # poses per task of the threaded batch kernels


@numba.njit(**_JIT)
def _check_range(poses, geo, segs, pairs, rsum, rows, start, stop):
    """Poses start..stop-1 into rows; the index of the first non-finite pose, or -1."""
    work = make_work(9 + segs.shape[0], pairs.shape[0])
    bad = -1
    for p in range(start, stop):
        if _check_into(poses[p], geo, segs, pairs, rsum, rows[p], work) != 0 and bad < 0:
            bad = p
    return bad


@numba.njit(**_JIT)
def _safe_range(poses, geo, segs, pairs, rsum, out, start, stop):
    work = make_work(9 + segs.shape[0], pairs.shape[0])
    row = np.empty(O_CLEAR + pairs.shape[0])
    for p in range(start, stop):
        out[p] = _safe_into(poses[p], geo, segs, pairs, rsum, row, work)


@numba.njit(**_JIT)
def check_many(poses, geo, segs, pairs, rsum, rows):
    """Poses (P, 7) into rows (P, W), one thread. Returns the index of the first non-finite
    pose, or -1."""
    return _check_range(poses, geo, segs, pairs, rsum, rows, 0, poses.shape[0])


@numba.njit(**_JIT)
def safe_many(poses, geo, segs, pairs, rsum, out):
    """Verdicts of poses (P, 7) into out (P,) int8 (see `_safe_into`), one thread."""
    _safe_range(poses, geo, segs, pairs, rsum, out, 0, poses.shape[0])


@numba.njit(parallel=True, **_JIT)
def check_many_parallel(poses, geo, segs, pairs, rsum, rows):
    """`check_many` with prange over chunks of 256 poses (numba's thread count)."""
    count = poses.shape[0]
    chunks = (count + CHUNK_POSES - 1) // CHUNK_POSES
    status = np.full(chunks, -1, dtype=np.int64)
    for c in numba.prange(chunks):
        status[c] = _check_range(poses, geo, segs, pairs, rsum, rows, c * CHUNK_POSES,
                                 min(count, (c + 1) * CHUNK_POSES))
    for c in range(chunks):
        if status[c] >= 0:
            return status[c]
    return -1


@numba.njit(parallel=True, **_JIT)
def safe_many_parallel(poses, geo, segs, pairs, rsum, out):
    """`safe_many` with prange over chunks of 256 poses."""
    count = poses.shape[0]
    chunks = (count + CHUNK_POSES - 1) // CHUNK_POSES
    for c in numba.prange(chunks):
        _safe_range(poses, geo, segs, pairs, rsum, out, c * CHUNK_POSES, min(count, (c + 1) * CHUNK_POSES))


@numba.njit(**_JIT)
def safe_one(pose, geo, segs, pairs, rsum):
    """The verdict of one pose (see `_safe_into`)."""
    work = make_work(9 + segs.shape[0], pairs.shape[0])
    row = np.empty(O_CLEAR + pairs.shape[0])
    return _safe_into(pose, geo, segs, pairs, rsum, row, work)


@numba.njit(**_JIT)
def rates_one(pose, pose_rate, geo, out):
    """q dot (9,) into out, m/s, for the pose X (7,) and its rate X dot (7,): [x', y', z'] m/s,
    Euler-angle rates rad/s, s23' m/s, as `kinematics.actuator_rates` (dq/dX @ X dot):
    qdot_k = -(v + omega x b_k + s23' R u23 [k on body 3]) . u_k with omega = E(phi) phi',
    qdot_9 = s23'. A zero-length cable has u_k = 0, hence qdot_k = 0, as in numpy."""
    x, y, z, s23 = pose[0], pose[1], pose[2], pose[6]
    rot = body_rotation(pose, geo[G_AXIS], geo[G_AXIS + 1], geo[G_AXIS + 2])
    awx, awy, awz = rot[9], rot[10], rot[11]
    cx, sx = math.cos(pose[3]), math.sin(pose[3])
    vx, vy, vz = pose_rate[0], pose_rate[1], pose_rate[2]
    dpx, dpy, dpz, ds = pose_rate[3], pose_rate[4], pose_rate[5], pose_rate[6]
    # omega = e_x phi_x' + Rx e_y phi_y' + Rx Ry e_z phi_z' (pose.euler_rate_matrix), CS1;
    # Rx Ry e_z is R's last column (r02, r12, r22)
    wx = dpx + rot[2] * dpz
    wy = cx * dpy + rot[5] * dpz
    wz = sx * dpy + rot[8] * dpz
    for k in range(8):
        up = geo[G_UPPER + k]
        bx, by, bz = anchor_offset(geo[G_LOCAL + 3 * k], geo[G_LOCAL + 3 * k + 1],
                                   geo[G_LOCAL + 3 * k + 2], up, s23, geo[G_AXIS],
                                   geo[G_AXIS + 1], geo[G_AXIS + 2], rot)
        ex = geo[G_FRAME + 3 * k] - (x + bx)
        ey = geo[G_FRAME + 3 * k + 1] - (y + by)
        ez = geo[G_FRAME + 3 * k + 2] - (z + bz)
        length = math.sqrt(ex * ex + ey * ey + ez * ez)
        if not length > 0.0:
            out[k] = 0.0
            continue
        ux, uy, uz = ex / length, ey / length, ez / length
        # velocity of anchor B_k: v + omega x b_k + s23' R u23 (body 3 only)
        px = vx + (wy * bz - wz * by) + ds * awx * up
        py = vy + (wz * bx - wx * bz) + ds * awy * up
        pz = vz + (wx * by - wy * bx) + ds * awz * up
        out[k] = -(px * ux + py * uy + pz * uz)
    out[8] = ds
