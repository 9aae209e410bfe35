"""The figures of the motion check at one pose, compiled (numba): the kernels of
`analyses.motion_reference.evaluate_figures` and `analyses.motion_bounds` (rate bounds and
certified steps), one pose and one figure at a time, for `motion_kernel`'s advancement.

Each `_nb_*` function mirrors the numpy function named in its docstring; test/test_motion.py
holds the compiled motion check to the numpy one. Poses X = [x, y, z, phi_x, phi_y, phi_z,
s23] (m, rad), points in CS1 (m). Method: doc/design.md §8.
"""
from __future__ import annotations

import math

import numba
import numpy as np

from ..model.tolerances import MARGIN_NOISE, RANK_TOLERANCE
from .body_pose import anchor_offset, body_rotation
from .force_closure_margin import largest_gap, sector_margin, sort_ascending
from .motion_layout import (LENGTH_FRACTION, SB_ACCEL, SB_OFFSET, SB_RATE, SB_SCALARS,
                            SB_SPEED)
from .segment_distance import segment_squared_distance

# cached on disk (a cold compile takes 10-15 s, which every node start would otherwise pay)
_NB = dict(cache=True, fastmath=False, error_model='numpy')
# helpers are only called from numba code: no Python wrapper to compile
_NBI = dict(_NB, no_cpython_wrapper=True, no_cfunc_wrapper=True)


@numba.njit(**_NBI)
def _nb_pose(t, x0, x1, x):
    for i in range(7):
        x[i] = (1.0 - t) * x0[i] + t * x1[i]


@numba.njit(**_NBI)
def _nb_points(x, frame, local, upper, axis, column_length, rot, offsets, pts):
    """Rotation (3, 3), anchor offsets b_i (m, 3) and all 2m + 2 points (see
    `capsule_points`), from `body_pose` as in the per-pose check."""
    m = frame.shape[0]
    r = body_rotation(x, axis[0], axis[1], axis[2])
    for i in range(3):
        for j in range(3):
            rot[i, j] = r[3 * i + j]
    for k in range(m):
        b = anchor_offset(local[k, 0], local[k, 1], local[k, 2], upper[k], x[6], axis[0],
                          axis[1], axis[2], r)
        for i in range(3):
            offsets[k, i] = b[i]
            pts[k, i] = frame[k, i]
            pts[m + k, i] = x[i] + b[i]
    for i in range(3):
        pts[2 * m, i] = x[i]
        pts[2 * m + 1, i] = x[i] + column_length * r[9 + i]


@numba.njit(**_NBI)
def _nb_pair_distance(pts, ids):
    return math.sqrt(segment_squared_distance(
        pts[ids[0], 0], pts[ids[0], 1], pts[ids[0], 2], pts[ids[1], 0], pts[ids[1], 1],
        pts[ids[1], 2], pts[ids[2], 0], pts[ids[2], 1], pts[ids[2], 2], pts[ids[3], 0],
        pts[ids[3], 1], pts[ids[3], 2]))


@numba.njit(**_NBI)
def _nb_matrices(pts, offsets, rot, axis, upper, m, jac, amat, lengths):
    """J (m+1, 7) as `kinematics.jacobian_twist`, A (6, m) as `structure_matrix`, lengths."""
    ax = rot[0, 0] * axis[0] + rot[0, 1] * axis[1] + rot[0, 2] * axis[2]
    ay = rot[1, 0] * axis[0] + rot[1, 1] * axis[1] + rot[1, 2] * axis[2]
    az = rot[2, 0] * axis[0] + rot[2, 1] * axis[1] + rot[2, 2] * axis[2]
    for r in range(m + 1):
        for c in range(7):
            jac[r, c] = 0.0
    jac[m, 6] = 1.0
    for k in range(m):
        cx = pts[k, 0] - pts[m + k, 0]
        cy = pts[k, 1] - pts[m + k, 1]
        cz = pts[k, 2] - pts[m + k, 2]
        length = math.sqrt(cx * cx + cy * cy + cz * cz)
        lengths[k] = length
        inv = 1.0 / length if length > 0 else 0.0
        ux, uy, uz = cx * inv, cy * inv, cz * inv
        bx, by, bz = offsets[k, 0], offsets[k, 1], offsets[k, 2]
        mx = by * uz - bz * uy
        my = bz * ux - bx * uz
        mz = bx * uy - by * ux
        jac[k, 0], jac[k, 1], jac[k, 2] = -ux, -uy, -uz
        jac[k, 3], jac[k, 4], jac[k, 5] = -mx, -my, -mz
        jac[k, 6] = -(ux * ax + uy * ay + uz * az) * upper[k]
        amat[0, k], amat[1, k], amat[2, k] = -ux, -uy, -uz
        amat[3, k], amat[4, k], amat[5, k] = -mx, -my, -mz


@numba.njit(**_NBI)
def _nb_sigma_min(jac):
    """Smallest singular value of J (LAPACK SVD, as `kinematics.jacobian_conditioning`)."""
    _u, sv, _vh = np.linalg.svd(jac)
    return sv[sv.shape[0] - 1]


@numba.njit(**_NBI)
def _nb_force_closure(amat):
    """(margin, sigma_6, sigma_1, nu, U, s, Vh) of A (6, 8), the margin as
    `statics.force_closure` (m = 8)."""
    u_mat, sv, vh = np.linalg.svd(amat)
    m = amat.shape[1]
    s1 = sv[0]
    rank = 0
    for i in range(6):
        if sv[i] > RANK_TOLERANCE * s1:
            rank += 1
    if s1 <= 0:
        rank = 0
    s6 = sv[5]
    if rank < 6:
        return -1.0, s6, s1, 0.0, u_mat, sv, vh
    nu = np.inf
    for k in range(m):
        nu = min(nu, math.hypot(vh[6, k], vh[7, k]))
    margin = sector_margin(vh.T, np.empty(m))       # rows n_k = (vh[6, k], vh[7, k])
    if abs(margin) <= MARGIN_NOISE * (s1 / s6):
        margin = 0.0
    return margin, s6, s1, nu, u_mat, sv, vh


@numba.njit(**_NBI)
def _nb_raw(x, frame, local, upper, axis, column_length, pair_points, radius_sum, raw):
    """Every raw figure of a pose: raw = [eps (P), L (m), sigma_min(J), margin, sigma_6,
    sigma_1, nu] (clearances without the threshold). Independent of the step."""
    m = frame.shape[0]
    n_pairs = pair_points.shape[0]
    rot = np.empty((3, 3))
    offsets = np.empty((m, 3))
    pts = np.empty((2 * m + 2, 3))
    _nb_points(x, frame, local, upper, axis, column_length, rot, offsets, pts)
    for q in range(n_pairs):
        raw[q] = _nb_pair_distance(pts, pair_points[q]) - radius_sum[q]
    jac = np.empty((m + 1, 7))
    amat = np.empty((6, m))
    lengths = np.empty(m)
    _nb_matrices(pts, offsets, rot, axis, upper, m, jac, amat, lengths)
    for k in range(m):
        raw[n_pairs + k] = lengths[k]
    raw[n_pairs + m] = _nb_sigma_min(jac)
    margin, s6, s1, nu, _u, _s, _vh = _nb_force_closure(amat)
    raw[n_pairs + m + 1] = margin
    raw[n_pairs + m + 2] = s6
    raw[n_pairs + m + 3] = s1
    raw[n_pairs + m + 4] = nu


@numba.njit(**_NBI)
def _nb_bounds(x0, x1, local, upper, axis, column_length, pair_points, tol, sb, pair_rate):
    """The `StepRateBounds` figures, in place: sb rows anchor speed, offset max, offset rate,
    offset accel, and in the last row [omega, omega_rate, tau]; pair_rate (P,)."""
    m = local.shape[0]
    dpx, dpy, dpz = x1[0] - x0[0], x1[1] - x0[1], x1[2] - x0[2]
    dp = math.sqrt(dpx * dpx + dpy * dpy + dpz * dpz)
    fx, fy, fz = x1[3] - x0[3], x1[4] - x0[4], x1[5] - x0[5]
    s = min(1.0, max(abs(x0[4]), abs(x1[4])))
    w = math.sqrt(max(0.0, fx * fx + fy * fy + fz * fz + 2.0 * s * abs(fx * fz)))
    w1 = abs(fx * fy) + abs(fz) * math.sqrt(fx * fx + fy * fy)
    ds = abs(x1[6] - x0[6])
    for k in range(m):
        n0 = 0.0
        n1 = 0.0
        for i in range(3):
            v0 = local[k, i] + x0[6] * axis[i] * upper[k]
            v1 = local[k, i] + x1[6] * axis[i] * upper[k]
            n0 += v0 * v0
            n1 += v1 * v1
        bmax = max(math.sqrt(n0), math.sqrt(n1))
        brate = w * bmax + ds * upper[k]
        sb[SB_OFFSET, k] = bmax
        sb[SB_RATE, k] = brate
        sb[SB_ACCEL, k] = w1 * bmax + w * brate + w * ds * upper[k]
        sb[SB_SPEED, k] = dp + brate
    speed = np.empty(2 * m + 2)
    for k in range(m):
        speed[k] = 0.0
        speed[m + k] = sb[SB_SPEED, k]
    speed[2 * m] = dp
    speed[2 * m + 1] = dp + w * column_length
    for q in range(pair_points.shape[0]):
        ids = pair_points[q]
        pair_rate[q] = max(speed[ids[0]], speed[ids[1]]) + max(speed[ids[2]], speed[ids[3]])
    largest = 0.0
    for i in range(7):
        largest = max(largest, abs(x1[i] - x0[i]))
    sb[SB_SCALARS, 0] = w
    sb[SB_SCALARS, 1] = w1
    sb[SB_SCALARS, 2] = tol / largest if largest > 0 else np.inf


@numba.njit(**_NBI)
def _nb_div(f, rate):
    return f / rate if rate > 0 else np.inf


@numba.njit(**_NBI)
def _nb_rates(lengths, sb, upper):
    """(cap, rate_J, rate_A, accel_J, accel_A) as `matrix_rates`, for one pose."""
    m = lengths.shape[0]
    w, w1 = sb[SB_SCALARS, 0], sb[SB_SCALARS, 1]
    cap = np.inf
    sa = 0.0
    sj = 0.0
    sa2 = 0.0
    sj2 = 0.0
    for k in range(m):
        vb = sb[SB_SPEED, k]
        if vb > 0:
            cap = min(cap, (1.0 - LENGTH_FRACTION) * lengths[k] / vb)
            low = LENGTH_FRACTION * lengths[k]
            udot = vb / low if low > 0 else np.inf
            uacc = sb[SB_ACCEL, k] / low + 3.0 * udot * udot if low > 0 else np.inf
        else:
            udot = 0.0
            uacc = 0.0
        mdot = sb[SB_RATE, k] + sb[SB_OFFSET, k] * udot
        macc = sb[SB_ACCEL, k] + 2.0 * sb[SB_RATE, k] * udot + sb[SB_OFFSET, k] * uacc
        edot = udot + w
        eacc = uacc + 2.0 * udot * w + w1 + w * w
        col = udot * udot + mdot * mdot
        col2 = uacc * uacc + macc * macc
        sa += col
        sj += col + upper[k] * edot * edot
        sa2 += col2
        sj2 += col2 + upper[k] * eacc * eacc
    return cap, math.sqrt(sj), math.sqrt(sa), math.sqrt(sj2), math.sqrt(sa2)


@numba.njit(**_NBI)
def _nb_exact_rates(x, x0, x1, pts, offsets, rot, axis, upper, m, jdot, adot):
    """Exact dJ/dt (m+1, 7) and dA/dt (6, m) along the step at pose x (as `exact_rates`)."""
    sx, cx = math.sin(x[3]), math.cos(x[3])
    sy, cy = math.sin(x[4]), math.cos(x[4])
    fx, fy, fz = x1[3] - x0[3], x1[4] - x0[4], x1[5] - x0[5]
    ds = x1[6] - x0[6]
    # omega = E(phi) phi_dot (`pose.euler_rate_matrix`)
    ox = fx + sy * fz
    oy = cx * fy - sx * cy * fz
    oz = sx * fy + cx * cy * fz
    ax = rot[0, 0] * axis[0] + rot[0, 1] * axis[1] + rot[0, 2] * axis[2]
    ay = rot[1, 0] * axis[0] + rot[1, 1] * axis[1] + rot[1, 2] * axis[2]
    az = rot[2, 0] * axis[0] + rot[2, 1] * axis[1] + rot[2, 2] * axis[2]
    adx, ady, adz = oy * az - oz * ay, oz * ax - ox * az, ox * ay - oy * ax
    for r in range(m + 1):
        for c in range(7):
            jdot[r, c] = 0.0
    for k in range(m):
        bx, by, bz = offsets[k, 0], offsets[k, 1], offsets[k, 2]
        bdx = oy * bz - oz * by + ax * ds * upper[k]
        bdy = oz * bx - ox * bz + ay * ds * upper[k]
        bdz = ox * by - oy * bx + az * ds * upper[k]
        cdx = -(x1[0] - x0[0] + bdx)
        cdy = -(x1[1] - x0[1] + bdy)
        cdz = -(x1[2] - x0[2] + bdz)
        cx_ = pts[k, 0] - pts[m + k, 0]
        cy_ = pts[k, 1] - pts[m + k, 1]
        cz_ = pts[k, 2] - pts[m + k, 2]
        length = math.sqrt(cx_ * cx_ + cy_ * cy_ + cz_ * cz_)
        inv = 1.0 / length if length > 0 else 0.0
        ux, uy, uz = cx_ * inv, cy_ * inv, cz_ * inv
        along = ux * cdx + uy * cdy + uz * cdz
        udx = (cdx - ux * along) * inv
        udy = (cdy - uy * along) * inv
        udz = (cdz - uz * along) * inv
        mdx = (bdy * uz - bdz * uy) + (by * udz - bz * udy)
        mdy = (bdz * ux - bdx * uz) + (bz * udx - bx * udz)
        mdz = (bdx * uy - bdy * ux) + (bx * udy - by * udx)
        edot = udx * ax + udy * ay + udz * az + ux * adx + uy * ady + uz * adz
        jdot[k, 0], jdot[k, 1], jdot[k, 2] = -udx, -udy, -udz
        jdot[k, 3], jdot[k, 4], jdot[k, 5] = -mdx, -mdy, -mdz
        jdot[k, 6] = -edot * upper[k]
        adot[0, k], adot[1, k], adot[2, k] = -udx, -udy, -udz
        adot[3, k], adot[4, k], adot[5, k] = -mdx, -mdy, -mdz


@numba.njit(**_NBI)
def _nb_quadratic(value, slope, curvature):
    """Largest d >= 0 with value + slope d - curvature d^2 / 2 >= 0 (as `quadratic_step`)."""
    if not value > 0 or not math.isfinite(slope):
        return 0.0
    if curvature > 0:
        d = (slope + math.sqrt(slope * slope + 2.0 * curvature * value)) / curvature
    elif slope < 0:
        d = -value / slope
    else:
        d = np.inf
    return d if d > 0 else 0.0


@numba.njit(**_NBI)
def _nb_jacobian_steps(f, thr_s, u_mat, sv, vh, jdot, cap, rate_j, acc_j):
    """(forward, backward) certified steps of sigma_min(J) - thr_s (as `jacobian_steps`),
    from the SVD U, s, Vh of J that gave f."""
    if not f > 0:
        return 0.0, 0.0
    lip = min(cap, _nb_div(f, rate_j))
    n = sv.shape[0]
    s1, s2, top = sv[n - 1], sv[n - 2], sv[0]
    lam_dot = 0.0
    for r in range(u_mat.shape[0]):
        row = 0.0
        for c in range(vh.shape[1]):
            row += jdot[r, c] * vh[n - 1, c]
        lam_dot += u_mat[r, n - 1] * row
    lam_dot *= 2.0 * s1
    d0 = min(cap, _nb_div(s2 - s1, 4.0 * rate_j))
    grow = rate_j * d0
    gap = (s2 - grow) ** 2 - (s1 + grow) ** 2
    if not gap > 0:
        return lip, lip
    norm = top + grow
    h_dot = 2.0 * norm * rate_j
    curvature = 2.0 * norm * acc_j + 2.0 * rate_j * rate_j + 2.0 * h_dot * h_dot / gap
    if not math.isfinite(curvature):
        return lip, lip
    target = max(thr_s, 0.0)
    value = s1 * s1 - target * target
    fwd = min(d0, _nb_quadratic(value, lam_dot, curvature))
    bwd = min(d0, _nb_quadratic(value, -lam_dot, curvature))
    return max(lip, fwd), max(lip, bwd)


@numba.njit(**_NBI)
def _nb_fc_steps(f, thr_fc, s6, s1, nu, u_mat, sv, vh, adot, cap, rate_a, acc_a):
    """(forward, backward) certified steps of margin - thr_fc (as `force_closure_steps`)."""
    if not f > 0:
        return 0.0, 0.0
    x_margin = f * nu * s6 / (1.0 + f * (1.0 + nu))
    x_rank = (s6 - RANK_TOLERANCE * s1) / (1.0 + RANK_TOLERANCE)
    lip = min(cap, _nb_div(max(min(x_margin, x_rank), 0.0), rate_a))
    m = vh.shape[0]
    # A^+ A' N (m, 2), N = rows 6, 7 of Vh transposed
    pa = np.zeros((6, 2))                    # A' N
    for i in range(6):
        for d in range(2):
            acc = 0.0
            for k in range(m):
                acc += adot[i, k] * vh[6 + d, k]
            pa[i, d] = acc
    ut = np.zeros((6, 2))                    # Sigma^-1 U^T A' N
    for i in range(6):
        for d in range(2):
            acc = 0.0
            for r in range(6):
                acc += u_mat[r, i] * pa[r, d]
            ut[i, d] = acc / sv[i]
    theta = np.empty(m)
    norms = np.empty(m)
    for k in range(m):
        norms[k] = math.hypot(vh[6, k], vh[7, k])
        theta[k] = math.atan2(vh[7, k], vh[6, k])
    order = np.empty(m)
    for k in range(m):
        order[k] = theta[k]
    sort_ascending(order, m)
    best_gap, start = largest_gap(order, m)        # l*: the middle of the largest gap
    middle = start + 0.5 * best_gap
    lx, ly = -math.cos(middle), -math.sin(middle)
    d0 = min(cap, _nb_div(nu * s6, 4.0 * rate_a))
    d0 = min(d0, 0.5 * _nb_div(s6 - RANK_TOLERANCE * s1, (1.0 + RANK_TOLERANCE) * rate_a))
    sigma_low = s6 - rate_a * d0
    if not sigma_low > 0:
        return lip, lip
    n_acc = 3.0 * rate_a * rate_a / (sigma_low * sigma_low) + acc_a / sigma_low
    n_vel = rate_a / sigma_low
    fwd = np.inf
    bwd = np.inf
    for k in range(m):
        nx, ny = vh[6, k] / norms[k], vh[7, k] / norms[k]
        # row k of dN/dt = -A^+ A' N = -V_1 (Sigma^-1 U^T A' N)
        dx = 0.0
        dy = 0.0
        for i in range(6):
            dx -= vh[i, k] * ut[i, 0]
            dy -= vh[i, k] * ut[i, 1]
        along = nx * dx + ny * dy
        g_dot = ((dx - nx * along) * lx + (dy - ny * along) * ly) / norms[k]
        value = nx * lx + ny * ly - thr_fc
        norm_low = norms[k] - rate_a * d0 / sigma_low
        if not (norm_low > 0 and value > 0):
            return lip, lip
        curvature = n_acc / norm_low + 3.0 * n_vel * n_vel / (norm_low * norm_low)
        if not math.isfinite(curvature):
            return lip, lip
        fwd = min(fwd, _nb_quadratic(value, g_dot, curvature))
        bwd = min(bwd, _nb_quadratic(value, -g_dot, curvature))
    return max(lip, min(d0, fwd)), max(lip, min(d0, bwd))


@numba.njit(**_NBI)
def _nb_figure_from_raw(j, raw, n_pairs, m, thr_c, thr_s, thr_fc, l_min, l_max, upper, sb,
                        pair_rate):
    """(f, h) of figure j from a raw vector of `_nb_raw` (first-order steps only: the raw
    vector does not depend on the step)."""
    if j < n_pairs:
        f = raw[j] - thr_c
        return f, _nb_div(max(f, 0.0), pair_rate[j])
    if j < n_pairs + 2 * m:
        k = (j - n_pairs) % m
        length = raw[n_pairs + k]
        f = length - l_min if j < n_pairs + m else l_max - length
        return f, _nb_div(max(f, 0.0), sb[SB_SPEED, k])
    cap, rate_j, rate_a, _aj, _aa = _nb_rates(raw[n_pairs:n_pairs + m], sb, upper)
    if j == n_pairs + 2 * m:
        f = raw[n_pairs + m] - thr_s
        return f, min(cap, _nb_div(max(f, 0.0), rate_j))
    f = raw[n_pairs + m + 1] - thr_fc
    if not f > 0:
        return f, 0.0
    s6, s1, nu = raw[n_pairs + m + 2], raw[n_pairs + m + 3], raw[n_pairs + m + 4]
    x_margin = f * nu * s6 / (1.0 + f * (1.0 + nu))
    x_rank = (s6 - RANK_TOLERANCE * s1) / (1.0 + RANK_TOLERANCE)
    return f, min(cap, _nb_div(max(min(x_margin, x_rank), 0.0), rate_a))


@numba.njit(**_NBI)
def _nb_figure(j, t, x0, x1, frame, local, upper, axis, column_length, pair_points,
               radius_sum, thr_c, thr_s, thr_fc, l_min, l_max, sb, pair_rate):
    """(f, h_fwd, h_bwd) of figure j at X(t), evaluating only what figure j needs."""
    m = frame.shape[0]
    n_pairs = pair_points.shape[0]
    x = np.empty(7)
    _nb_pose(t, x0, x1, x)
    rot = np.empty((3, 3))
    offsets = np.empty((m, 3))
    pts = np.empty((2 * m + 2, 3))
    _nb_points(x, frame, local, upper, axis, column_length, rot, offsets, pts)
    if j < n_pairs:
        f = _nb_pair_distance(pts, pair_points[j]) - radius_sum[j] - thr_c
        h = _nb_div(max(f, 0.0), pair_rate[j])
        return f, h, h
    if j < n_pairs + 2 * m:
        k = (j - n_pairs) % m
        cx = pts[k, 0] - pts[m + k, 0]
        cy = pts[k, 1] - pts[m + k, 1]
        cz = pts[k, 2] - pts[m + k, 2]
        length = math.sqrt(cx * cx + cy * cy + cz * cz)
        f = length - l_min if j < n_pairs + m else l_max - length
        h = _nb_div(max(f, 0.0), sb[SB_SPEED, k])
        return f, h, h
    jac = np.empty((m + 1, 7))
    amat = np.empty((6, m))
    lengths = np.empty(m)
    _nb_matrices(pts, offsets, rot, axis, upper, m, jac, amat, lengths)
    jdot = np.empty((m + 1, 7))
    adot = np.empty((6, m))
    _nb_exact_rates(x, x0, x1, pts, offsets, rot, axis, upper, m, jdot, adot)
    cap, rate_j, rate_a, acc_j, acc_a = _nb_rates(lengths, sb, upper)
    if j == n_pairs + 2 * m:
        u_mat, sv, vh = np.linalg.svd(jac)         # sigma_min(J) and its steps: one SVD
        f = sv[sv.shape[0] - 1] - thr_s
        hf, hb = _nb_jacobian_steps(f, thr_s, u_mat, sv, vh, jdot, cap, rate_j, acc_j)
        return f, hf, hb
    margin, s6, s1, nu, u_mat, sv, vh = _nb_force_closure(amat)
    f = margin - thr_fc
    hf, hb = _nb_fc_steps(f, thr_fc, s6, s1, nu, u_mat, sv, vh, adot, cap, rate_a, acc_a)
    return f, hf, hb
