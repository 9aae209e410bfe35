"""Motion checks between commands: no tunnelling.

Checking the commanded pose X1 alone misses two cables passing through each other between two
steps (thesis chapter 5). `check_motion` checks the whole straight line X(t) = (1 - t) X0 + t X1,
t in [0, 1] (X = [x, y, z, phi_x, phi_y, phi_z, s23], m and rad; points in the world frame CS1)
against every criterion of `safety.check_poses` that can change along it, by conservative
advancement, and reports the first t at which one fails; `MotionChecker` is the online form
that keeps the last approved pose's figures. Guarantee, method and rate bounds: doc/design.md
§8; timings: doc/benchmarks.md. Offline, `first_contact_along_path` and `first_contact_summary`
find the first contact along a whole trajectory (n, 7).
"""
from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np

from ..kernels.motion_kernel import _nb_entry_motion, _nb_entry_raw
from ..kernels.motion_layout import (DEFAULT_BUDGET, F_BUDGET, F_COLUMN, F_LMAX, F_LMIN,
                                     F_LOCATE, F_SCALARS, F_TCUT, F_THR_C, F_THR_FC, F_THR_S,
                                     F_TOL, FLAG_ACTIVE, FLAG_STRICT, KIND_CRITERION,
                                     LOCATE_ITERATIONS, MOTION_CRITERIA)
from ..model.manipulator import Manipulator
from ..model.pose import as_pose_batch
from ..model.safety import SafetyThresholds
from ..model.segments import segment_distance
from ..model.tolerances import MOTION_TOLERANCE as DEFAULT_TOLERANCE
from ..model.tolerances import REFINE_FRACTION, REFINE_MIN_STEP
from .motion_bounds import (MotionGeometry, StepRateBounds, capsule_points, motion_geometry,
                            rate_bounds, step_rate_bounds)
from .motion_reference import (MotionCheck, check_motion_numpy, checked_pose,
                               checked_tolerance, failure_details, figure_mask, stroke_exit)

__all__ = [
    'DEFAULT_BUDGET',
    'DEFAULT_TOLERANCE',
    'MOTION_CRITERIA',
    'MotionCheck',
    'MotionChecker',
    'PathContact',
    'StepRateBounds',
    'check_motion',
    'first_contact_along_path',
    'first_contact_summary',
    'step_rate_bounds',
]


# ----------------------------------------------------------------------------------------
# numba path
# ----------------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True, eq=False)
class _Kernel:
    """The numba kernels' packed arrays for one manipulator."""

    manipulator: Manipulator
    geo: MotionGeometry
    pts3: np.ndarray          # (2m + 1, 3): frame points, local anchors, u23
    fvec: np.ndarray          # upper (m), radius sums (P), then F_SCALARS scalars (template)

    def pack(self, thr: SafetyThresholds, tol: float, budget: int) -> np.ndarray:
        """The float vector with thresholds, tolerance and budget filled in."""
        fvec = self.fvec.copy()
        sc = fvec[len(fvec) - F_SCALARS:]
        sc[F_COLUMN] = self.geo.column_length
        sc[F_THR_C] = thr.clearance_min_m
        sc[F_THR_S] = thr.sigma_min_threshold
        sc[F_THR_FC] = thr.force_closure_margin_min
        sc[F_LMIN] = self.manipulator.cable_length_min_m
        sc[F_LMAX] = self.manipulator.cable_length_max_m
        sc[F_TOL] = tol
        sc[F_TCUT] = math.inf
        sc[F_BUDGET] = budget
        sc[F_LOCATE] = LOCATE_ITERATIONS
        return fvec

    def raw(self, pose: np.ndarray) -> np.ndarray:
        out = np.empty(self.geo.pair_count + self.geo.m + 5)
        _nb_entry_raw(pose, self.pts3, self.fvec, self.geo.pair_points, out)
        return out


@functools.lru_cache(maxsize=32)
def _kernel(manipulator: Manipulator) -> _Kernel:
    if manipulator.cable_count != 8:
        raise ValueError('compiled motion check: needs 8 cables (2-D null space); use the '
                         'numpy path (compiled=False)')
    geo = motion_geometry(manipulator)
    pts3 = np.ascontiguousarray(np.vstack([geo.frame, geo.local, geo.axis[None]]))
    fvec = np.concatenate([geo.upper, geo.radius_sum, np.zeros(F_SCALARS)])
    fvec[len(fvec) - F_SCALARS + F_COLUMN] = geo.column_length
    return _Kernel(manipulator, geo, pts3, fvec)


def _flags(geo: MotionGeometry, mask: np.ndarray) -> np.ndarray:
    return (mask * FLAG_ACTIVE + geo.strict * FLAG_STRICT).astype(np.int64)


@functools.lru_cache(maxsize=64)
def _compiled_setup(kern: _Kernel, thr: SafetyThresholds, tol: float, budget: int, criteria):
    """(flags, criteria, packed floats) of a compiled check; cached (all arguments are
    immutable), as building them costs more than a 1 kHz step's advancement."""
    mask, crit = figure_mask(kern.geo, criteria)
    return _flags(kern.geo, mask), crit, kern.pack(thr, tol, budget)


def _check_motion_compiled(kern: _Kernel, x0, x1, thr, tol, flags, criteria, fvec,
                           raw0=None, raw1=None):
    """One compiled motion check; returns (MotionCheck, raw figures of the end pose). raw0,
    raw1: the raw figures of the start / end pose if known (else evaluated here)."""
    manip, geo = kern.manipulator, kern.geo
    evaluations = 1
    if raw0 is None:
        raw0 = kern.raw(x0)
        evaluations += 1
    stroke_t = stroke_exit(manip, x0, x1) if 'limit' in criteria else None
    fvec[len(fvec) - F_SCALARS + F_TCUT] = math.inf if stroke_t is None else stroke_t
    n = geo.figure_count
    want_raw1 = raw1 is None
    if want_raw1:
        raw1 = np.empty(len(raw0))
    state = np.empty(n, dtype=np.int64)
    out_f = np.empty((2, n))
    spent, best_j, best_t, located, certified, tau = _nb_entry_motion(
        x0, x1, raw0, raw1, want_raw1, kern.pts3, fvec, geo.pair_points, flags, state, out_f)
    evaluations += spent
    if stroke_t is not None:
        t_stroke = min(1.0, stroke_t + max(REFINE_FRACTION * tau, REFINE_MIN_STEP)) if stroke_t > 0 else 0.0
        if t_stroke < best_t:
            best_j, best_t, located = -2, t_stroke, True
            certified = min(certified, stroke_t)
    if best_j == -1:
        return MotionCheck(safe=True, first_failure_t=None, first_failure_pose=None,
                           criterion=None, pairs=(), limits=(), located=True, certified_t=1.0,
                           evaluations=int(evaluations), start_pose=x0, end_pose=x1,
                           tolerance=tol), raw1
    criterion = 'limit' if best_j == -2 else KIND_CRITERION[geo.kind[best_j]]
    pose = x1.copy() if best_t >= 1.0 else (1.0 - best_t) * x0 + best_t * x1
    pairs, limits = failure_details(manip, geo, thr, pose, criterion, tol, kern.raw(pose))
    return MotionCheck(safe=False, first_failure_t=float(best_t), first_failure_pose=pose,
                       criterion=criterion, pairs=pairs, limits=limits, located=bool(located),
                       certified_t=float(certified), evaluations=int(evaluations) + 1,
                       start_pose=x0, end_pose=x1, tolerance=tol), raw1


# ----------------------------------------------------------------------------------------
# Public API
# ----------------------------------------------------------------------------------------

def check_motion(manipulator: Manipulator, start_pose, end_pose,
                 thresholds: SafetyThresholds | None = None,
                 tolerance: float = DEFAULT_TOLERANCE, *, compiled: bool = False,
                 criteria=None, report: bool = True,
                 budget: int = DEFAULT_BUDGET) -> MotionCheck:
    """Check the straight-line motion from start_pose to end_pose (7,) (m, rad).

    Returns a `MotionCheck`; the guarantee and the meaning of `tolerance` (m for clearances
    and cable lengths, dimensionless for sigma_min and the force-closure margin, m or rad for
    the location) are in the module docstring.

    compiled: use the numba kernels (8 cables only; no `end_report`, no wrench feasibility).
    criteria: subset of ('limit', 'collision', 'jacobian_singular', 'force_closure_singular',
        'wrench_infeasible') to check (default all; wrench feasibility at the end pose only).
    report: numpy path: also run `check_poses` on the end pose (`end_report`, wrench check).
    budget: evaluations allowed per figure (then vetoed, located=False).
    Malformed input (NaN, inf, wrong shape) raises ValueError.
    """
    thr = thresholds or SafetyThresholds()
    x0 = checked_pose(start_pose, 'start_pose')
    x1 = checked_pose(end_pose, 'end_pose')
    tol = checked_tolerance(tolerance)
    if compiled:
        kern = _kernel(manipulator)
        flags, crit, fvec = _compiled_setup(kern, thr, tol, int(budget),
                                            None if criteria is None else tuple(criteria))
        return _check_motion_compiled(kern, x0, x1, thr, tol, flags, crit, fvec.copy())[0]
    return check_motion_numpy(manipulator, x0, x1, thr, tol, criteria, int(budget), report)


class MotionChecker:
    """The 1 kHz path: checks each commanded pose against the motion from the last approved
    pose, with the numba kernels, keeping the approved pose's figures so that each command
    costs one new pose evaluation plus the advancement.

        checker = MotionChecker(manip, thresholds, start_pose=current)
        result = checker.check(command)    # approved -> becomes the new start

    A vetoed command leaves the start unchanged. `reset(pose)` sets the start without a check
    (e.g. the measured pose after a stop). Wrench feasibility is not part of it (see
    `check_motion`). Not thread-safe.
    """

    def __init__(self, manipulator: Manipulator, thresholds: SafetyThresholds | None = None,
                 tolerance: float = DEFAULT_TOLERANCE, start_pose=None, criteria=None,
                 budget: int = DEFAULT_BUDGET):
        self._kern = _kernel(manipulator)
        self._thr = thresholds or SafetyThresholds()
        self._tol = checked_tolerance(tolerance)
        mask, self._criteria = figure_mask(self._kern.geo, criteria)
        self._flags = _flags(self._kern.geo, mask)
        self._fvec = self._kern.pack(self._thr, self._tol, int(budget))
        self._pose = None
        self._raw = None
        if start_pose is not None:
            self.reset(start_pose)

    @property
    def pose(self) -> np.ndarray | None:
        """The last approved pose (7,), or None before `reset`."""
        return None if self._pose is None else self._pose.copy()

    def reset(self, pose) -> None:
        self._pose = checked_pose(pose, 'pose')
        self._raw = self._kern.raw(self._pose)

    def check(self, end_pose, advance: bool = True, end_figures=None) -> MotionCheck:
        """Check the motion from the last approved pose to end_pose; if safe and `advance`,
        end_pose becomes the new start.

        end_figures: the end pose's raw figures from its compiled safety check
        (`FastChecker.check_with_motion_figures`), so that it is not evaluated a second time
        (doc/design.md §8.4); None: evaluated here."""
        if self._pose is None:
            raise RuntimeError('MotionChecker.check: no start pose; call reset(pose) first')
        x1 = checked_pose(end_pose, 'end_pose')
        raw1 = None
        if end_figures is not None:
            raw1 = np.array(end_figures, dtype=np.float64)    # a copy: it is kept as the start
            if raw1.shape != self._raw.shape:
                raise ValueError(f'end_figures: expected shape {self._raw.shape}, got '
                                 f'{raw1.shape}')
        result, raw1 = _check_motion_compiled(self._kern, self._pose, x1, self._thr, self._tol,
                                              self._flags, self._criteria, self._fvec,
                                              raw0=self._raw, raw1=raw1)
        if result.safe and advance:
            self._pose, self._raw = x1, raw1
        return result


# ----------------------------------------------------------------------------------------
# Offline: first contact along a trajectory
# ----------------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class PathContact:
    """The first failure along a piecewise-linear trajectory of poses (n, 7).

    segment: 0-based index k of the segment from poses[k] to poses[k + 1] (so, in the thesis's
        1-based step numbers, between step k + 1 and step k + 2); t in [0, 1] along it;
        pose (7,) = (1 - t) poses[k] + t poses[k + 1].
    criterion, pairs, located: as in `MotionCheck`; evaluations: over the whole path.
    """

    segment: int
    t: float
    pose: np.ndarray
    criterion: str
    pairs: tuple[str, ...]
    located: bool
    evaluations: int


def first_contact_along_path(manipulator: Manipulator, poses,
                             thresholds: SafetyThresholds | None = None,
                             tolerance: float = DEFAULT_TOLERANCE, criteria=('collision',),
                             compiled: bool = False) -> PathContact | None:
    """The first contact (by default: collision, clearance <= clearance_min_m) along the
    trajectory through poses (n, 7), located between poses to `tolerance` (m or rad), or None
    if the whole path is proven free of it. Same guarantee as `check_motion`, per segment.

    All poses are evaluated in one batch; a segment whose two ends certify each other
    (f(0) / V + f(1) / V >= 1 for every pair) needs nothing more, the others run the
    advancement in order until one fails.
    """
    thr = thresholds or SafetyThresholds()
    tol = checked_tolerance(tolerance)
    poses = as_pose_batch(poses)
    if poses.ndim != 2 or len(poses) < 1:
        raise ValueError(f'poses: expected shape (n, 7) with n >= 1, got {poses.shape}')
    geo = motion_geometry(manipulator)
    mask, crit = figure_mask(geo, criteria)
    evaluations = len(poses)
    if len(poses) == 1:
        result = check_motion(manipulator, poses[0], poses[0], thr, tol, criteria=crit,
                              report=False, compiled=compiled)
        if result.safe:
            return None
        return PathContact(0, 0.0, poses[0].copy(), result.criterion, result.pairs,
                           result.located, evaluations)
    quick = None
    if set(crit) <= {'collision'}:
        # one batch: every pair at every pose, and each segment's per-pair rate bound
        pts = capsule_points(geo, poses)
        ids = geo.pair_points
        eps = segment_distance(pts[:, ids[:, 0]], pts[:, ids[:, 1]], pts[:, ids[:, 2]],
                               pts[:, ids[:, 3]]) - geo.radius_sum - thr.clearance_min_m
        rates = np.stack([rate_bounds(geo, poses[k], poses[k + 1], tol).pair_rate
                          for k in range(len(poses) - 1)])
        f0, f1 = eps[:-1], eps[1:]
        with np.errstate(divide='ignore', invalid='ignore'):
            covered = (f0 > 0) & (f1 > 0) & ((rates <= 0) | (f0 + f1 > rates))
        quick = np.all(covered, axis=1)
    for k in range(len(poses) - 1):
        if quick is not None and quick[k]:
            continue
        result = check_motion(manipulator, poses[k], poses[k + 1], thr, tol, criteria=crit,
                              report=False, compiled=compiled)
        evaluations += result.evaluations
        if not result.safe:
            return PathContact(k, float(result.first_failure_t),
                               result.first_failure_pose, result.criterion, result.pairs,
                               result.located, evaluations)
    return None


def first_contact_summary(manipulator: Manipulator, poses,
                          thresholds: SafetyThresholds | None = None,
                          tolerance: float = DEFAULT_TOLERANCE) -> dict:
    """`first_contact_along_path` as a JSON-ready dict for the simulate command's summary:

    {'step': 1-based pose index where the contact segment starts (the contact lies between
     step and step + 1; t = 0 means at `step` itself), 'next_step', 't', 'pose' (7 floats),
     'pairs' (names), 'located', 'tolerance'}; every value None (pairs []) when the whole path
    is proven free of contact.
    """
    contact = first_contact_along_path(manipulator, poses, thresholds, tolerance)
    if contact is None:
        return {'step': None, 'next_step': None, 't': None, 'pose': None, 'pairs': [],
                'located': None, 'tolerance': float(tolerance)}
    count = len(as_pose_batch(poses))
    return {'step': contact.segment + 1,
            'next_step': min(contact.segment + 2, count),
            't': float(contact.t), 'pose': [float(v) for v in contact.pose],
            'pairs': list(contact.pairs), 'located': bool(contact.located),
            'tolerance': float(tolerance)}
