"""The full safety check of `safety.check_poses`, compiled with numba.

`FastChecker(manipulator, thresholds)` computes, for one pose or a batch, every figure of
`check_poses` (m = 8 cables only; m, rad and N as there), with the same definitions,
tolerances and verdicts: `check(pose) -> FastResult`, `check_batch(poses)` (dict of arrays),
`check_rows(poses)` (packed rows), `safe_batch(poses)` (the verdict); `kernel='simd'` runs the
optional kernel of `batch_check`. numpy stays the reference (test/test_fast_check.py holds the
two to 1e-12). This module holds the stages of one pose and the entry kernels; the concepts
they are built from have a module each (`body_pose`, `segment_distance`, `small_linalg`,
`force_closure_margin`, `tensions`, the scratch arrays `check_work`, the result
`fast_result`). How the figures are computed and what is not ported: doc/design.md §7.1;
timings: doc/benchmarks.md.
"""
from __future__ import annotations

import math

import numba
import numpy as np

from ..model.collision import collision_model
from ..model.manipulator import Manipulator
from ..model.pose import as_pose_batch
from ..model.safety import CRITERIA, SafetyThresholds
from ..model.tolerances import BOUND_SLACK, GRAM_SHIFT_SLACK, MARGIN_NOISE, RANK_TOLERANCE
from .body_pose import anchor_offset, body_rotation
from .check_layout import (BIT_COLLISION, BIT_FORCE_CLOSURE, BIT_JACOBIAN, BIT_LIMIT, BIT_WRENCH,
                           G_AXIS, G_COLUMN, G_COM2, G_COM3, G_EXT, G_FRAME, G_GRAV, G_LMAX,
                           G_LMIN, G_LOCAL, G_MASS2, G_MASS3, G_SIZE, G_SMAX, G_SMIN, G_THR_CLEAR,
                           G_THR_FC, G_THR_SIGMA, G_TMAX, G_TMIN, G_UPPER, M_CABLES, ORDER_6,
                           ORDER_7, O_BITS, O_CLEAR, O_FALLBACK, O_FEASIBLE, O_LENGTH_OK,
                           O_MARGIN, O_MIN_CLEAR, O_Q, O_RANK, O_SIGMA, O_STROKE_OK, O_TAU,
                           O_ZETA, O_COND, ROW_FIELDS)
from .check_work import (W_C, W_CAPS, W_COL6, W_D, W_M, W_OFFSETS, W_Q, W_SOA, W_SVR, W_SVT,
                         W_T, W_TAU, W_THETA, W_UNITS, W_W, W_Y, make_work)
from .fast_result import FastResult
from .force_closure_margin import sector_margin
from .motion_layout import (RAW_MARGIN, RAW_NU, RAW_SIGMA1, RAW_SIGMA6, RAW_SIGMA_MIN,
                            raw_size)
from .numba_cache import compile_notice
from .segment_distance import pair_clearances
from .small_linalg import (gram_minus_shift_is_pd, householder_qr_8x6, jacobi_singular_values,
                           load_columns)
from .tensions import apply_pinv, gravity_wrench, refine_tensions, tension_polygon

__all__ = ['FastChecker', 'FastResult', 'ROW_FIELDS', 'rates_one', 'warm_up']

_JIT = dict(cache=True, fastmath=False, error_model='numpy', nogil=True)
_INLINE = dict(_JIT, inline='always')

# what a cold compile of a threaded batch variant takes (quoted on stderr at its first use)
EXPECTED_THREADED_COMPILE = 'about 1 min'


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


_CHUNK = 256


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
    chunks = (count + _CHUNK - 1) // _CHUNK
    status = np.full(chunks, -1, dtype=np.int64)
    for c in numba.prange(chunks):
        status[c] = _check_range(poses, geo, segs, pairs, rsum, rows, c * _CHUNK,
                                 min(count, (c + 1) * _CHUNK))
    for c in range(chunks):
        if status[c] >= 0:
            return status[c]
    return -1


@numba.njit(parallel=True, **_JIT)
def safe_many_parallel(poses, geo, segs, pairs, rsum, out):
    """`safe_many` with prange over chunks of 256 poses."""
    count = poses.shape[0]
    chunks = (count + _CHUNK - 1) // _CHUNK
    for c in numba.prange(chunks):
        _safe_range(poses, geo, segs, pairs, rsum, out, c * _CHUNK, min(count, (c + 1) * _CHUNK))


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


# ---------------------------------------------------------------------------------------------
# Python API

def _serial(count: int) -> bool:
    """One thread for small batches or when numba is set to one thread (the parallel
    kernels are compiled only when first used)."""
    return count <= 2 * _CHUNK or numba.get_num_threads() == 1


class FastChecker:
    """The compiled safety check for one manipulator (m = 8) and one set of thresholds.

    external_wrench: optional constant (6,) [N; N m about O2, CS1] added to gravity, as
    `check_poses(..., external_wrench=...)`.
    """

    def __init__(self, manipulator: Manipulator, thresholds: SafetyThresholds | None = None,
                 external_wrench=None):
        if manipulator.cable_count != M_CABLES:
            raise ValueError(f'FastChecker: needs m = 8 cables, the manipulator '
                             f"'{manipulator.name}' has {manipulator.cable_count}")
        self.manipulator = manipulator
        self.thresholds = thresholds or SafetyThresholds()
        model = collision_model(manipulator)
        self.pair_names = model.pair_names
        geo = np.zeros(G_SIZE)
        geo[G_FRAME:G_FRAME + 24] = manipulator.frame_points_m.ravel()
        geo[G_LOCAL:G_LOCAL + 24] = manipulator.anchors_local_m.ravel()
        geo[G_UPPER:G_UPPER + 8] = manipulator.upper_mask
        geo[G_AXIS:G_AXIS + 3] = manipulator.prismatic_axis
        geo[G_COM2:G_COM2 + 3] = manipulator.com_body2_m
        geo[G_COM3:G_COM3 + 3] = manipulator.com_body3_m
        geo[G_MASS2] = manipulator.mass_body2_kg
        geo[G_MASS3] = manipulator.mass_body3_kg
        geo[G_GRAV:G_GRAV + 3] = manipulator.gravity_mps2
        geo[G_COLUMN] = manipulator.column_length_m
        geo[G_SMIN] = manipulator.stroke_min_m
        geo[G_SMAX] = manipulator.stroke_max_m
        geo[G_LMIN] = manipulator.cable_length_min_m
        geo[G_LMAX] = manipulator.cable_length_max_m
        geo[G_TMIN] = manipulator.tension_min_n
        geo[G_TMAX] = manipulator.tension_max_n
        geo[G_THR_CLEAR] = self.thresholds.clearance_min_m
        geo[G_THR_SIGMA] = self.thresholds.sigma_min_threshold
        geo[G_THR_FC] = self.thresholds.force_closure_margin_min
        self.external_wrench = None
        if external_wrench is not None:
            ext = np.asarray(external_wrench, dtype=float)
            if ext.shape != (6,) or not np.all(np.isfinite(ext)):
                raise ValueError('external_wrench: expected 6 finite numbers')
            geo[G_EXT:G_EXT + 6] = ext
            self.external_wrench = ext
        self._geo = geo
        self._segs = np.array(model.platform_segments, dtype=np.int64).reshape(-1, 2)
        self._pairs = np.stack([model.pair_first, model.pair_second], axis=1).astype(np.int64)
        self._rsum = np.array(model.pair_radius_sum_m, dtype=float)
        self.width = O_CLEAR + len(self.pair_names)
        self.sweeps = 8             # most Jacobi sweeps of the SIMD kernel (batch_check)
        self.last_redo_count = 0

    # -- one pose ---------------------------------------------------------------------------
    def check_row(self, pose) -> np.ndarray:
        """The packed result row of one pose (no reference fallback applied)."""
        pose = np.ascontiguousarray(pose, dtype=np.float64)
        if pose.shape != (7,):
            raise ValueError(f'pose: expected shape (7,), got {pose.shape}')
        row = np.empty(self.width)
        if check_one(pose, self._geo, self._segs, self._pairs, self._rsum, row) != 0:
            raise ValueError('pose: contains NaN or inf')
        return row

    def check(self, pose) -> FastResult:
        """Every figure of the safety check of one pose (7,)."""
        row = self.check_row(pose)
        if row[O_FALLBACK]:
            self._reference_tensions(np.asarray(pose, dtype=float)[None], row[None])
        return FastResult(row, self.thresholds)

    def check_with_motion_figures(self, pose) -> tuple[FastResult, np.ndarray]:
        """`check(pose)` and, from the same evaluation, the pose's raw figures for the motion
        check (`MotionChecker.check(..., end_figures=...)`; layout `motion_layout`): the
        command check evaluates its end pose once (doc/design.md §8.4)."""
        pose = np.ascontiguousarray(pose, dtype=np.float64)
        if pose.shape != (7,):
            raise ValueError(f'pose: expected shape (7,), got {pose.shape}')
        row = np.empty(self.width)
        raw = np.empty(raw_size(len(self.pair_names), M_CABLES))
        if check_one_with_motion_figures(pose, self._geo, self._segs, self._pairs, self._rsum,
                                         row, raw) != 0:
            raise ValueError('pose: contains NaN or inf')
        if row[O_FALLBACK]:
            self._reference_tensions(pose[None], row[None])
        return FastResult(row, self.thresholds), raw

    def actuator_rates(self, pose, pose_rate) -> np.ndarray:
        """q dot (9,), m/s, of the pose X (7,) moving at X dot (7,) (m/s, Euler-angle rates
        rad/s, m/s): `kinematics.actuator_rates` compiled (~1 us instead of ~150 us)."""
        pose = np.ascontiguousarray(pose, dtype=np.float64)
        pose_rate = np.ascontiguousarray(pose_rate, dtype=np.float64)
        if pose.shape != (7,) or pose_rate.shape != (7,):
            raise ValueError(f'pose, pose_rate: expected shapes (7,), got {pose.shape}, '
                             f'{pose_rate.shape}')
        out = np.empty(9)
        rates_one(pose, pose_rate, self._geo, out)
        return out

    # -- batches ----------------------------------------------------------------------------
    def check_rows(self, poses, kernel: str = 'auto', out: np.ndarray | None = None
                   ) -> np.ndarray:
        """Packed rows (P, width) of poses (P, 7), reference fallback applied.

        kernel: 'per_pose' (the per-pose kernel in a loop; threaded for large batches when
        numba has more than one thread) or 'auto' (the same), or 'simd' (`batch_check`:
        blocks of poses, vectorised across poses, one thread, ~4x the per-pose loop; the
        rare pose it cannot prove equal to the per-pose result is recomputed per pose). The
        SIMD kernel is optional: its first use on a machine compiles it for minutes (said on
        stderr, `numba_cache.compile_notice`). The figures agree to ~1e-15, not bit for bit.
        `last_redo_count`: poses the SIMD kernel handed to the per-pose kernel.

        out: optional (P, width) float64 C-contiguous writeable array, not overlapping
        poses, that receives the rows (and is returned); a reused buffer spares a batch
        the page faults of a fresh array (~10 % of the SIMD kernel's time at 200,000
        poses). Anything else: ValueError."""
        poses = np.ascontiguousarray(poses, dtype=np.float64)
        if poses.ndim != 2 or poses.shape[1] != 7:
            raise ValueError(f'poses: expected shape (P, 7), got {poses.shape}')
        if kernel not in ('auto', 'simd', 'per_pose'):
            raise ValueError(f"kernel: 'auto', 'simd' or 'per_pose', got {kernel!r}")
        count = poses.shape[0]
        if out is None:
            rows = np.empty((count, self.width))
        else:
            if not isinstance(out, np.ndarray) or out.dtype != np.float64 or \
                    out.shape != (count, self.width) or not out.flags.c_contiguous or \
                    not out.flags.writeable:
                raise ValueError(f'out: expected a writeable C-contiguous float64 array of '
                                 f'shape {(count, self.width)}, got '
                                 f'{getattr(out, "shape", None)} '
                                 f'{getattr(out, "dtype", type(out).__name__)}')
            if np.may_share_memory(out, poses):
                raise ValueError('out: overlaps poses')
            rows = out
        args = (poses, self._geo, self._segs, self._pairs, self._rsum, rows)
        self.last_redo_count = 0
        if kernel == 'simd':
            from . import batch_check
            redo = np.zeros(count, dtype=np.uint8)
            with compile_notice(batch_check.check_rows_simd, batch_check.__file__,
                                'the SIMD batch kernel', batch_check.EXPECTED_COMPILE):
                bad, _n = batch_check.check_rows_simd(*args, redo, self.sweeps,
                                                     batch_check.STAGE_OUTPUT)
            if bad < 0:
                again = np.flatnonzero(redo)
                self.last_redo_count = int(again.size)
                if again.size:
                    sub = np.empty((again.size, self.width))
                    check_many(poses[again], self._geo, self._segs, self._pairs,
                               self._rsum, sub)
                    rows[again] = sub
        elif _serial(count):
            bad = check_many(*args)
        else:
            with compile_notice(check_many_parallel, __file__,
                                'the threaded per-pose batch kernel', EXPECTED_THREADED_COMPILE):
                bad = check_many_parallel(*args)
        if bad >= 0:
            raise ValueError(f'poses: contains NaN or inf (first at pose {bad})')
        fallback = np.flatnonzero(rows[:, O_FALLBACK] != 0.0)
        if fallback.size:
            sub = rows[fallback]
            self._reference_tensions(poses[fallback], sub)
            rows[fallback] = sub
        return rows

    def check_batch(self, poses) -> dict:
        """Every figure for poses (..., 7): a dict of arrays with leading shape `...`:
        q, clearance_m, min_clearance_m, sigma_min, condition_number, force_closure_margin,
        force_closure_rank, tensions_n, prismatic_force_n, wrench_feasible, stroke_within,
        cable_length_within, reference_fallback, verdict_bits, and one bool array per
        criterion (limit, collision, jacobian_singular, force_closure_singular,
        wrench_infeasible) plus safe."""
        poses = as_pose_batch(poses)
        batch = poses.shape[:-1]
        rows = self.check_rows(poses.reshape(-1, 7))
        return self.rows_to_dict(rows, batch)

    def rows_to_dict(self, rows: np.ndarray, batch=None) -> dict:
        batch = (rows.shape[0],) if batch is None else tuple(batch)
        out = {}
        for name, (start, size) in ROW_FIELDS.items():
            part = rows[:, start:start + size]
            out[name] = part.reshape(batch + ((size,) if size > 1 else ()))
        out['clearance_m'] = rows[:, O_CLEAR:].reshape(batch + (rows.shape[1] - O_CLEAR,))
        for name in ('wrench_feasible', 'stroke_within', 'cable_length_within',
                     'reference_fallback'):
            out[name] = out[name] != 0.0
        out['force_closure_rank'] = out['force_closure_rank'].astype(int)
        bits = out['verdict_bits'].astype(np.int64)
        out['verdict_bits'] = bits
        for k, criterion in enumerate(CRITERIA):
            out[criterion] = (bits >> k & 1).astype(bool)
        out['safe'] = bits == 0
        return out

    def safe_batch(self, poses, kernel: str = 'auto') -> np.ndarray:
        """(...) bool: safe poses. kernel 'auto'/'per_pose': the verdict only, per pose
        (stops at the first failed criterion); 'simd': the full SIMD check (faster on large
        batches, see `check_rows`)."""
        poses = as_pose_batch(poses)
        batch = poses.shape[:-1]
        flat = np.ascontiguousarray(poses.reshape(-1, 7))
        if kernel == 'simd':
            return (self.check_rows(flat, kernel='simd')[:, O_BITS] == 0).reshape(batch)
        if kernel not in ('auto', 'per_pose'):
            raise ValueError(f"kernel: 'auto', 'simd' or 'per_pose', got {kernel!r}")
        out = np.empty(flat.shape[0], dtype=np.int8)
        if _serial(flat.shape[0]):
            safe_many(flat, self._geo, self._segs, self._pairs, self._rsum, out)
        else:
            with compile_notice(safe_many_parallel, __file__,
                                'the threaded per-pose verdict kernel', EXPECTED_THREADED_COMPILE):
                safe_many_parallel(flat, self._geo, self._segs, self._pairs, self._rsum, out)
        if np.any(out < 0):
            raise ValueError(f'poses: contains NaN or inf (first at pose '
                             f'{int(np.flatnonzero(out < 0)[0])})')
        undecided = np.flatnonzero(out == 2)
        if undecided.size:
            out[undecided] = self.check_rows(flat[undecided])[:, O_BITS] == 0
        return (out == 1).reshape(batch)

    def safe(self, pose) -> bool:
        """The verdict of one pose (7,) only (stops at the first failed criterion)."""
        pose = np.ascontiguousarray(pose, dtype=np.float64)
        if pose.shape != (7,):
            raise ValueError(f'pose: expected shape (7,), got {pose.shape}')
        verdict = safe_one(pose, self._geo, self._segs, self._pairs, self._rsum)
        if verdict < 0:
            raise ValueError('pose: contains NaN or inf')
        if verdict == 2:
            return self.check(pose).safe
        return verdict == 1

    def _reference_tensions(self, poses: np.ndarray, rows: np.ndarray) -> None:
        """rank(A) < 6: tensions, zeta_9 and feasibility from check_poses (NNLS fallback)."""
        from ..model.safety import check_poses
        report = check_poses(self.manipulator, poses, self.thresholds,
                             None if self.external_wrench is None else
                             np.broadcast_to(self.external_wrench, (len(poses), 6)))
        rows[:, O_TAU:O_TAU + 8] = report.tensions_n
        rows[:, O_ZETA] = report.prismatic_force_n
        rows[:, O_FEASIBLE] = report.wrench_feasible
        bits = rows[:, O_BITS].astype(np.int64) & ~BIT_WRENCH
        bits |= np.where(report.wrench_feasible, 0, BIT_WRENCH)
        rows[:, O_BITS] = bits


def warm_up(manipulator: Manipulator | None = None, parallel: bool = False,
            simd: bool = False) -> float:
    """Compile (or load from the cache) the per-pose kernels (with parallel, also their
    threaded batch variants; with simd, the SIMD batch kernel); returns the seconds it took."""
    import time
    from ..model.manipulator import thesis_manipulator
    start = time.perf_counter()
    checker = FastChecker(manipulator or thesis_manipulator())
    pose = np.array([5.0, 5.0, 4.5, 0.0, 0.0, 0.0, 2.0])
    checker.check(pose)
    checker.check_with_motion_figures(pose)
    checker.check_rows(pose[None])
    checker.safe_batch(pose[None])
    checker.safe(pose)
    checker.actuator_rates(pose, np.zeros(7))
    if simd:
        checker.check_rows(np.repeat(pose[None], 32, axis=0), kernel='simd')
    if parallel and numba.config.NUMBA_NUM_THREADS > 1:
        many = np.repeat(pose[None], 4 * _CHUNK, axis=0)   # above _serial's limit
        checker.check_rows(many)
        checker.safe_batch(many)
    return time.perf_counter() - start
