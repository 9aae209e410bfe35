"""Orientation sets for the total orientation workspace: (n, 3) arrays of (phi_x, phi_y,
phi_z), rad, R = Rx(phi_x) Ry(phi_y) Rz(phi_z) (as `pose`).

- grid: every combination of phi_x, phi_y, phi_z each sampled evenly (both ends) over a
  symmetric range [-max, +max];
- cone: the platform's z axis tilted by theta in [0, tilt_max] towards azimuth alpha in
  [0, 2 pi) (theta = 0 once), times phi_z over [-max, +max]. The tilted axis
  R e_z = (sin phi_y, -sin phi_x cos phi_y, cos phi_x cos phi_y) equals
  (sin t cos a, sin t sin a, cos t) for phi_y = asin(sin t cos a),
  phi_x = atan2(-sin t sin a, cos t).

Text form (CLI, design YAML): 'grid:PHX_MAX,PHY_MAX,PHZ_MAX,COUNT' (COUNT per axis; an axis
with max 0 gets one sample) or 'cone:TILT_MAX,TILT_COUNT,AZIMUTH_COUNT,PHZ_MAX,PHZ_COUNT';
each number may be arithmetic with pi (e.g. pi/32).
"""
from __future__ import annotations

import ast
import math

import numpy as np

from ..analyses.workspace import _arithmetic


def _axis(maximum: float, count: int) -> np.ndarray:
    return np.zeros(1) if maximum == 0.0 or count <= 1 else np.linspace(-maximum, maximum, count)


def orientation_grid(phi_x_max: float, phi_y_max: float, phi_z_max: float,
                     count: int) -> np.ndarray:
    """(n, 3) rad: the product of `count` samples of each angle over [-max, +max]."""
    axes = [_axis(float(v), int(count)) for v in (phi_x_max, phi_y_max, phi_z_max)]
    return np.stack(np.meshgrid(*axes, indexing='ij'), axis=-1).reshape(-1, 3)


def orientation_cone(tilt_max: float, tilt_count: int, azimuth_count: int,
                     phi_z_max: float = 0.0, phi_z_count: int = 1) -> np.ndarray:
    """(n, 3) rad: tilts of the z axis up to tilt_max (rad) in azimuth_count directions,
    times phi_z samples (module docstring)."""
    tilts = np.linspace(0.0, tilt_max, int(tilt_count)) if tilt_count > 1 else np.zeros(1)
    azimuths = 2 * np.pi * np.arange(int(azimuth_count)) / max(int(azimuth_count), 1)
    axes = [(0.0, 0.0)]
    for t in tilts[tilts > 0]:
        for a in azimuths:
            axes.append((math.atan2(-math.sin(t) * math.sin(a), math.cos(t)),
                         math.asin(math.sin(t) * math.cos(a))))
    phi_z = _axis(float(phi_z_max), int(phi_z_count))
    return np.array([(px, py, pz) for px, py in axes for pz in phi_z])


def _number(text: str, spec: str) -> float:
    try:
        value = _arithmetic(ast.parse(text.strip(), mode='eval'))
    except (SyntaxError, ValueError, ZeroDivisionError):
        raise ValueError(f'orientation set {spec!r}: {text.strip()!r} is not a number') \
            from None
    if not math.isfinite(value):
        raise ValueError(f'orientation set {spec!r}: {text.strip()!r} is not finite')
    return value


def parse_orientation_set(spec: str) -> np.ndarray:
    """'grid:...' or 'cone:...' (module docstring) -> (n, 3) rad."""
    kind, _, rest = str(spec).partition(':')
    values = [_number(v, spec) for v in rest.split(',')] if rest else []
    if kind == 'grid' and len(values) == 4:
        *maxima, count = values
        if count < 1 or count != int(count) or min(maxima) < 0:
            raise ValueError(f'orientation set {spec!r}: maxima must be >= 0 and COUNT a '
                             'whole number >= 1')
        return orientation_grid(*maxima, int(count))
    if kind == 'cone' and len(values) == 5:
        tilt_max, tilt_count, azimuth_count, phi_z_max, phi_z_count = values
        counts = (tilt_count, azimuth_count, phi_z_count)
        if tilt_max < 0 or phi_z_max < 0 or any(c < 1 or c != int(c) for c in counts):
            raise ValueError(f'orientation set {spec!r}: maxima must be >= 0 and the counts '
                             'whole numbers >= 1')
        return orientation_cone(tilt_max, int(tilt_count), int(azimuth_count), phi_z_max,
                                int(phi_z_count))
    raise ValueError(f'orientation set {spec!r}: expected grid:PHX_MAX,PHY_MAX,PHZ_MAX,COUNT '
                     'or cone:TILT_MAX,TILT_COUNT,AZIMUTH_COUNT,PHZ_MAX,PHZ_COUNT (rad)')
