"""Inverse kinematics, Jacobians and the structure matrix (thesis sections 3.1-3.3).

All vectors are in the world frame CS1 unless a name says otherwise; lengths in m, angles in
rad. Every function takes a batch of poses of shape (..., 7) (see `pose`).

Two Jacobians, because the thesis's eq. 3.2.12 is not dq/dX (doc/design.md §13, erratum 4):
- `jacobian_twist`: J (9 x 7) with qdot = J @ [v, omega, s23dot], omega the angular velocity
  in CS1 (eq. 3.2.12 with the sign of rows 1-8 corrected, erratum 3).
- `jacobian_pose`: dq/dX (9 x 7) with qdot = dq/dX @ Xdot, Xdot the rates of the pose
  coordinates (Euler-angle rates). They differ by the Euler-rate matrix.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from .manipulator import Manipulator
from .pose import as_batch, as_pose_batch, euler_rate_matrix, rotation_matrix


@dataclasses.dataclass(frozen=True)
class PoseKinematics:
    """Inverse kinematics of a batch of poses (leading shape `...`), world frame CS1."""

    poses: np.ndarray              # (..., 7) the poses X
    rotation: np.ndarray           # (..., 3, 3) R of CS2 (and CS3) in CS1
    origin_body2_m: np.ndarray     # (..., 3) O2
    origin_body3_m: np.ndarray     # (..., 3) O3 = O2 + s23 R u23
    axis_world: np.ndarray         # (..., 3) R u23, unit
    anchor_offsets_m: np.ndarray   # (..., m, 3) b_i = B_i - O2
    anchors_m: np.ndarray          # (..., m, 3) B_i
    frame_points_m: np.ndarray     # (m, 3) A_i
    cable_vectors_m: np.ndarray    # (..., m, 3) c_i = A_i - B_i (eq. 3.1.4)
    cable_lengths_m: np.ndarray    # (..., m) |c_i| (eq. 3.2.3)
    cable_units: np.ndarray        # (..., m, 3) u_i = c_i / |c_i|, from B_i toward A_i

    @property
    def stroke_m(self) -> np.ndarray:
        return self.poses[..., 6]

    @property
    def actuator_positions(self) -> np.ndarray:
        """q (..., m+1): cable lengths then the stroke s23 (eqs. 3.2.3, 3.2.4), m."""
        return np.concatenate([self.cable_lengths_m, self.poses[..., 6:7]], axis=-1)


def inverse_kinematics(manipulator: Manipulator, poses) -> PoseKinematics:
    """Cable vectors, lengths and unit vectors for poses (..., 7) (eqs. 3.1.1-3.1.8).

    A cable of zero length has no direction: its unit vector is set to zero (so J and A lose
    rank there) and the safety check reports it as a cable-length limit violation.
    """
    poses = as_pose_batch(poses)
    rot = rotation_matrix(poses[..., 3:6])
    origin2 = poses[..., 0:3]
    local = manipulator.anchors_in_body2_m(poses[..., 6])           # (..., m, 3) in CS2
    offsets = np.einsum('...ij,...kj->...ki', rot, local)            # b_i in CS1
    anchors = origin2[..., None, :] + offsets
    cables = manipulator.frame_points_m - anchors
    lengths = np.linalg.norm(cables, axis=-1)
    positive = lengths > 0
    units = cables / np.where(positive, lengths, 1.0)[..., None] * positive[..., None]
    axis = rot @ manipulator.prismatic_axis
    return PoseKinematics(
        poses=poses, rotation=rot, origin_body2_m=origin2,
        origin_body3_m=origin2 + poses[..., 6:7] * axis, axis_world=axis,
        anchor_offsets_m=offsets, anchors_m=anchors,
        frame_points_m=manipulator.frame_points_m, cable_vectors_m=cables,
        cable_lengths_m=lengths, cable_units=units)


def _kinematics(manipulator: Manipulator, poses_or_kinematics) -> PoseKinematics:
    if isinstance(poses_or_kinematics, PoseKinematics):
        return poses_or_kinematics
    return inverse_kinematics(manipulator, poses_or_kinematics)


def jacobian_twist(manipulator: Manipulator, poses_or_kinematics) -> np.ndarray:
    """J (..., m+1, 7): qdot = J @ [v (m/s), omega (rad/s, CS1), s23dot (m/s)].

    Eq. 3.2.12 with rows 1..m negated (erratum 3): with u_i from B_i toward A_i a cable
    shortens when its anchor moves along u_i, qdot_i = -(v + omega x b_i + s23dot R u23) . u_i
    (the last term for cables on body 3 only). The last row is qdot_9 = s23dot.
    """
    kin = _kinematics(manipulator, poses_or_kinematics)
    m = manipulator.cable_count
    u = kin.cable_units
    jac = np.zeros(u.shape[:-2] + (m + 1, 7))
    jac[..., :m, 0:3] = -u
    jac[..., :m, 3:6] = -np.cross(kin.anchor_offsets_m, u)
    jac[..., :m, 6] = -np.einsum('...kj,...j->...k', u, kin.axis_world) * manipulator.upper_mask
    jac[..., m, 6] = 1.0
    return jac


def jacobian_pose(manipulator: Manipulator, poses_or_kinematics) -> np.ndarray:
    """dq/dX (..., m+1, 7): qdot = dq/dX @ Xdot, Xdot = [x', y', z', phi_x', phi_y', phi_z',
    s23'] (m/s, rad/s Euler-angle rates, m/s). Equals `jacobian_twist` @ diag(I, E(phi), 1)."""
    kin = _kinematics(manipulator, poses_or_kinematics)
    jac = jacobian_twist(manipulator, kin)
    jac[..., 3:6] = jac[..., 3:6] @ euler_rate_matrix(kin.poses[..., 3:6])
    return jac


def actuator_rates(manipulator: Manipulator, poses, pose_rates) -> np.ndarray:
    """qdot (..., m+1) for pose rates Xdot (..., 7) (Euler-angle rates): m/s."""
    kin = inverse_kinematics(manipulator, poses)
    rates = as_batch(pose_rates, 7, 'pose_rates')
    return np.einsum('...ij,...j->...i', jacobian_pose(manipulator, kin), rates)


def structure_matrix(manipulator: Manipulator, poses_or_kinematics) -> np.ndarray:
    """A (..., 6, m) of eq. 3.3.10: A = -[u_i ; b_i x u_i], moments about O2, CS1.

    Equilibrium (eq. 3.3.8): A @ tau = w, w the external wrench [N; N m] on the platform
    about O2; equivalently the cables' own wrench -A @ tau balances w.
    """
    kin = _kinematics(manipulator, poses_or_kinematics)
    u = kin.cable_units
    forces = np.swapaxes(u, -1, -2)
    moments = np.swapaxes(np.cross(kin.anchor_offsets_m, u), -1, -2)
    return -np.concatenate([forces, moments], axis=-2)


@dataclasses.dataclass(frozen=True)
class JacobianConditioning:
    """Singular-value figures of J (`jacobian_twist`) for a batch of poses."""

    sigma_min: np.ndarray          # (...) smallest singular value
    condition_number: np.ndarray   # (...) sigma_max / sigma_min (inf where sigma_min = 0)


def jacobian_conditioning(jacobian: np.ndarray) -> JacobianConditioning:
    """Smallest singular value and condition number of J (..., 9, 7).

    J is Jacobian-singular (loses a DOF) where sigma_min falls to the threshold.
    """
    sv = np.linalg.svd(jacobian, compute_uv=False)
    smin, smax = sv[..., -1], sv[..., 0]
    with np.errstate(divide='ignore'):
        cond = np.where(smin > 0, smax / np.where(smin > 0, smin, 1.0), np.inf)
    return JacobianConditioning(sigma_min=smin, condition_number=cond)
