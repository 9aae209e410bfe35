"""Redundancy resolution: choosing the stroke s23 for a 6-DOF pose (automatic stroke).

The manipulator has 7 DOF; a client that commands only the 6-DOF pose of body 2 leaves s23
(m) free. This module picks s23 within [stroke_min, stroke_max] to maximise the normalised
distance of the clearance, force-closure and sigma_min figures to their safety thresholds;
the score and its hard constraints are in doc/design.md §10. Entry points:
`stroke_margins(report)`, `resolve_strokes(manip, poses6, ...)` (each pose independently),
`resolve_stroke(manip, pose6, previous_stroke=..., max_stroke_step_m=...)` (one pose, what an
online node does per command) and `resolve_trajectory_strokes(manip, poses, ...)` (every NaN
stroke of a trajectory (n, 7); `method='plan'` or `'greedy'`).
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from ..model.manipulator import Manipulator
from ..model.safety import SafetyReport, SafetyThresholds, check_poses
from ..model.tolerances import GRID_ROUNDING, STEP_FLOOR_M, STEP_SLACK_M

# Default limit on how far s23 may move between two consecutive commands (m). The thesis's
# trajectory a moves s23 by 0.02 m a step; 0.05 m leaves room to follow faster changes.
DEFAULT_MAX_STROKE_STEP_M = 0.05
# Strokes on the first grid of `resolve_stroke(s)` (over the whole window).
DEFAULT_SAMPLES = 41
# Zoom refinement: rounds, and points per round in [best - h, best + h] (h the grid spacing).
REFINE_ROUNDS = 3
REFINE_SAMPLES = 9
# Score given on top of min(margin, 0) to a stroke whose tensions are infeasible or whose
# cable lengths leave their range: every such stroke ranks below every admissible one.
_INADMISSIBLE_OFFSET = 1.0
# In the trajectory plan a margin above this counts as this much: no reward for chasing an
# ever larger margin at one pose at the cost of others.
PLAN_MARGIN_CAP = 5.0
# Tie-break in the plan: cost per max_stroke_step_m moved, so that among (nearly) equally
# safe paths the one that moves the prismatic joint least wins.
_PLAN_MOVE_COST = 1e-3
# Largest stroke grid of the plan at half-step spacing (see `_plan`).
_PLAN_MAX_GRID = 201


@dataclasses.dataclass(frozen=True)
class MarginScales:
    """The figures that make one unit of margin, per criterion (see module docstring)."""

    clearance_m: float = 0.1         # m of capsule clearance (one cable capsule radius)
    force_closure: float = 0.1       # of the force-closure margin (cos of half the sector)
    sigma_min: float = 0.1           # of sigma_min(J)

    def __post_init__(self):
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f'MarginScales.{field.name}: must be a finite number > 0, '
                                 f'got {value!r}')


@dataclasses.dataclass(frozen=True)
class StrokeMargins:
    """Margin terms of a batch of poses (leading shape `...`), dimensionless."""

    clearance: np.ndarray        # (eps_min - clearance_min_m) / clearance_scale_m
    force_closure: np.ndarray    # (fc - force_closure_margin_min) / force_closure_scale
    sigma_min: np.ndarray        # (sigma_min - sigma_min_threshold) / sigma_min_scale
    admissible: np.ndarray       # bool: wrench feasible and within limits
    margin: np.ndarray           # min of the three terms
    score: np.ndarray            # margin if admissible else min(margin, 0) - 1
    safe: np.ndarray             # bool, == SafetyReport.safe


@dataclasses.dataclass(frozen=True)
class StrokeChoice:
    """The stroke chosen for one 6-DOF pose.

    stroke: s23 (m); margin: its safety margin (see module docstring; > 0 when collision-free
    and non-singular); safe: the full safety check's verdict for the 7-DOF pose;
    window: the (low, high) stroke interval that was searched (m).
    """

    stroke: float
    margin: float
    safe: bool
    window: tuple[float, float] = (math.nan, math.nan)
    score: float = math.nan


def stroke_margins(report: SafetyReport, scales: MarginScales | None = None) -> StrokeMargins:
    """The margin terms (module docstring) of every pose of a `SafetyReport`."""
    scales = scales or MarginScales()
    thr = report.thresholds
    clearance = (report.min_clearance_m - thr.clearance_min_m) / scales.clearance_m
    closure = (report.force_closure_margin - thr.force_closure_margin_min) / scales.force_closure
    sigma = (report.sigma_min - thr.sigma_min_threshold) / scales.sigma_min
    margin = np.minimum(np.minimum(clearance, closure), sigma)
    # NaN figures (degenerate poses) must never look safe
    margin = np.where(np.isnan(margin), -np.inf, margin)
    admissible = report.wrench_feasible & ~report.limit_violation
    score = np.where(admissible, margin, np.minimum(margin, 0.0) - _INADMISSIBLE_OFFSET)
    return StrokeMargins(clearance=clearance, force_closure=closure, sigma_min=sigma,
                         admissible=admissible, margin=margin, score=score,
                         safe=np.asarray(report.safe))


def _poses6(poses) -> np.ndarray:
    """(..., 6) float array of 6-DOF poses; a (..., 7) input drops its stroke column."""
    array = np.asarray(poses, dtype=float)
    if array.ndim == 0 or array.shape[-1] not in (6, 7):
        raise ValueError(f'6-DOF poses: expected shape (..., 6) or (..., 7), got {array.shape}')
    array = array[..., :6]
    if not np.all(np.isfinite(array)):
        raise ValueError('6-DOF poses: x, y, z, phi_x, phi_y, phi_z must be finite')
    return array


def _with_strokes(poses6: np.ndarray, strokes: np.ndarray) -> np.ndarray:
    """7-DOF poses (n, k, 7) from poses (n, 6) and strokes (n, k)."""
    n, k = strokes.shape
    out = np.empty((n, k, 7))
    out[..., :6] = poses6[:, None, :]
    out[..., 6] = strokes
    return out


@dataclasses.dataclass(frozen=True)
class _CompiledFigures:
    """The figures `stroke_margins` reads, from `FastChecker.check_batch` (same definitions)."""

    thresholds: SafetyThresholds
    min_clearance_m: np.ndarray
    force_closure_margin: np.ndarray
    sigma_min: np.ndarray
    wrench_feasible: np.ndarray
    limit_violation: np.ndarray
    safe: np.ndarray


def evaluate_strokes(manipulator: Manipulator, poses6, strokes,
                     thresholds: SafetyThresholds | None = None,
                     scales: MarginScales | None = None, checker=None) -> StrokeMargins:
    """Margins of poses (n, 6) at strokes (n, k) (m): one batched safety check of n*k poses.

    checker: optional `fast_checker.FastChecker` of this manipulator: the compiled check (same
    figures to 1e-12, ~100x faster) instead of `check_poses`; its thresholds are used, and
    `thresholds`, if given, must equal them."""
    poses6 = _poses6(poses6).reshape(-1, 6)
    strokes = np.asarray(strokes, dtype=float).reshape(len(poses6), -1)
    poses = _with_strokes(poses6, strokes)
    if checker is None:
        return stroke_margins(check_poses(manipulator, poses, thresholds), scales)
    if checker.manipulator is not manipulator:
        raise ValueError('evaluate_strokes: the checker is for another manipulator')
    if thresholds is not None and thresholds != checker.thresholds:
        raise ValueError(f'evaluate_strokes: thresholds {thresholds} differ from the '
                         f"checker's {checker.thresholds}")
    # the per-pose kernel: a stroke search is tens of poses, and a node must not depend on the
    # batch kernel's compile (minutes when its cache is cold)
    rows = checker.check_rows(poses.reshape(-1, 7), kernel='per_pose')
    figures = checker.rows_to_dict(rows, poses.shape[:-1])
    return stroke_margins(_CompiledFigures(
        thresholds=checker.thresholds, min_clearance_m=figures['min_clearance_m'],
        force_closure_margin=figures['force_closure_margin'], sigma_min=figures['sigma_min'],
        wrench_feasible=figures['wrench_feasible'], limit_violation=figures['limit'],
        safe=figures['safe']), scales)


def _stroke_range(manipulator: Manipulator) -> tuple[float, float]:
    return float(manipulator.stroke_min_m), float(manipulator.stroke_max_m)


def resolve_strokes(manipulator: Manipulator, poses6, thresholds: SafetyThresholds | None = None,
                    low=None, high=None, samples: int = DEFAULT_SAMPLES,
                    refine_rounds: int = REFINE_ROUNDS,
                    scales: MarginScales | None = None,
                    checker=None) -> tuple[np.ndarray, StrokeMargins]:
    """Best stroke for each of the poses (n, 6) independently, within [low, high] (n,) (m;
    default the stroke range).

    A grid of `samples` strokes over each window is checked in one batch; then `refine_rounds`
    rounds each check `REFINE_SAMPLES` strokes in [best - h, best + h] (h the current spacing,
    clipped to the window) and keep the best, shrinking h by (REFINE_SAMPLES - 1) / 2 per
    round. The grid is what finds the global optimum of a multi-modal margin; the refinement
    only polishes it (final resolution h_grid / 4**rounds).
    checker: optional FastChecker (see `evaluate_strokes`).
    Returns (strokes (n,), StrokeMargins of the chosen strokes, shape (n,)).
    """
    poses6 = _poses6(poses6).reshape(-1, 6)
    n = len(poses6)
    s_min, s_max = _stroke_range(manipulator)
    low = np.broadcast_to(np.asarray(s_min if low is None else low, dtype=float), (n,))
    high = np.broadcast_to(np.asarray(s_max if high is None else high, dtype=float), (n,))
    low, high = np.clip(low, s_min, s_max), np.clip(high, s_min, s_max)
    if np.any(low > high):
        raise ValueError('resolve_strokes: empty stroke window (low > high)')
    samples = max(int(samples), 1)
    t = np.linspace(0.0, 1.0, samples) if samples > 1 else np.zeros(1)
    grid = low[:, None] + t[None, :] * (high - low)[:, None]
    terms = evaluate_strokes(manipulator, poses6, grid, thresholds, scales, checker)
    best = np.argmax(terms.score.reshape(n, -1), axis=1)
    stroke = grid[np.arange(n), best]
    score = terms.score.reshape(n, -1)[np.arange(n), best]
    h = (high - low) / max(samples - 1, 1)
    offsets = np.linspace(-1.0, 1.0, REFINE_SAMPLES)
    for _ in range(refine_rounds if samples > 1 else 0):
        if not np.any(h > 0):
            break
        cand = np.clip(stroke[:, None] + offsets[None, :] * h[:, None], low[:, None],
                       high[:, None])
        cand_terms = evaluate_strokes(manipulator, poses6, cand, thresholds, scales, checker)
        cand_score = cand_terms.score.reshape(n, -1)
        k = np.argmax(cand_score, axis=1)
        better = cand_score[np.arange(n), k] > score
        stroke = np.where(better, cand[np.arange(n), k], stroke)
        score = np.where(better, cand_score[np.arange(n), k], score)
        h = h * 2.0 / (REFINE_SAMPLES - 1)
    final = evaluate_strokes(manipulator, poses6, stroke[:, None], thresholds, scales,
                             checker)
    flat = StrokeMargins(**{f.name: np.asarray(getattr(final, f.name)).reshape(n)
                            for f in dataclasses.fields(StrokeMargins)})
    return stroke, flat


def stroke_window(manipulator: Manipulator, previous_stroke: float | None,
                  max_stroke_step_m: float | None) -> tuple[float, float]:
    """The strokes reachable from previous_stroke within max_stroke_step_m, inside the stroke
    range (m). No previous stroke or no limit: the whole range. A previous stroke outside the
    range gives the nearest range end +- the step (the joint is driven back into range)."""
    s_min, s_max = _stroke_range(manipulator)
    if previous_stroke is None or max_stroke_step_m is None:
        return s_min, s_max
    if not math.isfinite(previous_stroke):
        raise ValueError(f'previous_stroke must be finite, got {previous_stroke!r}')
    if not (math.isfinite(max_stroke_step_m) and max_stroke_step_m >= 0):
        raise ValueError(f'max_stroke_step_m must be finite and >= 0, got {max_stroke_step_m!r}')
    low = min(max(previous_stroke - max_stroke_step_m, s_min), s_max)
    high = max(min(previous_stroke + max_stroke_step_m, s_max), s_min)
    if low > high:   # previous stroke far outside the range: move toward it as fast as allowed
        low = high = s_min if previous_stroke < s_min else s_max
    return low, high


def resolve_stroke(manipulator: Manipulator, pose6, thresholds: SafetyThresholds | None = None,
                   previous_stroke: float | None = None, max_stroke_step_m: float | None = None,
                   samples: int = DEFAULT_SAMPLES, scales: MarginScales | None = None,
                   refine_rounds: int = REFINE_ROUNDS, checker=None) -> StrokeChoice:
    """The stroke s23 (m) for one 6-DOF pose [x, y, z (m, CS1), phi_x, phi_y, phi_z (rad)]
    that maximises the safety margin (module docstring), searched within
    previous_stroke +- max_stroke_step_m (when both are given) inside [stroke_min, stroke_max].

    A manipulator with a fixed stroke returns that stroke. The choice is the best of a grid of
    `samples` strokes over the window, refined (see `resolve_strokes`). checker: optional
    FastChecker (see `evaluate_strokes`): what the kinematics node uses, ~0.3 ms a command.
    """
    pose6 = _poses6(pose6)
    if pose6.shape != (6,):
        raise ValueError(f'resolve_stroke: expected one pose (6,), got {pose6.shape}; '
                         'use resolve_strokes for a batch')
    low, high = stroke_window(manipulator, previous_stroke, max_stroke_step_m)
    if low == high:
        samples = 1
    stroke, terms = resolve_strokes(manipulator, pose6[None], thresholds, low=low, high=high,
                                    samples=samples, refine_rounds=refine_rounds, scales=scales,
                                    checker=checker)
    return StrokeChoice(stroke=float(stroke[0]), margin=float(terms.margin[0]),
                        safe=bool(terms.safe[0]), window=(float(low), float(high)),
                        score=float(terms.score[0]))


def _free_mask(poses: np.ndarray) -> np.ndarray:
    if poses.ndim != 2 or poses.shape[1] != 7:
        raise ValueError(f'resolve_trajectory_strokes: poses must have shape (n, 7), '
                         f'got {poses.shape}')
    if not np.all(np.isfinite(poses[:, :6])):
        bad = int(np.flatnonzero(~np.all(np.isfinite(poses[:, :6]), axis=1))[0])
        raise ValueError(f'resolve_trajectory_strokes: pose {bad + 1} has a non-finite '
                         'x, y, z or angle (only s23 may be NaN)')
    if np.any(np.isinf(poses[:, 6])):
        raise ValueError('resolve_trajectory_strokes: s23 must be finite or NaN')
    return np.isnan(poses[:, 6])


def _check_fixed_gaps(poses: np.ndarray, free: np.ndarray, step: float) -> None:
    """Two given strokes must be reachable from each other within the step limit."""
    fixed = np.flatnonzero(~free)
    for a, b in zip(fixed[:-1], fixed[1:]):
        if abs(poses[b, 6] - poses[a, 6]) > step * (b - a) + STEP_SLACK_M and b - a > 1:
            raise ValueError(
                f'resolve_trajectory_strokes: the given strokes {poses[a, 6]:g} m (pose '
                f'{a + 1}) and {poses[b, 6]:g} m (pose {b + 1}) are too far apart for '
                f'max_stroke_step_m = {step:g} m over {b - a} steps')


def _plan(manipulator, poses, free, thresholds, step, samples, scales, checker):
    """Dynamic programme over a stroke grid; see module docstring. Returns strokes (n,)."""
    s_min, s_max = _stroke_range(manipulator)
    span = s_max - s_min
    # grid spacing at most half the step limit, so the plan can move by 1 or 2 grid steps;
    # for a very small limit, spacing = the limit (bounds the work to ~span/step strokes)
    count = max(int(samples), int(math.ceil(span / (step / 2.0) - GRID_ROUNDING)) + 1, 2)
    if count > _PLAN_MAX_GRID:
        count = max(int(samples), int(math.ceil(span / step - GRID_ROUNDING)) + 1, 2)
    grid = np.linspace(s_min, s_max, count)
    index = np.flatnonzero(free)
    terms = evaluate_strokes(manipulator, poses[index, :6], np.broadcast_to(grid, (len(index),
                             count)), thresholds, scales, checker)
    score = terms.score.reshape(len(index), count)
    safe = terms.safe.reshape(len(index), count)
    n = len(poses)
    # lexicographic objective as one number: each unsafe pose costs more than any margin sum
    unsafe_cost = (PLAN_MARGIN_CAP + _INADMISSIBLE_OFFSET + 2.0) * n + 1.0
    reward = np.where(safe, np.minimum(score, PLAN_MARGIN_CAP),
                      np.maximum(score, -PLAN_MARGIN_CAP) - unsafe_cost)
    states, rewards = [], []
    row = 0
    for k in range(n):
        if free[k]:
            states.append(grid)
            rewards.append(reward[row])
            row += 1
        else:
            states.append(poses[k, 6:7])
            rewards.append(np.zeros(1))
    value = rewards[0].copy()
    back = []
    for k in range(1, n):
        move = np.abs(states[k][:, None] - states[k - 1][None, :])
        total = value[None, :] - _PLAN_MOVE_COST * move / max(step, STEP_FLOOR_M)
        # two given strokes in a row are the caller's business, not a constraint
        allowed = (move <= step + STEP_SLACK_M) | (not free[k] and not free[k - 1])
        total = np.where(allowed, total, -np.inf)
        arg = np.argmax(total, axis=1)
        value = total[np.arange(len(arg)), arg] + rewards[k]
        back.append(arg)
    if not np.any(np.isfinite(value)):
        raise ValueError('resolve_trajectory_strokes: no stroke sequence satisfies '
                         f'max_stroke_step_m = {step:g} m')
    j = int(np.argmax(value))
    out = np.empty(n)
    for k in range(n - 1, -1, -1):
        out[k] = states[k][j]
        if k > 0:
            j = int(back[k - 1][j])
    return out


def _greedy(manipulator, poses, free, thresholds, step, samples, scales, checker):
    """Pose after pose with `resolve_stroke`, the window also kept within reach of the next
    given stroke. Returns strokes (n,)."""
    n = len(poses)
    out = poses[:, 6].copy()
    fixed = np.flatnonzero(~free)
    previous = None
    for k in range(n):
        if not free[k]:
            previous = float(out[k])
            continue
        low, high = stroke_window(manipulator, previous, step)
        later = fixed[fixed > k]
        if step is not None and len(later):
            target, gap = out[later[0]], later[0] - k
            low, high = max(low, target - step * gap), min(high, target + step * gap)
            if low > high:
                low = high = min(max(target, low), high)
        stroke, terms = resolve_strokes(manipulator, poses[k:k + 1, :6], thresholds, low=low,
                                        high=high, samples=samples if high > low else 1,
                                        scales=scales, checker=checker)
        out[k] = stroke[0]
        previous = float(stroke[0])
    return out


def resolve_trajectory_strokes(manipulator: Manipulator, poses,
                               thresholds: SafetyThresholds | None = None,
                               max_stroke_step_m: float | None = DEFAULT_MAX_STROKE_STEP_M,
                               samples: int = DEFAULT_SAMPLES, method: str = 'plan',
                               scales: MarginScales | None = None,
                               checker=None) -> np.ndarray:
    """Poses (n, 7) with every NaN stroke replaced by a chosen s23 (m); given strokes are kept.

    Consecutive strokes (given or chosen) differ by at most max_stroke_step_m (m per pose;
    None: no limit, each pose independently). method 'plan' (default) optimises the whole
    sequence (module docstring; stroke resolution: the grid spacing, at most half the step
    limit and at most range / (samples - 1)); 'greedy' chooses pose after pose as an online
    node would. checker: optional FastChecker (see `evaluate_strokes`). Raises ValueError
    when two given strokes cannot be joined within the limit.
    """
    poses = np.array(poses, dtype=float)
    free = _free_mask(poses)
    if not free.any():
        return poses
    s_min, s_max = _stroke_range(manipulator)
    if s_min == s_max:
        poses[free, 6] = s_min
        return poses
    if method not in ('plan', 'greedy'):
        raise ValueError(f"resolve_trajectory_strokes: method must be 'plan' or 'greedy', "
                         f'got {method!r}')
    if max_stroke_step_m is not None:
        if not (math.isfinite(max_stroke_step_m) and max_stroke_step_m > 0):
            raise ValueError(f'max_stroke_step_m must be finite and > 0, '
                             f'got {max_stroke_step_m!r}')
        _check_fixed_gaps(poses, free, max_stroke_step_m)
    if max_stroke_step_m is None:
        strokes, _ = resolve_strokes(manipulator, poses[free, :6], thresholds, samples=samples,
                                     scales=scales, checker=checker)
        poses[free, 6] = strokes
        return poses
    solver = _plan if method == 'plan' else _greedy
    poses[:, 6] = solver(manipulator, poses, free, thresholds, float(max_stroke_step_m),
                         samples, scales, checker)
    return poses
