"""The platform's rotation and anchor offsets of one pose, compiled (numba): the capsule
endpoints of `collision.capsule_segments` and the anchors of `kinematics.inverse_kinematics`
are built from these two functions in every per-pose kernel (`fast_check`, `motion_figures`).
Pose X = [x, y, z, phi_x, phi_y, phi_z, s23] (m, rad), R = Rx Ry Rz, offsets in CS1 (m).
"""
from __future__ import annotations

import math

import numba

_JIT = dict(cache=True, fastmath=False, error_model='numpy', nogil=True)
_INLINE = dict(_JIT, inline='always')


@numba.njit(**_INLINE)
def body_rotation(pose, ax23, ay23, az23):
    """R = Rx Ry Rz of the pose's angles (row-major, 9 values) and R u23 (3): a 12-tuple, as
    `pose.rotation_matrix`; (ax23, ay23, az23) = u23 in CS2."""
    cx, cy, cz = math.cos(pose[3]), math.cos(pose[4]), math.cos(pose[5])
    sx, sy, sz = math.sin(pose[3]), math.sin(pose[4]), math.sin(pose[5])
    r00 = cy * cz
    r01 = -cy * sz
    r02 = sy
    r10 = cx * sz + sx * sy * cz
    r11 = cx * cz - sx * sy * sz
    r12 = -sx * cy
    r20 = sx * sz - cx * sy * cz
    r21 = sx * cz + cx * sy * sz
    r22 = cx * cy
    awx = r00 * ax23 + r01 * ay23 + r02 * az23
    awy = r10 * ax23 + r11 * ay23 + r12 * az23
    awz = r20 * ax23 + r21 * ay23 + r22 * az23
    return (r00, r01, r02, r10, r11, r12, r20, r21, r22, awx, awy, awz)


@numba.njit(**_INLINE)
def anchor_offset(lx, ly, lz, up, s23, ax23, ay23, az23, rot):
    """b_k = B_k - O2 in CS1 (m): R (r_k + s23 u23 up), r_k = (lx, ly, lz) in its body's frame,
    up = 1.0 for an anchor on body 3 (else 0.0), rot from `body_rotation` (as
    `kinematics.inverse_kinematics`'s anchor offsets)."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = rot[:9]
    lx = lx + s23 * ax23 * up
    ly = ly + s23 * ay23 * up
    lz = lz + s23 * az23 * up
    return (r00 * lx + r01 * ly + r02 * lz, r10 * lx + r11 * ly + r12 * lz,
            r20 * lx + r21 * ly + r22 * lz)
