"""External loads on the platform and the prismatic joint force (thesis section 3.3).

Wrenches are [force (N); moment about O2 (N m)] in the world frame CS1.
"""
from __future__ import annotations

import numpy as np

from .kinematics import PoseKinematics
from .manipulator import Manipulator


def gravity_wrenches(manipulator: Manipulator, kin: PoseKinematics) -> tuple[np.ndarray, np.ndarray]:
    """Gravity wrenches (w_2, w_3) of body 2 and body 3 about O2: each (..., 6).

    Body 2's centre of mass is at O2 + R c2, body 3's at O3 + R c3 (c2, c3 in their own
    frames). Eq. 3.3.6: the platform's total is w = w_2 + w_3.
    """
    g = manipulator.gravity_mps2
    arm2 = np.einsum('...ij,j->...i', kin.rotation, manipulator.com_body2_m)
    arm3 = kin.origin_body3_m - kin.origin_body2_m + np.einsum(
        '...ij,j->...i', kin.rotation, manipulator.com_body3_m)
    f2 = np.broadcast_to(manipulator.mass_body2_kg * g, arm2.shape)
    f3 = np.broadcast_to(manipulator.mass_body3_kg * g, arm3.shape)
    w2 = np.concatenate([f2, np.cross(arm2, f2)], axis=-1)
    w3 = np.concatenate([f3, np.cross(arm3, f3)], axis=-1)
    return w2, w3


def prismatic_joint_force(manipulator: Manipulator, kin: PoseKinematics, tensions_n: np.ndarray,
                          body3_external_force_n: np.ndarray | None = None) -> np.ndarray:
    """zeta_9 (...): the axial force the prismatic joint carries, N; positive = tension.

    Body 3 is in equilibrium along u23 when the joint transmits the axial part of what acts on
    it: zeta_9 = (sum_{j on body 3} tau_j u_j + F_3) . (R u23), F_3 the external force on
    body 3 (its weight). With F_3 = 0 this is eq. 3.3.11/3.3.12 as corrected (erratum 5),
    and equals -(sum_{i on body 2} tau_i u_i) . (R u23) when the whole platform is unloaded.
    """
    upper = manipulator.upper_mask
    cable_force = np.einsum('...k,...kj->...j', np.where(upper, tensions_n, 0.0), kin.cable_units)
    if body3_external_force_n is not None:
        cable_force = cable_force + body3_external_force_n
    return np.einsum('...j,...j->...', cable_force, kin.axis_world)
