"""The rate bounds of one motion step and the certified steps they give (numpy reference).

For the straight line X(t) = (1 - t) X0 + t X1, t in [0, 1] (X = [x, y, z, phi_x, phi_y,
phi_z, s23], m and rad; points in CS1): `MotionGeometry` (the pose-independent arrays of a
manipulator, its figures and capsules), `step_rate_bounds` (bounds on every point's speed,
on |dJ/dt|, |dA/dt| and their second derivatives), and the certified steps of the Jacobian
and force-closure figures. The compiled copies are in `kernels.motion_figures`. Derivation:
doc/design.md §8.
"""
from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np

from ..kernels.motion_layout import (KIND_COLLISION, KIND_FORCE_CLOSURE, KIND_JACOBIAN,
                                     KIND_LENGTH_MAX, KIND_LENGTH_MIN, LENGTH_FRACTION)
from ..model.collision import collision_model
from ..model.manipulator import Manipulator
from ..model.pose import euler_rate_matrix, rotation_matrix
from ..model.tolerances import MOTION_TOLERANCE as DEFAULT_TOLERANCE
from ..model.tolerances import RANK_TOLERANCE

__all__ = ['MotionGeometry', 'StepRateBounds', 'motion_geometry', 'step_rate_bounds']


# ----------------------------------------------------------------------------------------
# Geometry of a manipulator (cached)
# ----------------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True, eq=False)
class MotionGeometry:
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
def motion_geometry(manipulator: Manipulator) -> MotionGeometry:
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
    return MotionGeometry(
        m=m, frame=np.ascontiguousarray(manipulator.frame_points_m, dtype=float),
        local=np.ascontiguousarray(manipulator.anchors_local_m, dtype=float),
        upper=manipulator.upper_mask.astype(float),
        axis=np.ascontiguousarray(manipulator.prismatic_axis, dtype=float),
        column_length=float(manipulator.column_length_m), cap_points=cap_points,
        pair_first=first, pair_second=second, pair_points=np.ascontiguousarray(pair_points),
        radius_sum=np.ascontiguousarray(model.pair_radius_sum_m, dtype=float),
        pair_names=model.pair_names, kind=kind.astype(np.int64), item=item.astype(np.int64),
        strict=strict)


def capsule_points(geo: MotionGeometry, poses: np.ndarray) -> np.ndarray:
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
    geo = motion_geometry(manipulator)
    x0 = np.asarray(start_pose, dtype=float)
    x1 = np.asarray(end_pose, dtype=float)
    return rate_bounds(geo, x0, x1, tolerance)


def rate_bounds(geo: MotionGeometry, x0: np.ndarray, x1: np.ndarray, tol: float) -> StepRateBounds:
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


def divide_or_inf(f, rate):
    """f / rate with f / 0 = inf (a figure that cannot change)."""
    rate = np.asarray(rate, dtype=float)
    with np.errstate(divide='ignore', invalid='ignore'):
        return np.where(rate > 0, f / np.where(rate > 0, rate, 1.0), np.inf)


def matrix_rates(geo: MotionGeometry, b: StepRateBounds, lengths: np.ndarray):
    """For cable lengths (n, m) at the current t: the step cap that keeps L_i >= 0.9 L_i, and
    within it bounds on ||dJ/dt||_F, ||dA/dt||_F, ||d2J/dt2||_F, ||d2A/dt2||_F: (n,) each."""
    vb = b.anchor_speed
    with np.errstate(divide='ignore', invalid='ignore'):
        cap = np.min(divide_or_inf((1.0 - LENGTH_FRACTION) * lengths, vb), axis=-1)
        low = LENGTH_FRACTION * lengths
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


def fc_lipschitz_step(f, nu, sigma6, sigma1, rate_a, cap):
    """First-order certified step of the force-closure figure f = margin - threshold > 0."""
    x_margin = f * nu * sigma6 / (1.0 + f * (1.0 + nu))
    x_rank = (sigma6 - RANK_TOLERANCE * sigma1) / (1.0 + RANK_TOLERANCE)
    x = np.maximum(np.minimum(x_margin, x_rank), 0.0)
    return np.minimum(cap, divide_or_inf(x, rate_a))


def quadratic_step(value, slope, curvature):
    """Largest d >= 0 with value + slope d - curvature d^2 / 2 >= 0 (value > 0), elementwise;
    0 where the data are not usable."""
    with np.errstate(divide='ignore', invalid='ignore', over='ignore'):
        root = (slope + np.sqrt(slope * slope + 2.0 * curvature * value)) / curvature
        linear = np.where(slope < 0, -value / np.where(slope < 0, slope, -1.0), np.inf)
        d = np.where(curvature > 0, root, linear)
    return np.where((value > 0) & np.isfinite(slope) & (d > 0), d, 0.0)


def exact_rates(geo: MotionGeometry, b: StepRateBounds, poses, kin):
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


def jacobian_steps(f, thr_s, jac, j_dot, cap, rate_j, acc_j):
    """Certified (forward, backward) steps of f = sigma_min(J) - thr_s > 0, (n,) each: the
    larger of the Weyl step f / rate_j and the second-order step on lambda = sigma_min^2
    (exact d lambda/dt = 2 sigma u^T J' v, curvature bound ||H''|| + 2 ||H'||^2 / gap of
    H = J^T J over the step, valid while the gap stays positive)."""
    lip = np.minimum(cap, divide_or_inf(f, rate_j))
    u_mat, sv, vh = np.linalg.svd(jac)
    s1, s2, top = sv[:, -1], sv[:, -2], sv[:, 0]
    u1, v1 = u_mat[:, :, sv.shape[1] - 1], vh[:, -1, :]
    lam_dot = 2.0 * s1 * np.einsum('ni,nij,nj->n', u1, j_dot, v1)
    with np.errstate(divide='ignore', invalid='ignore'):
        d0 = np.minimum(cap, divide_or_inf(s2 - s1, 4.0 * rate_j))
        grow = rate_j * d0
        gap = (s2 - grow) ** 2 - (s1 + grow) ** 2
        norm = top + grow
        h_dot = 2.0 * norm * rate_j
        h_acc = 2.0 * norm * acc_j + 2.0 * rate_j ** 2
        curvature = h_acc + 2.0 * h_dot ** 2 / gap
    target = max(thr_s, 0.0)
    value = s1 ** 2 - target ** 2
    ok = (gap > 0) & np.isfinite(curvature)
    fwd = np.where(ok, np.minimum(d0, quadratic_step(value, lam_dot, curvature)), 0.0)
    bwd = np.where(ok, np.minimum(d0, quadratic_step(value, -lam_dot, curvature)), 0.0)
    positive = f > 0
    return (np.where(positive, np.maximum(lip, fwd), 0.0),
            np.where(positive, np.maximum(lip, bwd), 0.0))


def force_closure_steps(f, thr_fc, amat, a_dot, cap, rate_a, acc_a):
    """Certified (forward, backward) steps of f = margin - thr_fc > 0, (n,) each: the larger
    of the first-order step (`fc_lipschitz_step`) and, for a 2-D null space, a second-order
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
    lip = np.where(f > 0, fc_lipschitz_step(f, nu, s6, s1, rate_a, cap), 0.0)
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
        d0 = np.minimum(cap, divide_or_inf(nu * s6, 4.0 * rate_a))
        # keep the numerical rank at 6 (sigma_6 / sigma_1 > 1e-9) on the interval
        d0 = np.minimum(d0, 0.5 * divide_or_inf(s6 - RANK_TOLERANCE * s1,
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
    fwd = np.min(quadratic_step(value, g_dot, curvature), axis=-1)
    bwd = np.min(quadratic_step(value, -g_dot, curvature), axis=-1)
    fwd = np.where(ok, np.minimum(d0, fwd), 0.0)
    bwd = np.where(ok, np.minimum(d0, bwd), 0.0)
    return np.maximum(lip, fwd), np.maximum(lip, bwd)
