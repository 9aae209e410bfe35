"""Trajectories as waypoints with step counts, and the four trajectories of thesis section 4.2.

A trajectory is a start pose and a list of (waypoint, steps): "N steps" to a waypoint means
N further poses, linearly interpolated in pose space, ending on the waypoint
(doc/design.md §9). So simulation a, two legs of 100 steps, is 201 poses X_1 ... X_201;
step k is pose k (1-based).

File formats (`load_trajectory`):
- YAML: `waypoints: [{pose: [x, y, z, phi_x, phi_y, phi_z, s23], steps: N}, ...]`; the first
  waypoint's steps is ignored (it is the start). A 6-DOF waypoint has `pose` of 6 numbers
  (no s23): the stroke is then chosen automatically.
- CSV: header `x,y,z,phi_x,phi_y,phi_z,s23,steps`, one waypoint a row; an empty s23 makes the
  waypoint 6-DOF.
Units: m and rad.
"""
from __future__ import annotations

import csv
import dataclasses
import math
import os

import numpy as np
import yaml

from ..model.pose import POSE_NAMES, as_batch

THESIS_TRAJECTORY_NAMES = ('a', 'b', 'c', 'd')


@dataclasses.dataclass(frozen=True)
class Trajectory:
    """Waypoints (k, 7) with the number of steps from the previous waypoint (k,).

    A NaN stroke (column 6) marks a 6-DOF waypoint whose s23 is to be resolved.
    """

    name: str
    waypoints: np.ndarray
    steps: np.ndarray

    @property
    def has_free_stroke(self) -> bool:
        return bool(np.any(np.isnan(self.waypoints[:, 6])))

    def poses(self) -> np.ndarray:
        """Every pose of the trajectory, (1 + sum(steps[1:]), 7); NaN strokes stay NaN."""
        out = [self.waypoints[:1]]
        for k in range(1, len(self.waypoints)):
            n = int(self.steps[k])
            t = (np.arange(1, n + 1) / n)[:, None]
            leg = self.waypoints[k - 1] + t * (self.waypoints[k] - self.waypoints[k - 1])
            leg[-1] = self.waypoints[k]   # exact, and keeps a given s23 after a 6-DOF waypoint
            out.append(leg)
        return np.concatenate(out, axis=0)


def thesis_trajectory(name: str) -> Trajectory:
    """Simulations a-d of thesis section 4.2 (eqs. 4.2.1-4.2.12)."""
    if name not in THESIS_TRAJECTORY_NAMES:
        raise ValueError(f"unknown thesis trajectory {name!r}; known: a, b, c, d")
    if name in ('a', 'b'):
        end_stroke = 4.0 if name == 'a' else 2.0
        waypoints = [[5, 5, 4.5, 0, 0, 0, 2], [5, 5, 2.5, 0, 0, 0, 2],
                     [5, 5, 0.5, 0, 0, 0, end_stroke]]
        steps = [0, 100, 100]
    else:
        stroke = 2.0 if name == 'c' else 4.0
        waypoints = [[5, 5, 5, 0, 0, 0, stroke], [5, 5, 5, math.pi / 8, 0, 0, stroke]]
        steps = [0, 100]
    return Trajectory(f'thesis_{name}', np.array(waypoints, dtype=float), np.array(steps))


def _checked(name: str, waypoints: list, steps: list, source: str) -> Trajectory:
    if len(waypoints) < 1:
        raise ValueError(f'{source}: a trajectory needs at least one waypoint')
    array = np.array(waypoints, dtype=float)
    free = np.isnan(array[:, 6])
    as_batch(np.where(free[:, None], 0.0, array), 7, f'{source}: waypoints')
    for k, n in enumerate(steps[1:], start=2):
        if not isinstance(n, (int, np.integer)) or isinstance(n, bool) or n < 1:
            raise ValueError(f'{source}: waypoint {k}: steps must be a whole number >= 1, '
                             f'got {n!r}')
    return Trajectory(name, array, np.array([0] + [int(n) for n in steps[1:]]))


def load_trajectory(path: str | os.PathLike) -> Trajectory:
    """A trajectory from a YAML or CSV waypoint file (see module docstring)."""
    source = os.fspath(path)
    name = os.path.splitext(os.path.basename(source))[0]
    waypoints, steps = [], []
    if source.endswith('.csv'):
        with open(source, newline='', encoding='utf-8') as stream:
            reader = csv.DictReader(stream)
            expected = list(POSE_NAMES) + ['steps']
            if reader.fieldnames is None or [f.strip() for f in reader.fieldnames] != expected:
                raise ValueError(f'{source}: header must be {",".join(expected)}, '
                                 f'got {reader.fieldnames}')
            for row_number, row in enumerate(reader, start=2):
                try:
                    pose = [float(row[k]) if row[k].strip() or k != 's23' else math.nan
                            for k in POSE_NAMES]
                    step_text = row['steps'].strip()
                    steps.append(int(step_text) if step_text else 0)
                except (ValueError, AttributeError) as error:
                    raise ValueError(f'{source}: row {row_number}: {error}') from None
                waypoints.append(pose)
    else:
        with open(source, encoding='utf-8') as stream:
            document = yaml.safe_load(stream)
        if not isinstance(document, dict) or not isinstance(document.get('waypoints'), list):
            raise ValueError(f'{source}: expected a mapping with a list `waypoints`')
        for k, entry in enumerate(document['waypoints'], start=1):
            if not isinstance(entry, dict) or 'pose' not in entry:
                raise ValueError(f'{source}: waypoint {k}: expected {{pose: [...], steps: N}}')
            pose = entry['pose']
            if not isinstance(pose, list) or len(pose) not in (6, 7):
                raise ValueError(f'{source}: waypoint {k}: pose must have 6 or 7 numbers')
            waypoints.append(list(pose) + ([math.nan] if len(pose) == 6 else []))
            steps.append(entry.get('steps', 0) if k > 1 else 0)
        name = str(document.get('name', name))
    return _checked(name, waypoints, steps, source)
