"""The 7-DOF pose X = [x, y, z, phi_x, phi_y, phi_z, s23] and its validation.

x, y, z: position of O2 (origin of body 2's frame CS2) in the world frame CS1, m.
phi_x, phi_y, phi_z: the orientation of CS2 as R = Rx(phi_x) Ry(phi_y) Rz(phi_z) (eq. 3.1.1,
right-handed, positive angles), rad.
s23: stroke of the prismatic joint, the distance O2 -> O3 along u23, m.
"""
from __future__ import annotations

import numpy as np

POSE_NAMES = ('x', 'y', 'z', 'phi_x', 'phi_y', 'phi_z', 's23')
POSE_UNITS = ('m', 'm', 'm', 'rad', 'rad', 'rad', 'm')
POSE_SIZE = len(POSE_NAMES)


def as_batch(values, last_dim: int, name: str) -> np.ndarray:
    """`values` as a float64 array of shape (..., last_dim); ValueError if it is not one or
    holds NaN/inf. A single vector becomes a batch of one only where the caller asks."""
    try:
        array = np.asarray(values, dtype=float)
    except (TypeError, ValueError) as error:
        raise ValueError(f'{name}: not a numeric array ({error})') from None
    if array.ndim == 0 or array.shape[-1] != last_dim:
        raise ValueError(f'{name}: expected shape (..., {last_dim}), got {array.shape}')
    if not np.all(np.isfinite(array)):
        bad = np.argwhere(~np.isfinite(array))[0]
        raise ValueError(f'{name}: contains NaN or inf (first at index {tuple(bad.tolist())})')
    return array


def as_pose_batch(poses) -> np.ndarray:
    """Poses as a float64 array of shape (..., 7); a single pose (7,) stays (7,)."""
    return as_batch(poses, POSE_SIZE, 'poses')


def rotation_matrix(phi: np.ndarray) -> np.ndarray:
    """R = Rx(phi_x) Ry(phi_y) Rz(phi_z) for angles of shape (..., 3): shape (..., 3, 3)."""
    cx, cy, cz = np.cos(phi[..., 0]), np.cos(phi[..., 1]), np.cos(phi[..., 2])
    sx, sy, sz = np.sin(phi[..., 0]), np.sin(phi[..., 1]), np.sin(phi[..., 2])
    rot = np.empty(phi.shape[:-1] + (3, 3))
    rot[..., 0, 0] = cy * cz
    rot[..., 0, 1] = -cy * sz
    rot[..., 0, 2] = sy
    rot[..., 1, 0] = cx * sz + sx * sy * cz
    rot[..., 1, 1] = cx * cz - sx * sy * sz
    rot[..., 1, 2] = -sx * cy
    rot[..., 2, 0] = sx * sz - cx * sy * cz
    rot[..., 2, 1] = sx * cz + cx * sy * sz
    rot[..., 2, 2] = cx * cy
    return rot


def euler_rate_matrix(phi: np.ndarray) -> np.ndarray:
    """E(phi) with omega = E(phi) @ phi_dot, omega in the world frame CS1, rad/s.

    For R = Rx Ry Rz: omega = e_x phi_x' + Rx e_y phi_y' + Rx Ry e_z phi_z'. Shape (..., 3, 3).
    """
    sx, cx = np.sin(phi[..., 0]), np.cos(phi[..., 0])
    sy, cy = np.sin(phi[..., 1]), np.cos(phi[..., 1])
    e = np.zeros(phi.shape[:-1] + (3, 3))
    e[..., 0, 0] = 1.0
    e[..., 1, 1] = cx
    e[..., 2, 1] = sx
    e[..., 0, 2] = sy
    e[..., 1, 2] = -sx * cy
    e[..., 2, 2] = cx * cy
    return e


def quaternion_to_euler_xyz(quaternion_xyzw: np.ndarray) -> np.ndarray:
    """Angles (phi_x, phi_y, phi_z) with R = Rx Ry Rz for a unit quaternion (x, y, z, w).

    The caller checks unit length. Shape (..., 4) -> (..., 3), rad; phi_y in [-pi/2, pi/2].
    """
    x, y, z, w = np.moveaxis(np.asarray(quaternion_xyzw, dtype=float), -1, 0)
    # the rotation matrix's entries used by the Rx Ry Rz decomposition
    r02 = 2 * (x * z + w * y)
    r12 = 2 * (y * z - w * x)
    r22 = 1 - 2 * (x * x + y * y)
    r01 = 2 * (x * y - w * z)
    r00 = 1 - 2 * (y * y + z * z)
    phi_y = np.arcsin(np.clip(r02, -1.0, 1.0))
    phi_x = np.arctan2(-r12, r22)
    phi_z = np.arctan2(-r01, r00)
    return np.stack([phi_x, phi_y, phi_z], axis=-1)
