"""numba kernel of the forward-kinematics solve from ONE start (the single-pose fast path of
`forward_kinematics.forward_kinematics`).

The same Levenberg-Marquardt as `forward_kinematics.solve_batch` (the numpy reference, which
the tests hold it to at 1e-12): SVD of the m x 6 dl/dX, Gauss-Newton step test, Nielsen
damping, and the accepted trial's kinematics reused for the next Jacobian. What it avoids is
the cost of small calls: on the 2-core target one 8x6 SVD takes ~40 us through numpy.linalg
and ~14 us through numba's LAPACK binding (workspace query, copies), against ~2 us for the
one-sided Jacobi SVD here (`_svd`), which is also the more accurate (singular values to high
relative accuracy, so a near-zero sigma_min is not round-off of sigma_max).

Frames and units: CS1, m, rad; pose conventions of `pose` (R = Rx Ry Rz). Cached on disk
keyed on this file's sources (`numba_cache`); the cold compile takes a few seconds.
"""
from __future__ import annotations

import math

import numba
import numpy as np

from ..model.tolerances import FK_JACOBI_MAX_SWEEPS, FLOAT64_EPS, FLOAT64_TINY

_JIT = dict(cache=True, fastmath=False, error_model='numpy', nogil=True)


@numba.njit(**_JIT)
def _svd(a, w, u, s, v, warm):
    """Thin SVD a (m, n) = u diag(s) v^T by one-sided Jacobi (Hestenes), m >= n: s (n,)
    descending; u (m, n) (a column of a zero singular value is zero); v (n, n). w (m, n) is
    scratch. Columns of w = a v are rotated pairwise until every pair is orthogonal to
    working precision. warm: v holds the right singular vectors of a nearby matrix (the
    last iterate's Jacobian) to start from: w = a v is then nearly orthogonal already and
    one or two sweeps finish it, instead of ~6 from v = I."""
    m, n = a.shape
    if warm:
        for i in range(m):
            for j in range(n):
                acc = 0.0
                for k in range(n):
                    acc += a[i, k] * v[k, j]
                w[i, j] = acc
    else:
        for i in range(m):
            for j in range(n):
                w[i, j] = a[i, j]
        for i in range(n):
            for j in range(n):
                v[i, j] = 1.0 if i == j else 0.0
    for _sweep in range(FK_JACOBI_MAX_SWEEPS):
        rotated = False
        for p in range(n - 1):
            for q in range(p + 1, n):
                alpha, beta, gamma = 0.0, 0.0, 0.0
                for i in range(m):
                    alpha += w[i, p] * w[i, p]
                    beta += w[i, q] * w[i, q]
                    gamma += w[i, p] * w[i, q]
                if gamma == 0.0 or abs(gamma) <= FLOAT64_EPS * math.sqrt(alpha * beta):
                    continue
                rotated = True
                zeta = (beta - alpha) / (2.0 * gamma)
                t = math.copysign(1.0, zeta) / (abs(zeta) + math.sqrt(1.0 + zeta * zeta))
                c = 1.0 / math.sqrt(1.0 + t * t)
                sn = c * t
                for i in range(m):
                    wp, wq = w[i, p], w[i, q]
                    w[i, p] = c * wp - sn * wq
                    w[i, q] = sn * wp + c * wq
                for i in range(n):
                    vp, vq = v[i, p], v[i, q]
                    v[i, p] = c * vp - sn * vq
                    v[i, q] = sn * vp + c * vq
        if not rotated:
            break
    norms = np.empty(n)
    for j in range(n):
        acc = 0.0
        for i in range(m):
            acc += w[i, j] * w[i, j]
        norms[j] = math.sqrt(acc)
    order = np.arange(n)              # descending, ties in column order (insertion sort)
    for k in range(1, n):
        j = order[k]
        i = k
        while i > 0 and norms[order[i - 1]] < norms[j]:
            order[i] = order[i - 1]
            i -= 1
        order[i] = j
    v_sorted = v.copy()
    for k in range(n):
        j = order[k]
        s[k] = norms[j]
        for i in range(m):
            u[i, k] = w[i, j] / norms[j] if norms[j] > 0 else 0.0
        for i in range(n):
            v[i, k] = v_sorted[i, j]


@numba.njit(**_JIT)
def _kinematics(frame, local, x, lengths, jac, want_jac):
    """Cable lengths (m,) [m] at the pose x (6,) = [x, y, z, phi_x, phi_y, phi_z] (m, rad) of
    anchors `local` (m, 3) in CS2 at the measured stroke, frame points `frame` (m, 3) in CS1;
    with want_jac also dl/dX (m, 6) = -[u_i, (b_i x u_i) E(phi)] (kinematics.jacobian_pose)."""
    cx, cy, cz = math.cos(x[3]), math.cos(x[4]), math.cos(x[5])
    sx, sy, sz = math.sin(x[3]), math.sin(x[4]), math.sin(x[5])
    r00, r01, r02 = cy * cz, -cy * sz, sy
    r10, r11, r12 = cx * sz + sx * sy * cz, cx * cz - sx * sy * sz, -sx * cy
    r20, r21, r22 = sx * sz - cx * sy * cz, sx * cz + cx * sy * sz, cx * cy
    # E(phi): omega = E phi_dot (pose.euler_rate_matrix), columns e_x, Rx e_y, Rx Ry e_z
    e11, e21 = cx, sx
    e02, e12, e22 = sy, -sx * cy, cx * cy
    for i in range(frame.shape[0]):
        px, py, pz = local[i, 0], local[i, 1], local[i, 2]
        bx = r00 * px + r01 * py + r02 * pz           # b_i = R r_i, CS1
        by = r10 * px + r11 * py + r12 * pz
        bz = r20 * px + r21 * py + r22 * pz
        c0 = frame[i, 0] - (x[0] + bx)                # c_i = A_i - B_i
        c1 = frame[i, 1] - (x[1] + by)
        c2 = frame[i, 2] - (x[2] + bz)
        length = math.sqrt(c0 * c0 + c1 * c1 + c2 * c2)
        lengths[i] = length
        if not want_jac:
            continue
        if length > 0:
            u0, u1, u2 = c0 / length, c1 / length, c2 / length
        else:                                          # no direction: a zero row (as numpy)
            u0, u1, u2 = 0.0, 0.0, 0.0
        w0 = by * u2 - bz * u1                         # b_i x u_i
        w1 = bz * u0 - bx * u2
        w2 = bx * u1 - by * u0
        jac[i, 0] = -u0
        jac[i, 1] = -u1
        jac[i, 2] = -u2
        jac[i, 3] = -w0
        jac[i, 4] = -(w1 * e11 + w2 * e21)
        jac[i, 5] = -(w0 * e02 + w1 * e12 + w2 * e22)


@numba.njit(**_JIT)
def _wrap(angle):
    return (angle + math.pi) % (2 * math.pi) - math.pi


@numba.njit(**_JIT)
def solve_one(frame, local, shift, stroke, measured, start, max_iterations, tolerances,
              pose, residuals):
    """Levenberg-Marquardt from one start; see `forward_kinematics.solve_batch`.

    frame (m, 3) A_i in CS1; local (m, 3) anchors r_i in their bodies' frames and shift
    (m, 3) u23 for body-3 anchors, 0 else (so b_i = local + stroke shift in CS2, eq. 3.1.7);
    stroke s23 (m); measured (m,) cable lengths (m); start (>= 6,) [x y z phi_x phi_y phi_z]
    (m, rad); tolerances (step, gradient, step rcond, initial, min and max damping) as in
    `forward_kinematics`. Writes pose (7,) (angles canonical, as
    `forward_kinematics.canonical_angles`; s23 = stroke) and residuals (m,) = l_meas -
    l(pose) (m). Returns (iterations, converged, stagnated, sigma_min, residual rms (m),
    residual max (m), index of the cable with the largest |residual|).
    """
    step_tolerance, gradient_tolerance, step_rcond = tolerances[0], tolerances[1], tolerances[2]
    mu, min_damping, max_damping = tolerances[3], tolerances[4], tolerances[5]
    nu = 2.0
    m = frame.shape[0]
    anchors = np.empty((m, 3))
    for i in range(m):
        for j in range(3):
            anchors[i, j] = local[i, j] + stroke * shift[i, j]
    x = np.empty(6)
    for k in range(6):
        x[k] = start[k]
    lengths, jac = np.empty(m), np.empty((m, 6))
    trial_lengths, trial_jac = np.empty(m), np.empty((m, 6))
    res, trial = np.empty(m), np.empty(6)
    scratch, u, s, v = np.empty((m, 6)), np.empty((m, 6)), np.empty(6), np.empty((6, 6))
    coeff, z, step = np.empty(6), np.empty(6), np.empty(6)
    _kinematics(frame, anchors, x, lengths, jac, True)
    for i in range(m):
        res[i] = lengths[i] - measured[i]
    iterations = 0
    converged = False
    stagnated = False
    sigma_min = np.nan
    while True:
        _svd(jac, scratch, u, s, v, iterations > 0)
        s0 = s[0]
        for k in range(6):
            if not s[k] > step_rcond * s0:
                s[k] = 0.0
            acc = 0.0
            for i in range(m):
                acc += u[i, k] * res[i]
            coeff[k] = acc                        # U^T r
        sigma_min = s[5]
        for i in range(m):
            residuals[i] = -res[i]
        # the Gauss-Newton (minimum-norm) step: the damped step below with mu = 0
        largest, gradient, cost = 0.0, 0.0, 0.0
        for k in range(6):
            denom = s[k] ** 2
            z[k] = -(s[k] / denom if denom > 0 else 0.0) * coeff[k]
            gradient += (s[k] * coeff[k]) ** 2
        for j in range(6):
            acc = 0.0
            for k in range(6):
                acc += v[j, k] * z[k]
            step[j] = acc
            largest = max(largest, abs(acc))
        for i in range(m):
            cost += res[i] * res[i]
        small = largest <= step_tolerance
        # stationary: the residual is orthogonal to the range of J (cosine of the angle)
        stationary = math.sqrt(gradient) <= gradient_tolerance * s[0] * math.sqrt(cost)
        if small:                      # the last, tiny step: square the error away
            for j in range(6):
                x[j] += step[j]
            _kinematics(frame, anchors, x, lengths, jac, False)
            for i in range(m):
                residuals[i] = measured[i] - lengths[i]
        if small or stationary:
            converged = True
            break
        if iterations >= max_iterations:
            break
        accepted = False
        while True:                    # raise the damping until the sum of squares drops
            lam = mu * s[0] ** 2
            predicted = 0.0            # |c|^2 - |c + s z|^2, the linear model's reduction
            for k in range(6):
                denom = s[k] ** 2 + lam
                z[k] = -(s[k] / denom if denom > 0 else 0.0) * coeff[k]
                predicted += coeff[k] ** 2 - (coeff[k] + s[k] * z[k]) ** 2
            for j in range(6):
                acc = 0.0
                for k in range(6):
                    acc += v[j, k] * z[k]
                trial[j] = x[j] + acc
            _kinematics(frame, anchors, trial, trial_lengths, trial_jac, True)
            trial_cost = 0.0
            for i in range(m):
                r = trial_lengths[i] - measured[i]
                trial_cost += r * r
            actual = cost - trial_cost
            if actual > 0:
                accepted = True
                for j in range(6):
                    x[j] = trial[j]
                # Nielsen's update, as solve_batch
                rho = actual / max(predicted, FLOAT64_TINY)
                mu = max(mu * max(1 / 3, 1 - (2 * rho - 1) ** 3), min_damping)
                nu = 2.0
                break
            mu *= nu
            nu *= 2.0
            if mu > max_damping:
                stagnated = True
                break
        if not accepted:
            break
        iterations += 1
        # the accepted trial's lengths and Jacobian are the next iterate's
        lengths, trial_lengths = trial_lengths, lengths
        jac, trial_jac = trial_jac, jac
        for i in range(m):
            res[i] = lengths[i] - measured[i]
    for k in range(3):
        pose[k] = x[k]
    # canonical angles (forward_kinematics.canonical_angles for one pose)
    ax, ay, az = _wrap(x[3]), _wrap(x[4]), _wrap(x[5])
    if abs(ay) > math.pi / 2:
        ax, ay, az = ax + math.pi, math.copysign(math.pi, ay) - ay, az + math.pi
    pose[3], pose[4], pose[5] = _wrap(ax), _wrap(ay), _wrap(az)
    pose[6] = stroke
    square, worst, cable = 0.0, -1.0, 0
    for i in range(m):
        square += residuals[i] * residuals[i]
        if abs(residuals[i]) > worst:
            worst, cable = abs(residuals[i]), i
    if square != square:                # NaN residuals (as np.max would say)
        worst = np.nan
    return (iterations, converged, stagnated, sigma_min, math.sqrt(square / m), worst,
            cable)
