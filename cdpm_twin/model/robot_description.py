"""The manipulator as a URDF (robot_description, for RViz's RobotModel): a pure function of a
manipulator, no rclpy.

Links: the fixed frame `<frame_id>` (the world frame CS1 the markers use) with a sphere at
every frame point A_i; `body2` (CS2, the lower platform body: its platform segments and the
prismatic column) and `body3` (CS3, the upper body: its platform segments). Joints:
`platform` (floating, frame -> body2: the 6-DOF pose x y z phi) and `s23` (prismatic,
body2 -> body3 along u23, limits stroke_min..stroke_max m: body 3's origin is
O3 = O2 + s23 R u23). Segments are cylinders of the capsule radii, so the model drawn is the
collision model of msg_docs/parameters.md. Lengths in m, masses in kg.
"""
from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import numpy as np

from .collision import collision_model
from .manipulator import Manipulator

FRAME_POINT_RADIUS_M = 0.1
BODY_LINKS = {2: 'body2', 3: 'body3'}
PLATFORM_JOINT = 'platform'
PRISMATIC_JOINT = 's23'


def _rpy_z_to(direction) -> tuple[float, float, float]:
    """roll pitch yaw (rad) of a frame whose z axis points along `direction` (a cylinder's
    axis in URDF): R = Rz(yaw) Ry(pitch)."""
    u = np.asarray(direction, dtype=float)
    u = u / np.linalg.norm(u)
    return 0.0, math.atan2(math.hypot(u[0], u[1]), u[2]), math.atan2(u[1], u[0])


def _numbers(values) -> str:
    return ' '.join(repr(float(v)) for v in values)


def _cylinder(link: ET.Element, start, end, radius_m: float, name: str) -> None:
    """A visual cylinder of radius `radius_m` from `start` to `end` (the link's frame, m)."""
    start, end = np.asarray(start, dtype=float), np.asarray(end, dtype=float)
    length = float(np.linalg.norm(end - start))
    if length <= 0.0:
        return
    visual = ET.SubElement(link, 'visual', name=name)
    ET.SubElement(visual, 'origin', xyz=_numbers(0.5 * (start + end)),
                  rpy=_numbers(_rpy_z_to(end - start)))
    geometry = ET.SubElement(visual, 'geometry')
    ET.SubElement(geometry, 'cylinder', radius=repr(float(radius_m)), length=repr(length))


def _finite_or_zero(value) -> float:
    """URDF limits are finite numbers; an unlimited one is written 0 (no limit)."""
    return float(value) if math.isfinite(float(value)) else 0.0


def _inertial(link: ET.Element, mass_kg: float, com_m) -> None:
    inertial = ET.SubElement(link, 'inertial')
    ET.SubElement(inertial, 'origin', xyz=_numbers(com_m), rpy='0 0 0')
    ET.SubElement(inertial, 'mass', value=repr(float(mass_kg)))
    # the model has no inertia tensor (statics only): a small one keeps parsers content
    ET.SubElement(inertial, 'inertia', ixx='0.001', ixy='0', ixz='0', iyy='0.001', iyz='0',
                  izz='0.001')


def urdf_description(manipulator: Manipulator, frame_id: str = 'world') -> str:
    """The URDF (XML text) of `manipulator` with its fixed frame named `frame_id`."""
    if not frame_id:
        raise ValueError('frame_id: must not be empty')
    manip = manipulator
    robot = ET.Element('robot', name=manip.name)
    world = ET.SubElement(robot, 'link', name=frame_id)
    for k, point in enumerate(manip.frame_points_m, start=1):
        visual = ET.SubElement(world, 'visual', name=f'frame_point_{k}')
        ET.SubElement(visual, 'origin', xyz=_numbers(point), rpy='0 0 0')
        geometry = ET.SubElement(visual, 'geometry')
        ET.SubElement(geometry, 'sphere', radius=repr(FRAME_POINT_RADIUS_M))
    links = {body: ET.SubElement(robot, 'link', name=name) for body, name in BODY_LINKS.items()}
    _inertial(links[2], manip.mass_body2_kg, manip.com_body2_m)
    _inertial(links[3], manip.mass_body3_kg, manip.com_body3_m)
    anchors, bodies = manip.anchors_local_m, np.asarray(manip.anchor_body, dtype=int)
    segments = np.asarray(collision_model(manip).platform_segments, dtype=int).reshape(-1, 2)
    for k, (i, j) in enumerate(segments, start=1):
        if bodies[i] == bodies[j]:       # a segment of one body, in that body's frame
            _cylinder(links[int(bodies[i])], anchors[i], anchors[j], manip.radius_platform_m,
                      f'platform_segment_{k}')
    axis = np.asarray(manip.prismatic_axis, dtype=float)
    _cylinder(links[2], np.zeros(3), manip.column_length_m * axis, manip.radius_column_m,
              'column')
    floating = ET.SubElement(robot, 'joint', name=PLATFORM_JOINT, type='floating')
    ET.SubElement(floating, 'parent', link=frame_id)
    ET.SubElement(floating, 'child', link=BODY_LINKS[2])
    prismatic = ET.SubElement(robot, 'joint', name=PRISMATIC_JOINT, type='prismatic')
    ET.SubElement(prismatic, 'parent', link=BODY_LINKS[2])
    ET.SubElement(prismatic, 'child', link=BODY_LINKS[3])
    ET.SubElement(prismatic, 'origin', xyz='0 0 0', rpy='0 0 0')
    ET.SubElement(prismatic, 'axis', xyz=_numbers(axis))
    ET.SubElement(prismatic, 'limit', lower=repr(float(manip.stroke_min_m)),
                  upper=repr(float(manip.stroke_max_m)), effort=repr(float(manip.tension_max_n)),
                  velocity=repr(_finite_or_zero(manip.stroke_speed_max_mps)))
    ET.indent(robot)
    return '<?xml version="1.0"?>\n' + ET.tostring(robot, encoding='unicode') + '\n'
