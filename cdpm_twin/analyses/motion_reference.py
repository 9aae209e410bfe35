"""The motion check in numpy: the specification the compiled check (`kernels.motion_kernel`)
must equal.

`check_motion_numpy` checks the straight line X(t) = (1 - t) X0 + t X1, t in [0, 1], against
every criterion of `safety.check_poses` that can change along it, by conservative advancement
of every figure in lockstep (`advance`), refines the bracket of the first failure
(`refine_bracket`) and reports it as a `MotionCheck`. The figures at their own t come from
`evaluate_figures`, their certified steps from `motion_bounds`. Guarantee and method:
doc/design.md §8.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from ..kernels.motion_layout import (ACTIVE, BUDGET, CERTIFIED, CUT, FAILED, KIND_COLLISION,
                                     KIND_CRITERION, KIND_JACOBIAN, KIND_LENGTH_MAX,
                                     KIND_LENGTH_MIN, LOCATE_ITERATIONS, MOTION_CRITERIA, NEAR,
                                     REFINE_ITERATIONS)
from ..model.kinematics import (inverse_kinematics, jacobian_conditioning, jacobian_twist,
                                structure_matrix)
from ..model.manipulator import Manipulator
from ..model.pose import as_pose_batch
from ..model.safety import SafetyReport, SafetyThresholds, check_poses
from ..model.segments import segment_distance
from ..model.statics import force_closure
from ..model.tolerances import BRACKET_ROUNDING, REFINE_FRACTION, REFINE_MIN_STEP
from .motion_bounds import (MotionGeometry, StepRateBounds, capsule_points, divide_or_inf,
                            exact_rates, force_closure_steps, jacobian_steps, matrix_rates,
                            motion_geometry, rate_bounds)

__all__ = ['MotionCheck', 'check_motion_numpy', 'evaluate_figures', 'StepContext']


# ----------------------------------------------------------------------------------------
# numpy evaluation of figures at their own t
# ----------------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True, eq=False)
class StepContext:
    manipulator: Manipulator
    geo: MotionGeometry
    x0: np.ndarray
    x1: np.ndarray
    bounds: StepRateBounds
    thresholds: SafetyThresholds

    def poses(self, ts):
        ts = np.asarray(ts, dtype=float)[:, None]
        return (1.0 - ts) * self.x0 + ts * self.x1


def evaluate_figures(ctx: StepContext, figures: np.ndarray, ts: np.ndarray):
    """Figures f_j(t) (minus threshold) and certified forward / backward steps (f_j > 0 on
    [t, t + h_fwd] and [t - h_bwd, t]) for paired arrays of figure indices and times (k,):
    three arrays (k,). A failing figure gets steps 0."""
    geo, b, thr = ctx.geo, ctx.bounds, ctx.thresholds
    figures = np.asarray(figures, dtype=np.int64)
    f = np.empty(len(figures))
    hf = np.empty(len(figures))
    hb = np.empty(len(figures))
    if not len(figures):
        return f, hf, hb
    poses = ctx.poses(ts)
    kind = geo.kind[figures]
    item = geo.item[figures]
    simple = kind <= KIND_LENGTH_MAX
    if np.any(simple):
        rows = np.flatnonzero(simple)
        pts = capsule_points(geo, poses[rows])
        r = np.arange(len(rows))
        pair = kind[rows] == KIND_COLLISION
        if np.any(pair):
            sel = rows[pair]
            q = item[sel]
            ids = geo.pair_points[q]
            rr = r[pair]
            dist = segment_distance(pts[rr, ids[:, 0]], pts[rr, ids[:, 1]],
                                    pts[rr, ids[:, 2]], pts[rr, ids[:, 3]])
            f[sel] = dist - geo.radius_sum[q] - thr.clearance_min_m
            hf[sel] = divide_or_inf(np.maximum(f[sel], 0.0), b.pair_rate[q])
        cable = ~pair
        if np.any(cable):
            sel = rows[cable]
            k = item[sel]
            rr = r[cable]
            length = np.linalg.norm(pts[rr, k] - pts[rr, geo.m + k], axis=-1)
            lo = kind[sel] == KIND_LENGTH_MIN
            f[sel] = np.where(lo, length - ctx.manipulator.cable_length_min_m,
                              ctx.manipulator.cable_length_max_m - length)
            hf[sel] = divide_or_inf(np.maximum(f[sel], 0.0), b.anchor_speed[k])
        hb[rows] = hf[rows]
    matrix = ~simple
    if np.any(matrix):
        rows = np.flatnonzero(matrix)
        kin = inverse_kinematics(ctx.manipulator, poses[rows])
        cap, rate_j, rate_a, acc_j, acc_a = matrix_rates(geo, b, kin.cable_lengths_m)
        a_dot, j_dot = exact_rates(geo, b, poses[rows], kin)
        jac = kind[rows] == KIND_JACOBIAN
        if np.any(jac):
            sel = rows[jac]
            jmat = jacobian_twist(ctx.manipulator, kin)[jac]
            f[sel] = jacobian_conditioning(jmat).sigma_min - thr.sigma_min_threshold
            hf[sel], hb[sel] = jacobian_steps(f[sel], thr.sigma_min_threshold, jmat,
                                               j_dot[jac], cap[jac], rate_j[jac], acc_j[jac])
        fc = ~jac
        if np.any(fc):
            sel = rows[fc]
            amat = structure_matrix(ctx.manipulator, kin)[fc]
            f[sel] = force_closure(amat).margin - thr.force_closure_margin_min
            hf[sel], hb[sel] = force_closure_steps(
                f[sel], thr.force_closure_margin_min, amat, a_dot[fc], cap[fc], rate_a[fc],
                acc_a[fc])
    return f, hf, hb


def fails(f, strict):
    return np.where(strict, f < 0, f <= 0) | np.isnan(f)


# ----------------------------------------------------------------------------------------
# The advancement (numpy, every figure in lockstep)
# ----------------------------------------------------------------------------------------

@dataclasses.dataclass
class Outcome:
    """Per-figure result of the advancement."""

    state: np.ndarray        # CERTIFIED, FAILED, NEAR, CUT, BUDGET
    certified: np.ndarray    # proven f > 0 on [0, certified)
    report_t: np.ndarray     # failed: first failing t found; near/budget: the point reported
    bracket_lo: np.ndarray   # failed: certified left end of the bracket, its f
    bracket_f: np.ndarray
    failing_f: np.ndarray    # failed: f at report_t
    evaluations: int


def advance(evaluate, strict, f0, hf0, f1, hb1, active, tol, tau, t_cut, budget):
    """Conservative advancement of every figure with `active` set, in lockstep.

    evaluate(figures, ts) -> (f, h_fwd, h_bwd). f0, hf0: figures and forward steps at t = 0;
    f1, hb1: figures and backward steps at t = 1. Returns an `Outcome`; figures whose proven
    prefix reaches t_cut (a failure of another figure) stop there (CUT).
    """
    n = len(f0)
    state = np.where(active, ACTIVE, CERTIFIED)   # figures not asked for: nothing to prove
    lo = np.zeros(n)
    flo, hlo = f0.copy(), hf0.copy()
    report = np.full(n, np.inf)
    a_t = np.zeros(n)
    a_f = f0.copy()
    fail_f = np.full(n, np.nan)
    entry = np.full(n, np.nan)
    near_iterations = np.zeros(n, dtype=np.int64)
    spent = np.zeros(n, dtype=np.int64)
    evaluations = 0
    certified = np.where(active, 0.0, 1.0)

    bad = active & fails(f0, strict)
    state[bad] = FAILED
    report[bad] = 0.0
    fail_f[bad] = f0[bad]
    end_fails = fails(f1, strict)
    cover = np.where(end_fails, 1.0, 1.0 - np.minimum(hb1, 2.0))
    if np.any(bad):
        t_cut = min(t_cut, 0.0)

    def failed(j, t_fail, f_fail):
        state[j] = FAILED
        report[j] = t_fail
        a_t[j], a_f[j] = lo[j], flo[j]
        fail_f[j] = f_fail

    while True:
        idx = np.flatnonzero(state == ACTIVE)
        if not len(idx):
            break
        cut = lo[idx] >= t_cut
        if np.any(cut):
            state[idx[cut]] = CUT
            certified[idx[cut]] = lo[idx[cut]]
            idx = idx[~cut]
        nxt = lo[idx] + hlo[idx]
        done = nxt > cover[idx]       # open intervals: the meeting point needs > 
        state[idx[done]] = CERTIFIED
        certified[idx[done]] = 1.0
        idx, nxt = idx[~done], nxt[~done]
        over = spent[idx] >= budget
        if np.any(over):
            j = idx[over]
            state[j] = BUDGET
            report[j] = np.where(np.isnan(entry[j]), lo[j], entry[j])
            certified[j] = lo[j]
            idx, nxt = idx[~over], nxt[~over]
        if not len(idx):
            continue
        # near: within tol of the threshold, or a bound that cannot advance at all
        near = (flo[idx] <= tol) | ~(hlo[idx] > 0)
        new_entry = near & np.isnan(entry[idx])
        entry[idx[new_entry]] = lo[idx[new_entry]]
        probe = near & ~(hlo[idx] >= tau)
        near_iterations[idx[probe]] += 1
        stuck = probe & (near_iterations[idx] > LOCATE_ITERATIONS)
        if np.any(stuck):
            j = idx[stuck]
            state[j] = NEAR
            report[j] = entry[j]
            certified[j] = lo[j]
            keep = ~stuck
            idx, nxt, probe = idx[keep], nxt[keep], probe[keep]
        if not len(idx):
            continue
        step_idx, step_t = idx[~probe], nxt[~probe]
        probe_idx = idx[probe]
        probe_t = np.minimum(lo[probe_idx] + tau, 1.0)
        probe_nxt = nxt[probe]
        f, hf, hb = evaluate(np.concatenate([step_idx, probe_idx]),
                             np.concatenate([step_t, probe_t]))
        evaluations += len(f)
        spent[idx] += 1
        ns = len(step_idx)
        # plain advancement (a failure here is a rounding artefact at a root: keep it)
        bad = fails(f[:ns], strict[step_idx])
        failed(step_idx[bad], step_t[bad], f[:ns][bad])
        j = step_idx[~bad]
        lo[j], flo[j], hlo[j] = step_t[~bad], f[:ns][~bad], hf[:ns][~bad]
        # probes: a failing probe brackets the first failure within tau of the proven lo
        fp, hfp, hbp = f[ns:], hf[ns:], hb[ns:]
        bad = fails(fp, strict[probe_idx])
        failed(probe_idx[bad], probe_t[bad], fp[bad])
        ok = ~bad
        j, pt, pn = probe_idx[ok], probe_t[ok], probe_nxt[ok]
        through = pn > pt - hbp[ok]            # the two certified intervals overlap
        jt = j[through]
        lo[jt], flo[jt], hlo[jt] = pt[through], fp[ok][through], hfp[ok][through]
        jn, tn = j[~through], pn[~through]
        if len(jn):
            f2, hf2, _hb2 = evaluate(jn, tn)
            evaluations += len(f2)
            spent[jn] += 1
            bad2 = fails(f2, strict[jn])
            failed(jn[bad2], tn[bad2], f2[bad2])
            jg = jn[~bad2]
            lo[jg], flo[jg], hlo[jg] = tn[~bad2], f2[~bad2], hf2[~bad2]
        finished = (state == FAILED) | (state == NEAR) | (state == BUDGET)
        if np.any(finished):
            t_cut = min(t_cut, float(np.min(report[finished])))
    done_failed = state == FAILED
    certified[done_failed] = a_t[done_failed]
    return Outcome(state=state, certified=certified, report_t=report, bracket_lo=a_t,
                    bracket_f=a_f, failing_f=fail_f, evaluations=evaluations)


def refine_bracket(evaluate_one, strict, a, fa, b, fb, tau):
    """Shrink a bracket [a, b] (f(a) passes, f(b) fails) by the Illinois variant of regula
    falsi, with bisection as a safeguard. Returns (b, a, evaluations): b the smallest failing
    t found, a the largest passing t below it (not proven: only b and the input a are)."""
    evaluations = 0
    side = 0
    target = max(REFINE_FRACTION * tau, BRACKET_ROUNDING * max(1.0, abs(b)))
    fa_w, fb_w = fa, fb
    for it in range(REFINE_ITERATIONS):
        width = b - a
        if width <= target:
            break
        if it % 4 == 3 or not (np.isfinite(fa_w) and np.isfinite(fb_w)) or fa_w == fb_w:
            c = a + 0.5 * width
        else:
            c = a + width * fa_w / (fa_w - fb_w)
            if not a + 0.01 * width < c < b - 0.01 * width:
                c = min(max(c, a + 0.01 * width), b - 0.01 * width)
        fc = evaluate_one(c)
        evaluations += 1
        failing = (fc < 0 if strict else fc <= 0) or math.isnan(fc)
        if failing:
            b, fb, fb_w = c, fc, fc
            if side == -1:
                fa_w *= 0.5
            side = -1
        else:
            a, fa, fa_w = c, fc, fc
            if side == 1:
                fb_w *= 0.5
            side = 1
    return b, a, evaluations


# ----------------------------------------------------------------------------------------
# Results
# ----------------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class MotionCheck:
    """Verdict on the straight-line motion X(t) = (1 - t) X0 + t X1, t in [0, 1].

    safe: every criterion proven to hold on all of [0, 1] (see the module docstring).
    first_failure_t: None when safe; else the t of the first failure found, in [0, 1].
    first_failure_pose: (7,) X(first_failure_t) (m, rad), or None.
    criterion: the failing criterion (`safety.CRITERIA` names), or None.
    pairs: collision pairs (`collision_model(...).pair_names`) whose clearance at the first
        failure pose is within `tolerance` of the threshold, closest first (collision only).
    limits: limit names at the first failure pose ('stroke', 'cable_<i>_length'), if any.
    located: True when X(first_failure_t) itself fails the criterion and the failure is
        located to `tolerance` (pose units); False for a grazing motion (came within
        `tolerance` of a threshold, no crossing found) or an exhausted evaluation budget.
    certified_t: every criterion is proven to hold on [0, certified_t) (1.0 when safe).
    evaluations: pose evaluations: the two end poses count 2 (every figure there), then each
        further evaluation of one figure (one pair's clearance, one cable length, sigma_min(J)
        or the force-closure margin) at its own t counts 1; plus 1 for the first-failure pose.
    end_report: `SafetyReport` of the end pose (numpy path), or None (compiled path).
    """

    safe: bool
    first_failure_t: float | None
    first_failure_pose: np.ndarray | None
    criterion: str | None
    pairs: tuple[str, ...]
    limits: tuple[str, ...]
    located: bool
    certified_t: float
    evaluations: int
    start_pose: np.ndarray
    end_pose: np.ndarray
    tolerance: float
    end_report: SafetyReport | None = None

    @property
    def message(self) -> str:
        if self.safe:
            return 'motion safe'
        where = (f't = {self.first_failure_t:.9g} (pose '
                 + ', '.join(f'{v:.9g}' for v in self.first_failure_pose) + ')')
        what = self.criterion + (f" ({', '.join(self.pairs)})" if self.pairs else '') + (
            f" ({', '.join(self.limits)})" if self.limits else '')
        how = '' if self.located else (f'; within {self.tolerance:g} of the threshold, '
                                       'crossing not located')
        return f'motion vetoed: {what} at {where}{how}'


# ----------------------------------------------------------------------------------------
# numpy path
# ----------------------------------------------------------------------------------------

def checked_pose(pose, name):
    array = as_pose_batch(pose)
    if array.shape != (7,):
        raise ValueError(f'{name}: expected one pose of shape (7,), got {array.shape}')
    return array.copy()


def checked_tolerance(tolerance):
    tol = float(tolerance)
    if not math.isfinite(tol) or tol <= 0:
        raise ValueError(f'tolerance: must be a finite number > 0, got {tolerance!r}')
    return tol


def stroke_exit(manip: Manipulator, x0, x1):
    """First t at which the (linear) stroke is outside [stroke_min, stroke_max], or None."""
    s0, s1 = float(x0[6]), float(x1[6])
    lo, hi = manip.stroke_min_m, manip.stroke_max_m
    if not lo <= s0 <= hi:
        return 0.0
    if lo <= s1 <= hi:
        return None
    limit = hi if s1 > hi else lo
    return (limit - s0) / (s1 - s0)


def figure_mask(geo: MotionGeometry, criteria) -> np.ndarray:
    criteria = MOTION_CRITERIA if criteria is None else tuple(criteria)
    unknown = set(criteria) - set(MOTION_CRITERIA) - {'wrench_infeasible'}
    if unknown:
        raise ValueError(f'criteria: unknown {sorted(unknown)}; known: {MOTION_CRITERIA}')
    names = np.array(KIND_CRITERION)[geo.kind]
    return np.isin(names, criteria), criteria


def failure_details(manip, geo, thr, pose, criterion, tol, raw=None):
    """Pair names and limit names at a failure pose (raw: its `_nb_raw` figures, if known)."""
    pairs, limits = (), ()
    if raw is not None:
        eps = raw[:geo.pair_count]
        lengths = raw[geo.pair_count:geo.pair_count + geo.m]
    else:
        pts = capsule_points(geo, pose[None])[0]
        ids = geo.pair_points
        eps = segment_distance(pts[ids[:, 0]], pts[ids[:, 1]], pts[ids[:, 2]],
                               pts[ids[:, 3]]) - geo.radius_sum
        lengths = np.linalg.norm(pts[:geo.m] - pts[geo.m:2 * geo.m], axis=1)
    if criterion == 'collision':
        hits = np.flatnonzero(eps <= thr.clearance_min_m + tol)
        hits = hits[np.argsort(eps[hits], kind='stable')]
        pairs = tuple(geo.pair_names[k] for k in hits)
    elif criterion == 'limit':
        out = ((lengths < manip.cable_length_min_m + tol)
               | (lengths > manip.cable_length_max_m - tol))
        names = []
        if not manip.stroke_min_m <= pose[6] <= manip.stroke_max_m:
            names.append('stroke')
        names += [f'cable_{k + 1}_length' for k in np.flatnonzero(out)]
        limits = tuple(names)
    return pairs, limits


def finish(manip, geo, thr, x0, x1, tol, tau, outcome, figures_kind, stroke_t, evaluations,
            refine_one, wrench_end_fails):
    """Pick the first failure over every figure (refining brackets) and build the result."""
    best_t, best_j, best_located = math.inf, -1, True
    if stroke_t is not None:
        best_t = min(1.0, stroke_t + max(REFINE_FRACTION * tau, REFINE_MIN_STEP)) if stroke_t > 0 else 0.0
        best_j = -2
    state = outcome.state
    candidates = np.flatnonzero(state == FAILED)
    order = candidates[np.argsort(outcome.bracket_lo[candidates], kind='stable')]
    for j in order:
        if outcome.bracket_lo[j] >= best_t:
            break
        t_fail = float(outcome.report_t[j])
        if t_fail > outcome.bracket_lo[j]:
            t_fail, _a, spent = refine_one(j, float(outcome.bracket_lo[j]),
                                           float(outcome.bracket_f[j]), t_fail,
                                           float(outcome.failing_f[j]))
            evaluations += spent
        if t_fail < best_t:
            best_t, best_j, best_located = t_fail, int(j), True
    for j in np.flatnonzero((state == NEAR) | (state == BUDGET)):
        if outcome.report_t[j] < best_t:
            best_t, best_j, best_located = float(outcome.report_t[j]), int(j), False
    if best_j == -1 and wrench_end_fails:
        best_t, best_j, best_located = 1.0, -3, True
    if best_j == -1:
        return dict(safe=True, first_failure_t=None, first_failure_pose=None, criterion=None,
                    pairs=(), limits=(), located=True, certified_t=1.0,
                    evaluations=int(evaluations))
    if best_j == -2:
        criterion = 'limit'
    elif best_j == -3:
        criterion = 'wrench_infeasible'
    else:
        criterion = KIND_CRITERION[figures_kind[best_j]]
    pose = x1.copy() if best_t >= 1.0 else (1.0 - best_t) * x0 + best_t * x1
    pairs, limits = failure_details(manip, geo, thr, pose, criterion, tol)
    certified = float(min(best_t, np.min(np.where(state == CERTIFIED, 1.0,
                                                  outcome.certified))))
    if best_j == -2:
        certified = min(certified, stroke_t)     # the stroke leaves its range at stroke_t
    return dict(safe=False, first_failure_t=float(best_t), first_failure_pose=pose,
                criterion=criterion, pairs=pairs, limits=limits, located=best_located,
                certified_t=certified, evaluations=int(evaluations) + 1)


def check_motion_numpy(manip, x0, x1, thr, tol, criteria, budget, report):
    geo = motion_geometry(manip)
    mask, criteria = figure_mask(geo, criteria)
    bounds = rate_bounds(geo, x0, x1, tol)
    ctx = StepContext(manip, geo, x0, x1, bounds, thr)
    n = geo.figure_count
    every = np.arange(n)
    # both end poses in one batch
    f01, hf01, hb01 = evaluate_figures(ctx, np.concatenate([every, every]),
                                   np.concatenate([np.zeros(n), np.ones(n)]))
    f0, hf0, f1, hb1 = f01[:n], hf01[:n], f01[n:], hb01[n:]
    end_report = check_poses(manip, x1, thr) if report else None
    stroke_t = stroke_exit(manip, x0, x1) if 'limit' in criteria else None
    t_cut = math.inf if stroke_t is None else stroke_t

    def evaluate(figures, ts):
        return evaluate_figures(ctx, figures, ts)

    outcome = advance(evaluate, geo.strict, f0, hf0, f1, hb1, mask, tol, bounds.tau, t_cut,
                       budget)

    def refine_one(j, a, fa, b, fb):
        def one(t):
            return float(evaluate_figures(ctx, np.array([j]), np.array([t]))[0][0])
        return refine_bracket(one, bool(geo.strict[j]), a, fa, b, fb, bounds.tau)

    wrench = bool(end_report is not None and 'wrench_infeasible' in criteria
                  and end_report.wrench_infeasible)
    fields = finish(manip, geo, thr, x0, x1, tol, bounds.tau, outcome, geo.kind, stroke_t,
                     2 + outcome.evaluations, refine_one, wrench)
    return MotionCheck(start_pose=x0, end_pose=x1, tolerance=tol, end_report=end_report,
                       **fields)
