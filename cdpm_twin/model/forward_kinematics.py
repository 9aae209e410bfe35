"""Forward kinematics: the 7-DOF pose X from measured cable lengths and the measured stroke.

The stroke s23 is taken as measured; the six platform coordinates [x, y, z, phi_x, phi_y,
phi_z] (m, rad; CS1, pose conventions of `pose`) are the nonlinear least-squares solution of
the cable-length residuals r(X) = l(X) - l_meas (m), by Gauss-Newton warm-started from the
last pose (doc/design.md §11). `forward_kinematics` solves one measurement with the compiled
kernel `fk_kernel.solve_one`, `solve_batch` is the batched numpy reference, `warm_up` compiles
or loads the kernel. Nothing is guessed: every result carries a status ('converged',
'inconsistent lengths', 'singular', 'did not converge', 'invalid input'; see
`ForwardKinematicsResult`).
"""
from __future__ import annotations

import dataclasses
import math
import weakref

import numpy as np

from ..kernels import fk_kernel
from ..kernels.numba_cache import compile_notice
from .kinematics import inverse_kinematics, jacobian_pose
from .manipulator import Manipulator
from .pose import POSE_SIZE
from .tolerances import (GRADIENT_TOLERANCE, INITIAL_DAMPING, MAX_DAMPING, MAX_ITERATIONS,
                         MIN_DAMPING, RESIDUAL_TOLERANCE_M, SINGULAR_SIGMA_MIN, STEP_RCOND,
                         STEP_TOLERANCE, STROKE_RANGE_TOLERANCE_M)

STATUS_CONVERGED = 'converged'
STATUS_DID_NOT_CONVERGE = 'did not converge'
STATUS_INCONSISTENT = 'inconsistent lengths'
STATUS_SINGULAR = 'singular'
STATUS_INVALID = 'invalid input'


@dataclasses.dataclass(frozen=True)
class ForwardKinematicsResult:
    """The pose from one set of measured lengths.

    pose: (7,) X (m, rad, m) in CS1; the last iterate even when not converged (NaN for
        invalid input) - use it only when `ok`.
    residual_rms_m, residual_max_m: RMS and max over cables of |l_meas - l(pose)|, m: the
        consistency figure (a slack or mis-zeroed cable shows here).
    residuals_m: (m,) l_meas - l(pose), m (which cable is off).
    sigma_min: smallest singular value of dl/dX (m x 6) at the pose: how well the lengths
        determine the pose (a length error e moves the pose by up to e / sigma_min).
    iterations: Gauss-Newton steps taken by the solve that gave `pose`.
    starts_tried: start poses solved from (1 for a warm start that converged).
    converged: the solver met STEP_TOLERANCE (independently of the residual).
    status: one of the STATUS_* strings; reason: one line with the figures behind it.
    """

    pose: np.ndarray
    residual_rms_m: float
    residual_max_m: float
    residuals_m: np.ndarray
    sigma_min: float
    iterations: int
    starts_tried: int
    converged: bool
    status: str
    reason: str

    @property
    def ok(self) -> bool:
        """The pose is the (locally unique) pose of the lengths to the tolerances."""
        return self.status == STATUS_CONVERGED


@dataclasses.dataclass(frozen=True)
class BatchSolve:
    """Gauss-Newton from one start per row, shape (n, ...): see `solve_batch`."""

    poses: np.ndarray          # (n, 7)
    residuals_m: np.ndarray    # (n, m) l_meas - l(pose)
    sigma_min: np.ndarray      # (n,)
    iterations: np.ndarray     # (n,) int
    converged: np.ndarray      # (n,) bool: the step fell below STEP_TOLERANCE
    stagnated: np.ndarray      # (n,) bool: the line search found no decrease

    @property
    def residual_max_m(self) -> np.ndarray:
        return np.max(np.abs(self.residuals_m), axis=-1)

    @property
    def residual_rms_m(self) -> np.ndarray:
        return np.sqrt(np.mean(self.residuals_m ** 2, axis=-1))


def _lengths_and_jacobian(manipulator: Manipulator, poses: np.ndarray):
    """l (n, m) and dl/dX[:, :6] (n, m, 6) at poses (n, 7)."""
    kin = inverse_kinematics(manipulator, poses)
    m = manipulator.cable_count
    return kin.cable_lengths_m, jacobian_pose(manipulator, kin)[:, :m, :6]


def _svd(jac: np.ndarray, residual: np.ndarray):
    """SVD pieces of the linearised problem jac dx = -residual: U^T r (n, 6), s (n, 6) with
    singular values below STEP_RCOND * s_max zeroed, Vt (n, 6, 6)."""
    u, s, vt = np.linalg.svd(jac, full_matrices=False)          # (n,m,6) (n,6) (n,6,6)
    s = np.where(s > STEP_RCOND * s[:, :1], s, 0.0)
    return np.einsum('nmk,nm->nk', u, residual), s, vt


def _damped_step(coeff, s, vt, mu):
    """Levenberg step dx (n, 6) = -V diag(s / (s^2 + mu s_max^2)) U^T r; mu = 0 is the
    minimum-norm Gauss-Newton step."""
    lam = mu[:, None] * s[:, :1] ** 2
    denom = s ** 2 + lam
    gain = np.where(denom > 0, s / np.where(denom > 0, denom, 1.0), 0.0)
    return -np.einsum('nkj,nk->nj', vt, gain * coeff)


def solve_batch(manipulator: Manipulator, lengths_m, strokes_m, starts,
                max_iterations: int = MAX_ITERATIONS) -> BatchSolve:
    """Levenberg-Marquardt for n rows at once, no input checks (see `forward_kinematics`).

    lengths_m: (n, m) measured cable lengths, m. strokes_m: (n,) measured s23, m.
    starts: (n, 7) start poses (their s23 is replaced by strokes_m).

    Each iteration: at the current pose, stop if the Gauss-Newton step is at most
    STEP_TOLERANCE in every coordinate (the step is then applied: the pose is exact to its
    square) or the pose is stationary (GRADIENT_TOLERANCE); else try the damped step, and
    raise the damping until the sum of squares drops (then lower it by the gain ratio).
    Damping above MAX_DAMPING without a drop is stagnation.
    """
    lengths_m = np.asarray(lengths_m, dtype=float)
    poses = np.array(starts, dtype=float, copy=True)
    n = poses.shape[0]
    poses[:, 6] = strokes_m
    iterations = np.zeros(n, dtype=int)
    converged = np.zeros(n, dtype=bool)
    stagnated = np.zeros(n, dtype=bool)
    sigma_min = np.full(n, np.nan)
    residuals = np.empty_like(lengths_m)
    mu_all = np.full(n, INITIAL_DAMPING)
    nu_all = np.full(n, 2.0)             # growth factor of the damping after a failed step
    active = np.arange(n)
    lengths, jac = _lengths_and_jacobian(manipulator, poses)
    res = lengths - lengths_m
    while active.size:
        coeff, s, vt = _svd(jac, res)
        sigma_min[active] = s[:, -1]
        residuals[active] = -res         # l_meas - l(X)
        gn_step = _damped_step(coeff, s, vt, np.zeros(active.size))
        small = np.max(np.abs(gn_step), axis=-1) <= STEP_TOLERANCE
        # stationary: the residual is orthogonal to the range of J (cosine of the angle)
        norm_r = np.linalg.norm(res, axis=-1)
        gradient = np.linalg.norm(s * coeff, axis=-1)
        stationary = gradient <= GRADIENT_TOLERANCE * s[:, 0] * norm_r
        if small.any():                  # the last, tiny step: square the error away
            rows = active[small]
            poses[rows, :6] += gn_step[small]
            residuals[rows] = lengths_m[rows] - inverse_kinematics(
                manipulator, poses[rows]).cable_lengths_m
        done = small | stationary
        converged[active[done]] = True
        done |= iterations[active] >= max_iterations
        keep = ~done
        active, coeff, s, vt, res = active[keep], coeff[keep], s[keep], vt[keep], res[keep]
        if not active.size:
            break
        cost = np.einsum('nm,nm->n', res, res)
        mu, nu = mu_all[active], nu_all[active]
        pending = np.arange(active.size)
        accepted = np.zeros(active.size, dtype=bool)
        while pending.size:
            rows = active[pending]
            c, sv = coeff[pending], s[pending]
            lam = mu[pending, None] * sv[:, :1] ** 2
            denom = sv ** 2 + lam
            z = -np.where(denom > 0, sv / np.where(denom > 0, denom, 1.0), 0.0) * c
            trial = poses[rows].copy()
            trial[:, :6] += np.einsum('nkj,nk->nj', vt[pending], z)
            trial_res = inverse_kinematics(manipulator, trial).cable_lengths_m - lengths_m[rows]
            actual = cost[pending] - np.einsum('nm,nm->n', trial_res, trial_res)
            # the reduction the linear model predicts: |c|^2 - |c + s z|^2 (U basis)
            predicted = np.sum(c ** 2 - (c + sv * z) ** 2, axis=-1)
            better = actual > 0
            good = pending[better]
            poses[rows[better]] = trial[better]
            accepted[good] = True
            # Nielsen's update: a gain ratio rho near 1 lowers the damping up to threefold,
            # one near 0 raises it (no tenfold see-saw between overshooting and creeping)
            rho = actual[better] / np.maximum(predicted[better], np.finfo(float).tiny)
            mu[good] = np.maximum(mu[good] * np.maximum(1 / 3, 1 - (2 * rho - 1) ** 3),
                                  MIN_DAMPING)
            nu[good] = 2.0
            pending = pending[~better]
            mu[pending] *= nu[pending]
            nu[pending] *= 2.0
            give_up = mu[pending] > MAX_DAMPING
            stagnated[active[pending[give_up]]] = True
            pending = pending[~give_up]
        nu_all[active] = nu
        mu_all[active] = mu
        active = active[accepted]
        iterations[active] += 1
        if active.size:
            lengths, jac = _lengths_and_jacobian(manipulator, poses[active])
            res = lengths - lengths_m[active]
    poses[:, 3:6] = canonical_angles(poses[:, 3:6])
    return BatchSolve(poses=poses, residuals_m=residuals, sigma_min=sigma_min,
                      iterations=iterations, converged=converged, stagnated=stagnated)


def _wrap(angles: np.ndarray) -> np.ndarray:
    return np.mod(angles + np.pi, 2 * np.pi) - np.pi


def canonical_angles(phi: np.ndarray) -> np.ndarray:
    """The same rotation R = Rx Ry Rz (..., 3) with phi_y in [-pi/2, pi/2] and phi_x, phi_z in
    [-pi, pi) (rad), the range `pose.quaternion_to_euler_xyz` returns: a solve may cross to
    the twin representation (phi_x + pi, pi - phi_y, phi_z + pi) of the same rotation."""
    phi = _wrap(np.asarray(phi, dtype=float))
    flip = np.abs(phi[..., 1]) > np.pi / 2
    out = phi.copy()
    out[..., 0] = np.where(flip, phi[..., 0] + np.pi, phi[..., 0])
    out[..., 1] = np.where(flip, np.copysign(np.pi, phi[..., 1]) - phi[..., 1], phi[..., 1])
    out[..., 2] = np.where(flip, phi[..., 2] + np.pi, phi[..., 2])
    return _wrap(out)


def fallback_starts(manipulator: Manipulator, stroke_m: float) -> np.ndarray:
    """Start poses (3, 7) when there is no last pose: level (zero angles) at the centre of the
    frame points' footprint, at 1/4, 1/2 and 3/4 of the height from the floor (z = min(0,
    lowest frame point)) to the highest frame point, with the stroke `stroke_m`, CS1."""
    lo = manipulator.frame_points_m.min(axis=0)
    hi = manipulator.frame_points_m.max(axis=0)
    floor = min(0.0, float(lo[2]))
    starts = np.zeros((3, POSE_SIZE))
    starts[:, 0:2] = 0.5 * (lo[:2] + hi[:2])
    starts[:, 2] = floor + np.array([0.25, 0.5, 0.75]) * (hi[2] - floor)
    starts[:, 6] = stroke_m
    return starts


def _invalid(manipulator: Manipulator, reason: str) -> ForwardKinematicsResult:
    m = manipulator.cable_count
    return ForwardKinematicsResult(
        pose=np.full(POSE_SIZE, np.nan), residual_rms_m=np.nan, residual_max_m=np.nan,
        residuals_m=np.full(m, np.nan), sigma_min=np.nan, iterations=0, starts_tried=0,
        converged=False, status=STATUS_INVALID, reason=f'{STATUS_INVALID}: {reason}')


def _check_input(manipulator: Manipulator, lengths_m, stroke_m, start):
    """(lengths (m,), stroke, start (7,) or None) or a reason string. The arrays are fresh
    contiguous float64 copies (what the kernel takes)."""
    m = manipulator.cable_count
    try:
        lengths = np.array(lengths_m, dtype=float).reshape(-1)
        stroke = float(stroke_m)
    except (TypeError, ValueError) as error:
        return f'not numeric ({error})'
    if lengths.size != m:
        return f'expected {m} cable lengths, got {lengths.size}'
    # one pass in Python for the usual all-good case (numpy's per-call cost dominates on 8
    # values); the reasons below find the first bad one
    if not all(0.0 < value < math.inf for value in lengths.tolist()):
        if not np.all(np.isfinite(lengths)):
            return (f'cable length {int(np.flatnonzero(~np.isfinite(lengths))[0]) + 1} is '
                    f'not finite')
        k = int(np.flatnonzero(lengths <= 0)[0])
        return f'cable length {k + 1} is {float(lengths[k])!r} m (must be > 0)'
    if not math.isfinite(stroke):
        return f'stroke {stroke!r} is not finite'
    low = manipulator.stroke_min_m - STROKE_RANGE_TOLERANCE_M
    high = manipulator.stroke_max_m + STROKE_RANGE_TOLERANCE_M
    if not low <= stroke <= high:
        return (f'stroke {stroke:.6g} m outside [{manipulator.stroke_min_m:g}, '
                f'{manipulator.stroke_max_m:g}] m by more than {STROKE_RANGE_TOLERANCE_M:g} m')
    if start is not None:
        try:
            start = np.array(start, dtype=float).reshape(-1)
        except (TypeError, ValueError) as error:
            return f'start pose not numeric ({error})'
        if start.size != POSE_SIZE or not all(math.isfinite(v) for v in start.tolist()):
            return f'start pose must be {POSE_SIZE} finite values'
    return lengths, stroke, start


def forward_kinematics(manipulator: Manipulator, lengths_m, stroke_m, start=None,
                       residual_tolerance_m: float = RESIDUAL_TOLERANCE_M,
                       max_iterations: int = MAX_ITERATIONS) -> ForwardKinematicsResult:
    """The pose X (7,) of measured cable lengths (m,) [m] and the measured stroke s23 [m].

    start: the last pose (7,) to warm-start from (its s23 is ignored), or None. If it is None,
    or the solve from it does not end 'converged', the solver also starts from
    `fallback_starts` and keeps the solution with the smallest residual.
    residual_tolerance_m: largest |l_meas - l(X)| [m] of a consistent solution.

    Each start is solved by the compiled single-start kernel (`fk_kernel.solve_one`, the
    algorithm of `solve_batch` to ~1e-14 for consistent lengths; ~60 us per warm-started call,
    ~20 us of it the kernel, against ~3.6 ms through the batched numpy path; bench row 7);
    fewer than 6 cables take `solve_batch`. The first call in a process compiles the kernel
    (~10 s once per machine and source version, then a ~0.2-0.6 s cache load): call
    `warm_up` where that must not happen in a time-critical thread.
    """
    return _forward_kinematics(manipulator, lengths_m, stroke_m, start, residual_tolerance_m,
                               max_iterations, _solve_start)


def _forward_kinematics(manipulator, lengths_m, stroke_m, start, residual_tolerance_m,
                        max_iterations, solve_start) -> ForwardKinematicsResult:
    """`forward_kinematics` with each start solved by `solve_start` (`_solve_start`, or the
    numpy reference `_solve_start_numpy` for the tests and the benchmark)."""
    checked = _check_input(manipulator, lengths_m, stroke_m, start)
    if isinstance(checked, str):
        return _invalid(manipulator, checked)
    lengths, stroke, start = checked
    tried = 0
    best = None
    for warm in (True, False):
        if warm:
            if start is None:
                continue
            starts = start[None]
        else:
            starts = fallback_starts(manipulator, stroke)
        solves = [solve_start(manipulator, lengths, stroke, row, max_iterations)
                  for row in starts]
        tried += len(starts)
        # prefer converged solves, then the smallest residual; of unconverged ones the first
        # (the batched path's score, 1e300 + rms, cannot tell their residuals apart)
        chosen = min(solves, key=lambda solve: (0, solve[6]) if solve[4] else (1, 0.0))
        candidate = _result_of(*chosen, tried, residual_tolerance_m)
        if best is None or _better(candidate, best):
            best = candidate
        if best.status == STATUS_CONVERGED:
            break
    if best.starts_tried != tried:
        best = dataclasses.replace(best, starts_tried=tried)
    return best


# per manipulator: its frame points and the stroke's shift of the anchors, as the kernel
# takes them (contiguous, writable float64: one compiled signature for every caller)
_KERNEL_ARRAYS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _kernel_arrays(manipulator: Manipulator):
    arrays = _KERNEL_ARRAYS.get(manipulator)
    if arrays is None:
        frame = np.array(manipulator.frame_points_m, dtype=np.float64, order='C')
        local = np.array(manipulator.anchors_local_m, dtype=np.float64, order='C')
        shift = np.array(manipulator.prismatic_axis * manipulator.upper_mask[:, None],
                         dtype=np.float64, order='C')
        arrays = _KERNEL_ARRAYS[manipulator] = (frame, local, shift)
    return arrays


def _solve_start(manipulator: Manipulator, lengths: np.ndarray, stroke: float,
                 start: np.ndarray, max_iterations: int):
    """One start (7,) solved: (pose (7,), residuals (m,) l_meas - l [m], sigma_min,
    iterations, converged, stagnated, residual rms [m], residual max [m], index of the cable
    with the largest |residual|). lengths and start are contiguous float64 arrays
    (`_check_input` makes them so)."""
    if manipulator.cable_count < 6:          # the kernel indexes six singular values
        return _solve_start_numpy(manipulator, lengths, stroke, start, max_iterations)
    frame, local, shift = _kernel_arrays(manipulator)
    pose = np.empty(POSE_SIZE)
    residuals = np.empty(lengths.size)
    if _KERNEL_READY:
        figures = fk_kernel.solve_one(frame, local, shift, stroke, lengths, start,
                                      int(max_iterations), _TOLERANCES, pose, residuals)
    else:
        figures = _first_call(frame, local, shift, stroke, lengths, start,
                              int(max_iterations), _TOLERANCES, pose, residuals)
    its, converged, stagnated, sigma, rms, worst, cable = figures
    return pose, residuals, sigma, its, converged, stagnated, rms, worst, cable


def _solve_start_numpy(manipulator: Manipulator, lengths: np.ndarray, stroke: float,
                       start: np.ndarray, max_iterations: int):
    """`_solve_start` by `solve_batch` (the numpy reference; the tests compare the two)."""
    solve = solve_batch(manipulator, lengths[None], np.array([stroke]), start[None],
                        max_iterations)
    return (solve.poses[0], solve.residuals_m[0], float(solve.sigma_min[0]),
            int(solve.iterations[0]), bool(solve.converged[0]), bool(solve.stagnated[0]),
            float(solve.residual_rms_m[0]), float(solve.residual_max_m[0]),
            int(np.argmax(np.abs(solve.residuals_m[0]))))


_TOLERANCES = np.array([STEP_TOLERANCE, GRADIENT_TOLERANCE, STEP_RCOND, INITIAL_DAMPING,
                        MIN_DAMPING, MAX_DAMPING])
_KERNEL_READY = False


def _first_call(*args):
    """The kernel's first call in this process: compiles it when its cache is cold (a few
    seconds, said on stderr) or loads it."""
    global _KERNEL_READY
    with compile_notice(fk_kernel.solve_one, fk_kernel.__file__,
                        'the forward-kinematics kernel', 'a few seconds'):
        figures = fk_kernel.solve_one(*args)
    _KERNEL_READY = True
    return figures


def warm_up() -> float:
    """Compile (or load from the cache) the forward-kinematics kernel; seconds it took."""
    import time
    from .manipulator import thesis_manipulator
    began = time.perf_counter()
    manipulator = thesis_manipulator()
    pose = np.array([5.0, 5.0, 4.5, 0.0, 0.0, 0.0, 3.0])
    lengths = inverse_kinematics(manipulator, pose).cable_lengths_m
    forward_kinematics(manipulator, lengths, pose[6], pose)
    return time.perf_counter() - began


def _better(a: ForwardKinematicsResult, b: ForwardKinematicsResult) -> bool:
    if a.converged != b.converged:
        return a.converged
    return a.residual_rms_m < b.residual_rms_m          # the least-squares objective


def _result_of(pose, residuals, sigma, its, converged, stagnated, rms, worst, cable, tried,
               tolerance) -> ForwardKinematicsResult:
    """The result and its status for one solve (pose (7,), residuals (m,) l_meas - l, m;
    cable: index of the largest |residual|)."""
    figures = (f'residual max {worst:.3g} m (cable {cable + 1}), '
               f'rms {rms:.3g} m, sigma_min {sigma:.3g}, {its} iterations')
    if not converged:
        why = ('no step reduced the residual (stagnation)' if stagnated
               else f'iteration cap {its} reached')
        status, reason = STATUS_DID_NOT_CONVERGE, f'{STATUS_DID_NOT_CONVERGE}: {why}; {figures}'
    elif worst > tolerance:
        status = STATUS_INCONSISTENT
        reason = (f'{STATUS_INCONSISTENT}: no pose reproduces the lengths to {tolerance:g} m '
                  f'(slack or mis-zeroed cable, or unreachable lengths); {figures}')
    elif sigma < SINGULAR_SIGMA_MIN:
        status = STATUS_SINGULAR
        reason = (f'{STATUS_SINGULAR}: the lengths do not determine the pose '
                  f'(sigma_min below {SINGULAR_SIGMA_MIN:g}); {figures}')
    else:
        status, reason = STATUS_CONVERGED, f'{STATUS_CONVERGED}: {figures}'
    return ForwardKinematicsResult(
        pose=pose, residual_rms_m=rms, residual_max_m=worst, residuals_m=residuals,
        sigma_min=sigma, iterations=its, starts_tried=tried, converged=converged,
        status=status, reason=reason)
