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

import numba
import numpy as np

from ..model.collision import collision_model
from ..model.kinematics import (inverse_kinematics, jacobian_conditioning, jacobian_twist,
                                structure_matrix)
from ..model.manipulator import Manipulator
from ..model.pose import as_pose_batch, euler_rate_matrix, rotation_matrix
from ..model.safety import SafetyReport, SafetyThresholds, check_poses
from ..model.segments import segment_distance, segment_distance_kernel
from ..model.statics import force_closure
from ..model.tolerances import (BRACKET_ROUNDING, MARGIN_NOISE, RANK_TOLERANCE, REFINE_FRACTION,
                                REFINE_MIN_STEP, ZERO_ROW_TOLERANCE)
from ..model.tolerances import MOTION_TOLERANCE as DEFAULT_TOLERANCE

__all__ = [
    'MotionCheck',
    'MotionChecker',
    'PathContact',
    'check_motion',
    'first_contact_along_path',
    'first_contact_summary',
    'step_rate_bounds',
]

# Evaluations allowed per figure and step before giving up (a veto, located=False). Only a
# motion that stays within ~1e-5 of a threshold over a long stretch comes near it.
DEFAULT_BUDGET = 20000
# Locating iterations (figure within tol of its threshold, crossing not yet bracketed) allowed
# per figure before the veto is reported as not located (a grazing motion).
_LOCATE_ITERATIONS = 400
# The matrix criteria's steps keep every cable length above this fraction of its value.
_LENGTH_FRACTION = 0.9
# Refinement of a located bracket: at most this many iterations (stops below REFINE_FRACTION
# of tau).
_REFINE_ITERATIONS = 60

# Figure kinds (the figure index j runs over pairs, then cables (min, max), then J, then A).
KIND_COLLISION, KIND_LENGTH_MIN, KIND_LENGTH_MAX, KIND_JACOBIAN, KIND_FORCE_CLOSURE = range(5)
_KIND_CRITERION = ('collision', 'limit', 'limit', 'jacobian_singular', 'force_closure_singular')
MOTION_CRITERIA = ('limit', 'collision', 'jacobian_singular', 'force_closure_singular')

# Figure states in the advancement.
_ACTIVE, _CERTIFIED, _FAILED, _NEAR, _CUT, _BUDGET = range(6)


# ----------------------------------------------------------------------------------------
# Geometry of a manipulator (cached)
# ----------------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True, eq=False)
class _Geometry:
    """Pose-independent arrays. Points of a pose, in this order: A_1..A_m, B_1..B_m, O2,
    column end; every capsule is a pair of point ids."""

    m: int
    frame: np.ndarray         # (m, 3)
    local: np.ndarray         # (m, 3) r_i in its body's frame
    upper: np.ndarray         # (m,) float 1.0 on body 3
    axis: np.ndarray          # (3,) u23 in CS2
    column_length: float
    cap_points: np.ndarray    # (n_caps, 2) int
    pair_first: np.ndarray    # (P,) capsule
    pair_second: np.ndarray   # (P,)
    pair_points: np.ndarray   # (P, 4) point ids: segment 1 start, end, segment 2 start, end
    radius_sum: np.ndarray    # (P,)
    pair_names: tuple
    kind: np.ndarray          # (n_fun,) figure kinds
    item: np.ndarray          # (n_fun,) pair or cable index
    strict: np.ndarray        # (n_fun,) bool: fails iff f < 0 (limits) instead of f <= 0

    @property
    def pair_count(self) -> int:
        return len(self.pair_names)

    @property
    def figure_count(self) -> int:
        return len(self.kind)


@functools.lru_cache(maxsize=32)
def _geometry(manipulator: Manipulator) -> _Geometry:
    model = collision_model(manipulator)
    m = manipulator.cable_count
    caps = [(k, m + k) for k in range(m)]
    caps += [(m + a, m + b) for a, b in model.platform_segments]
    caps.append((2 * m, 2 * m + 1))
    cap_points = np.array(caps, dtype=np.int64)
    first = np.asarray(model.pair_first, dtype=np.int64)
    second = np.asarray(model.pair_second, dtype=np.int64)
    pair_points = np.concatenate([cap_points[first], cap_points[second]], axis=1)
    n_pairs = len(first)
    kind = np.concatenate([np.full(n_pairs, KIND_COLLISION), np.full(m, KIND_LENGTH_MIN),
                           np.full(m, KIND_LENGTH_MAX), [KIND_JACOBIAN, KIND_FORCE_CLOSURE]])
    item = np.concatenate([np.arange(n_pairs), np.arange(m), np.arange(m), [0, 0]])
    strict = (kind == KIND_LENGTH_MIN) | (kind == KIND_LENGTH_MAX)
    return _Geometry(
        m=m, frame=np.ascontiguousarray(manipulator.frame_points_m, dtype=float),
        local=np.ascontiguousarray(manipulator.anchors_local_m, dtype=float),
        upper=manipulator.upper_mask.astype(float),
        axis=np.ascontiguousarray(manipulator.prismatic_axis, dtype=float),
        column_length=float(manipulator.column_length_m), cap_points=cap_points,
        pair_first=first, pair_second=second, pair_points=np.ascontiguousarray(pair_points),
        radius_sum=np.ascontiguousarray(model.pair_radius_sum_m, dtype=float),
        pair_names=model.pair_names, kind=kind.astype(np.int64), item=item.astype(np.int64),
        strict=strict)


def _points(geo: _Geometry, poses: np.ndarray) -> np.ndarray:
    """Every capsule endpoint for poses (n, 7): (n, 2m + 2, 3), CS1, m (as `collision`)."""
    rot = rotation_matrix(poses[:, 3:6])
    shift = poses[:, 6, None, None] * geo.axis * geo.upper[:, None]
    offsets = np.einsum('nij,nkj->nki', rot, geo.local + shift)
    origin = poses[:, :3]
    anchors = origin[:, None, :] + offsets
    column_end = origin + geo.column_length * (rot @ geo.axis)
    frame = np.broadcast_to(geo.frame, anchors.shape)
    return np.concatenate([frame, anchors, origin[:, None], column_end[:, None]], axis=1)


# ----------------------------------------------------------------------------------------
# Rate bounds of a step
# ----------------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class StepRateBounds:
    """Bounds over t in [0, 1] of the rates along X(t) = (1 - t) X0 + t X1, per unit of t
    (multiply by 1 / duration for per second). CS1; m, rad.

    omega: bound on |omega| (rad per unit t); omega_rate: on |d omega / dt|;
    point_speed (2m + 2,): bound on |dP/dt| (m per unit t) of A_1..A_m (0), B_1..B_m, O2, the
    column end; anchor_speed (m,) = the B_i part; offset_max (m,): max |b_i| over the step;
    offset_rate (m,): bound on |db_i/dt|; offset_accel (m,): on |d2 b_i/dt2| (= |d2 B_i/dt2|);
    pair_rate (P,): Lipschitz constant of each pair's clearance in t; tau: t-length of a pose
    change of `tolerance` in the largest coordinate (inf for no motion).
    """

    delta: np.ndarray
    omega: float
    omega_rate: float
    translation: float
    stroke_rate: float
    offset_max: np.ndarray
    offset_rate: np.ndarray
    offset_accel: np.ndarray
    anchor_speed: np.ndarray
    point_speed: np.ndarray
    pair_rate: np.ndarray
    tau: float


def step_rate_bounds(manipulator: Manipulator, start_pose, end_pose,
                     tolerance: float = DEFAULT_TOLERANCE) -> StepRateBounds:
    """The rate bounds used by the advancement for one step (see the module docstring)."""
    geo = _geometry(manipulator)
    x0 = np.asarray(start_pose, dtype=float)
    x1 = np.asarray(end_pose, dtype=float)
    return _bounds(geo, x0, x1, tolerance)


def _bounds(geo: _Geometry, x0: np.ndarray, x1: np.ndarray, tol: float) -> StepRateBounds:
    delta = x1 - x0
    dp = float(np.sqrt(delta[0] ** 2 + delta[1] ** 2 + delta[2] ** 2))
    fx, fy, fz = (float(v) for v in delta[3:6])
    s = min(1.0, max(abs(x0[4]), abs(x1[4])))
    w = math.sqrt(max(0.0, fx * fx + fy * fy + fz * fz + 2.0 * s * abs(fx * fz)))
    # d omega/dt = phi_y' (phi_x' e_x) x Rx e_y + phi_z' (omega of Rx Ry) x Rx Ry e_z
    w1 = abs(fx * fy) + abs(fz) * math.sqrt(fx * fx + fy * fy)
    ds = abs(float(delta[6]))
    b0 = np.linalg.norm(geo.local + x0[6] * geo.axis * geo.upper[:, None], axis=1)
    b1 = np.linalg.norm(geo.local + x1[6] * geo.axis * geo.upper[:, None], axis=1)
    bmax = np.maximum(b0, b1)
    brate = w * bmax + ds * geo.upper
    # d2 b/dt2 = omega' x b + omega x b' + (omega x R u23) s23'
    baccel = w1 * bmax + w * brate + w * ds * geo.upper
    vb = dp + brate
    points = np.concatenate([np.zeros(geo.m), vb, [dp, dp + w * geo.column_length]])
    caps = np.max(points[geo.cap_points], axis=1)
    pair_rate = caps[geo.pair_first] + caps[geo.pair_second]
    largest = float(np.max(np.abs(delta)))
    tau = tol / largest if largest > 0 else math.inf
    return StepRateBounds(delta=delta, omega=w, omega_rate=w1, translation=dp, stroke_rate=ds,
                          offset_max=bmax, offset_rate=brate, offset_accel=baccel,
                          anchor_speed=vb, point_speed=points, pair_rate=pair_rate, tau=tau)


def _divide(f, rate):
    """f / rate with f / 0 = inf (a figure that cannot change)."""
    rate = np.asarray(rate, dtype=float)
    with np.errstate(divide='ignore', invalid='ignore'):
        return np.where(rate > 0, f / np.where(rate > 0, rate, 1.0), np.inf)


def _matrix_rates(geo: _Geometry, b: StepRateBounds, lengths: np.ndarray):
    """For cable lengths (n, m) at the current t: the step cap that keeps L_i >= 0.9 L_i, and
    within it bounds on ||dJ/dt||_F, ||dA/dt||_F, ||d2J/dt2||_F, ||d2A/dt2||_F: (n,) each."""
    vb = b.anchor_speed
    with np.errstate(divide='ignore', invalid='ignore'):
        cap = np.min(_divide((1.0 - _LENGTH_FRACTION) * lengths, vb), axis=-1)
        low = _LENGTH_FRACTION * lengths
        udot = np.where(vb > 0, vb / low, 0.0)
        # |d2u/dt2| <= |c''| / L + 3 |c'|^2 / L^2 (u = c / |c|)
        uacc = np.where(vb > 0, b.offset_accel / low + 3.0 * udot ** 2, 0.0)
    mdot = b.offset_rate + b.offset_max * udot
    macc = b.offset_accel + 2.0 * b.offset_rate * udot + b.offset_max * uacc
    edot = udot + b.omega
    eacc = uacc + 2.0 * udot * b.omega + b.omega_rate + b.omega ** 2
    col = udot ** 2 + mdot ** 2
    col2 = uacc ** 2 + macc ** 2
    rate_a = np.sqrt(np.sum(col, axis=-1))
    rate_j = np.sqrt(np.sum(col + geo.upper * edot ** 2, axis=-1))
    acc_a = np.sqrt(np.sum(col2, axis=-1))
    acc_j = np.sqrt(np.sum(col2 + geo.upper * eacc ** 2, axis=-1))
    return cap, rate_j, rate_a, acc_j, acc_a


def _fc_lipschitz_step(f, nu, sigma6, sigma1, rate_a, cap):
    """First-order certified step of the force-closure figure f = margin - threshold > 0."""
    x_margin = f * nu * sigma6 / (1.0 + f * (1.0 + nu))
    x_rank = (sigma6 - RANK_TOLERANCE * sigma1) / (1.0 + RANK_TOLERANCE)
    x = np.maximum(np.minimum(x_margin, x_rank), 0.0)
    return np.minimum(cap, _divide(x, rate_a))


def _quadratic_step(value, slope, curvature):
    """Largest d >= 0 with value + slope d - curvature d^2 / 2 >= 0 (value > 0), elementwise;
    0 where the data are not usable."""
    with np.errstate(divide='ignore', invalid='ignore', over='ignore'):
        root = (slope + np.sqrt(slope * slope + 2.0 * curvature * value)) / curvature
        linear = np.where(slope < 0, -value / np.where(slope < 0, slope, -1.0), np.inf)
        d = np.where(curvature > 0, root, linear)
    return np.where((value > 0) & np.isfinite(slope) & (d > 0), d, 0.0)


def _exact_rates(geo: _Geometry, b: StepRateBounds, poses, kin):
    """Exact dA/dt (n, 6, m) and dJ/dt (n, m+1, 7) along the step at poses (n, 7)."""
    delta = b.delta
    u, off, axis = kin.cable_units, kin.anchor_offsets_m, kin.axis_world
    omega = np.einsum('nij,j->ni', euler_rate_matrix(poses[:, 3:6]), delta[3:6])
    bdot = (np.cross(omega[:, None, :], off)
            + axis[:, None, :] * (delta[6] * geo.upper)[None, :, None])
    cdot = -(delta[:3] + bdot)
    lengths = kin.cable_lengths_m[..., None]
    udot = (cdot - u * np.sum(u * cdot, axis=-1, keepdims=True)) / np.where(
        lengths > 0, lengths, np.inf)
    mdot = np.cross(bdot, u) + np.cross(off, udot)
    adot = np.cross(omega, axis)
    edot = (np.einsum('nkj,nj->nk', udot, axis) + np.einsum('nkj,nj->nk', u, adot))
    a_dot = -np.concatenate([np.swapaxes(udot, -1, -2), np.swapaxes(mdot, -1, -2)], axis=-2)
    m = geo.m
    j_dot = np.zeros((len(poses), m + 1, 7))
    j_dot[:, :m, 0:3] = -udot
    j_dot[:, :m, 3:6] = -mdot
    j_dot[:, :m, 6] = -edot * geo.upper
    return a_dot, j_dot


def _jacobian_steps(f, thr_s, jac, j_dot, cap, rate_j, acc_j):
    """Certified (forward, backward) steps of f = sigma_min(J) - thr_s > 0, (n,) each: the
    larger of the Weyl step f / rate_j and the second-order step on lambda = sigma_min^2
    (exact d lambda/dt = 2 sigma u^T J' v, curvature bound ||H''|| + 2 ||H'||^2 / gap of
    H = J^T J over the step, valid while the gap stays positive)."""
    lip = np.minimum(cap, _divide(f, rate_j))
    u_mat, sv, vh = np.linalg.svd(jac)
    s1, s2, top = sv[:, -1], sv[:, -2], sv[:, 0]
    u1, v1 = u_mat[:, :, sv.shape[1] - 1], vh[:, -1, :]
    lam_dot = 2.0 * s1 * np.einsum('ni,nij,nj->n', u1, j_dot, v1)
    with np.errstate(divide='ignore', invalid='ignore'):
        d0 = np.minimum(cap, _divide(s2 - s1, 4.0 * rate_j))
        grow = rate_j * d0
        gap = (s2 - grow) ** 2 - (s1 + grow) ** 2
        norm = top + grow
        h_dot = 2.0 * norm * rate_j
        h_acc = 2.0 * norm * acc_j + 2.0 * rate_j ** 2
        curvature = h_acc + 2.0 * h_dot ** 2 / gap
    target = max(thr_s, 0.0)
    value = s1 ** 2 - target ** 2
    ok = (gap > 0) & np.isfinite(curvature)
    fwd = np.where(ok, np.minimum(d0, _quadratic_step(value, lam_dot, curvature)), 0.0)
    bwd = np.where(ok, np.minimum(d0, _quadratic_step(value, -lam_dot, curvature)), 0.0)
    positive = f > 0
    return (np.where(positive, np.maximum(lip, fwd), 0.0),
            np.where(positive, np.maximum(lip, bwd), 0.0))


def _force_closure_steps(f, thr_fc, amat, a_dot, cap, rate_a, acc_a):
    """Certified (forward, backward) steps of f = margin - thr_fc > 0, (n,) each: the larger
    of the first-order step (`_fc_lipschitz_step`) and, for a 2-D null space, a second-order
    step on the rows g_k = n_k / |n_k| . l* of the transported basis with l* fixed at the
    current optimum (margin >= min_k g_k): exact dg_k/dt from dN/dt = -A^+ A' N, curvature
    |n_k''| / |n_k| + 3 |n_k'|^2 / |n_k|^2 with ||N''|| <= 3 a^2 / s^2 + a2 / s."""
    n, _, m = amat.shape
    u_mat, sv, vh = np.linalg.svd(amat, full_matrices=True)
    if sv.shape[1] < 6 or m < 7:
        zero = np.zeros(n)
        return zero, zero
    s6, s1 = sv[:, 5], sv[:, 0]
    null = np.swapaxes(vh[:, 6:, :], -1, -2)                        # (n, m, d)
    norms = np.linalg.norm(null, axis=-1)
    nu = np.min(norms, axis=-1)
    lip = np.where(f > 0, _fc_lipschitz_step(f, nu, s6, s1, rate_a, cap), 0.0)
    if null.shape[-1] != 2:
        return lip, lip
    pinv = np.einsum('nkm,nk,njk->nmj', vh[:, :6, :], 1.0 / sv, u_mat)    # A^+ (n, m, 6)
    n_dot = -np.einsum('nmj,njk,nkd->nmd', pinv, a_dot, null)
    with np.errstate(divide='ignore', invalid='ignore'):
        unit = null / norms[..., None]
        theta = np.sort(np.arctan2(unit[..., 1], unit[..., 0]), axis=-1)
        gaps = np.diff(theta, axis=-1, append=theta[:, :1] + 2.0 * np.pi)
        k = np.argmax(gaps, axis=-1)
        middle = theta[np.arange(n), k] + 0.5 * gaps[np.arange(n), k]
        direction = -np.stack([np.cos(middle), np.sin(middle)], axis=-1)   # l*
        g = np.einsum('nmd,nd->nm', unit, direction)
        tangential = n_dot - unit * np.sum(unit * n_dot, axis=-1, keepdims=True)
        g_dot = np.einsum('nmd,nd->nm', tangential, direction) / norms
        d0 = np.minimum(cap, _divide(nu * s6, 4.0 * rate_a))
        # keep the numerical rank at 6 (sigma_6 / sigma_1 > 1e-9) on the interval
        d0 = np.minimum(d0, 0.5 * _divide(s6 - RANK_TOLERANCE * s1,
                                          (1.0 + RANK_TOLERANCE) * rate_a))
        sigma_low = s6 - rate_a * d0
        norm_low = norms - (rate_a * d0 / sigma_low)[:, None]
        n_acc = 3.0 * rate_a ** 2 / sigma_low ** 2 + acc_a / sigma_low
        n_vel = rate_a / sigma_low
        curvature = (n_acc[:, None] / norm_low
                     + 3.0 * n_vel[:, None] ** 2 / norm_low ** 2)
    value = g - thr_fc
    ok = (np.all(norm_low > 0, axis=-1) & (sigma_low > 0) & (f > 0)
          & np.all(np.isfinite(curvature), axis=-1) & np.all(value > 0, axis=-1))
    fwd = np.min(_quadratic_step(value, g_dot, curvature), axis=-1)
    bwd = np.min(_quadratic_step(value, -g_dot, curvature), axis=-1)
    fwd = np.where(ok, np.minimum(d0, fwd), 0.0)
    bwd = np.where(ok, np.minimum(d0, bwd), 0.0)
    return np.maximum(lip, fwd), np.maximum(lip, bwd)


# ----------------------------------------------------------------------------------------
# numpy evaluation of figures at their own t
# ----------------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True, eq=False)
class _Context:
    manipulator: Manipulator
    geo: _Geometry
    x0: np.ndarray
    x1: np.ndarray
    bounds: StepRateBounds
    thresholds: SafetyThresholds

    def poses(self, ts):
        ts = np.asarray(ts, dtype=float)[:, None]
        return (1.0 - ts) * self.x0 + ts * self.x1


def _np_evaluate(ctx: _Context, figures: np.ndarray, ts: np.ndarray):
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
        pts = _points(geo, poses[rows])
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
            hf[sel] = _divide(np.maximum(f[sel], 0.0), b.pair_rate[q])
        cable = ~pair
        if np.any(cable):
            sel = rows[cable]
            k = item[sel]
            rr = r[cable]
            length = np.linalg.norm(pts[rr, k] - pts[rr, geo.m + k], axis=-1)
            lo = kind[sel] == KIND_LENGTH_MIN
            f[sel] = np.where(lo, length - ctx.manipulator.cable_length_min_m,
                              ctx.manipulator.cable_length_max_m - length)
            hf[sel] = _divide(np.maximum(f[sel], 0.0), b.anchor_speed[k])
        hb[rows] = hf[rows]
    matrix = ~simple
    if np.any(matrix):
        rows = np.flatnonzero(matrix)
        kin = inverse_kinematics(ctx.manipulator, poses[rows])
        cap, rate_j, rate_a, acc_j, acc_a = _matrix_rates(geo, b, kin.cable_lengths_m)
        a_dot, j_dot = _exact_rates(geo, b, poses[rows], kin)
        jac = kind[rows] == KIND_JACOBIAN
        if np.any(jac):
            sel = rows[jac]
            jmat = jacobian_twist(ctx.manipulator, kin)[jac]
            f[sel] = jacobian_conditioning(jmat).sigma_min - thr.sigma_min_threshold
            hf[sel], hb[sel] = _jacobian_steps(f[sel], thr.sigma_min_threshold, jmat,
                                               j_dot[jac], cap[jac], rate_j[jac], acc_j[jac])
        fc = ~jac
        if np.any(fc):
            sel = rows[fc]
            amat = structure_matrix(ctx.manipulator, kin)[fc]
            f[sel] = force_closure(amat).margin - thr.force_closure_margin_min
            hf[sel], hb[sel] = _force_closure_steps(
                f[sel], thr.force_closure_margin_min, amat, a_dot[fc], cap[fc], rate_a[fc],
                acc_a[fc])
    return f, hf, hb


def _fails(f, strict):
    return np.where(strict, f < 0, f <= 0) | np.isnan(f)


# ----------------------------------------------------------------------------------------
# The advancement (numpy, every figure in lockstep)
# ----------------------------------------------------------------------------------------

@dataclasses.dataclass
class _Outcome:
    """Per-figure result of the advancement."""

    state: np.ndarray        # _CERTIFIED, _FAILED, _NEAR, _CUT, _BUDGET
    certified: np.ndarray    # proven f > 0 on [0, certified)
    report_t: np.ndarray     # failed: first failing t found; near/budget: the point reported
    bracket_lo: np.ndarray   # failed: certified left end of the bracket, its f
    bracket_f: np.ndarray
    failing_f: np.ndarray    # failed: f at report_t
    evaluations: int


def _advance(evaluate, strict, f0, hf0, f1, hb1, active, tol, tau, t_cut, budget):
    """Conservative advancement of every figure with `active` set, in lockstep.

    evaluate(figures, ts) -> (f, h_fwd, h_bwd). f0, hf0: figures and forward steps at t = 0;
    f1, hb1: figures and backward steps at t = 1. Returns an `_Outcome`; figures whose proven
    prefix reaches t_cut (a failure of another figure) stop there (_CUT).
    """
    n = len(f0)
    state = np.where(active, _ACTIVE, _CERTIFIED)   # figures not asked for: nothing to prove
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

    bad = active & _fails(f0, strict)
    state[bad] = _FAILED
    report[bad] = 0.0
    fail_f[bad] = f0[bad]
    end_fails = _fails(f1, strict)
    cover = np.where(end_fails, 1.0, 1.0 - np.minimum(hb1, 2.0))
    if np.any(bad):
        t_cut = min(t_cut, 0.0)

    def failed(j, t_fail, f_fail):
        state[j] = _FAILED
        report[j] = t_fail
        a_t[j], a_f[j] = lo[j], flo[j]
        fail_f[j] = f_fail

    while True:
        idx = np.flatnonzero(state == _ACTIVE)
        if not len(idx):
            break
        cut = lo[idx] >= t_cut
        if np.any(cut):
            state[idx[cut]] = _CUT
            certified[idx[cut]] = lo[idx[cut]]
            idx = idx[~cut]
        nxt = lo[idx] + hlo[idx]
        done = nxt > cover[idx]       # open intervals: the meeting point needs > 
        state[idx[done]] = _CERTIFIED
        certified[idx[done]] = 1.0
        idx, nxt = idx[~done], nxt[~done]
        over = spent[idx] >= budget
        if np.any(over):
            j = idx[over]
            state[j] = _BUDGET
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
        stuck = probe & (near_iterations[idx] > _LOCATE_ITERATIONS)
        if np.any(stuck):
            j = idx[stuck]
            state[j] = _NEAR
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
        bad = _fails(f[:ns], strict[step_idx])
        failed(step_idx[bad], step_t[bad], f[:ns][bad])
        j = step_idx[~bad]
        lo[j], flo[j], hlo[j] = step_t[~bad], f[:ns][~bad], hf[:ns][~bad]
        # probes: a failing probe brackets the first failure within tau of the proven lo
        fp, hfp, hbp = f[ns:], hf[ns:], hb[ns:]
        bad = _fails(fp, strict[probe_idx])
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
            bad2 = _fails(f2, strict[jn])
            failed(jn[bad2], tn[bad2], f2[bad2])
            jg = jn[~bad2]
            lo[jg], flo[jg], hlo[jg] = tn[~bad2], f2[~bad2], hf2[~bad2]
        finished = (state == _FAILED) | (state == _NEAR) | (state == _BUDGET)
        if np.any(finished):
            t_cut = min(t_cut, float(np.min(report[finished])))
    done_failed = state == _FAILED
    certified[done_failed] = a_t[done_failed]
    return _Outcome(state=state, certified=certified, report_t=report, bracket_lo=a_t,
                    bracket_f=a_f, failing_f=fail_f, evaluations=evaluations)


def _refine(evaluate_one, strict, a, fa, b, fb, tau):
    """Shrink a bracket [a, b] (f(a) passes, f(b) fails) by the Illinois variant of regula
    falsi, with bisection as a safeguard. Returns (b, a, evaluations): b the smallest failing
    t found, a the largest passing t below it (not proven: only b and the input a are)."""
    evaluations = 0
    side = 0
    target = max(REFINE_FRACTION * tau, BRACKET_ROUNDING * max(1.0, abs(b)))
    fa_w, fb_w = fa, fb
    for it in range(_REFINE_ITERATIONS):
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

def _checked_pose(pose, name):
    array = as_pose_batch(pose)
    if array.shape != (7,):
        raise ValueError(f'{name}: expected one pose of shape (7,), got {array.shape}')
    return array.copy()


def _checked_tolerance(tolerance):
    tol = float(tolerance)
    if not math.isfinite(tol) or tol <= 0:
        raise ValueError(f'tolerance: must be a finite number > 0, got {tolerance!r}')
    return tol


def _stroke_exit(manip: Manipulator, x0, x1):
    """First t at which the (linear) stroke is outside [stroke_min, stroke_max], or None."""
    s0, s1 = float(x0[6]), float(x1[6])
    lo, hi = manip.stroke_min_m, manip.stroke_max_m
    if not lo <= s0 <= hi:
        return 0.0
    if lo <= s1 <= hi:
        return None
    limit = hi if s1 > hi else lo
    return (limit - s0) / (s1 - s0)


def _figure_mask(geo: _Geometry, criteria) -> np.ndarray:
    criteria = MOTION_CRITERIA if criteria is None else tuple(criteria)
    unknown = set(criteria) - set(MOTION_CRITERIA) - {'wrench_infeasible'}
    if unknown:
        raise ValueError(f'criteria: unknown {sorted(unknown)}; known: {MOTION_CRITERIA}')
    names = np.array(_KIND_CRITERION)[geo.kind]
    return np.isin(names, criteria), criteria


def _failure_details(manip, geo, thr, pose, criterion, tol, raw=None):
    """Pair names and limit names at a failure pose (raw: its `_nb_raw` figures, if known)."""
    pairs, limits = (), ()
    if raw is not None:
        eps = raw[:geo.pair_count]
        lengths = raw[geo.pair_count:geo.pair_count + geo.m]
    else:
        pts = _points(geo, pose[None])[0]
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


def _finish(manip, geo, thr, x0, x1, tol, tau, outcome, figures_kind, stroke_t, evaluations,
            refine_one, wrench_end_fails):
    """Pick the first failure over every figure (refining brackets) and build the result."""
    best_t, best_j, best_located = math.inf, -1, True
    if stroke_t is not None:
        best_t = min(1.0, stroke_t + max(REFINE_FRACTION * tau, REFINE_MIN_STEP)) if stroke_t > 0 else 0.0
        best_j = -2
    state = outcome.state
    candidates = np.flatnonzero(state == _FAILED)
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
    for j in np.flatnonzero((state == _NEAR) | (state == _BUDGET)):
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
        criterion = _KIND_CRITERION[figures_kind[best_j]]
    pose = x1.copy() if best_t >= 1.0 else (1.0 - best_t) * x0 + best_t * x1
    pairs, limits = _failure_details(manip, geo, thr, pose, criterion, tol)
    certified = float(min(best_t, np.min(np.where(state == _CERTIFIED, 1.0,
                                                  outcome.certified))))
    if best_j == -2:
        certified = min(certified, stroke_t)     # the stroke leaves its range at stroke_t
    return dict(safe=False, first_failure_t=float(best_t), first_failure_pose=pose,
                criterion=criterion, pairs=pairs, limits=limits, located=best_located,
                certified_t=certified, evaluations=int(evaluations) + 1)


def _check_motion_numpy(manip, x0, x1, thr, tol, criteria, budget, report):
    geo = _geometry(manip)
    mask, criteria = _figure_mask(geo, criteria)
    bounds = _bounds(geo, x0, x1, tol)
    ctx = _Context(manip, geo, x0, x1, bounds, thr)
    n = geo.figure_count
    every = np.arange(n)
    # both end poses in one batch
    f01, hf01, hb01 = _np_evaluate(ctx, np.concatenate([every, every]),
                                   np.concatenate([np.zeros(n), np.ones(n)]))
    f0, hf0, f1, hb1 = f01[:n], hf01[:n], f01[n:], hb01[n:]
    end_report = check_poses(manip, x1, thr) if report else None
    stroke_t = _stroke_exit(manip, x0, x1) if 'limit' in criteria else None
    t_cut = math.inf if stroke_t is None else stroke_t

    def evaluate(figures, ts):
        return _np_evaluate(ctx, figures, ts)

    outcome = _advance(evaluate, geo.strict, f0, hf0, f1, hb1, mask, tol, bounds.tau, t_cut,
                       budget)

    def refine_one(j, a, fa, b, fb):
        def one(t):
            return float(_np_evaluate(ctx, np.array([j]), np.array([t]))[0][0])
        return _refine(one, bool(geo.strict[j]), a, fa, b, fb, bounds.tau)

    wrench = bool(end_report is not None and 'wrench_infeasible' in criteria
                  and end_report.wrench_infeasible)
    fields = _finish(manip, geo, thr, x0, x1, tol, bounds.tau, outcome, geo.kind, stroke_t,
                     2 + outcome.evaluations, refine_one, wrench)
    return MotionCheck(start_pose=x0, end_pose=x1, tolerance=tol, end_report=end_report,
                       **fields)


# ----------------------------------------------------------------------------------------
# numba path
# ----------------------------------------------------------------------------------------

# cached on disk (a cold compile takes 10-15 s, which every node start would otherwise pay)
_NB = dict(cache=True, fastmath=False, error_model='numpy')
# helpers are only called from numba code: no Python wrapper to compile
_NBI = dict(_NB, no_cpython_wrapper=True, no_cfunc_wrapper=True)


@numba.njit(**_NBI)
def _nb_rotation(x, rot):
    cx, cy, cz = math.cos(x[3]), math.cos(x[4]), math.cos(x[5])
    sx, sy, sz = math.sin(x[3]), math.sin(x[4]), math.sin(x[5])
    rot[0, 0] = cy * cz
    rot[0, 1] = -cy * sz
    rot[0, 2] = sy
    rot[1, 0] = cx * sz + sx * sy * cz
    rot[1, 1] = cx * cz - sx * sy * sz
    rot[1, 2] = -sx * cy
    rot[2, 0] = sx * sz - cx * sy * cz
    rot[2, 1] = sx * cz + cx * sy * sz
    rot[2, 2] = cx * cy


@numba.njit(**_NBI)
def _nb_pose(t, x0, x1, x):
    for i in range(7):
        x[i] = (1.0 - t) * x0[i] + t * x1[i]


@numba.njit(**_NBI)
def _nb_points(x, frame, local, upper, axis, column_length, rot, offsets, pts):
    """Rotation, anchor offsets b_i (m, 3) and all 2m + 2 points (see `_points`)."""
    m = frame.shape[0]
    _nb_rotation(x, rot)
    for k in range(m):
        lx = local[k, 0] + x[6] * axis[0] * upper[k]
        ly = local[k, 1] + x[6] * axis[1] * upper[k]
        lz = local[k, 2] + x[6] * axis[2] * upper[k]
        for i in range(3):
            offsets[k, i] = rot[i, 0] * lx + rot[i, 1] * ly + rot[i, 2] * lz
            pts[k, i] = frame[k, i]
            pts[m + k, i] = x[i] + offsets[k, i]
    for i in range(3):
        pts[2 * m, i] = x[i]
        pts[2 * m + 1, i] = x[i] + column_length * (
            rot[i, 0] * axis[0] + rot[i, 1] * axis[1] + rot[i, 2] * axis[2])


@numba.njit(**_NBI)
def _nb_pair_distance(pts, ids):
    d, _s, _t = segment_distance_kernel(
        pts[ids[0], 0], pts[ids[0], 1], pts[ids[0], 2], pts[ids[1], 0], pts[ids[1], 1],
        pts[ids[1], 2], pts[ids[2], 0], pts[ids[2], 1], pts[ids[2], 2], pts[ids[3], 0],
        pts[ids[3], 1], pts[ids[3], 2])
    return d


@numba.njit(**_NBI)
def _nb_matrices(pts, offsets, rot, axis, upper, m, jac, amat, lengths):
    """J (m+1, 7) as `kinematics.jacobian_twist`, A (6, m) as `structure_matrix`, lengths."""
    ax = rot[0, 0] * axis[0] + rot[0, 1] * axis[1] + rot[0, 2] * axis[2]
    ay = rot[1, 0] * axis[0] + rot[1, 1] * axis[1] + rot[1, 2] * axis[2]
    az = rot[2, 0] * axis[0] + rot[2, 1] * axis[1] + rot[2, 2] * axis[2]
    for r in range(m + 1):
        for c in range(7):
            jac[r, c] = 0.0
    jac[m, 6] = 1.0
    for k in range(m):
        cx = pts[k, 0] - pts[m + k, 0]
        cy = pts[k, 1] - pts[m + k, 1]
        cz = pts[k, 2] - pts[m + k, 2]
        length = math.sqrt(cx * cx + cy * cy + cz * cz)
        lengths[k] = length
        inv = 1.0 / length if length > 0 else 0.0
        ux, uy, uz = cx * inv, cy * inv, cz * inv
        bx, by, bz = offsets[k, 0], offsets[k, 1], offsets[k, 2]
        mx = by * uz - bz * uy
        my = bz * ux - bx * uz
        mz = bx * uy - by * ux
        jac[k, 0], jac[k, 1], jac[k, 2] = -ux, -uy, -uz
        jac[k, 3], jac[k, 4], jac[k, 5] = -mx, -my, -mz
        jac[k, 6] = -(ux * ax + uy * ay + uz * az) * upper[k]
        amat[0, k], amat[1, k], amat[2, k] = -ux, -uy, -uz
        amat[3, k], amat[4, k], amat[5, k] = -mx, -my, -mz


@numba.njit(**_NBI)
def _nb_sigma_min(jac):
    """Smallest singular value of J (LAPACK SVD, as `kinematics.jacobian_conditioning`)."""
    _u, sv, _vh = np.linalg.svd(jac)
    return sv[sv.shape[0] - 1]


@numba.njit(**_NBI)
def _nb_force_closure(amat):
    """(margin, sigma_6, sigma_1, nu, U, s, Vh) of A (6, 8), the margin as
    `statics.force_closure` (m = 8)."""
    u_mat, sv, vh = np.linalg.svd(amat)
    m = amat.shape[1]
    s1 = sv[0]
    rank = 0
    for i in range(6):
        if sv[i] > RANK_TOLERANCE * s1:
            rank += 1
    if s1 <= 0:
        rank = 0
    s6 = sv[5]
    if rank < 6:
        return -1.0, s6, s1, 0.0, u_mat, sv, vh
    norms = np.empty(m)
    theta = np.empty(m)
    largest = 0.0
    arg = 0
    for k in range(m):
        nx, ny = vh[6, k], vh[7, k]
        norms[k] = math.hypot(nx, ny)
        theta[k] = math.atan2(ny, nx)
        if norms[k] > largest:
            largest = norms[k]
            arg = k
    nu = np.inf
    for k in range(m):
        nu = min(nu, norms[k])
    any_zero = False
    for k in range(m):
        if norms[k] <= ZERO_ROW_TOLERANCE * largest:
            theta[k] = theta[arg]
            any_zero = True
    _nb_sort(theta)
    gap = theta[0] + 2.0 * math.pi - theta[m - 1]
    for k in range(m - 1):
        gap = max(gap, theta[k + 1] - theta[k])
    margin = -math.cos(0.5 * gap)
    if any_zero:
        margin = min(margin, 0.0)
    if abs(margin) <= MARGIN_NOISE * (s1 / s6):
        margin = 0.0
    return margin, s6, s1, nu, u_mat, sv, vh


@numba.njit(**_NBI)
def _nb_sort(values):
    """In-place insertion sort (a few values; np.sort compiles slowly)."""
    for k in range(1, values.shape[0]):
        value = values[k]
        i = k - 1
        while i >= 0 and values[i] > value:
            values[i + 1] = values[i]
            i -= 1
        values[i + 1] = value


@numba.njit(**_NBI)
def _nb_raw(x, frame, local, upper, axis, column_length, pair_points, radius_sum, raw):
    """Every raw figure of a pose: raw = [eps (P), L (m), sigma_min(J), margin, sigma_6,
    sigma_1, nu] (clearances without the threshold). Independent of the step."""
    m = frame.shape[0]
    n_pairs = pair_points.shape[0]
    rot = np.empty((3, 3))
    offsets = np.empty((m, 3))
    pts = np.empty((2 * m + 2, 3))
    _nb_points(x, frame, local, upper, axis, column_length, rot, offsets, pts)
    for q in range(n_pairs):
        raw[q] = _nb_pair_distance(pts, pair_points[q]) - radius_sum[q]
    jac = np.empty((m + 1, 7))
    amat = np.empty((6, m))
    lengths = np.empty(m)
    _nb_matrices(pts, offsets, rot, axis, upper, m, jac, amat, lengths)
    for k in range(m):
        raw[n_pairs + k] = lengths[k]
    raw[n_pairs + m] = _nb_sigma_min(jac)
    margin, s6, s1, nu, _u, _s, _vh = _nb_force_closure(amat)
    raw[n_pairs + m + 1] = margin
    raw[n_pairs + m + 2] = s6
    raw[n_pairs + m + 3] = s1
    raw[n_pairs + m + 4] = nu


# rows of the per-step bound array `sb` (5, m) of the numba kernels
_SB_SPEED, _SB_OFFSET, _SB_RATE, _SB_ACCEL, _SB_SCALARS = range(5)


@numba.njit(**_NBI)
def _nb_bounds(x0, x1, local, upper, axis, column_length, pair_points, tol, sb, pair_rate):
    """The `StepRateBounds` figures, in place: sb rows anchor speed, offset max, offset rate,
    offset accel, and in the last row [omega, omega_rate, tau]; pair_rate (P,)."""
    m = local.shape[0]
    dpx, dpy, dpz = x1[0] - x0[0], x1[1] - x0[1], x1[2] - x0[2]
    dp = math.sqrt(dpx * dpx + dpy * dpy + dpz * dpz)
    fx, fy, fz = x1[3] - x0[3], x1[4] - x0[4], x1[5] - x0[5]
    s = min(1.0, max(abs(x0[4]), abs(x1[4])))
    w = math.sqrt(max(0.0, fx * fx + fy * fy + fz * fz + 2.0 * s * abs(fx * fz)))
    w1 = abs(fx * fy) + abs(fz) * math.sqrt(fx * fx + fy * fy)
    ds = abs(x1[6] - x0[6])
    for k in range(m):
        n0 = 0.0
        n1 = 0.0
        for i in range(3):
            v0 = local[k, i] + x0[6] * axis[i] * upper[k]
            v1 = local[k, i] + x1[6] * axis[i] * upper[k]
            n0 += v0 * v0
            n1 += v1 * v1
        bmax = max(math.sqrt(n0), math.sqrt(n1))
        brate = w * bmax + ds * upper[k]
        sb[_SB_OFFSET, k] = bmax
        sb[_SB_RATE, k] = brate
        sb[_SB_ACCEL, k] = w1 * bmax + w * brate + w * ds * upper[k]
        sb[_SB_SPEED, k] = dp + brate
    speed = np.empty(2 * m + 2)
    for k in range(m):
        speed[k] = 0.0
        speed[m + k] = sb[_SB_SPEED, k]
    speed[2 * m] = dp
    speed[2 * m + 1] = dp + w * column_length
    for q in range(pair_points.shape[0]):
        ids = pair_points[q]
        pair_rate[q] = max(speed[ids[0]], speed[ids[1]]) + max(speed[ids[2]], speed[ids[3]])
    largest = 0.0
    for i in range(7):
        largest = max(largest, abs(x1[i] - x0[i]))
    sb[_SB_SCALARS, 0] = w
    sb[_SB_SCALARS, 1] = w1
    sb[_SB_SCALARS, 2] = tol / largest if largest > 0 else np.inf


@numba.njit(**_NBI)
def _nb_div(f, rate):
    return f / rate if rate > 0 else np.inf


@numba.njit(**_NBI)
def _nb_rates(lengths, sb, upper):
    """(cap, rate_J, rate_A, accel_J, accel_A) as `_matrix_rates`, for one pose."""
    m = lengths.shape[0]
    w, w1 = sb[_SB_SCALARS, 0], sb[_SB_SCALARS, 1]
    cap = np.inf
    sa = 0.0
    sj = 0.0
    sa2 = 0.0
    sj2 = 0.0
    for k in range(m):
        vb = sb[_SB_SPEED, k]
        if vb > 0:
            cap = min(cap, (1.0 - _LENGTH_FRACTION) * lengths[k] / vb)
            low = _LENGTH_FRACTION * lengths[k]
            udot = vb / low if low > 0 else np.inf
            uacc = sb[_SB_ACCEL, k] / low + 3.0 * udot * udot if low > 0 else np.inf
        else:
            udot = 0.0
            uacc = 0.0
        mdot = sb[_SB_RATE, k] + sb[_SB_OFFSET, k] * udot
        macc = sb[_SB_ACCEL, k] + 2.0 * sb[_SB_RATE, k] * udot + sb[_SB_OFFSET, k] * uacc
        edot = udot + w
        eacc = uacc + 2.0 * udot * w + w1 + w * w
        col = udot * udot + mdot * mdot
        col2 = uacc * uacc + macc * macc
        sa += col
        sj += col + upper[k] * edot * edot
        sa2 += col2
        sj2 += col2 + upper[k] * eacc * eacc
    return cap, math.sqrt(sj), math.sqrt(sa), math.sqrt(sj2), math.sqrt(sa2)


@numba.njit(**_NBI)
def _nb_exact_rates(x, x0, x1, pts, offsets, rot, axis, upper, m, jdot, adot):
    """Exact dJ/dt (m+1, 7) and dA/dt (6, m) along the step at pose x (as `_exact_rates`)."""
    sx, cx = math.sin(x[3]), math.cos(x[3])
    sy, cy = math.sin(x[4]), math.cos(x[4])
    fx, fy, fz = x1[3] - x0[3], x1[4] - x0[4], x1[5] - x0[5]
    ds = x1[6] - x0[6]
    # omega = E(phi) phi_dot (`pose.euler_rate_matrix`)
    ox = fx + sy * fz
    oy = cx * fy - sx * cy * fz
    oz = sx * fy + cx * cy * fz
    ax = rot[0, 0] * axis[0] + rot[0, 1] * axis[1] + rot[0, 2] * axis[2]
    ay = rot[1, 0] * axis[0] + rot[1, 1] * axis[1] + rot[1, 2] * axis[2]
    az = rot[2, 0] * axis[0] + rot[2, 1] * axis[1] + rot[2, 2] * axis[2]
    adx, ady, adz = oy * az - oz * ay, oz * ax - ox * az, ox * ay - oy * ax
    for r in range(m + 1):
        for c in range(7):
            jdot[r, c] = 0.0
    for k in range(m):
        bx, by, bz = offsets[k, 0], offsets[k, 1], offsets[k, 2]
        bdx = oy * bz - oz * by + ax * ds * upper[k]
        bdy = oz * bx - ox * bz + ay * ds * upper[k]
        bdz = ox * by - oy * bx + az * ds * upper[k]
        cdx = -(x1[0] - x0[0] + bdx)
        cdy = -(x1[1] - x0[1] + bdy)
        cdz = -(x1[2] - x0[2] + bdz)
        cx_ = pts[k, 0] - pts[m + k, 0]
        cy_ = pts[k, 1] - pts[m + k, 1]
        cz_ = pts[k, 2] - pts[m + k, 2]
        length = math.sqrt(cx_ * cx_ + cy_ * cy_ + cz_ * cz_)
        inv = 1.0 / length if length > 0 else 0.0
        ux, uy, uz = cx_ * inv, cy_ * inv, cz_ * inv
        along = ux * cdx + uy * cdy + uz * cdz
        udx = (cdx - ux * along) * inv
        udy = (cdy - uy * along) * inv
        udz = (cdz - uz * along) * inv
        mdx = (bdy * uz - bdz * uy) + (by * udz - bz * udy)
        mdy = (bdz * ux - bdx * uz) + (bz * udx - bx * udz)
        mdz = (bdx * uy - bdy * ux) + (bx * udy - by * udx)
        edot = udx * ax + udy * ay + udz * az + ux * adx + uy * ady + uz * adz
        jdot[k, 0], jdot[k, 1], jdot[k, 2] = -udx, -udy, -udz
        jdot[k, 3], jdot[k, 4], jdot[k, 5] = -mdx, -mdy, -mdz
        jdot[k, 6] = -edot * upper[k]
        adot[0, k], adot[1, k], adot[2, k] = -udx, -udy, -udz
        adot[3, k], adot[4, k], adot[5, k] = -mdx, -mdy, -mdz


@numba.njit(**_NBI)
def _nb_quadratic(value, slope, curvature):
    """Largest d >= 0 with value + slope d - curvature d^2 / 2 >= 0 (as `_quadratic_step`)."""
    if not value > 0 or not math.isfinite(slope):
        return 0.0
    if curvature > 0:
        d = (slope + math.sqrt(slope * slope + 2.0 * curvature * value)) / curvature
    elif slope < 0:
        d = -value / slope
    else:
        d = np.inf
    return d if d > 0 else 0.0


@numba.njit(**_NBI)
def _nb_jacobian_steps(f, thr_s, jac, jdot, cap, rate_j, acc_j):
    """(forward, backward) certified steps of sigma_min(J) - thr_s (as `_jacobian_steps`)."""
    if not f > 0:
        return 0.0, 0.0
    lip = min(cap, _nb_div(f, rate_j))
    u_mat, sv, vh = np.linalg.svd(jac)
    n = sv.shape[0]
    s1, s2, top = sv[n - 1], sv[n - 2], sv[0]
    lam_dot = 0.0
    for r in range(jac.shape[0]):
        row = 0.0
        for c in range(jac.shape[1]):
            row += jdot[r, c] * vh[n - 1, c]
        lam_dot += u_mat[r, n - 1] * row
    lam_dot *= 2.0 * s1
    d0 = min(cap, _nb_div(s2 - s1, 4.0 * rate_j))
    grow = rate_j * d0
    gap = (s2 - grow) ** 2 - (s1 + grow) ** 2
    if not gap > 0:
        return lip, lip
    norm = top + grow
    h_dot = 2.0 * norm * rate_j
    curvature = 2.0 * norm * acc_j + 2.0 * rate_j * rate_j + 2.0 * h_dot * h_dot / gap
    if not math.isfinite(curvature):
        return lip, lip
    target = max(thr_s, 0.0)
    value = s1 * s1 - target * target
    fwd = min(d0, _nb_quadratic(value, lam_dot, curvature))
    bwd = min(d0, _nb_quadratic(value, -lam_dot, curvature))
    return max(lip, fwd), max(lip, bwd)


@numba.njit(**_NBI)
def _nb_fc_steps(f, thr_fc, s6, s1, nu, u_mat, sv, vh, adot, cap, rate_a, acc_a):
    """(forward, backward) certified steps of margin - thr_fc (as `_force_closure_steps`)."""
    if not f > 0:
        return 0.0, 0.0
    x_margin = f * nu * s6 / (1.0 + f * (1.0 + nu))
    x_rank = (s6 - RANK_TOLERANCE * s1) / (1.0 + RANK_TOLERANCE)
    lip = min(cap, _nb_div(max(min(x_margin, x_rank), 0.0), rate_a))
    m = vh.shape[0]
    # A^+ A' N (m, 2), N = rows 6, 7 of Vh transposed
    pa = np.zeros((6, 2))                    # A' N
    for i in range(6):
        for d in range(2):
            acc = 0.0
            for k in range(m):
                acc += adot[i, k] * vh[6 + d, k]
            pa[i, d] = acc
    ut = np.zeros((6, 2))                    # Sigma^-1 U^T A' N
    for i in range(6):
        for d in range(2):
            acc = 0.0
            for r in range(6):
                acc += u_mat[r, i] * pa[r, d]
            ut[i, d] = acc / sv[i]
    theta = np.empty(m)
    norms = np.empty(m)
    for k in range(m):
        norms[k] = math.hypot(vh[6, k], vh[7, k])
        theta[k] = math.atan2(vh[7, k], vh[6, k])
    order = np.empty(m)
    for k in range(m):
        order[k] = theta[k]
    _nb_sort(order)
    # the largest gap, first one on ties (as np.argmax in `_force_closure_steps`)
    best_gap = order[1] - order[0]
    start = order[0]
    for k in range(1, m - 1):
        if order[k + 1] - order[k] > best_gap:
            best_gap = order[k + 1] - order[k]
            start = order[k]
    if order[0] + 2.0 * math.pi - order[m - 1] > best_gap:
        best_gap = order[0] + 2.0 * math.pi - order[m - 1]
        start = order[m - 1]
    middle = start + 0.5 * best_gap
    lx, ly = -math.cos(middle), -math.sin(middle)
    d0 = min(cap, _nb_div(nu * s6, 4.0 * rate_a))
    d0 = min(d0, 0.5 * _nb_div(s6 - RANK_TOLERANCE * s1, (1.0 + RANK_TOLERANCE) * rate_a))
    sigma_low = s6 - rate_a * d0
    if not sigma_low > 0:
        return lip, lip
    n_acc = 3.0 * rate_a * rate_a / (sigma_low * sigma_low) + acc_a / sigma_low
    n_vel = rate_a / sigma_low
    fwd = np.inf
    bwd = np.inf
    for k in range(m):
        nx, ny = vh[6, k] / norms[k], vh[7, k] / norms[k]
        # row k of dN/dt = -A^+ A' N = -V_1 (Sigma^-1 U^T A' N)
        dx = 0.0
        dy = 0.0
        for i in range(6):
            dx -= vh[i, k] * ut[i, 0]
            dy -= vh[i, k] * ut[i, 1]
        along = nx * dx + ny * dy
        g_dot = ((dx - nx * along) * lx + (dy - ny * along) * ly) / norms[k]
        value = nx * lx + ny * ly - thr_fc
        norm_low = norms[k] - rate_a * d0 / sigma_low
        if not (norm_low > 0 and value > 0):
            return lip, lip
        curvature = n_acc / norm_low + 3.0 * n_vel * n_vel / (norm_low * norm_low)
        if not math.isfinite(curvature):
            return lip, lip
        fwd = min(fwd, _nb_quadratic(value, g_dot, curvature))
        bwd = min(bwd, _nb_quadratic(value, -g_dot, curvature))
    return max(lip, min(d0, fwd)), max(lip, min(d0, bwd))


@numba.njit(**_NBI)
def _nb_figure_from_raw(j, raw, n_pairs, m, thr_c, thr_s, thr_fc, l_min, l_max, upper, sb,
                        pair_rate):
    """(f, h) of figure j from a raw vector of `_nb_raw` (first-order steps only: the raw
    vector does not depend on the step)."""
    if j < n_pairs:
        f = raw[j] - thr_c
        return f, _nb_div(max(f, 0.0), pair_rate[j])
    if j < n_pairs + 2 * m:
        k = (j - n_pairs) % m
        length = raw[n_pairs + k]
        f = length - l_min if j < n_pairs + m else l_max - length
        return f, _nb_div(max(f, 0.0), sb[_SB_SPEED, k])
    cap, rate_j, rate_a, _aj, _aa = _nb_rates(raw[n_pairs:n_pairs + m], sb, upper)
    if j == n_pairs + 2 * m:
        f = raw[n_pairs + m] - thr_s
        return f, min(cap, _nb_div(max(f, 0.0), rate_j))
    f = raw[n_pairs + m + 1] - thr_fc
    if not f > 0:
        return f, 0.0
    s6, s1, nu = raw[n_pairs + m + 2], raw[n_pairs + m + 3], raw[n_pairs + m + 4]
    x_margin = f * nu * s6 / (1.0 + f * (1.0 + nu))
    x_rank = (s6 - RANK_TOLERANCE * s1) / (1.0 + RANK_TOLERANCE)
    return f, min(cap, _nb_div(max(min(x_margin, x_rank), 0.0), rate_a))


@numba.njit(**_NBI)
def _nb_figure(j, t, x0, x1, frame, local, upper, axis, column_length, pair_points,
               radius_sum, thr_c, thr_s, thr_fc, l_min, l_max, sb, pair_rate):
    """(f, h_fwd, h_bwd) of figure j at X(t), evaluating only what figure j needs."""
    m = frame.shape[0]
    n_pairs = pair_points.shape[0]
    x = np.empty(7)
    _nb_pose(t, x0, x1, x)
    rot = np.empty((3, 3))
    offsets = np.empty((m, 3))
    pts = np.empty((2 * m + 2, 3))
    _nb_points(x, frame, local, upper, axis, column_length, rot, offsets, pts)
    if j < n_pairs:
        f = _nb_pair_distance(pts, pair_points[j]) - radius_sum[j] - thr_c
        h = _nb_div(max(f, 0.0), pair_rate[j])
        return f, h, h
    if j < n_pairs + 2 * m:
        k = (j - n_pairs) % m
        cx = pts[k, 0] - pts[m + k, 0]
        cy = pts[k, 1] - pts[m + k, 1]
        cz = pts[k, 2] - pts[m + k, 2]
        length = math.sqrt(cx * cx + cy * cy + cz * cz)
        f = length - l_min if j < n_pairs + m else l_max - length
        h = _nb_div(max(f, 0.0), sb[_SB_SPEED, k])
        return f, h, h
    jac = np.empty((m + 1, 7))
    amat = np.empty((6, m))
    lengths = np.empty(m)
    _nb_matrices(pts, offsets, rot, axis, upper, m, jac, amat, lengths)
    jdot = np.empty((m + 1, 7))
    adot = np.empty((6, m))
    _nb_exact_rates(x, x0, x1, pts, offsets, rot, axis, upper, m, jdot, adot)
    cap, rate_j, rate_a, acc_j, acc_a = _nb_rates(lengths, sb, upper)
    if j == n_pairs + 2 * m:
        f = _nb_sigma_min(jac) - thr_s
        hf, hb = _nb_jacobian_steps(f, thr_s, jac, jdot, cap, rate_j, acc_j)
        return f, hf, hb
    margin, s6, s1, nu, u_mat, sv, vh = _nb_force_closure(amat)
    f = margin - thr_fc
    hf, hb = _nb_fc_steps(f, thr_fc, s6, s1, nu, u_mat, sv, vh, adot, cap, rate_a, acc_a)
    return f, hf, hb


@numba.njit(**_NBI)
def _nb_fails(f, strict):
    if f != f:
        return True
    return f < 0 if strict else f <= 0


@numba.njit(**_NBI)
def _nb_motion(x0, x1, raw0, raw1, active, strict, frame, local, upper, axis, column_length,
               pair_points, radius_sum, thr_c, thr_s, thr_fc, l_min, l_max, tol, t_cut, budget,
               locate_iterations, out_state, out_t, out_certified):
    """The advancement of every active figure, one after another (same rules as `_advance`),
    then the refinement of the earliest brackets and the choice of the first failure.

    Returns (evaluations, figure, t, located, certified, tau): figure -1 when every figure is
    proven; t its first failure; certified the proven prefix of all figures."""
    m = frame.shape[0]
    n_pairs = pair_points.shape[0]
    n_fun = n_pairs + 2 * m + 2
    sb = np.empty((5, m))
    pair_rate = np.empty(n_pairs)
    _nb_bounds(x0, x1, local, upper, axis, column_length, pair_points, tol, sb, pair_rate)
    tau = sb[_SB_SCALARS, 2]
    evaluations = 0
    a_t = np.zeros(n_fun)
    a_f = np.zeros(n_fun)
    b_f = np.zeros(n_fun)
    for j in range(n_fun):
        out_state[j] = _CERTIFIED      # figures not asked for: nothing to prove
        out_t[j] = np.inf
        out_certified[j] = 1.0
    # quick pass: figures whose two end certificates already cover [0, 1] (the usual case for
    # a 1 kHz step), from the step-independent raw figures of the two end poses
    # (written out for pairs and cables: a call per figure costs more than the test itself)
    pending = np.zeros(n_fun, dtype=np.bool_)
    matrix_first = n_pairs + 2 * m
    for j in range(n_fun):
        if not active[j]:
            continue
        if j < matrix_first:
            if j < n_pairs:
                g0 = raw0[j] - thr_c
                g1 = raw1[j] - thr_c
                rate = pair_rate[j]
            else:
                k = (j - n_pairs) % m
                if j < n_pairs + m:
                    g0 = raw0[n_pairs + k] - l_min
                    g1 = raw1[n_pairs + k] - l_min
                else:
                    g0 = l_max - raw0[n_pairs + k]
                    g1 = l_max - raw1[n_pairs + k]
                rate = sb[_SB_SPEED, k]
            if g0 > 0 and g1 > 0 and g0 + g1 > rate:
                continue                 # stays CERTIFIED
        else:
            g0, h0 = _nb_figure_from_raw(j, raw0, n_pairs, m, thr_c, thr_s, thr_fc, l_min,
                                         l_max, upper, sb, pair_rate)
            g1, h1 = _nb_figure_from_raw(j, raw1, n_pairs, m, thr_c, thr_s, thr_fc, l_min,
                                         l_max, upper, sb, pair_rate)
            if g0 > 0 and g1 > 0 and h0 + h1 > 1.0:
                continue
        pending[j] = True
    for j in range(n_fun):
        if not pending[j]:
            continue
        out_certified[j] = 0.0
        st = strict[j]
        if j < matrix_first:
            f0, hf0 = _nb_figure_from_raw(j, raw0, n_pairs, m, thr_c, thr_s, thr_fc, l_min,
                                          l_max, upper, sb, pair_rate)
            f1, hb1 = _nb_figure_from_raw(j, raw1, n_pairs, m, thr_c, thr_s, thr_fc, l_min,
                                          l_max, upper, sb, pair_rate)
        else:
            # the second-order steps need the step direction: evaluate the ends again
            f0, hf0, _hb = _nb_figure(j, 0.0, x0, x1, frame, local, upper, axis,
                                      column_length, pair_points, radius_sum, thr_c, thr_s,
                                      thr_fc, l_min, l_max, sb, pair_rate)
            f1, _hf, hb1 = _nb_figure(j, 1.0, x0, x1, frame, local, upper, axis,
                                      column_length, pair_points, radius_sum, thr_c, thr_s,
                                      thr_fc, l_min, l_max, sb, pair_rate)
            evaluations += 2
        if _nb_fails(f0, st):
            out_state[j] = _FAILED
            out_t[j] = 0.0
            a_t[j] = 0.0
            a_f[j] = f0
            b_f[j] = f0
            t_cut = 0.0
            continue
        cover = 1.0 if _nb_fails(f1, st) else 1.0 - (hb1 if hb1 < 2.0 else 2.0)
        lo, flo, hlo = 0.0, f0, hf0
        entry = -1.0
        near_iterations = 0
        spent = 0
        while True:
            if lo >= t_cut:
                out_state[j] = _CUT
                out_certified[j] = lo
                break
            nxt = lo + hlo
            if nxt > cover:
                out_state[j] = _CERTIFIED
                out_certified[j] = 1.0
                break
            if spent >= budget:
                out_state[j] = _BUDGET
                out_t[j] = lo if entry < 0 else entry
                out_certified[j] = lo
                t_cut = min(t_cut, out_t[j])
                break
            near = flo <= tol or not hlo > 0
            if near and entry < 0:
                entry = lo
            if (not near) or hlo >= tau:
                f, hf, _hb = _nb_figure(j, nxt, x0, x1, frame, local, upper, axis,
                                        column_length, pair_points, radius_sum, thr_c, thr_s,
                                        thr_fc, l_min, l_max, sb, pair_rate)
                evaluations += 1
                spent += 1
                if _nb_fails(f, st):
                    out_state[j] = _FAILED
                    out_t[j] = nxt
                    a_t[j], a_f[j], b_f[j] = lo, flo, f
                    t_cut = min(t_cut, nxt)
                    break
                lo, flo, hlo = nxt, f, hf
                continue
            near_iterations += 1
            if near_iterations > locate_iterations:
                out_state[j] = _NEAR
                out_t[j] = entry
                out_certified[j] = lo
                t_cut = min(t_cut, entry)
                break
            p = min(lo + tau, 1.0)
            fp, hfp, hbp = _nb_figure(j, p, x0, x1, frame, local, upper, axis, column_length,
                                      pair_points, radius_sum, thr_c, thr_s, thr_fc, l_min,
                                      l_max, sb, pair_rate)
            evaluations += 1
            spent += 1
            if _nb_fails(fp, st):
                out_state[j] = _FAILED
                out_t[j] = p
                a_t[j], a_f[j], b_f[j] = lo, flo, fp
                t_cut = min(t_cut, p)
                break
            if nxt > p - hbp:
                lo, flo, hlo = p, fp, hfp
                continue
            f, hf, _hb = _nb_figure(j, nxt, x0, x1, frame, local, upper, axis, column_length,
                                    pair_points, radius_sum, thr_c, thr_s, thr_fc, l_min,
                                    l_max, sb, pair_rate)
            evaluations += 1
            spent += 1
            if _nb_fails(f, st):
                out_state[j] = _FAILED
                out_t[j] = nxt
                a_t[j], a_f[j], b_f[j] = lo, flo, f
                t_cut = min(t_cut, nxt)
                break
            lo, flo, hlo = nxt, f, hf
    # refine the brackets that can hold the first failure, earliest first
    best_t = np.inf
    winner = -1
    for j in range(n_fun):
        if out_state[j] == _FAILED:
            out_certified[j] = a_t[j]
    done = np.zeros(n_fun, dtype=np.bool_)
    while True:
        # the unrefined failure with the earliest proven bracket end (np.argsort compiles
        # slowly)
        j = -1
        for i in range(n_fun):
            if out_state[i] == _FAILED and not done[i] and (j < 0 or a_t[i] < a_t[j]):
                j = i
        if j < 0 or a_t[j] >= best_t:
            break
        done[j] = True
        a, fa, b, fb = a_t[j], a_f[j], out_t[j], b_f[j]
        if b > a:
            st = strict[j]
            side = 0
            target = max(REFINE_FRACTION * tau, BRACKET_ROUNDING * max(1.0, abs(b)))
            fa_w, fb_w = fa, fb
            for it in range(_REFINE_ITERATIONS):
                width = b - a
                if width <= target:
                    break
                if it % 4 == 3 or fa_w == fb_w or not (math.isfinite(fa_w)
                                                       and math.isfinite(fb_w)):
                    c = a + 0.5 * width
                else:
                    c = a + width * fa_w / (fa_w - fb_w)
                    c = min(max(c, a + 0.01 * width), b - 0.01 * width)
                fc, _hf, _hb = _nb_figure(j, c, x0, x1, frame, local, upper, axis,
                                          column_length, pair_points, radius_sum, thr_c, thr_s,
                                          thr_fc, l_min, l_max, sb, pair_rate)
                evaluations += 1
                if _nb_fails(fc, st):
                    b, fb, fb_w = c, fc, fc
                    if side == -1:
                        fa_w *= 0.5
                    side = -1
                else:
                    a, fa, fa_w = c, fc, fc
                    if side == 1:
                        fb_w *= 0.5
                    side = 1
            out_t[j] = b
        if out_t[j] < best_t:
            best_t = out_t[j]
            winner = j
    located = True
    certified = 1.0
    for j in range(n_fun):
        if (out_state[j] == _NEAR or out_state[j] == _BUDGET) and out_t[j] < best_t:
            best_t = out_t[j]
            winner = j
            located = False
        if out_state[j] != _CERTIFIED:
            certified = min(certified, out_certified[j])
    return evaluations, winner, best_t, located, min(certified, best_t), tau


# Scalars at the end of the packed float vector (see `_Kernel.pack`).
_F_COLUMN, _F_THR_C, _F_THR_S, _F_THR_FC, _F_LMIN, _F_LMAX, _F_TOL, _F_TCUT, _F_BUDGET, \
    _F_LOCATE = range(10)
_F_SCALARS = 10
FLAG_ACTIVE, FLAG_STRICT = 1, 2


@numba.njit(**_NBI)
def _nb_unpack(pts3, fvec, pair_points):
    m = (pts3.shape[0] - 1) // 2
    n_pairs = pair_points.shape[0]
    base = m + n_pairs
    return (m, n_pairs, pts3[:m], pts3[m:2 * m], pts3[2 * m], fvec[:m], fvec[m:base],
            fvec[base:])


@numba.njit(**_NB)
def _nb_entry_raw(x, pts3, fvec, pair_points, raw):
    """Packed entry (few arguments: numba's dispatch costs ~0.5 us per argument): the raw
    figures of one pose."""
    m, n_pairs, frame, local, axis, upper, radius_sum, sc = _nb_unpack(pts3, fvec, pair_points)
    _nb_raw(x, frame, local, upper, axis, sc[_F_COLUMN], pair_points, radius_sum, raw)


@numba.njit(**_NB)
def _nb_entry_motion(x0, x1, raw0, raw1, want_raw1, pts3, fvec, pair_points, flags, out_state,
                     out_f):
    """Packed entry: evaluate the end pose into raw1 if want_raw1, then `_nb_motion`.
    out_f (2, n_fun): first failing / reported t, proven prefix per figure."""
    m, n_pairs, frame, local, axis, upper, radius_sum, sc = _nb_unpack(pts3, fvec, pair_points)
    if want_raw1:
        _nb_raw(x1, frame, local, upper, axis, sc[_F_COLUMN], pair_points, radius_sum, raw1)
    n_fun = flags.shape[0]
    active = np.empty(n_fun, dtype=np.bool_)
    strict = np.empty(n_fun, dtype=np.bool_)
    for j in range(n_fun):
        active[j] = (flags[j] & FLAG_ACTIVE) != 0
        strict[j] = (flags[j] & FLAG_STRICT) != 0
    return _nb_motion(x0, x1, raw0, raw1, active, strict, frame, local, upper, axis,
                      sc[_F_COLUMN], pair_points, radius_sum, sc[_F_THR_C], sc[_F_THR_S],
                      sc[_F_THR_FC], sc[_F_LMIN], sc[_F_LMAX], sc[_F_TOL], sc[_F_TCUT],
                      int(sc[_F_BUDGET]), int(sc[_F_LOCATE]), out_state, out_f[0], out_f[1])


@dataclasses.dataclass(frozen=True, eq=False)
class _Kernel:
    """The numba kernels' packed arrays for one manipulator."""

    manipulator: Manipulator
    geo: _Geometry
    pts3: np.ndarray          # (2m + 1, 3): frame points, local anchors, u23
    fvec: np.ndarray          # upper (m), radius sums (P), then _F_SCALARS scalars (template)

    def pack(self, thr: SafetyThresholds, tol: float, budget: int) -> np.ndarray:
        """The float vector with thresholds, tolerance and budget filled in."""
        fvec = self.fvec.copy()
        sc = fvec[len(fvec) - _F_SCALARS:]
        sc[_F_COLUMN] = self.geo.column_length
        sc[_F_THR_C] = thr.clearance_min_m
        sc[_F_THR_S] = thr.sigma_min_threshold
        sc[_F_THR_FC] = thr.force_closure_margin_min
        sc[_F_LMIN] = self.manipulator.cable_length_min_m
        sc[_F_LMAX] = self.manipulator.cable_length_max_m
        sc[_F_TOL] = tol
        sc[_F_TCUT] = math.inf
        sc[_F_BUDGET] = budget
        sc[_F_LOCATE] = _LOCATE_ITERATIONS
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
    geo = _geometry(manipulator)
    pts3 = np.ascontiguousarray(np.vstack([geo.frame, geo.local, geo.axis[None]]))
    fvec = np.concatenate([geo.upper, geo.radius_sum, np.zeros(_F_SCALARS)])
    fvec[len(fvec) - _F_SCALARS + _F_COLUMN] = geo.column_length
    return _Kernel(manipulator, geo, pts3, fvec)


def _flags(geo: _Geometry, mask: np.ndarray) -> np.ndarray:
    return (mask * FLAG_ACTIVE + geo.strict * FLAG_STRICT).astype(np.int64)


@functools.lru_cache(maxsize=64)
def _compiled_setup(kern: _Kernel, thr: SafetyThresholds, tol: float, budget: int, criteria):
    """(flags, criteria, packed floats) of a compiled check; cached (all arguments are
    immutable), as building them costs more than a 1 kHz step's advancement."""
    mask, crit = _figure_mask(kern.geo, criteria)
    return _flags(kern.geo, mask), crit, kern.pack(thr, tol, budget)


def _check_motion_compiled(kern: _Kernel, x0, x1, thr, tol, flags, criteria, fvec,
                           raw0=None):
    """One compiled motion check; returns (MotionCheck, raw figures of the end pose)."""
    manip, geo = kern.manipulator, kern.geo
    evaluations = 1
    if raw0 is None:
        raw0 = kern.raw(x0)
        evaluations += 1
    stroke_t = _stroke_exit(manip, x0, x1) if 'limit' in criteria else None
    fvec[len(fvec) - _F_SCALARS + _F_TCUT] = math.inf if stroke_t is None else stroke_t
    n = geo.figure_count
    raw1 = np.empty(len(raw0))
    state = np.empty(n, dtype=np.int64)
    out_f = np.empty((2, n))
    spent, best_j, best_t, located, certified, tau = _nb_entry_motion(
        x0, x1, raw0, raw1, True, kern.pts3, fvec, geo.pair_points, flags, state, out_f)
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
    criterion = 'limit' if best_j == -2 else _KIND_CRITERION[geo.kind[best_j]]
    pose = x1.copy() if best_t >= 1.0 else (1.0 - best_t) * x0 + best_t * x1
    pairs, limits = _failure_details(manip, geo, thr, pose, criterion, tol, kern.raw(pose))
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
    x0 = _checked_pose(start_pose, 'start_pose')
    x1 = _checked_pose(end_pose, 'end_pose')
    tol = _checked_tolerance(tolerance)
    if compiled:
        kern = _kernel(manipulator)
        flags, crit, fvec = _compiled_setup(kern, thr, tol, int(budget),
                                            None if criteria is None else tuple(criteria))
        return _check_motion_compiled(kern, x0, x1, thr, tol, flags, crit, fvec.copy())[0]
    return _check_motion_numpy(manipulator, x0, x1, thr, tol, criteria, int(budget), report)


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
        self._tol = _checked_tolerance(tolerance)
        mask, self._criteria = _figure_mask(self._kern.geo, criteria)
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
        self._pose = _checked_pose(pose, 'pose')
        self._raw = self._kern.raw(self._pose)

    def check(self, end_pose, advance: bool = True) -> MotionCheck:
        """Check the motion from the last approved pose to end_pose; if safe and `advance`,
        end_pose becomes the new start."""
        if self._pose is None:
            raise RuntimeError('MotionChecker.check: no start pose; call reset(pose) first')
        x1 = _checked_pose(end_pose, 'end_pose')
        result, raw1 = _check_motion_compiled(self._kern, self._pose, x1, self._thr, self._tol,
                                              self._flags, self._criteria, self._fvec,
                                              raw0=self._raw)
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
    tol = _checked_tolerance(tolerance)
    poses = as_pose_batch(poses)
    if poses.ndim != 2 or len(poses) < 1:
        raise ValueError(f'poses: expected shape (n, 7) with n >= 1, got {poses.shape}')
    geo = _geometry(manipulator)
    mask, crit = _figure_mask(geo, criteria)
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
        pts = _points(geo, poses)
        ids = geo.pair_points
        eps = segment_distance(pts[:, ids[:, 0]], pts[:, ids[:, 1]], pts[:, ids[:, 2]],
                               pts[:, ids[:, 3]]) - geo.radius_sum - thr.clearance_min_m
        rates = np.stack([_bounds(geo, poses[k], poses[k + 1], tol).pair_rate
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
