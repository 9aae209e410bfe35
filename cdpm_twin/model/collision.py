"""The capsule collision model (thesis sections 3.1.2 and 3.4) and its pair table.

Capsules, in this order: the m cables, the closed anchor polygon of each platform body, the
column of the prismatic joint (moving with body 2); pairs: cable/cable, cable/platform
segment (except those ending at the cable's own anchor), cable/column (84 for the thesis
manipulator). Clearance eps = delta - (rho_i + rho_j) (eq. 3.4.5); interference iff eps <= 0.
Points are in the world frame CS1, distances in m. The table and its order: doc/design.md §4.
"""
from __future__ import annotations

import dataclasses
import functools

import numpy as np

from .kinematics import PoseKinematics, inverse_kinematics
from .manipulator import BODY_LOWER, BODY_UPPER, Manipulator
from .segments import segment_proximity


@dataclasses.dataclass(frozen=True)
class CollisionModel:
    """Names, radii and pair table of a manipulator's capsules (independent of the pose)."""

    capsule_names: tuple[str, ...]
    capsule_radii_m: np.ndarray        # (n_capsules,)
    # platform segments as (anchor index, anchor index) into the cables' anchors B
    platform_segments: tuple[tuple[int, int], ...]
    pair_names: tuple[str, ...]
    pair_first: np.ndarray             # (n_pairs,) capsule index i
    pair_second: np.ndarray            # (n_pairs,) capsule index j
    pair_radius_sum_m: np.ndarray      # (n_pairs,) rho_i + rho_j

    @property
    def pair_count(self) -> int:
        return len(self.pair_names)

    def pair_index(self, name: str) -> int:
        return self.pair_names.index(name)


def _body_polygon(manipulator: Manipulator, body: int) -> list[tuple[int, int]]:
    members = [int(k) for k in np.flatnonzero(manipulator.anchor_body == body)]
    if len(members) < 2:
        return []
    if len(members) == 2:
        return [(members[0], members[1])]
    return [(members[k], members[(k + 1) % len(members)]) for k in range(len(members))]


@functools.lru_cache(maxsize=32)
def _collision_model_cached(manipulator: Manipulator) -> CollisionModel:
    m = manipulator.cable_count
    segments = _body_polygon(manipulator, BODY_LOWER) + _body_polygon(manipulator, BODY_UPPER)
    names = [f'cable_{i + 1}' for i in range(m)]
    names += [f'body{manipulator.anchor_body[a]}_B{a + 1}B{b + 1}' for a, b in segments]
    names.append('column')
    radii = ([manipulator.radius_cable_m] * m + [manipulator.radius_platform_m] * len(segments)
             + [manipulator.radius_column_m])
    column = len(names) - 1
    first, second = [], []
    for i in range(m):
        for j in range(i + 1, m):
            first.append(i)
            second.append(j)
    for i in range(m):
        for s, (a, b) in enumerate(segments):
            if i not in (a, b):
                first.append(i)
                second.append(m + s)
    for i in range(m):
        first.append(i)
        second.append(column)
    radii = np.array(radii, dtype=float)
    first, second = np.array(first), np.array(second)
    pair_names = tuple(f'{names[i]}/{names[j]}' for i, j in zip(first, second))
    for array in (radii, first, second):
        array.setflags(write=False)
    radius_sum = radii[first] + radii[second]
    radius_sum.setflags(write=False)
    return CollisionModel(tuple(names), radii, tuple(segments), pair_names, first, second,
                          radius_sum)


def collision_model(manipulator: Manipulator) -> CollisionModel:
    """The capsules and pairs of `manipulator` (cached per manipulator object)."""
    return _collision_model_cached(manipulator)


def capsule_segments(manipulator: Manipulator, kin: PoseKinematics) -> np.ndarray:
    """Core segments of every capsule: shape (..., n_capsules, 2, 3), CS1, m."""
    model = collision_model(manipulator)
    frame = np.broadcast_to(manipulator.frame_points_m, kin.anchors_m.shape)
    cables = np.stack([frame, kin.anchors_m], axis=-2)                       # (..., m, 2, 3)
    seg_index = np.array(model.platform_segments, dtype=int).reshape(-1, 2)
    platform = kin.anchors_m[..., seg_index, :]                              # (..., s, 2, 3)
    column_end = kin.origin_body2_m + manipulator.column_length_m * kin.axis_world
    column = np.stack([kin.origin_body2_m, column_end], axis=-2)[..., None, :, :]
    return np.concatenate([cables, platform, column], axis=-3)


@dataclasses.dataclass(frozen=True)
class Clearances:
    """Clearances of every pair for a batch of poses (pair order of `CollisionModel`)."""

    clearance_m: np.ndarray     # (..., n_pairs) eps = delta - (rho_i + rho_j)
    distance_m: np.ndarray      # (..., n_pairs) delta, between the core segments
    xi_first: np.ndarray        # (..., n_pairs) where on the first segment (0..1)
    xi_second: np.ndarray       # (..., n_pairs) where on the second segment (0..1)
    closest_first_m: np.ndarray   # (..., n_pairs, 3) closest point on the first segment
    closest_second_m: np.ndarray  # (..., n_pairs, 3) closest point on the second segment

    @property
    def distance_vector_m(self) -> np.ndarray:
        """d_ij (..., n_pairs, 3): from the closest point on the first segment to the second."""
        return self.closest_second_m - self.closest_first_m


def clearances(manipulator: Manipulator, poses_or_kinematics) -> Clearances:
    """Every pair's clearance and closest points for poses (..., 7)."""
    kin = (poses_or_kinematics if isinstance(poses_or_kinematics, PoseKinematics)
           else inverse_kinematics(manipulator, poses_or_kinematics))
    model = collision_model(manipulator)
    seg = capsule_segments(manipulator, kin)
    first = seg[..., model.pair_first, :, :]
    second = seg[..., model.pair_second, :, :]
    prox = segment_proximity(first[..., 0, :], first[..., 1, :], second[..., 0, :],
                             second[..., 1, :])
    return Clearances(
        clearance_m=prox.distance - model.pair_radius_sum_m, distance_m=prox.distance,
        xi_first=prox.xi_i, xi_second=prox.xi_j,
        closest_first_m=prox.closest_i, closest_second_m=prox.closest_j)
