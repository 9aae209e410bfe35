"""The manipulator description: frame points, platform anchors, prismatic joint, capsule radii,
limits and masses, loaded from a ROS 2 parameter YAML without ROS.

Frames (thesis section 3.1.1): CS1 is the fixed world frame of the winch frame; CS2 is fixed
in body 2 (the lower body, origin O2 = r12); CS3 is fixed in body 3 (the upper body,
origin O3 = O2 + s23 * R u23). All lengths are in metres, masses in kilograms, forces in
newtons, accelerations in m/s^2.

The file layout is `<node or /**>: ros__parameters: manipulator: {...}`; the keys are listed
in `SCHEMA_KEYS` and documented in msg_docs/parameters.md. A bad file raises
`ManipulatorFileError` whose message names the key and what is wrong.
"""
from __future__ import annotations

import dataclasses
import math
import os
from typing import Any

import numpy as np
import yaml

from .tolerances import COINCIDENT_TOLERANCE_M, UNIT_AXIS_TOLERANCE

BODY_LOWER = 2
BODY_UPPER = 3

# key path -> kind. 'vec3' a list of 3 finite floats; 'per_cable_vec3' a mapping
# cable_1..cable_m -> vec3; 'float' a finite float; 'int_list' a list of ints; 'str' a string.
SCHEMA_KEYS = {
    'name': 'str',
    'frame_points': 'per_cable_vec3',
    'anchor_body': 'int_list',
    'platform_anchors': 'per_cable_vec3',
    'prismatic.axis': 'vec3',
    'prismatic.stroke_min': 'float',
    'prismatic.stroke_max': 'float',
    'prismatic.column_length': 'float',
    'capsule_radii.cable': 'float',
    'capsule_radii.platform_segment': 'float',
    'capsule_radii.column': 'float',
    'cable_length_min': 'float',
    'cable_length_max': 'float',
    'tension_min': 'float',
    'tension_max': 'float',
    'body2.mass': 'float',
    'body2.centre_of_mass': 'vec3',
    'body3.mass': 'float',
    'body3.centre_of_mass': 'vec3',
    'gravity': 'vec3',
}

# Optional keys: path -> default. The actuators' rate limits (m/s, m/s^2) that the safety
# monitor enforces on commanded and implied speeds. The defaults are assumed (the thesis gives
# none): fast enough for the thesis's trajectories replayed at 100 Hz (cable speeds up to
# 1.6 m/s, stroke 2.0 m/s); set them to the machine's winches and prismatic drive.
OPTIONAL_KEYS = {
    'rate_limits.cable_speed_max': 2.5,
    'rate_limits.stroke_speed_max': 2.5,
    'rate_limits.cable_accel_max': 20.0,
    'rate_limits.stroke_accel_max': 20.0,
}


class ManipulatorFileError(ValueError):
    """A manipulator parameter file (or dict) is invalid; the message names the key."""

    def __init__(self, key: str, problem: str, source: str = ''):
        self.key = key
        self.problem = problem
        where = f'{source}: ' if source else ''
        super().__init__(f"{where}manipulator parameter '{key}': {problem}")


# eq=False: identity hash, so per-manipulator caches (collision model) can key on it.
@dataclasses.dataclass(frozen=True, eq=False)
class Manipulator:
    """A cable-driven manipulator with a two-body platform joined by a prismatic joint.

    A conventional rigid-platform robot is the special case stroke_min == stroke_max.
    Arrays are read-only numpy float64 arrays.
    """

    name: str
    frame_points_m: np.ndarray        # (m, 3) A_i in CS1
    anchor_body: np.ndarray           # (m,) 2 or 3: the body cable i ends on
    anchors_local_m: np.ndarray       # (m, 3) r_i in the frame of its own body
    prismatic_axis: np.ndarray        # (3,) unit u23 in CS2
    stroke_min_m: float
    stroke_max_m: float
    column_length_m: float
    radius_cable_m: float
    radius_platform_m: float
    radius_column_m: float
    cable_length_min_m: float
    cable_length_max_m: float
    tension_min_n: float
    tension_max_n: float
    mass_body2_kg: float
    com_body2_m: np.ndarray           # (3,) in CS2
    mass_body3_kg: float
    com_body3_m: np.ndarray           # (3,) in CS3
    gravity_mps2: np.ndarray          # (3,) in CS1
    cable_speed_max_mps: float = OPTIONAL_KEYS['rate_limits.cable_speed_max']
    stroke_speed_max_mps: float = OPTIONAL_KEYS['rate_limits.stroke_speed_max']
    cable_accel_max_mps2: float = OPTIONAL_KEYS['rate_limits.cable_accel_max']
    stroke_accel_max_mps2: float = OPTIONAL_KEYS['rate_limits.stroke_accel_max']

    @property
    def cable_count(self) -> int:
        return int(self.frame_points_m.shape[0])

    @property
    def actuator_count(self) -> int:
        """Cable winches plus the prismatic joint."""
        return self.cable_count + 1

    @property
    def upper_mask(self) -> np.ndarray:
        """(m,) bool: cables that end on body 3."""
        return self.anchor_body == BODY_UPPER

    @property
    def has_adjustable_platform(self) -> bool:
        return self.stroke_max_m > self.stroke_min_m

    def anchors_in_body2_m(self, stroke_m: np.ndarray) -> np.ndarray:
        """Anchor points b_i in CS2 for strokes s23 of shape (...): shape (..., m, 3).

        Body 3 anchors are s23 * u23 + r_j (eq. 3.1.7); body 2 anchors are r_i (eq. 3.1.6).
        """
        stroke_m = np.asarray(stroke_m, dtype=float)
        shift = stroke_m[..., None, None] * self.prismatic_axis * self.upper_mask[:, None]
        return self.anchors_local_m + shift


def _lookup(tree: dict, path: str) -> Any:
    node: Any = tree
    for part in path.split('.'):
        if not isinstance(node, dict) or part not in node:
            raise KeyError(path)
        node = node[part]
    return node


def _leaf_paths(tree: Any, prefix: str = '') -> list[str]:
    """Every key path of a nested mapping, stopping at the schema's leaves."""
    if prefix in SCHEMA_KEYS or not isinstance(tree, dict):
        return [prefix]
    paths = []
    for key, value in tree.items():
        paths.extend(_leaf_paths(value, f'{prefix}.{key}' if prefix else str(key)))
    return paths


def _finite_float(value: Any, key: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ManipulatorFileError(key, f'expected a number, got {value!r}')
    if not math.isfinite(value):
        raise ManipulatorFileError(key, f'must be finite, got {value!r}')
    return float(value)


def _vec3(value: Any, key: str) -> np.ndarray:
    if not isinstance(value, (list, tuple)) or len(value) != 3:
        raise ManipulatorFileError(key, f'expected a list of 3 numbers, got {value!r}')
    return np.array([_finite_float(v, key) for v in value])


def _per_cable(value: Any, key: str) -> np.ndarray:
    if not isinstance(value, dict) or not value:
        raise ManipulatorFileError(key, 'expected a mapping cable_1 .. cable_m -> [x, y, z]')
    count = len(value)
    expected = [f'cable_{i}' for i in range(1, count + 1)]
    if sorted(value, key=str) != sorted(expected):
        raise ManipulatorFileError(
            key, f'expected exactly the keys {expected[0]} .. {expected[-1]}, '
                 f'got {sorted(map(str, value))}')
    return np.array([_vec3(value[name], f'{key}.{name}') for name in expected])


def manipulator_from_dict(params: dict, source: str = '') -> Manipulator:
    """Build a `Manipulator` from the `manipulator:` mapping of a parameter file."""
    def fail(key, problem):
        raise ManipulatorFileError(key, problem, source)

    if not isinstance(params, dict):
        fail('manipulator', 'expected a mapping')
    for path in _leaf_paths(params):
        if path not in SCHEMA_KEYS and path not in OPTIONAL_KEYS:
            fail(path, 'unknown key (a typo?); known keys: '
                 + ', '.join([*SCHEMA_KEYS, *OPTIONAL_KEYS]))
    values = {}
    for path, kind in SCHEMA_KEYS.items():
        try:
            raw = _lookup(params, path)
        except KeyError:
            fail(path, 'missing')
        try:
            if kind == 'str':
                if not isinstance(raw, str) or not raw:
                    fail(path, f'expected a non-empty string, got {raw!r}')
                values[path] = raw
            elif kind == 'float':
                values[path] = _finite_float(raw, path)
            elif kind == 'vec3':
                values[path] = _vec3(raw, path)
            elif kind == 'per_cable_vec3':
                values[path] = _per_cable(raw, path)
            elif kind == 'int_list':
                if not isinstance(raw, (list, tuple)) or not all(
                        isinstance(v, int) and not isinstance(v, bool) for v in raw):
                    fail(path, f'expected a list of integers, got {raw!r}')
                values[path] = np.array(raw, dtype=int)
        except ManipulatorFileError as error:
            raise ManipulatorFileError(error.key, error.problem, source) from None
    for path, default in OPTIONAL_KEYS.items():
        try:
            raw = _lookup(params, path)
        except KeyError:
            values[path] = default
            continue
        try:
            values[path] = _finite_float(raw, path)
        except ManipulatorFileError as error:
            raise ManipulatorFileError(error.key, error.problem, source) from None
        if values[path] <= 0:
            fail(path, f'must be > 0, got {values[path]}')

    frame = values['frame_points']
    anchors = values['platform_anchors']
    bodies = values['anchor_body']
    m = frame.shape[0]
    if m < 1:
        fail('frame_points', 'needs at least one cable')
    if anchors.shape[0] != m:
        fail('platform_anchors', f'has {anchors.shape[0]} cables, frame_points has {m}')
    if bodies.shape != (m,):
        fail('anchor_body', f'expected {m} entries (one per cable), got {bodies.size}')
    if not np.all(np.isin(bodies, (BODY_LOWER, BODY_UPPER))):
        fail('anchor_body', f'entries must be 2 or 3, got {bodies.tolist()}')
    for name, points in (('frame_points', frame), ('platform_anchors', anchors)):
        gaps = np.linalg.norm(points[:, None] - points[None], axis=-1)
        gaps[np.diag_indices(m)] = np.inf
        # anchors on different bodies may share local coordinates; compare within a body
        if name == 'platform_anchors':
            gaps[bodies[:, None] != bodies[None]] = np.inf
        i, j = np.unravel_index(np.argmin(gaps), gaps.shape)
        if gaps[i, j] <= COINCIDENT_TOLERANCE_M:
            fail(name, f'cable_{i + 1} and cable_{j + 1} coincide at {points[i].tolist()}')
    axis = values['prismatic.axis']
    norm = float(np.linalg.norm(axis))
    if abs(norm - 1.0) > UNIT_AXIS_TOLERANCE:
        fail('prismatic.axis', f'must be a unit vector, has length {norm:.12g}')
    s_min, s_max = values['prismatic.stroke_min'], values['prismatic.stroke_max']
    if s_min > s_max:
        fail('prismatic.stroke_min', f'empty stroke range: stroke_min {s_min} > stroke_max {s_max}')
    if s_min < 0:
        fail('prismatic.stroke_min', f'must be >= 0, got {s_min}')
    for key in ('capsule_radii.cable', 'capsule_radii.platform_segment',
                'capsule_radii.column'):
        if values[key] < 0:
            fail(key, f'radius must be >= 0, got {values[key]}')
    if values['prismatic.column_length'] < 0:
        fail('prismatic.column_length', f'must be >= 0, got {values["prismatic.column_length"]}')
    l_min, l_max = values['cable_length_min'], values['cable_length_max']
    if l_min < 0:
        fail('cable_length_min', f'must be >= 0, got {l_min}')
    if l_min >= l_max:
        fail('cable_length_min', f'empty range: cable_length_min {l_min} >= cable_length_max {l_max}')
    t_min, t_max = values['tension_min'], values['tension_max']
    if t_min < 0:
        fail('tension_min', f'must be >= 0, got {t_min}')
    if t_min >= t_max:
        fail('tension_min', f'empty range: tension_min {t_min} >= tension_max {t_max}')
    for key in ('body2.mass', 'body3.mass'):
        if values[key] < 0:
            fail(key, f'must be >= 0, got {values[key]}')

    def frozen(a):
        a = np.array(a)
        a.setflags(write=False)
        return a

    return Manipulator(
        name=values['name'],
        frame_points_m=frozen(frame),
        anchor_body=frozen(bodies),
        anchors_local_m=frozen(anchors),
        prismatic_axis=frozen(axis / norm),
        stroke_min_m=s_min,
        stroke_max_m=s_max,
        column_length_m=values['prismatic.column_length'],
        radius_cable_m=values['capsule_radii.cable'],
        radius_platform_m=values['capsule_radii.platform_segment'],
        radius_column_m=values['capsule_radii.column'],
        cable_length_min_m=l_min,
        cable_length_max_m=l_max,
        tension_min_n=t_min,
        tension_max_n=t_max,
        mass_body2_kg=values['body2.mass'],
        com_body2_m=frozen(values['body2.centre_of_mass']),
        mass_body3_kg=values['body3.mass'],
        com_body3_m=frozen(values['body3.centre_of_mass']),
        gravity_mps2=frozen(values['gravity']),
        cable_speed_max_mps=values['rate_limits.cable_speed_max'],
        stroke_speed_max_mps=values['rate_limits.stroke_speed_max'],
        cable_accel_max_mps2=values['rate_limits.cable_accel_max'],
        stroke_accel_max_mps2=values['rate_limits.stroke_accel_max'],
    )


def ros_parameters(document: Any, source: str = '') -> dict:
    """The `ros__parameters` mapping of a ROS 2 parameter YAML document with one node entry
    (a node name or `/**`)."""
    if not isinstance(document, dict) or not document:
        raise ManipulatorFileError('<file>', 'expected `<node>: ros__parameters: ...`', source)
    if len(document) != 1:
        raise ManipulatorFileError(
            '<file>', f'expected one node entry, got {sorted(map(str, document))}', source)
    (node_name, entry), = document.items()
    if not isinstance(entry, dict) or set(entry) != {'ros__parameters'}:
        raise ManipulatorFileError(f'{node_name}', 'expected only `ros__parameters:`', source)
    return entry['ros__parameters'] or {}


def load_manipulator(path: str | os.PathLike) -> Manipulator:
    """Load a manipulator from a ROS 2 parameter YAML file (see module docstring)."""
    source = os.fspath(path)
    try:
        with open(source, encoding='utf-8') as stream:
            document = yaml.safe_load(stream)
    except OSError as error:
        raise ManipulatorFileError('<file>', f'cannot read: {error.strerror}', source) from None
    except yaml.YAMLError as error:
        raise ManipulatorFileError('<file>', f'not valid YAML: {error}', source) from None
    params = ros_parameters(document, source)
    if 'manipulator' not in params:
        raise ManipulatorFileError('manipulator', 'missing', source)
    extra = sorted(set(params) - {'manipulator'})
    if extra:
        raise ManipulatorFileError(extra[0], 'unknown key next to `manipulator`', source)
    return manipulator_from_dict(params['manipulator'], source)


def package_share_path(*parts: str) -> str:
    """A file shipped in share/cdpm_twin (installed) or the source tree (development)."""
    here = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    candidate = os.path.join(here, *parts)
    if os.path.exists(candidate):
        return candidate
    try:
        from ament_index_python.packages import get_package_share_directory
        return os.path.join(get_package_share_directory('cdpm_twin'), *parts)
    except Exception:  # noqa: BLE001 - fall back to the source-tree path in the error below
        return candidate


def thesis_manipulator() -> Manipulator:
    """The manipulator of the thesis, listing 4.2 (params/thesis_manipulator.yaml)."""
    return load_manipulator(package_share_path('params', 'thesis_manipulator.yaml'))
