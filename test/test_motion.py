"""Motion checks between commands (cdpm_twin.analyses.motion): no tunnelling.

References are independent of motion.py: the library's own pose figures (`collision`,
`kinematics`, `statics`, `safety.check_poses`), dense sampling along the step, and
scipy's brentq on those figures for the exact crossing.

Measured on the 2-core development machine (loaded by other work; medians), a 1 kHz step of
1 mm / 1 mrad: check_poses (numpy, 1 pose) ~1.0 ms; check_motion numpy (report=False)
~1.2-1.7 ms, with the end-pose report ~2.3-2.9 ms; compiled evaluation of one pose ~20 us;
check_motion(compiled=True) ~70 us (2 evaluations); MotionChecker.check ~33 us (1 evaluation).
The first compiled call compiles the kernels (~10-15 s, most of this module's runtime).
"""
import dataclasses
import json
import math

import numba
import numpy as np
import pytest
from scipy.optimize import brentq

from cdpm_twin.analyses import motion, motion_bounds, motion_reference
from cdpm_twin.analyses.motion import (MOTION_CRITERIA, MotionChecker, check_motion,
                                       first_contact_along_path, first_contact_summary,
                                       step_rate_bounds)
from cdpm_twin.analyses.trajectory import thesis_trajectory
from cdpm_twin.kernels import motion_layout
from cdpm_twin.kernels.fast_checker import FastChecker
from cdpm_twin.model.collision import capsule_segments, clearances, collision_model
from cdpm_twin.model.kinematics import (inverse_kinematics, jacobian_conditioning,
                                        jacobian_twist, structure_matrix)
from cdpm_twin.model.manipulator import thesis_manipulator
from cdpm_twin.model.safety import SafetyThresholds, check_poses
from cdpm_twin.model.segments import segment_distance_kernel
from cdpm_twin.model.statics import force_closure

TOL = 1e-6
D_PAIRS = {'cable_1/cable_5', 'cable_4/cable_8'}


@pytest.fixture(scope='module')
def manip():
    return thesis_manipulator()


@pytest.fixture(scope='module')
def thr():
    return SafetyThresholds()


def line(x0, x1, t):
    t = np.asarray(t, dtype=float)[..., None]
    return (1.0 - t) * np.asarray(x0, dtype=float) + t * np.asarray(x1, dtype=float)


def pair_clearance(manip, poses, names):
    model = collision_model(manip)
    idx = [model.pair_index(n) for n in names]
    return clearances(manip, poses).clearance_m[..., idx]


def d_pose(phi, stroke=4.0):
    return np.array([5.0, 5.0, 5.0, phi, 0.0, 0.0, stroke])


def first_root(fun, samples=2000):
    """First t in [0, 1] where fun crosses 0 from above: dense sampling, then brentq."""
    ts = np.linspace(0.0, 1.0, samples + 1)
    values = np.array([fun(t) for t in ts])
    k = int(np.argmax(values <= 0))
    assert values[k] <= 0 < values[0]
    return brentq(fun, ts[k - 1], ts[k], xtol=1e-15, rtol=1e-15)


def d_contact_angle(manip, stroke=4.0):
    """phi_x of the first contact of trajectory d (c for stroke 2), by brentq."""
    def fun(phi):
        return float(np.min(pair_clearance(manip, d_pose(phi, stroke), sorted(D_PAIRS))))
    phis = np.linspace(0.0, math.pi / 8, 4001)
    values = pair_clearance(manip, np.array([d_pose(p, stroke) for p in phis]),
                            sorted(D_PAIRS)).min(axis=1)
    k = int(np.argmax(values <= 0))
    return brentq(fun, phis[k - 1], phis[k], xtol=1e-15, rtol=1e-15)


@pytest.fixture(scope='module')
def phi_d(manip):
    return d_contact_angle(manip, 4.0)


@pytest.fixture(scope='module')
def phi_c(manip):
    return d_contact_angle(manip, 2.0)


def tau_of(x0, x1):
    return TOL / np.max(np.abs(np.asarray(x1) - np.asarray(x0)))


# ----------------------------------------------------------------------------------------
# (1) steps whose ends are safe but whose motion is not
# ----------------------------------------------------------------------------------------

@pytest.mark.parametrize('compiled', [False, True])
def test_d_single_step_through_the_collision_region_is_vetoed_at_first_contact(
        manip, thr, compiled):
    x0, x1 = d_pose(0.0), d_pose(0.37)
    ends = check_poses(manip, np.stack([x0, x1]), thr)
    assert not ends.collision.any() and ends.safe.all()   # both ends safe: tunnelling
    # the collision region of d is phi_x in [0.1038, 0.3607]: the step passes right through
    root = first_root(lambda t: float(np.min(pair_clearance(manip, line(x0, x1, t),
                                                            sorted(D_PAIRS)))))
    result = check_motion(manip, x0, x1, thr, TOL, compiled=compiled)
    assert not result.safe and result.located
    assert result.criterion == 'collision'
    assert set(result.pairs) == D_PAIRS
    assert abs(result.first_failure_t - root) <= 1e-6
    assert abs(result.first_failure_pose[3] - 0.37 * root) <= 1e-6
    assert result.first_failure_t - result.certified_t <= tau_of(x0, x1) * (1 + 1e-9)
    assert check_poses(manip, result.first_failure_pose, thr).collision
    assert 'collision' in result.message and 'cable_1/cable_5' in result.message


@pytest.mark.parametrize('compiled', [False, True])
def test_b_step_across_the_force_closure_singularity_locates_the_threshold(manip, thr,
                                                                           compiled):
    # Trajectory b (s23 = 2): force-closed above z = 2, singular from z = 2 down. On this
    # straight line the closed set is convex in z, so no step with both ends closed crosses
    # it; the step z = 2.2 -> 1.9 must fail where the margin reaches the threshold.
    x0 = np.array([5, 5, 2.2, 0, 0, 0, 2.0])
    x1 = np.array([5, 5, 1.9, 0, 0, 0, 2.0])

    def figure(t):
        return float(force_closure(structure_matrix(manip, line(x0, x1, t))).margin
                     - thr.force_closure_margin_min)
    root = first_root(figure)
    result = check_motion(manip, x0, x1, thr, TOL, compiled=compiled)
    assert not result.safe and result.located
    assert result.criterion == 'force_closure_singular'
    assert abs(result.first_failure_t - root) <= 1e-6
    assert abs(result.first_failure_pose[2] - (2.2 - 0.3 * root)) <= 1e-6
    assert check_poses(manip, result.first_failure_pose, thr).force_closure_singular


# Found by a random search: both ends safe (force-closed, no collision), force closure lost
# in the middle of a large tilt about y.
FC_STEP = (np.array([4.689, 5.783, 6.587, -0.08, 0.505, -0.065, 3.986]),
           np.array([4.143, 6.531, 6.292, -0.113, 1.266, -0.077, 3.781]))


@pytest.mark.parametrize('compiled', [False, True])
def test_force_closure_lost_only_in_the_middle_of_a_step(manip, thr, compiled):
    x0, x1 = FC_STEP
    assert check_poses(manip, np.stack([x0, x1]), thr).safe.all()

    def figure(t):
        return float(force_closure(structure_matrix(manip, line(x0, x1, t))).margin
                     - thr.force_closure_margin_min)
    root = first_root(figure)
    result = check_motion(manip, x0, x1, thr, TOL, compiled=compiled,
                          criteria=MOTION_CRITERIA)
    assert not result.safe and result.located
    assert result.criterion == 'force_closure_singular'
    assert abs(result.first_failure_t - root) <= 1e-6


@pytest.mark.parametrize('compiled', [False, True])
def test_jacobian_dip_in_the_middle_of_a_step(manip, compiled):
    # sigma_min(J) dips from 0.9715 at both ends to 0.9676 mid-way along x = 4 -> 6: with the
    # threshold at 0.969 the ends pass and the middle is "Jacobian-singular".
    x0 = np.array([4.0, 5, 5, 0, 0, 0, 3.0])
    x1 = np.array([6.0, 5, 5, 0, 0, 0, 3.0])
    thr = SafetyThresholds(sigma_min_threshold=0.969)
    assert check_poses(manip, np.stack([x0, x1]), thr).safe.all()

    def figure(t):
        return float(jacobian_conditioning(jacobian_twist(manip, line(x0, x1, t))).sigma_min
                     - thr.sigma_min_threshold)
    root = first_root(figure)
    result = check_motion(manip, x0, x1, thr, TOL, compiled=compiled)
    assert not result.safe and result.located
    assert result.criterion == 'jacobian_singular'
    assert abs(result.first_failure_t - root) <= 1e-6


@pytest.mark.parametrize('compiled', [False, True])
def test_force_closure_margin_dip_with_a_raised_threshold(manip, compiled):
    # tilting about y from -0.15 to 0.15: margin 0.6561 at the ends, 0.6510 on the way
    x0 = np.array([5.0, 5, 5, 0, -0.15, 0, 3.0])
    x1 = np.array([5.0, 5, 5, 0, 0.15, 0, 3.0])
    thr = SafetyThresholds(force_closure_margin_min=0.6535)
    assert check_poses(manip, np.stack([x0, x1]), thr).safe.all()

    def figure(t):
        return float(force_closure(structure_matrix(manip, line(x0, x1, t))).margin
                     - thr.force_closure_margin_min)
    root = first_root(figure)
    result = check_motion(manip, x0, x1, thr, TOL, compiled=compiled)
    assert result.criterion == 'force_closure_singular' and result.located
    assert abs(result.first_failure_t - root) <= 1e-6


@pytest.mark.parametrize('compiled', [False, True])
def test_limits_stroke_and_cable_length(manip, thr, compiled):
    x0 = np.array([5.0, 5, 5, 0, 0, 0, 3.9])
    x1 = np.array([5.0, 5, 5, 0, 0, 0, 4.1])
    result = check_motion(manip, x0, x1, thr, TOL, compiled=compiled)
    assert result.criterion == 'limit' and result.limits == ('stroke',)
    assert 0.5 <= result.first_failure_t <= 0.5 + tau_of(x0, x1)
    # a cable longer than the (lowered) maximum half-way: root of L_1(t) - L_max
    short = dataclasses.replace(manip, cable_length_max_m=7.5)
    x0 = np.array([5.0, 5, 5, 0, 0, 0, 3.0])
    x1 = np.array([4.0, 6.0, 4.5, 0, 0, 0, 3.0])

    def figure(t):
        return float(short.cable_length_max_m
                     - np.max(inverse_kinematics(short, line(x0, x1, t)).cable_lengths_m))
    root = first_root(figure)
    result = check_motion(short, x0, x1, thr, TOL, compiled=compiled)
    assert result.criterion == 'limit' and result.located
    assert abs(result.first_failure_t - root) <= 1e-6
    assert all(name.endswith('_length') for name in result.limits) and result.limits


# ----------------------------------------------------------------------------------------
# (2) safe steps that pass close to contact are not vetoed
# ----------------------------------------------------------------------------------------

@pytest.mark.parametrize('compiled', [False, True])
def test_safe_steps_up_to_just_below_the_contact_are_not_vetoed(manip, thr, phi_d, compiled):
    below = phi_d - 1e-5
    for start in (0.0, 26 * math.pi / 800, 0.1, below - 1e-3):
        result = check_motion(manip, d_pose(start), d_pose(below), thr, TOL,
                              compiled=compiled)
        assert result.safe, (start, result.message)
        assert result.first_failure_t is None and result.certified_t == 1.0
    # ... and just past it: vetoed at the contact
    result = check_motion(manip, d_pose(0.0), d_pose(phi_d + 1e-5), thr, TOL,
                          compiled=compiled)
    assert not result.safe and set(result.pairs) == D_PAIRS
    assert abs(result.first_failure_pose[3] - phi_d) <= 1e-6


def test_a_1khz_stream_approaching_contact(manip, thr, phi_d):
    """1 mrad steps along d: every step short of the contact is approved from the two end
    evaluations (one new pose per command); the crossing step is vetoed at the contact."""
    checker = MotionChecker(manip, thr, TOL, start_pose=d_pose(0.09))
    phis = np.arange(0.09, phi_d - 5e-3, 1e-3)
    for phi in phis[1:]:
        result = checker.check(d_pose(phi))
        assert result.safe and result.evaluations == 1
    for phi in np.linspace(phis[-1], phi_d - 1e-5, 6)[1:]:   # closer and closer
        assert checker.check(d_pose(phi)).safe
    start = checker.pose
    result = checker.check(d_pose(phi_d + 5e-4))
    assert not result.safe and result.located and set(result.pairs) == D_PAIRS
    assert abs(result.first_failure_pose[3] - phi_d) <= 1e-6
    assert np.array_equal(checker.pose, start)          # a veto does not move the start
    numpy_result = check_motion(manip, start, d_pose(phi_d + 5e-4), thr, TOL)
    assert numpy_result.evaluations >= 2
    assert abs(numpy_result.first_failure_t - result.first_failure_t) <= tau_of(
        start, d_pose(phi_d + 5e-4))


def test_1khz_steps_need_only_the_end_evaluations(manip, thr):
    rng = np.random.default_rng(7)
    x = np.array([5.0, 5.0, 5.0, 0.05, 0.02, -0.03, 3.0])
    for _ in range(50):
        y = x + rng.uniform(-1e-3, 1e-3, 7)
        assert check_motion(manip, x, y, thr, report=False).evaluations == 2
        assert check_motion(manip, x, y, thr, compiled=True).evaluations == 2
        x = y


def test_no_motion_and_bad_input(manip, thr):
    x = d_pose(0.05)
    result = check_motion(manip, x, x, thr)
    assert result.safe and result.evaluations == 2 and result.end_report.safe
    with pytest.raises(ValueError):
        check_motion(manip, x, np.full(7, np.nan), thr)
    with pytest.raises(ValueError):
        check_motion(manip, x, x[:6], thr)
    with pytest.raises(ValueError):
        check_motion(manip, x, x, thr, tolerance=0.0)
    with pytest.raises(RuntimeError):
        MotionChecker(manip, thr).check(x)


# ----------------------------------------------------------------------------------------
# (3) against dense sampling on random short steps
# ----------------------------------------------------------------------------------------

@numba.njit(cache=False)
def _dense_clearances(seg, first, second, radius_sum, out):
    for n in range(seg.shape[0]):
        for q in range(first.shape[0]):
            a = seg[n, first[q]]
            b = seg[n, second[q]]
            d, _s, _t = segment_distance_kernel(a[0, 0], a[0, 1], a[0, 2], a[1, 0], a[1, 1],
                                                a[1, 2], b[0, 0], b[0, 1], b[0, 2], b[1, 0],
                                                b[1, 1], b[1, 2])
            out[n, q] = d - radius_sum[q]


def dense_figures(manip, thr, poses, chunk=40000, matrix_mask=None):
    """(n, 4) figures minus thresholds (limit, collision, jacobian, force closure) of poses
    (n, 7) from the library's own functions; the collision figure is the smallest clearance
    (numba segment kernel on `capsule_segments`). The two matrix figures only where
    matrix_mask (n,) is set (+inf elsewhere: they vary slowly and their SVDs dominate)."""
    model = collision_model(manip)
    out = np.empty((len(poses), 4))
    for s in range(0, len(poses), chunk):
        p = poses[s:s + chunk]
        kin = inverse_kinematics(manip, p)
        seg = np.ascontiguousarray(capsule_segments(manip, kin))
        eps = np.empty((len(p), model.pair_count))
        _dense_clearances(seg, np.asarray(model.pair_first), np.asarray(model.pair_second),
                          np.asarray(model.pair_radius_sum_m), eps)
        lengths = kin.cable_lengths_m
        out[s:s + chunk, 0] = np.minimum(
            np.min(np.minimum(lengths - manip.cable_length_min_m,
                              manip.cable_length_max_m - lengths), axis=1),
            np.minimum(p[:, 6] - manip.stroke_min_m, manip.stroke_max_m - p[:, 6]))
        out[s:s + chunk, 1] = eps.min(axis=1) - thr.clearance_min_m
        out[s:s + chunk, 2:] = np.inf
        rows = np.arange(s, s + len(p))
        sel = np.ones(len(p), bool) if matrix_mask is None else matrix_mask[rows]
        sub = p[sel]
        out[rows[sel], 2] = (jacobian_conditioning(jacobian_twist(manip, sub)).sigma_min
                             - thr.sigma_min_threshold)
        out[rows[sel], 3] = (force_closure(structure_matrix(manip, sub)).margin
                             - thr.force_closure_margin_min)
    return out


def dense_fails(figures):
    return (figures[:, 0] < 0) | np.any(figures[:, 1:] <= 0, axis=1)


CRITERION_COLUMN = {'limit': 0, 'collision': 1, 'jacobian_singular': 2,
                    'force_closure_singular': 3}


def random_steps(manip, thr, count, rng):
    """Random short steps with both ends safe: a third generic (up to 0.25 m / rad in the
    largest coordinate), a third rotations about x through d/c's collision region, a third
    ending within 1e-3 short of (or past) a contact."""
    steps = []
    while len(steps) < count:
        batch = []
        for n in range(3 * count):
            kind = n % 3
            x0 = np.r_[rng.uniform(4.0, 6.0, 2), rng.uniform(3.5, 6.0),
                       rng.uniform(-0.35, 0.35, 2), rng.uniform(-0.3, 0.3), rng.uniform(2.0, 4.0)]
            if kind == 0:
                d = rng.normal(size=7)
                x1 = x0 + d / np.max(np.abs(d)) * rng.uniform(1e-3, 0.25)
            else:
                x0[3:6] = [rng.uniform(-0.05, 0.1), rng.normal(0, 0.02), rng.normal(0, 0.02)]
                x0[:3] = [5 + rng.normal(0, 0.1), 5 + rng.normal(0, 0.1), rng.uniform(4.5, 5.5)]
                x0[6] = rng.uniform(2.5, 4.0)
                x1 = x0 + np.r_[rng.normal(0, 0.02, 3), 0, rng.normal(0, 0.01, 2), 0]
                x1[3] = rng.uniform(0.3, 0.5) if kind == 1 else x0[3] + rng.uniform(0.05, 0.25)
            x1[6] = min(max(x1[6], manip.stroke_min_m), manip.stroke_max_m)
            batch.append((x0, x1))
        ends = dense_figures(manip, thr, np.concatenate([np.stack(b) for b in batch]))
        bad = dense_fails(ends).reshape(-1, 2).any(axis=1)
        steps += [b for b, fail in zip(batch, bad) if not fail]
    # keep the three kinds in proportion
    return steps[:count]


def test_random_short_steps_agree_with_dense_sampling(manip, thr):
    rng = np.random.default_rng(20240601)
    steps = random_steps(manip, thr, 300, rng)
    samples = 2000
    ts = np.linspace(0.0, 1.0, samples + 1)
    poses = np.concatenate([line(x0, x1, ts) for x0, x1 in steps])
    # sigma_min(J) and the margin at every 4th sample: 501 per step
    every_4th = np.tile(np.arange(samples + 1) % 4 == 0, len(steps))
    figures = dense_figures(manip, thr, poses, matrix_mask=every_4th).reshape(
        len(steps), samples + 1, 4)
    counts = dict(safe=0, vetoed_mid=0, vetoed_near=0)
    for k, (x0, x1) in enumerate(steps):
        fig = figures[k]
        fails = dense_fails(fig)
        tau = tau_of(x0, x1)
        result = check_motion(manip, x0, x1, thr, TOL, compiled=True, criteria=MOTION_CRITERIA)
        if k % 6 == 0:     # the numpy path agrees with the compiled one
            other = check_motion(manip, x0, x1, thr, TOL, criteria=MOTION_CRITERIA,
                                 report=False)
            assert other.safe == result.safe, k
            if not result.safe and result.located and other.located:
                assert abs(other.first_failure_t - result.first_failure_t) <= tau * 1.001
        if result.safe:
            # safe is proven: not a single sample may fail
            assert not fails.any(), (k, ts[np.argmax(fails)])
            counts['safe'] += 1
            continue
        t_f = result.first_failure_t
        # nothing fails in the proven prefix, and the first sampled failure is not earlier
        assert not np.any(fails & (ts < result.certified_t)), k
        if fails.any():
            assert t_f <= ts[np.argmax(fails)] + tau * 1.001, k
            counts['vetoed_mid'] += 1
        else:
            counts['vetoed_near'] += 1
        # a veto is never further than the tolerance from an actual failure
        column = CRITERION_COLUMN[result.criterion]
        at = dense_figures(manip, thr, result.first_failure_pose[None])[0]
        if result.located:
            assert t_f - result.certified_t <= tau * (1 + 1e-9), k
            # fails, up to the rounding of two implementations of the figure (~1e-15)
            assert at[column] <= 1e-12, (k, at)
        else:
            assert at[column] <= TOL, (k, at)
        # dense sampling clearly safe (beyond the tolerance and the sampling gaps): no veto
        finite = fig[::4]
        gap = np.max(np.abs(np.diff(finite, axis=0)), axis=0)
        assert not np.all(finite.min(axis=0) > np.maximum(1e-3, 2 * gap)), k
    assert counts['safe'] >= 60 and counts['vetoed_mid'] >= 60, counts


# ----------------------------------------------------------------------------------------
# The bounds themselves
# ----------------------------------------------------------------------------------------

def test_rate_bounds_hold_against_finite_differences(manip, thr):
    rng = np.random.default_rng(3)
    model = collision_model(manip)
    for _ in range(40):
        x0 = np.r_[rng.uniform(4, 6, 3), rng.uniform(-0.5, 0.5, 3), rng.uniform(2, 4)]
        x1 = x0 + rng.normal(0, 0.3, 7)
        x1[6] = np.clip(x1[6], 2, 4)
        b = step_rate_bounds(manip, x0, x1)
        ts = np.linspace(0, 1, 401)
        h = ts[1] - ts[0]
        kin = inverse_kinematics(manip, line(x0, x1, ts))
        speed = np.linalg.norm(np.diff(kin.anchors_m, axis=0), axis=-1) / h
        assert np.all(speed <= b.anchor_speed * (1 + 1e-6) + 1e-9)
        # |omega| from R(t): the angle of R(t+h) R(t)^T per unit t
        rel = np.einsum('nij,nkj->nik', kin.rotation[1:], kin.rotation[:-1])
        angle = np.arccos(np.clip((np.trace(rel, axis1=1, axis2=2) - 1) / 2, -1, 1)) / h
        assert np.all(angle <= b.omega * (1 + 1e-6) + 1e-9)
        eps = clearances(manip, kin).clearance_m
        slope = np.abs(np.diff(eps, axis=0)) / h
        assert np.all(slope <= b.pair_rate * (1 + 1e-6) + 1e-9)
        assert model.pair_count == len(b.pair_rate)


def test_certified_steps_are_sound(manip, thr):
    """Every figure stays above its threshold on [t - h_bwd, t + h_fwd] around random t
    (sampled densely), for the certified steps of `_np_evaluate` - the core of the guarantee.
    Thresholds are set just below the figures at t (by 1e-4 .. 3e-2), where the second-order
    steps of sigma_min(J) and of the force-closure margin matter."""
    rng = np.random.default_rng(11)
    geo = motion_bounds.motion_geometry(manip)
    model = collision_model(manip)
    every = np.arange(geo.figure_count)
    checked = {'collision': 0, 'jacobian_singular': 0, 'force_closure_singular': 0}
    longest = {'jacobian_singular': 0.0, 'force_closure_singular': 0.0}
    for trial in range(40):
        x0 = np.r_[rng.uniform(4, 6, 3), rng.uniform(-0.4, 0.4, 3), rng.uniform(2, 4)]
        x1 = x0 + rng.normal(0, 0.3, 7)
        x1[6] = np.clip(x1[6], 2, 4)
        t = rng.uniform(0, 1)
        pose = line(x0, x1, t)
        gap = 10.0 ** rng.uniform(-4, -1.5, 3)
        local = SafetyThresholds(
            clearance_min_m=float(np.min(clearances(manip, pose).clearance_m)) - gap[0],
            sigma_min_threshold=float(jacobian_conditioning(
                jacobian_twist(manip, pose)).sigma_min) - gap[1],
            force_closure_margin_min=float(force_closure(structure_matrix(manip, pose)).margin)
            - gap[2])
        bounds = motion_bounds.rate_bounds(geo, x0, x1, TOL)
        ctx = motion_reference.StepContext(manip, geo, x0, x1, bounds, local)
        f, hf, hb = motion_reference.evaluate_figures(ctx, every, np.full(geo.figure_count, t))
        closest = int(np.argmin(f[:model.pair_count]))
        for j in [closest, geo.figure_count - 2, geo.figure_count - 1]:
            if not f[j] > 0:
                continue
            grid = np.linspace(max(0.0, t - hb[j]), min(1.0, t + hf[j]), 301)
            g, _, _ = motion_reference.evaluate_figures(ctx, np.full(len(grid), j), grid)
            assert np.all(g > 0), (trial, j, t, hf[j], hb[j], g.min())
            kind = motion_layout.KIND_CRITERION[geo.kind[j]]
            checked[kind] += 1
            if kind in longest:
                longest[kind] = max(longest[kind], (hf[j] + hb[j]) / 2)
    assert min(checked.values()) >= 30, checked
    assert min(longest.values()) > 1e-3, longest    # the steps are not vanishingly small


# ----------------------------------------------------------------------------------------
# (4) first contact along a whole trajectory
# ----------------------------------------------------------------------------------------

@pytest.mark.parametrize('name, segment', [('d', 26), ('c', 69)])
def test_first_contact_along_thesis_c_and_d(manip, thr, phi_d, phi_c, name, segment):
    poses = thesis_trajectory(name).poses()
    root = phi_d if name == 'd' else phi_c
    for compiled in (False, True):
        contact = first_contact_along_path(manip, poses, thr, TOL, compiled=compiled)
        # between steps 27 and 28 (d), 70 and 71 (c), 1-based
        assert contact.segment == segment and 0 < contact.t < 1
        assert abs(contact.pose[3] - root) <= 1e-6
        assert set(contact.pairs) == D_PAIRS and contact.located
    summary = first_contact_summary(manip, poses, thr)
    assert summary['step'] == segment + 1 and summary['next_step'] == segment + 2
    assert abs(summary['pose'][3] - root) <= 1e-6
    assert set(summary['pairs']) == D_PAIRS
    json.dumps(summary)


def test_first_contact_none_on_a_and_b_and_at_the_first_pose(manip, thr):
    for name in 'ab':
        summary = first_contact_summary(manip, thesis_trajectory(name).poses(), thr)
        assert summary['step'] is None and summary['pairs'] == []
        json.dumps(summary)
    poses = np.stack([d_pose(0.2), d_pose(0.25)])          # starts in contact
    contact = first_contact_along_path(manip, poses, thr)
    assert contact.segment == 0 and contact.t == 0.0


# ---------------------------------------------------------------------------------------------
# One evaluation of the end pose per command (doc/design.md §8.4)

def test_end_figures_of_the_fast_check_equal_the_motion_kernels_own(manip, thr):
    """The raw figures FastChecker.check_with_motion_figures hands to the motion check (QR +
    Jacobi) against the motion kernel's own evaluation of the pose (LAPACK SVD): clearances
    and cable lengths bit for bit (the same functions), the singular values, the margin and
    nu to 1e-12; the check's result is check()'s."""
    fast = FastChecker(manip, thr)
    kern = motion._kernel(manip)
    n_pairs, m = kern.geo.pair_count, manip.cable_count
    rng = np.random.default_rng(16)
    poses = np.column_stack([rng.uniform(2.0, 8.0, (300, 3)), rng.uniform(-0.5, 0.5, (300, 3)),
                             rng.uniform(manip.stroke_min_m, manip.stroke_max_m, 300)])
    poses = np.concatenate([poses, thesis_trajectory('c').poses(),
                            thesis_trajectory('b').poses()])
    ranks = set()
    for pose in poses:
        result, figures = fast.check_with_motion_figures(pose)
        assert np.array_equal(result.row, fast.check(pose).row, equal_nan=True)
        own = kern.raw(pose)
        assert figures.shape == own.shape
        assert np.array_equal(figures[:n_pairs + m], own[:n_pairs + m])
        ranks.add(result.force_closure_rank)
        scalars, expected = figures[n_pairs + m:], own[n_pairs + m:]
        assert np.allclose(scalars, expected, rtol=1e-12, atol=1e-12), (pose, scalars, expected)
    assert 6 in ranks


def test_a_command_stream_is_judged_alike_with_the_fast_checks_end_figures(manip, thr):
    """MotionChecker with the end figures of the per-pose check against MotionChecker
    evaluating the end pose itself, on random steps (a third of them vetoed between two safe
    ends) and on a 1 kHz stream up to d's contact: the same verdicts, criteria, pairs and
    first failures; the approved end pose's figures become the next start."""
    fast = FastChecker(manip, thr)
    rng = np.random.default_rng(61)
    vetoed = 0
    for x0, x1 in random_steps(manip, thr, 60, rng):
        own = MotionChecker(manip, thr, TOL, start_pose=x0).check(x1)
        _result, figures = fast.check_with_motion_figures(x1)
        shared = MotionChecker(manip, thr, TOL, start_pose=x0).check(x1, end_figures=figures)
        assert (own.safe, own.criterion, own.pairs, own.limits, own.located) == (
            shared.safe, shared.criterion, shared.pairs, shared.limits, shared.located)
        if not own.safe:
            vetoed += 1
            assert abs(own.first_failure_t - shared.first_failure_t) <= 1e-9
    assert vetoed >= 5
    checker = MotionChecker(manip, thr, TOL, start_pose=d_pose(0.09))
    alone = MotionChecker(manip, thr, TOL, start_pose=d_pose(0.09))
    phi_d = d_contact_angle(manip)
    for phi in np.arange(0.091, phi_d - 1e-4, 1e-3):
        _result, figures = fast.check_with_motion_figures(d_pose(phi))
        result = checker.check(d_pose(phi), end_figures=figures)
        own = alone.check(d_pose(phi))
        assert result.safe and own.safe and result.evaluations == own.evaluations
        assert np.array_equal(checker._raw, figures)          # kept as the next start
    start = checker.pose
    _result, figures = fast.check_with_motion_figures(d_pose(phi_d + 5e-4))
    result = checker.check(d_pose(phi_d + 5e-4), end_figures=figures)
    assert not result.safe and set(result.pairs) == D_PAIRS
    assert abs(result.first_failure_pose[3] - phi_d) <= 1e-6
    assert np.array_equal(checker.pose, start)
    with pytest.raises(ValueError, match='end_figures'):
        checker.check(d_pose(0.1), end_figures=figures[:-1])
    # control: the figures given are the ones the certificates use (which is why they must
    # be the end pose's own): clearances inflated to 10 m certify a step through d's contact
    x0, x1 = d_pose(phi_d - 2e-3), d_pose(phi_d + 2e-3)
    _result, figures = fast.check_with_motion_figures(x1)
    assert not MotionChecker(manip, thr, TOL, start_pose=x0).check(x1, end_figures=figures).safe
    figures[:len(collision_model(manip).pair_names)] = 10.0
    assert MotionChecker(manip, thr, TOL, start_pose=x0).check(x1, end_figures=figures).safe
