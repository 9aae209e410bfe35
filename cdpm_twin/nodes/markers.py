"""RViz markers of one checked pose: cables coloured by clearance, platform, column, and the
closest-distance segments of the worst pairs. A pure function of a pose and its clearances
(the monitor has those from its compiled check; only the worst pairs' closest points are
computed here, so a marker update costs a fraction of a millisecond, not a full numpy check).

Every point is in the world frame CS1 (the configured frame_id), in metres. Line widths are the
capsule diameters (2 rho), so what RViz draws is the collision model itself.
"""
from __future__ import annotations

import numpy as np
from builtin_interfaces.msg import Duration, Time
from geometry_msgs.msg import Point
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from ..model.collision import capsule_segments, collision_model
from ..model.kinematics import inverse_kinematics
from ..model.manipulator import Manipulator
from ..model.segments import segment_proximity

# A clearance at or above this is drawn fully green; at or below zero fully red (m).
GREEN_CLEARANCE_M = 0.5
PLATFORM_COLOUR = (0.3, 0.5, 0.9, 1.0)
COLUMN_COLOUR = (0.6, 0.6, 0.6, 1.0)


def clearance_colour(clearance_m: float, green_at_m: float = GREEN_CLEARANCE_M) -> ColorRGBA:
    """Red (eps <= 0) through yellow to green (eps >= green_at_m)."""
    t = float(np.clip(clearance_m / green_at_m, 0.0, 1.0)) if np.isfinite(clearance_m) else 0.0
    return ColorRGBA(r=float(min(1.0, 2.0 * (1.0 - t))), g=float(min(1.0, 2.0 * t)), b=0.0,
                     a=1.0)


def lifetime_duration(lifetime_s: float) -> Duration:
    """A marker's lifetime [s] as a Duration (0: forever, which RViz keeps until replaced)."""
    seconds = max(0.0, float(lifetime_s))
    return Duration(sec=int(seconds), nanosec=int(round((seconds % 1.0) * 1e9)) % 1_000_000_000)


def _line_list(ns: str, frame_id: str, stamp: Time, segments: np.ndarray, width_m: float,
               colour=None, colours=None, lifetime: Duration | None = None) -> Marker:
    marker = Marker()
    marker.header.frame_id = frame_id
    marker.header.stamp = stamp
    marker.ns = ns
    marker.id = 0
    marker.type = Marker.LINE_LIST
    marker.action = Marker.ADD
    marker.pose.orientation.w = 1.0
    marker.scale.x = float(max(width_m, 0.005))
    marker.lifetime = lifetime if lifetime is not None else Duration()
    marker.points = [Point(x=float(p[0]), y=float(p[1]), z=float(p[2]))
                     for p in segments.reshape(-1, 3)]
    if colours is not None:
        marker.colors = [c for c in colours for _ in (0, 1)]   # one colour per vertex
        marker.color = ColorRGBA(r=1.0, g=1.0, b=1.0, a=1.0)
    else:
        marker.color = ColorRGBA(r=colour[0], g=colour[1], b=colour[2], a=colour[3])
    return marker


def safety_markers(manipulator: Manipulator, pose, clearance_m, frame_id: str, stamp: Time,
                   worst_pairs: int = 3, lifetime_s: float = 0.0) -> MarkerArray:
    """Markers of one pose X (7,) whose pair clearances (n_pairs,) m, `collision_model`
    order, are `clearance_m`.

    ns 'cables': LINE_LIST, each cable coloured by the smallest clearance of the pairs it is in;
    ns 'platform': the platform segments of both bodies; ns 'column': the prismatic column;
    ns 'closest': LINE_LIST from closest point to closest point of the `worst_pairs` pairs
    with the smallest clearance, coloured by that clearance; ns 'closest_labels': their names.
    Every marker expires after `lifetime_s` (0: never), so a stopped monitor's markers go.
    """
    lifetime = lifetime_duration(lifetime_s)
    manip = manipulator
    model = collision_model(manip)
    m = manip.cable_count
    segments = capsule_segments(manip, inverse_kinematics(manip, pose))     # (17, 2, 3)
    eps = np.asarray(clearance_m, dtype=float)
    if eps.shape != (model.pair_count,):
        raise ValueError(f'clearance_m: expected {model.pair_count} values, got {eps.shape}')
    per_cable = np.full(m, np.inf)
    for k in range(model.pair_count):
        for capsule in (model.pair_first[k], model.pair_second[k]):
            if capsule < m:
                per_cable[capsule] = min(per_cable[capsule], eps[k])
    out = MarkerArray()
    out.markers.append(_line_list('cables', frame_id, stamp, segments[:m],
                                  2 * manip.radius_cable_m,
                                  colours=[clearance_colour(e) for e in per_cable],
                                  lifetime=lifetime))
    out.markers.append(_line_list('platform', frame_id, stamp, segments[m:-1],
                                  2 * manip.radius_platform_m, colour=PLATFORM_COLOUR,
                                  lifetime=lifetime))
    out.markers.append(_line_list('column', frame_id, stamp, segments[-1:],
                                  2 * manip.radius_column_m, colour=COLUMN_COLOUR,
                                  lifetime=lifetime))
    worst = np.argsort(eps, kind='stable')[:max(0, worst_pairs)]
    first = segments[np.asarray(model.pair_first)[worst]]
    second = segments[np.asarray(model.pair_second)[worst]]
    prox = segment_proximity(first[:, 0], first[:, 1], second[:, 0], second[:, 1])
    closest = np.stack([prox.closest_i, prox.closest_j], axis=-2)
    out.markers.append(_line_list('closest', frame_id, stamp, closest, 0.02,
                                  colours=[clearance_colour(eps[k]) for k in worst],
                                  lifetime=lifetime))
    for rank, k in enumerate(worst):
        label = Marker()
        label.header.frame_id = frame_id
        label.header.stamp = stamp
        label.ns = 'closest_labels'
        label.id = rank
        label.type = Marker.TEXT_VIEW_FACING
        label.action = Marker.ADD
        middle = 0.5 * (closest[rank, 0] + closest[rank, 1])
        label.pose.position = Point(x=float(middle[0]), y=float(middle[1]),
                                    z=float(middle[2]) + 0.3)
        label.pose.orientation.w = 1.0
        label.scale.z = 0.25
        label.color = clearance_colour(eps[k])
        label.text = f'{model.pair_names[k]}: {eps[k]:.3f} m'
        label.lifetime = lifetime
        out.markers.append(label)
    return out
