"""Minimum distance of two segments and the clearances of capsule pairs, compiled (numba).

`segment_squared_distance` is `segments.segment_proximity`'s distance squared (m^2): the same
five candidates with the same operation order as `segments.segment_distance_kernel`, without
branches (the smallest candidate is kept by min), so that LLVM vectorises a loop over pairs;
its square root equals the reference's distance bit for bit in practice (test_segments.py).
`pair_clearances` applies it to every capsule pair of a pose (the per-pose check and, through
`segment_distance`, the motion kernels). Points in one common frame, m.
"""
from __future__ import annotations

import math

import numba
import numpy as np

from .check_layout import O_CLEAR, O_MIN_CLEAR

_JIT = dict(cache=True, fastmath=False, error_model='numpy', nogil=True)
_INLINE = dict(_JIT, inline='always')


@numba.njit(**_INLINE)
def project_clamped(px, py, pz, cx, cy, cz, vx, vy, vz, vv):
    dot = (px - cx) * vx + (py - cy) * vy + (pz - cz) * vz
    t = dot / vv if vv > 0.0 else 0.0
    return min(max(t, 0.0), 1.0)


@numba.njit(**_INLINE)
def squared_gap(ax, ay, az, ux, uy, uz, cx, cy, cz, vx, vy, vz, s, t):
    dx = (cx + t * vx) - (ax + s * ux)
    dy = (cy + t * vy) - (ay + s * uy)
    dz = (cz + t * vz) - (az + s * uz)
    return dx * dx + dy * dy + dz * dz


@numba.njit(**_INLINE)
def segment_squared_distance(ax, ay, az, bx, by, bz, cx, cy, cz, dx, dy, dz):
    """delta^2 (m^2) of segments [A, B] and [C, D]: the five candidates of
    segments.segment_distance_kernel, same arithmetic; sqrt of it is bit-identical."""
    ux, uy, uz = bx - ax, by - ay, bz - az
    vx, vy, vz = dx - cx, dy - cy, dz - cz
    wx, wy, wz = cx - ax, cy - ay, cz - az
    uu = ux * ux + uy * uy + uz * uz
    vv = vx * vx + vy * vy + vz * vz
    t = project_clamped(ax + 0.0 * ux, ay + 0.0 * uy, az + 0.0 * uz, cx, cy, cz, vx, vy, vz, vv)
    best = squared_gap(ax, ay, az, ux, uy, uz, cx, cy, cz, vx, vy, vz, 0.0, t)
    t = project_clamped(ax + 1.0 * ux, ay + 1.0 * uy, az + 1.0 * uz, cx, cy, cz, vx, vy, vz, vv)
    best = min(best, squared_gap(ax, ay, az, ux, uy, uz, cx, cy, cz, vx, vy, vz, 1.0, t))
    s = project_clamped(cx + 0.0 * vx, cy + 0.0 * vy, cz + 0.0 * vz, ax, ay, az, ux, uy, uz, uu)
    best = min(best, squared_gap(ax, ay, az, ux, uy, uz, cx, cy, cz, vx, vy, vz, s, 0.0))
    s = project_clamped(cx + 1.0 * vx, cy + 1.0 * vy, cz + 1.0 * vz, ax, ay, az, ux, uy, uz, uu)
    best = min(best, squared_gap(ax, ay, az, ux, uy, uz, cx, cy, cz, vx, vy, vz, s, 1.0))
    nx, ny, nz = uy * vz - uz * vy, uz * vx - ux * vz, ux * vy - uy * vx
    mx, my, mz = wy * vz - wz * vy, wz * vx - wx * vz, wx * vy - wy * vx
    nn = nx * nx + ny * ny + nz * nz
    mn = mx * nx + my * ny + mz * nz
    s = mn / nn if nn > 0.0 else 0.0
    s = min(max(s, 0.0), 1.0)
    t = project_clamped(ax + s * ux, ay + s * uy, az + s * uz, cx, cy, cz, vx, vy, vz, vv)
    s = project_clamped(cx + t * vx, cy + t * vy, cz + t * vz, ax, ay, az, ux, uy, uz, uu)
    return min(best, squared_gap(ax, ay, az, ux, uy, uz, cx, cy, cz, vx, vy, vz, s, t))


@numba.njit(**_JIT)
def pair_clearances(caps, pairs, rsum, soa, row):
    """eps of every pair into row[O_CLEAR:], row[O_MIN_CLEAR] = the smallest."""
    n = pairs.shape[0]
    for p in range(n):
        i = pairs[p, 0]
        j = pairs[p, 1]
        for c in range(6):
            soa[c, p] = caps[i, c]
            soa[6 + c, p] = caps[j, c]
    for p in range(n):      # vectorised by LLVM (no branches, no calls)
        row[O_CLEAR + p] = math.sqrt(segment_squared_distance(
            soa[0, p], soa[1, p], soa[2, p], soa[3, p], soa[4, p], soa[5, p],
            soa[6, p], soa[7, p], soa[8, p], soa[9, p], soa[10, p], soa[11, p])) - rsum[p]
    lowest = np.inf
    for p in range(n):
        lowest = min(lowest, row[O_CLEAR + p])
    row[O_MIN_CLEAR] = lowest
