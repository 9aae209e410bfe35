"""The tensions of one pose, compiled (numba): the gravity wrench (`loads.gravity_wrenches`),
the minimum-norm tensions A^+ w, the feasible tension polygon of the 2-D null space and its
area centroid (`statics._pair_vertices`, `_inside_slabs`, `_polygon_centroid`), and one step
of iterative refinement. Used by `fast_check` on its scratch arrays (`check_work`).
"""
from __future__ import annotations

import math

import numba

from ..model.tolerances import CONSTRAINT_TOLERANCE, DEGENERATE_AREA_TOLERANCE, PARALLEL_TOLERANCE
from .check_layout import (G_COM2, G_COM3, G_EXT, G_GRAV, G_MASS2, G_MASS3, G_TMAX, G_TMIN,
                           N_VERTICES, PAIR_A, PAIR_B)
from .check_work import (W_ANGLE, W_HI, W_IDX, W_LO, W_M, W_OFFSETS, W_OK, W_Q, W_R, W_TAU,
                         W_THETA, W_UNITS, W_VX, W_VY, W_W, W_Y)

_JIT = dict(cache=True, fastmath=False, error_model='numpy', nogil=True)
_INLINE = dict(_JIT, inline='always')


@numba.njit(**_JIT)
def gravity_wrench(pose, geo, rot, w):
    """Gravity wrench of both bodies about O2 plus the external one into w (6); returns the
    weight of body 3 (3-tuple, N), as loads.gravity_wrenches."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22, awx, awy, awz = rot
    gx, gy, gz = geo[G_GRAV], geo[G_GRAV + 1], geo[G_GRAV + 2]
    m2, m3 = geo[G_MASS2], geo[G_MASS3]
    c2x, c2y, c2z = geo[G_COM2], geo[G_COM2 + 1], geo[G_COM2 + 2]
    c3x, c3y, c3z = geo[G_COM3], geo[G_COM3 + 1], geo[G_COM3 + 2]
    a2x = r00 * c2x + r01 * c2y + r02 * c2z
    a2y = r10 * c2x + r11 * c2y + r12 * c2z
    a2z = r20 * c2x + r21 * c2y + r22 * c2z
    x, y, z, s23 = pose[0], pose[1], pose[2], pose[6]
    a3x = ((x + s23 * awx) - x) + (r00 * c3x + r01 * c3y + r02 * c3z)
    a3y = ((y + s23 * awy) - y) + (r10 * c3x + r11 * c3y + r12 * c3z)
    a3z = ((z + s23 * awz) - z) + (r20 * c3x + r21 * c3y + r22 * c3z)
    f2x, f2y, f2z = m2 * gx, m2 * gy, m2 * gz
    f3x, f3y, f3z = m3 * gx, m3 * gy, m3 * gz
    w[0] = f2x + f3x
    w[1] = f2y + f3y
    w[2] = f2z + f3z
    w[3] = (a2y * f2z - a2z * f2y) + (a3y * f3z - a3z * f3y)
    w[4] = (a2z * f2x - a2x * f2z) + (a3z * f3x - a3x * f3z)
    w[5] = (a2x * f2y - a2y * f2x) + (a3x * f3y - a3y * f3x)
    for i in range(6):
        w[i] += geo[G_EXT + i]
    return f3x, f3y, f3z


@numba.njit(**_JIT)
def apply_pinv(M, Q, rhs, y, out, accumulate):
    """out (+)= A^+ rhs = Q1 R^-T rhs (R in M[:6]); y (6,) scratch."""
    for i in range(6):
        acc = rhs[i]
        for j in range(i):
            acc -= M[j, i] * y[j]
        y[i] = acc / M[i, i]
    for k in range(8):
        acc = 0.0
        for j in range(6):
            acc += Q[k, j] * y[j]
        out[k] = out[k] + acc if accumulate else acc


@numba.njit(**_JIT)
def tension_polygon(work, geo, centroid):
    """The feasible tension polygon {lambda : lo <= N lambda <= hi} (statics._pair_vertices,
    _inside_slabs): marks the valid candidate vertices; returns their number. tau_p must be
    in work[W_TAU]. With centroid True, also moves tau to the barycentric tensions."""
    Q, vx_, vy_, ok = work[W_Q], work[W_VX], work[W_VY], work[W_OK]
    lo, hi, tau = work[W_LO], work[W_HI], work[W_TAU]
    tmin, tmax = geo[G_TMIN], geo[G_TMAX]
    big = 1.0
    for k in range(8):
        lo[k] = tmin - tau[k]
        hi[k] = tmax - tau[k]
        big = max(big, max(abs(lo[k]), abs(hi[k])))
    tol = CONSTRAINT_TOLERANCE * big
    norms = work[W_THETA]
    for k in range(8):
        norms[k] = math.sqrt(Q[k, 6] * Q[k, 6] + Q[k, 7] * Q[k, 7])
    for q in range(PAIR_A.shape[0]):
        a = PAIR_A[q]
        b = PAIR_B[q]
        na0, na1, nb0, nb1 = Q[a, 6], Q[a, 7], Q[b, 6], Q[b, 7]
        det = na0 * nb1 - na1 * nb0
        parallel = not abs(det) > PARALLEL_TOLERANCE * (norms[a] * norms[b])
        # one division per pair (numpy divides each vertex: results differ in the last bit)
        inv = 0.0 if parallel else 1.0 / det
        okv = 0.0 if parallel else 1.0
        for choice in range(4):
            ca = hi[a] if choice >= 2 else lo[a]
            cb = hi[b] if (choice & 1) else lo[b]
            v = 4 * q + choice
            vx_[v] = (ca * nb1 - cb * na1) * inv
            vy_[v] = (na0 * cb - nb0 * ca) * inv
            ok[v] = okv
    for k in range(8):            # inner loop over candidates: vectorised
        n0, n1 = Q[k, 6], Q[k, 7]
        low, high = lo[k] - tol, hi[k] + tol
        for v in range(N_VERTICES):
            value = n0 * vx_[v] + n1 * vy_[v]
            inside = value >= low and value <= high
            ok[v] = ok[v] if inside else 0.0
    count = 0
    idx = work[W_IDX]
    for v in range(N_VERTICES):
        if ok[v] != 0.0:
            idx[count] = v
            count += 1
    if count == 0 or not centroid:
        return count
    # area centroid (statics._polygon_centroid): mean, angle sort, shoelace
    angle = work[W_ANGLE]
    mx = 0.0
    my = 0.0
    for i in range(count):
        mx += vx_[idx[i]]
        my += vy_[idx[i]]
    mx /= count
    my /= count
    for i in range(count):
        v = idx[i]
        vx_[v] -= mx
        vy_[v] -= my
        angle[v] = math.atan2(vy_[v], vx_[v])
    for j in range(1, count):
        key = idx[j]
        key_angle = angle[key]
        i = j - 1
        while i >= 0 and angle[idx[i]] > key_angle:
            idx[i + 1] = idx[i]
            i -= 1
        idx[i + 1] = key
    area2 = 0.0
    sx = 0.0
    sy = 0.0
    extent2 = 0.0
    for i in range(count):
        p = idx[i]
        q = idx[(i + 1) % count]
        cross = vx_[p] * vy_[q] - vx_[q] * vy_[p]
        area2 += cross
        sx += (vx_[p] + vx_[q]) * cross
        sy += (vy_[p] + vy_[q]) * cross
        extent2 = max(extent2, vx_[p] * vx_[p] + vy_[p] * vy_[p])
    lx, ly = mx, my
    if not abs(area2) <= DEGENERATE_AREA_TOLERANCE * extent2:
        lx = mx + sx / (3.0 * area2)
        ly = my + sy / (3.0 * area2)
    for k in range(8):
        tau[k] += Q[k, 6] * lx + Q[k, 7] * ly
    return count


@numba.njit(**_JIT)
def refine_tensions(work):
    """One step of iterative refinement: tau += A^+ (w - A tau)."""
    units, offsets, tau, w, r = work[W_UNITS], work[W_OFFSETS], work[W_TAU], work[W_W], \
        work[W_R]
    for i in range(6):
        r[i] = w[i]
    for k in range(8):
        ux, uy, uz = units[k, 0], units[k, 1], units[k, 2]
        bx, by, bz = offsets[k, 0], offsets[k, 1], offsets[k, 2]
        t = tau[k]
        r[0] += ux * t
        r[1] += uy * t
        r[2] += uz * t
        r[3] += (by * uz - bz * uy) * t
        r[4] += (bz * ux - bx * uz) * t
        r[5] += (bx * uy - by * ux) * t
    apply_pinv(work[W_M], work[W_Q], r, work[W_Y], tau, True)
