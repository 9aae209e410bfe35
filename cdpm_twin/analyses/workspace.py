"""Workspace analysis: where the platform may be, with a fixed stroke and with an adjustable one.

The workspace of a pose set is evaluated pose by pose with the one safety check
(`safety.check_poses`), each criterion separately and all together (`WORKSPACE_CRITERIA`),
over a grid of positions of O2 in a box of the world frame CS1 (m), orientation triples
(phi_x, phi_y, phi_z) (rad) and a grid of strokes s23 (m): at a fixed stroke, and adjustable
(a pose counts if SOME stroke of the grid passes). Volumes are in m^3, fractions of the box.
Definitions, the volume rule and what pose-by-pose analysis misses: doc/design.md §7.2;
`first_failure` measures a connected range from a start pose instead.
"""
from __future__ import annotations

import ast
import dataclasses
import math
import time
from typing import Callable

import numpy as np

from ..model.manipulator import Manipulator
from ..model.safety import SafetyReport, SafetyThresholds, check_poses
from ..model.tolerances import BOUNDARY_TOLERANCE, GRID_ROUNDING
from .redundancy import MarginScales, stroke_margins

WORKSPACE_CRITERIA = ('within_limits', 'collision_free', 'jacobian_regular', 'force_closed',
                      'wrench_feasible', 'collision_free_force_closed', 'safe')

# Poses per call of check_poses: bounds the memory of the batch (84 pairs of closest points
# per pose) to some tens of MB.
DEFAULT_CHUNK = 4096


def criteria_flags(report: SafetyReport) -> dict[str, np.ndarray]:
    """Every entry of WORKSPACE_CRITERIA as a bool array over the report's batch: True where
    the criterion is satisfied."""
    collision_free = ~report.collision
    force_closed = ~report.force_closure_singular
    return {
        'within_limits': ~report.limit_violation,
        'collision_free': collision_free,
        'jacobian_regular': ~report.jacobian_singular,
        'force_closed': force_closed,
        'wrench_feasible': np.asarray(report.wrench_feasible, dtype=bool),
        'collision_free_force_closed': collision_free & force_closed,
        'safe': np.asarray(report.safe, dtype=bool),
    }


def evaluate_poses(manipulator: Manipulator, poses, thresholds: SafetyThresholds | None = None,
                   scales: MarginScales | None = None
                   ) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Criteria flags and the redundancy score (`redundancy.stroke_margins`) of poses (..., 7)."""
    report = check_poses(manipulator, poses, thresholds)
    return criteria_flags(report), stroke_margins(report, scales).score


def _axis_weights(nodes: np.ndarray, low: float, high: float, spacing: float) -> np.ndarray:
    """Trapezoidal weights of 1-D nodes for the interval [low, high]: 1 strictly inside, 1/2 on
    an end that is a node, 0 outside."""
    tol = GRID_ROUNDING * max(1.0, spacing)
    w = ((nodes > low - tol) & (nodes < high + tol)).astype(float)
    w[np.abs(nodes - low) <= tol] = 0.5
    w[np.abs(nodes - high) <= tol] = 0.5
    if high - low <= tol:        # a degenerate axis (one node): no thickness
        w[:] = 0.0
    return w


@dataclasses.dataclass(frozen=True)
class Grid:
    """Nodes of a box in CS1 (m): x, y, z 1-D coordinate arrays with spacing resolution_m."""

    x: np.ndarray
    y: np.ndarray
    z: np.ndarray
    resolution_m: float
    bounds: tuple[tuple[float, float], tuple[float, float], tuple[float, float]]

    @property
    def shape(self) -> tuple[int, int, int]:
        return (len(self.x), len(self.y), len(self.z))

    @property
    def size(self) -> int:
        return int(np.prod(self.shape))

    @property
    def cell_volume_m3(self) -> float:
        return self.resolution_m ** 3

    def positions(self) -> np.ndarray:
        """(nx, ny, nz, 3) node positions, m."""
        return np.stack(np.meshgrid(self.x, self.y, self.z, indexing='ij'), axis=-1)

    def weights(self, z_range: tuple[float, float] | None = None) -> np.ndarray:
        """(nx, ny, nz) trapezoidal node weights for the box, or for the slab of the box with
        z in z_range (its ends should be nodes)."""
        (x0, x1), (y0, y1), (z0, z1) = self.bounds
        if z_range is not None:
            z0, z1 = max(z0, z_range[0]), min(z1, z_range[1])
        h = self.resolution_m
        wx, wy, wz = (_axis_weights(self.x, x0, x1, h), _axis_weights(self.y, y0, y1, h),
                      _axis_weights(self.z, z0, z1, h))
        return wx[:, None, None] * wy[None, :, None] * wz[None, None, :]

    def box_volume_m3(self, z_range: tuple[float, float] | None = None) -> float:
        return float(np.sum(self.weights(z_range)) * self.cell_volume_m3)

    def index(self, axis: str, value: float) -> int:
        """Index of the node nearest `value` on axis 'x', 'y' or 'z'."""
        nodes = getattr(self, axis)
        return int(np.argmin(np.abs(nodes - value)))


def box_grid(bounds, resolution_m: float) -> Grid:
    """Nodes from low to high (inclusive) on each axis, spacing resolution_m (m). The box is
    widened to a whole number of spacings if needed (high = low + n * resolution)."""
    resolution_m = float(resolution_m)
    if not (math.isfinite(resolution_m) and resolution_m > 0):
        raise ValueError(f'resolution must be a finite number > 0, got {resolution_m!r}')
    axes, box = [], []
    for name, (low, high) in zip('xyz', bounds):
        low, high = float(low), float(high)
        if not (math.isfinite(low) and math.isfinite(high) and high >= low):
            raise ValueError(f'bounds for {name}: need finite low <= high, got {low}, {high}')
        n = int(math.ceil((high - low) / resolution_m - GRID_ROUNDING))
        axes.append(low + resolution_m * np.arange(n + 1))
        box.append((low, low + n * resolution_m))
    return Grid(axes[0], axes[1], axes[2], resolution_m, tuple(box))


def default_bounds(manipulator: Manipulator) -> tuple[tuple[float, float], ...]:
    """The frame points' bounding box in x and y; in z from min(0, lowest frame point) (the
    floor, so that the region below the frame points is included) to the highest frame point."""
    lo = manipulator.frame_points_m.min(axis=0)
    hi = manipulator.frame_points_m.max(axis=0)
    return ((float(lo[0]), float(hi[0])), (float(lo[1]), float(hi[1])),
            (float(min(0.0, lo[2])), float(hi[2])))


def frame_levels(manipulator: Manipulator) -> np.ndarray:
    """The distinct z of the frame points (m), ascending: [4, 8] for the thesis manipulator."""
    return np.unique(np.round(manipulator.frame_points_m[:, 2], 9))


def stroke_grid(manipulator: Manipulator, count: int) -> np.ndarray:
    """`count` strokes evenly over [stroke_min, stroke_max] (both ends included), m; one
    stroke for a manipulator with a fixed stroke."""
    s_min, s_max = manipulator.stroke_min_m, manipulator.stroke_max_m
    if s_min == s_max or count <= 1:
        return np.array([s_min] if s_min == s_max else [s_min])
    return np.linspace(s_min, s_max, int(count))


def _arithmetic(node) -> float:
    """Value of a parsed expression of numbers, pi, + - * / and unary minus (nothing else)."""
    if isinstance(node, ast.Expression):
        return _arithmetic(node.body)
    if isinstance(node, ast.Constant) and isinstance(node.value, (int, float)) \
            and not isinstance(node.value, bool):
        return float(node.value)
    if isinstance(node, ast.Name) and node.id == 'pi':
        return math.pi
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd)):
        value = _arithmetic(node.operand)
        return -value if isinstance(node.op, ast.USub) else value
    if isinstance(node, ast.BinOp) and isinstance(node.op, (ast.Add, ast.Sub, ast.Mult,
                                                            ast.Div)):
        a, b = _arithmetic(node.left), _arithmetic(node.right)
        if isinstance(node.op, ast.Add):
            return a + b
        if isinstance(node.op, ast.Sub):
            return a - b
        if isinstance(node.op, ast.Mult):
            return a * b
        return a / b
    raise ValueError('not an arithmetic expression of numbers and pi')


def parse_orientation(text: str) -> tuple[float, float, float]:
    """'phi_x,phi_y,phi_z' (rad) -> a tuple; each may be arithmetic with pi, e.g. 'pi/16,0,0'."""
    parts = text.split(',')
    if len(parts) != 3:
        raise ValueError(f'orientation {text!r}: expected phi_x,phi_y,phi_z (rad)')
    values = []
    for part in parts:
        try:
            value = _arithmetic(ast.parse(part.strip(), mode='eval'))
        except (SyntaxError, ValueError, ZeroDivisionError):
            raise ValueError(f'orientation {text!r}: {part.strip()!r} is not a number') from None
        if not math.isfinite(value):
            raise ValueError(f'orientation {text!r}: {part.strip()!r} is not finite')
        values.append(value)
    return tuple(values)


@dataclasses.dataclass(frozen=True)
class WorkspaceSweep:
    """Criteria at every (orientation, x, y, z, stroke) of a sweep.

    flags[criterion]: (no, nx, ny, nz, ns) bool, True where satisfied; score: same shape,
    float32, the redundancy score (`redundancy.stroke_margins`: > 0 iff safe).
    """

    manipulator_name: str
    grid: Grid
    orientations: np.ndarray       # (no, 3) rad
    strokes: np.ndarray            # (ns,) m
    flags: dict
    score: np.ndarray
    seconds: float = 0.0

    def fixed(self, criterion: str, stroke_index: int) -> np.ndarray:
        """(no, nx, ny, nz) bool: the fixed-stroke workspace at strokes[stroke_index]."""
        return self.flags[criterion][..., stroke_index]

    def adjustable(self, criterion: str) -> np.ndarray:
        """(no, nx, ny, nz) bool: some stroke of the grid satisfies the criterion."""
        return np.any(self.flags[criterion], axis=-1)

    def best_stroke(self) -> np.ndarray:
        """(no, nx, ny, nz): the stroke of the grid with the largest score where some stroke is
        safe, NaN elsewhere (m)."""
        best = self.strokes[np.argmax(self.score, axis=-1)]
        return np.where(self.adjustable('safe'), best, np.nan)

    def volume(self, mask: np.ndarray, z_range=None) -> np.ndarray:
        """Volume (m^3) of a (no, nx, ny, nz) mask, per orientation (no,), optionally only
        the slab z in z_range."""
        w = self.grid.weights(z_range)
        return np.einsum('oxyz,xyz->o', mask.astype(float), w) * self.grid.cell_volume_m3

    def volumes(self, z_range=None) -> dict:
        """Per orientation and criterion: volume (m^3) and fraction of the (slab of the) box
        for each fixed stroke, for the best fixed stroke, and for the adjustable platform.

        {criterion: {'fixed_m3': (no, ns), 'adjustable_m3': (no,), 'best_fixed_m3': (no,),
                     'best_fixed_stroke_m': (no,), 'ratio_adjustable_to_best_fixed': (no,),
                     'box_m3': float}}
        """
        box = self.grid.box_volume_m3(z_range)
        out = {}
        for criterion in WORKSPACE_CRITERIA:
            fixed = np.stack([self.volume(self.fixed(criterion, k), z_range)
                              for k in range(len(self.strokes))], axis=-1)
            adjustable = self.volume(self.adjustable(criterion), z_range)
            best = np.argmax(fixed, axis=-1)
            best_m3 = fixed[np.arange(len(best)), best]
            # no fixed-stroke volume: inf if the adjustable platform has some, else NaN
            ratio = np.where(best_m3 > 0, adjustable / np.where(best_m3 > 0, best_m3, 1.0),
                             np.where(adjustable > 0, np.inf, np.nan))
            out[criterion] = {'fixed_m3': fixed, 'adjustable_m3': adjustable,
                              'best_fixed_m3': best_m3, 'best_fixed_stroke_m': self.strokes[best],
                              'ratio_adjustable_to_best_fixed': ratio, 'box_m3': box}
        return out


ProgressCallback = Callable[[int, int], None]


def sweep_workspace(manipulator: Manipulator, grid: Grid, orientations=((0.0, 0.0, 0.0),),
                    strokes=None, thresholds: SafetyThresholds | None = None,
                    chunk: int = DEFAULT_CHUNK, progress: ProgressCallback | None = None,
                    scales: MarginScales | None = None) -> WorkspaceSweep:
    """Evaluate every criterion at every node x orientation x stroke (see module docstring).

    strokes: (ns,) m, default `stroke_grid(manipulator, 9)`; progress(done, total) is called
    after each chunk of poses. Cost: no * nx * ny * nz * ns safety checks.
    """
    started = time.monotonic()
    orientations = np.atleast_2d(np.asarray(orientations, dtype=float))
    if orientations.shape[-1] != 3 or not np.all(np.isfinite(orientations)):
        raise ValueError(f'orientations: expected finite (no, 3) rad, got {orientations.shape}')
    strokes = stroke_grid(manipulator, 9) if strokes is None else np.atleast_1d(
        np.asarray(strokes, dtype=float))
    no, ns = len(orientations), len(strokes)
    shape = (no,) + grid.shape + (ns,)
    total = int(np.prod(shape))
    poses = np.empty(shape + (7,))
    poses[..., 0:3] = grid.positions()[None, :, :, :, None, :]
    poses[..., 3:6] = orientations[:, None, None, None, None, :]
    poses[..., 6] = strokes
    flat = poses.reshape(-1, 7)
    flags = {c: np.empty(total, dtype=bool) for c in WORKSPACE_CRITERIA}
    score = np.empty(total, dtype=np.float32)
    chunk = max(int(chunk), 1)
    for start in range(0, total, chunk):
        stop = min(start + chunk, total)
        part_flags, part_score = evaluate_poses(manipulator, flat[start:stop], thresholds, scales)
        for c in WORKSPACE_CRITERIA:
            flags[c][start:stop] = part_flags[c]
        score[start:stop] = part_score
        if progress is not None:
            progress(stop, total)
    return WorkspaceSweep(manipulator.name, grid, orientations, strokes,
                          {c: v.reshape(shape) for c, v in flags.items()},
                          score.reshape(shape), time.monotonic() - started)


@dataclasses.dataclass(frozen=True)
class FirstFailure:
    """Where a criterion first fails moving away from start poses along one coordinate.

    For each start pose: the distance t (in the coordinate's unit, m or rad) along the
    direction at which the criterion first fails; the scan samples t = 0, step, 2 step, ...
    up to span, then bisection between the last passing and the first failing sample until
    they are within tolerance. last_ok < first_fail, with check verdicts: pass at last_ok,
    fail at first_fail. found False: never failed up to span (first_fail = inf); failed at
    t = 0: last_ok = NaN, first_fail = 0.
    """

    last_ok: np.ndarray          # (k,)
    first_fail: np.ndarray       # (k,)
    found: np.ndarray            # (k,) bool
    failed_criteria: list        # per start pose: the criteria failed at first_fail


def first_failure(manipulator: Manipulator, start_poses, coordinate: int, direction: float,
                  span: float, step: float, tolerance: float = BOUNDARY_TOLERANCE,
                  criterion: str = 'safe', thresholds: SafetyThresholds | None = None
                  ) -> FirstFailure:
    """Scan then bisect, along pose coordinate `coordinate` (0..6) in direction +1 or -1, for
    every start pose (k, 7) at once; see `FirstFailure`. A criterion of WORKSPACE_CRITERIA.

    The scan is what finds the FIRST failure: a failing stretch shorter than `step` between
    two passing samples can be missed; the bisection only sharpens the scan's bracket.
    """
    if criterion not in WORKSPACE_CRITERIA:
        raise ValueError(f'criterion must be one of {WORKSPACE_CRITERIA}, got {criterion!r}')
    start = np.atleast_2d(np.asarray(start_poses, dtype=float))
    k = len(start)
    direction = 1.0 if direction >= 0 else -1.0
    samples = np.arange(0.0, span + 0.5 * step, step)
    poses = np.repeat(start[:, None, :], len(samples), axis=1)
    poses[..., coordinate] += direction * samples
    ok = _passes(manipulator, poses, criterion, thresholds)
    fails = ~ok
    found = fails.any(axis=1)
    first = np.argmax(fails, axis=1)
    low = np.where(found, np.where(first > 0, samples[np.maximum(first - 1, 0)], np.nan),
                   samples[-1])
    high = np.where(found, samples[first], np.inf)
    active = found & (first > 0)
    while np.any(active & (high - low > tolerance)):
        mid = 0.5 * (low + high)
        probe = start.copy()
        probe[:, coordinate] += direction * np.where(active, mid, 0.0)
        passed = _passes(manipulator, probe, criterion, thresholds)
        move = active & (high - low > tolerance)
        low = np.where(move & passed, mid, low)
        high = np.where(move & ~passed, mid, high)
    failed = []
    at = start.copy()
    at[:, coordinate] += direction * np.where(found, high, 0.0)
    report = check_poses(manipulator, at, thresholds)
    flags = criteria_flags(report)
    for i in range(k):
        failed.append([c for c in WORKSPACE_CRITERIA[:5] if not flags[c][i]] if found[i] else [])
    return FirstFailure(last_ok=low, first_fail=high, found=found, failed_criteria=failed)


def _passes(manipulator, poses, criterion, thresholds) -> np.ndarray:
    flat = poses.reshape(-1, 7)
    out = np.empty(len(flat), dtype=bool)
    for s in range(0, len(flat), DEFAULT_CHUNK):
        out[s:s + DEFAULT_CHUNK] = criteria_flags(
            check_poses(manipulator, flat[s:s + DEFAULT_CHUNK], thresholds))[criterion]
    return out.reshape(poses.shape[:-1])


@dataclasses.dataclass(frozen=True)
class RotationRange:
    """Reachable rotation about one axis at a point, for each stroke (rad).

    positive/negative[criterion]: FirstFailure scanning +phi / -phi from the start orientation
    (its first_fail is the first failing angle's magnitude).
    """

    point_m: tuple[float, float, float]
    axis: str
    strokes: np.ndarray
    positive: dict
    negative: dict


def rotation_range(manipulator: Manipulator, point_m, strokes, axis: str = 'x',
                   span: float = 0.8, step: float = 0.0025, tolerance: float = BOUNDARY_TOLERANCE,
                   criteria=('collision_free', 'safe'), orientation=(0.0, 0.0, 0.0),
                   thresholds: SafetyThresholds | None = None) -> RotationRange:
    """First failure of each criterion rotating about `axis` ('x', 'y' or 'z': phi_x, phi_y,
    phi_z) in both directions from `orientation` at O2 = point_m (m, CS1), for each stroke."""
    coordinate = 3 + 'xyz'.index(axis)
    strokes = np.atleast_1d(np.asarray(strokes, dtype=float))
    start = np.zeros((len(strokes), 7))
    start[:, 0:3] = point_m
    start[:, 3:6] = orientation
    start[:, 6] = strokes
    pos, neg = {}, {}
    for criterion in criteria:
        pos[criterion] = first_failure(manipulator, start, coordinate, +1, span, step,
                                       tolerance, criterion, thresholds)
        neg[criterion] = first_failure(manipulator, start, coordinate, -1, span, step,
                                       tolerance, criterion, thresholds)
    return RotationRange(tuple(float(v) for v in point_m), axis, strokes, pos, neg)


@dataclasses.dataclass(frozen=True)
class ColumnReach:
    """How far down a vertical line the platform reaches, per stroke (m).

    lowest[criterion] (ns,): the z where the criterion first fails descending from z_top
    (FirstFailure.first_fail converted to z; -inf if it never fails down to z_bottom);
    lowest_ok[criterion] (ns,): the lowest z known to pass (z_bottom if it never fails);
    failed_criteria[criterion]: per stroke, the criteria failing at lowest[criterion];
    z_samples (nz,): z_top, z_top - step, ... down to z_bottom; flags[c] (nz, ns): every
    criterion of WORKSPACE_CRITERIA at each sample and stroke.
    """

    x_m: float
    y_m: float
    z_top_m: float
    z_bottom_m: float
    strokes: np.ndarray
    lowest: dict
    lowest_ok: dict
    failed_criteria: dict
    z_samples: np.ndarray
    flags: dict


def column_reach(manipulator: Manipulator, x_m: float, y_m: float, z_top_m: float,
                 z_bottom_m: float, strokes, step: float = 0.01, tolerance: float = BOUNDARY_TOLERANCE,
                 criteria=('collision_free_force_closed', 'safe'), orientation=(0.0, 0.0, 0.0),
                 thresholds: SafetyThresholds | None = None) -> ColumnReach:
    """Descend from z_top to z_bottom at (x, y) (m, CS1) at a constant orientation for each
    stroke: where each criterion first fails (bisection) and the flags at every sample."""
    strokes = np.atleast_1d(np.asarray(strokes, dtype=float))
    start = np.zeros((len(strokes), 7))
    start[:, 0:3] = (x_m, y_m, z_top_m)
    start[:, 3:6] = orientation
    start[:, 6] = strokes
    span = z_top_m - z_bottom_m
    lowest, lowest_ok, failed = {}, {}, {}
    for criterion in criteria:
        ff = first_failure(manipulator, start, 2, -1, span, step, tolerance, criterion,
                           thresholds)
        lowest[criterion] = np.where(ff.found, z_top_m - ff.first_fail, -np.inf)
        lowest_ok[criterion] = np.where(ff.found, z_top_m - ff.last_ok, z_bottom_m)
        failed[criterion] = ff.failed_criteria
    z = np.arange(z_top_m, z_bottom_m - 0.5 * step, -step)
    poses = np.zeros((len(z), len(strokes), 7))
    poses[..., 0], poses[..., 1], poses[..., 2] = x_m, y_m, z[:, None]
    poses[..., 3:6] = orientation
    poses[..., 6] = strokes
    flags = criteria_flags(check_poses(manipulator, poses, thresholds))
    return ColumnReach(x_m, y_m, z_top_m, z_bottom_m, strokes, lowest, lowest_ok, failed, z,
                       flags)
