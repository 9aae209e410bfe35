"""Property tests (hypothesis) of the model and of message validation, on random input.

- Random valid poses and random valid geometries (frame points, anchors, bodies, axis, radii,
  limits, masses built through `manipulator_from_dict`): `check_poses` never raises, every
  figure is finite, every clearance equals the pair's true distance minus the radii, and the
  pair table is the one of doc/design.md §4, all rebuilt here independently (own rotation
  from scipy, own capsules, own pair list, own distance: a nested convex minimisation by
  ternary search, not the segment routine of the model).
- Verdicts are stable: a perturbation of 1e-12 (far below every threshold's meaning) changes a
  criterion's verdict only for poses whose margin to that threshold is within 1e-9.
- Wrench feasibility agrees with an LP (scipy HiGHS) wherever the LP's margin is clear.
- Finite poses of any magnitude (1e300, 1e-300) never give a safe verdict on non-finite
  figures; non-finite poses raise ValueError.
- Message validation (`parse_pose_joint_state`, `parse_pose_stamped`) on arbitrary content
  (unicode and duplicate names, mismatched lengths, NaN, huge values, any stamp) either
  returns a finite, reordered pose or raises MalformedCommand, never anything else.
Example counts are small in CI; CDPM_TWIN_LONG=1 multiplies them.
"""
import math
import os

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped
from hypothesis import HealthCheck, Phase, assume, given, settings, strategies as st
from scipy.optimize import linprog
from scipy.spatial.transform import Rotation
from sensor_msgs.msg import JointState

from cdpm_twin.analyses.trajectory import thesis_trajectory
from cdpm_twin.model.collision import collision_model
from cdpm_twin.model.kinematics import structure_matrix, inverse_kinematics
from cdpm_twin.model.loads import gravity_wrenches
from cdpm_twin.model.manipulator import (ManipulatorFileError, manipulator_from_dict,
                                         thesis_manipulator)
from cdpm_twin.model.pose import POSE_NAMES
from cdpm_twin.model.safety import CRITERIA, SafetyThresholds, check_poses
from cdpm_twin.nodes.messages import (MalformedCommand, parse_pose_joint_state,
                                      parse_pose_stamped)

LONG = os.environ.get('CDPM_TWIN_LONG') == '1'
SCALE = 20 if LONG else 1
MANIP = thesis_manipulator()
THRESHOLDS = SafetyThresholds()
PERTURBATION = 1e-12
NEAR_THRESHOLD = 1e-9
CLEARANCE_TOLERANCE_M = 1e-10

SETTINGS = dict(deadline=None, derandomize=not LONG, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                       HealthCheck.filter_too_much])


# -- independent references ----------------------------------------------------------------------
def point_segment_distance(p, a, b):
    """|p - closest point of [a, b]|, vectorised over leading axes."""
    v = b - a
    vv = np.einsum('...k,...k->...', v, v)
    t = np.where(vv > 0, np.einsum('...k,...k->...', p - a, v) / np.where(vv > 0, vv, 1), 0)
    t = np.clip(t, 0.0, 1.0)
    return np.linalg.norm(p - (a + t[..., None] * v), axis=-1)


def brute_force_distance(a0, a1, b0, b1, iterations=200):
    """min over s in [0,1] of dist(a0 + s (a1 - a0), [b0, b1]): the inner minimum is the exact
    point-segment distance and the outer function is convex in s (a partial minimum of a
    jointly convex function), so a ternary search converges to the global minimum."""
    lo = np.zeros(a0.shape[:-1])
    hi = np.ones(a0.shape[:-1])

    def f(s):
        return point_segment_distance(a0 + s[..., None] * (a1 - a0), b0, b1)

    for _ in range(iterations):
        m1 = lo + (hi - lo) / 3
        m2 = hi - (hi - lo) / 3
        left = f(m1) <= f(m2)
        hi = np.where(left, m2, hi)
        lo = np.where(left, lo, m1)
    s = 0.5 * (lo + hi)
    return np.minimum.reduce([f(s), f(np.zeros_like(s)), f(np.ones_like(s))])


def reference_capsules(params: dict, pose):
    """name -> (start, end, radius) of every capsule, from the definitions (doc/design.md §4)."""
    pose = np.asarray(pose, dtype=float)
    rot = Rotation.from_euler('XYZ', pose[3:6]).as_matrix()     # intrinsic XYZ = Rx Ry Rz
    o2, s23 = pose[:3], pose[6]
    axis = np.array(params['prismatic']['axis'], dtype=float)
    axis = axis / np.linalg.norm(axis)
    m = len(params['frame_points'])
    bodies = params['anchor_body']
    frame = [np.array(params['frame_points'][f'cable_{i + 1}'], dtype=float) for i in range(m)]
    local = [np.array(params['platform_anchors'][f'cable_{i + 1}'], dtype=float)
             for i in range(m)]
    anchors = [o2 + rot @ (local[i] + (s23 * axis if bodies[i] == 3 else 0.0))
               for i in range(m)]
    radii = params['capsule_radii']
    capsules = {f'cable_{i + 1}': (frame[i], anchors[i], radii['cable']) for i in range(m)}
    segments = {}
    for body in (2, 3):
        members = [i for i in range(m) if bodies[i] == body]
        if len(members) == 2:
            ring = [(members[0], members[1])]
        elif len(members) > 2:
            ring = list(zip(members, members[1:] + members[:1]))
        else:
            ring = []
        for i, j in ring:
            name = f'body{body}_B{i + 1}B{j + 1}'
            capsules[name] = (anchors[i], anchors[j], radii['platform_segment'])
            segments[name] = (i, j)
    capsules['column'] = (o2, o2 + params['prismatic']['column_length'] * (rot @ axis),
                          radii['column'])
    pairs = [f'cable_{i + 1}/cable_{j + 1}' for i in range(m) for j in range(i + 1, m)]
    pairs += [f'cable_{i + 1}/{name}' for i in range(m) for name, ends in segments.items()
              if i not in ends]
    pairs += [f'cable_{i + 1}/column' for i in range(m)]
    return capsules, pairs


def reference_clearances(params, pose, pair_names):
    capsules, _ = reference_capsules(params, pose)
    first = [capsules[n.split('/')[0]] for n in pair_names]
    second = [capsules[n.split('/')[1]] for n in pair_names]
    a0, a1 = np.array([c[0] for c in first]), np.array([c[1] for c in first])
    b0, b1 = np.array([c[0] for c in second]), np.array([c[1] for c in second])
    rsum = np.array([c[2] for c in first]) + np.array([c[2] for c in second])
    return brute_force_distance(a0, a1, b0, b1) - rsum


def lp_tension_margin(manip, pose):
    """max t such that tensions in [t_min + t, t_max - t] balance the gravity wrench (N; < 0
    when infeasible), by HiGHS."""
    kin = inverse_kinematics(manip, pose)
    a = structure_matrix(manip, kin)
    w2, w3 = gravity_wrenches(manip, kin)
    load = w2 + w3
    m = manip.cable_count
    # variables tau (m), t; maximise t: A tau = load (statics.distribute_tensions' w_ext);
    # tau - t >= t_min; tau + t <= t_max
    c = np.zeros(m + 1)
    c[-1] = -1.0
    a_eq = np.hstack([a, np.zeros((a.shape[0], 1))])
    a_ub = np.vstack([np.hstack([-np.eye(m), np.ones((m, 1))]),
                      np.hstack([np.eye(m), np.ones((m, 1))])])
    b_ub = np.concatenate([-np.full(m, manip.tension_min_n), np.full(m, manip.tension_max_n)])
    res = linprog(c, A_ub=a_ub, b_ub=b_ub, A_eq=a_eq, b_eq=load,
                  bounds=[(None, None)] * (m + 1), method='highs')
    if res.status == 2:            # infeasible even with negative t: far from feasible
        return -math.inf
    assert res.status == 0, res.message
    return -res.fun


# -- strategies ---------------------------------------------------------------------------------
finite = st.floats(allow_nan=False, allow_infinity=False)


@st.composite
def geometries(draw):
    """A valid `manipulator:` mapping with 4..10 cables."""
    m = draw(st.integers(4, 10))
    width = draw(st.floats(4.0, 20.0))
    height = draw(st.floats(3.0, 12.0))
    coord = st.floats(0.0, 1.0)
    frame, anchors = {}, {}
    bodies = draw(st.lists(st.sampled_from([2, 3]), min_size=m, max_size=m))
    points = []
    for i in range(m):
        p = [draw(coord) * width, draw(coord) * width, draw(coord) * height]
        assume(all(np.linalg.norm(np.subtract(p, q)) > 1e-3 for q in points))
        points.append(p)
        frame[f'cable_{i + 1}'] = p
    local = []
    for i in range(m):
        r = [draw(st.floats(-1.5, 1.5)), draw(st.floats(-1.5, 1.5)), draw(st.floats(-0.3, 0.3))]
        assume(all(np.linalg.norm(np.subtract(r, q)) > 1e-3
                   for q, b in local if b == bodies[i]))
        local.append((r, bodies[i]))
        anchors[f'cable_{i + 1}'] = r
    axis = np.array([draw(st.floats(-1, 1)), draw(st.floats(-1, 1)), draw(st.floats(0.2, 1))])
    axis = (axis / np.linalg.norm(axis)).tolist()
    stroke_min = draw(st.floats(0.0, 2.0))
    stroke_max = stroke_min + draw(st.floats(0.0, 3.0))
    length_min = draw(st.floats(0.0, 1.0))
    tension_min = draw(st.floats(0.0, 50.0))
    return {
        'name': 'random',
        'frame_points': frame,
        'anchor_body': bodies,
        'platform_anchors': anchors,
        'prismatic': {'axis': axis, 'stroke_min': stroke_min, 'stroke_max': stroke_max,
                      'column_length': draw(st.floats(0.0, 5.0))},
        'capsule_radii': {'cable': draw(st.floats(0.0, 0.2)),
                          'platform_segment': draw(st.floats(0.0, 0.3)),
                          'column': draw(st.floats(0.0, 0.6))},
        'cable_length_min': length_min,
        'cable_length_max': length_min + draw(st.floats(1.0, 30.0)),
        'tension_min': tension_min,
        'tension_max': tension_min + draw(st.floats(1.0, 5000.0)),
        'body2': {'mass': draw(st.floats(0.0, 50.0)),
                  'centre_of_mass': [draw(st.floats(-0.5, 0.5)) for _ in range(3)]},
        'body3': {'mass': draw(st.floats(0.0, 50.0)),
                  'centre_of_mass': [draw(st.floats(-0.5, 0.5)) for _ in range(3)]},
        'gravity': [draw(st.floats(-1, 1)), draw(st.floats(-1, 1)), draw(st.floats(-10, -5))],
    }


def poses_for(params, count):
    """`count` poses inside (and a little outside) the geometry's box and stroke range."""
    frame = np.array(list(params['frame_points'].values()))
    lo, hi = frame.min(axis=0), frame.max(axis=0)
    s_lo = params['prismatic']['stroke_min'] - 0.5
    s_hi = params['prismatic']['stroke_max'] + 0.5
    return st.lists(st.tuples(
        *[st.floats(float(lo[k]) - 1.0, float(hi[k]) + 1.0) for k in range(3)],
        *[st.floats(-math.pi, math.pi) for _ in range(3)],
        st.floats(max(0.0, s_lo), s_hi)), min_size=count, max_size=count)


thesis_poses = st.tuples(st.floats(2.0, 8.0), st.floats(2.0, 8.0), st.floats(0.5, 6.5),
                         st.floats(-0.6, 0.6), st.floats(-0.6, 0.6), st.floats(-0.6, 0.6),
                         st.floats(1.8, 4.2))


def figures_finite(report):
    arrays = [report.clearances.clearance_m, report.sigma_min, report.condition_number,
              report.force_closure_margin, report.actuator_positions]
    return all(np.all(np.isfinite(a)) for a in arrays)


def assert_consistent(params, manip, poses):
    report = check_poses(manip, poses, THRESHOLDS)
    assert figures_finite(report)
    model = collision_model(manip)
    _, pairs = reference_capsules(params, poses[0])
    assert list(model.pair_names) == pairs                # the documented pair table, in order
    for n, pose in enumerate(poses):
        expected = reference_clearances(params, pose, model.pair_names)
        got = report.clearances.clearance_m[n]
        worst = float(np.max(np.abs(got - expected)))
        assert worst <= CLEARANCE_TOLERANCE_M, (pose, model.pair_names[int(np.argmax(
            np.abs(got - expected)))], worst)
    # the verdict is the conjunction of the criteria, and the reasons name exactly those failed
    for n in range(len(poses)):
        failed = {c for c in CRITERIA if bool(report.failed(c)[n])}
        assert bool(report.safe[n]) == (not failed)
        assert {r['criterion'] for r in report.reasons(n)} == failed
    return report


# -- properties ---------------------------------------------------------------------------------
@settings(max_examples=40 * SCALE, **SETTINGS)
@given(poses=st.lists(thesis_poses, min_size=1, max_size=8))
def test_thesis_manipulator_random_poses_are_consistent(poses):
    from cdpm_twin.model.manipulator import package_share_path
    import yaml
    with open(package_share_path('params', 'thesis_manipulator.yaml'), encoding='utf-8') as f:
        params = yaml.safe_load(f)['/**']['ros__parameters']['manipulator']
    assert_consistent(params, MANIP, np.array(poses))


@settings(max_examples=30 * SCALE, **SETTINGS)
@given(data=st.data())
def test_random_geometries_never_raise_and_are_consistent(data):
    params = data.draw(geometries())
    manip = manipulator_from_dict(params)
    poses = np.array(data.draw(poses_for(params, 3)))
    # a pose may put an anchor on its frame point (cable of zero length): still no exception
    assert_consistent(params, manip, poses)


@settings(max_examples=20 * SCALE, **SETTINGS)
@given(params=geometries(), key=st.sampled_from(['stroke', 'radius', 'axis', 'tension',
                                                 'coincide', 'bodies']))
def test_invalid_geometries_are_refused_with_the_key(params, key):
    bad = dict(params)
    if key == 'stroke':
        bad['prismatic'] = dict(params['prismatic'], stroke_min=params['prismatic'][
            'stroke_max'] + 1.0)
        words = 'prismatic.stroke_min'
    elif key == 'radius':
        bad['capsule_radii'] = dict(params['capsule_radii'], column=-0.1)
        words = 'capsule_radii.column'
    elif key == 'axis':
        bad['prismatic'] = dict(params['prismatic'], axis=[0.0, 0.0, 2.0])
        words = 'prismatic.axis'
    elif key == 'tension':
        bad['tension_max'] = params['tension_min']
        words = 'tension_min'
    elif key == 'coincide':
        frame = dict(params['frame_points'])
        frame['cable_2'] = list(frame['cable_1'])
        bad['frame_points'] = frame
        words = 'frame_points'
    else:
        bad['anchor_body'] = params['anchor_body'][:-1]
        words = 'anchor_body'
    with pytest.raises(ManipulatorFileError, match=words.replace('.', r'\.')):
        manipulator_from_dict(bad)


def margins(report, manip, thresholds):
    """Per criterion, the signed distance of each pose (n,) to its threshold (limit: to the
    nearest limit; wrench: None, checked against the LP separately)."""
    lengths = report.kinematics.cable_lengths_m
    stroke = report.kinematics.poses[..., 6]
    limit = np.minimum.reduce([
        np.min(lengths - manip.cable_length_min_m, axis=-1),
        np.min(manip.cable_length_max_m - lengths, axis=-1),
        stroke - manip.stroke_min_m, manip.stroke_max_m - stroke])
    return {'limit': np.abs(limit),
            'collision': np.abs(np.min(report.clearances.clearance_m
                                       - thresholds.clearance_min_m, axis=-1)),
            'jacobian_singular': np.abs(report.sigma_min - thresholds.sigma_min_threshold),
            'force_closure_singular': np.abs(report.force_closure_margin
                                             - thresholds.force_closure_margin_min)}


def boundary_poses():
    """Poses within ~1e-13 of a threshold: the first collision of thesis trajectory d and the
    force-closure boundary of trajectory b, located by bisection."""
    out = []
    for name, criterion in (('d', 'collision'), ('b', 'force_closure_singular')):
        poses = thesis_trajectory(name).poses()
        failed = check_poses(MANIP, poses).failed(criterion)
        k = int(np.argmax(failed))
        lo, hi = poses[k - 1], poses[k]
        for _ in range(80):
            mid = 0.5 * (lo + hi)
            if bool(check_poses(MANIP, mid).failed(criterion)):
                hi = mid
            else:
                lo = mid
        out += [lo, hi]
    return out


BOUNDARY = boundary_poses()


def test_boundary_poses_are_on_a_threshold():
    report = check_poses(MANIP, np.array(BOUNDARY), THRESHOLDS)
    m = margins(report, MANIP, THRESHOLDS)
    assert np.all(np.minimum(m['collision'], m['force_closure_singular']) < 1e-12)


@settings(max_examples=60 * SCALE, **SETTINGS)
@given(pose=st.one_of(thesis_poses, st.sampled_from(BOUNDARY).map(tuple)),
       direction=st.lists(st.floats(-1.0, 1.0), min_size=7, max_size=7),
       size=st.sampled_from([PERTURBATION, -PERTURBATION, PERTURBATION / 7]))
def test_verdicts_are_stable_under_tiny_perturbations(pose, direction, size):
    pose = np.array(pose)
    d = np.array(direction)
    assume(np.linalg.norm(d) > 1e-3)
    perturbed = pose + size * d / np.linalg.norm(d)
    report = check_poses(MANIP, np.stack([pose, perturbed]), THRESHOLDS)
    near = margins(report, MANIP, THRESHOLDS)
    for criterion in ('limit', 'collision', 'jacobian_singular', 'force_closure_singular'):
        flags = report.failed(criterion)
        if flags[0] != flags[1]:
            assert near[criterion][0] <= NEAR_THRESHOLD, (
                f'{criterion} flipped under a {size:g} perturbation with margin '
                f'{near[criterion][0]:g}')
    if report.wrench_feasible[0] != report.wrench_feasible[1]:
        assert abs(lp_tension_margin(MANIP, pose)) <= 1e-6


@settings(max_examples=25 * SCALE, **SETTINGS)
@given(pose=thesis_poses)
def test_wrench_feasibility_agrees_with_an_lp(pose):
    pose = np.array(pose)
    report = check_poses(MANIP, pose, THRESHOLDS)
    assume(float(report.force_closure_margin) > 1e-6)   # away from rank loss
    margin = lp_tension_margin(MANIP, pose)
    assume(abs(margin) > 1e-6)
    assert bool(report.wrench_feasible) == (margin > 0), margin


extreme = st.one_of(finite, st.sampled_from([1e300, -1e300, 1e-300, -1e-300, 5e-324,
                                             1.7976931348623157e308]))


@settings(max_examples=80 * SCALE, **SETTINGS)
@given(pose=st.lists(extreme, min_size=7, max_size=7))
def test_finite_poses_of_any_magnitude_never_pass_on_non_finite_figures(pose):
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter('ignore', RuntimeWarning)
        try:
            report = check_poses(MANIP, np.array(pose), THRESHOLDS)
        except (ValueError, ArithmeticError, np.linalg.LinAlgError):
            return           # refused: the monitor vetoes a failed check
        if bool(report.safe):
            assert figures_finite(report), pose
            assert np.all(np.isfinite(report.tensions_n))


@pytest.mark.parametrize('bad', [math.nan, math.inf, -math.inf])
def test_non_finite_poses_raise_value_error(bad):
    pose = np.array([5.0, 5.0, 4.5, 0.0, 0.0, 0.0, 3.0])
    for k in range(7):
        p = pose.copy()
        p[k] = bad
        with pytest.raises(ValueError):
            check_poses(MANIP, p)


# -- message validation -------------------------------------------------------------------------
# a reason quotes what the client sent: it must stay one short line whatever that was
# (a newline in a frame id would forge a log line; a megabyte name would flood the verdict)
REASON_MAX_CHARS = 400
long_text = st.text(min_size=300, max_size=3000)
names = st.one_of(st.sampled_from(POSE_NAMES), st.text(max_size=6), long_text,
                  st.sampled_from(['X', ' x', 'x ', 'phi_x\x00', 'φ_x', 's23\u200b', '', 'ｘ']))
values_ = st.one_of(finite, st.just(math.nan), st.just(math.inf), st.just(-math.inf),
                    st.sampled_from([1e300, 1e-300, -0.0]))
int32 = st.integers(-2**31, 2**31 - 1)
uint32 = st.integers(0, 2**32 - 1)


@st.composite
def joint_states(draw):
    msg = JointState()
    msg.header.stamp = Time(sec=draw(int32), nanosec=draw(uint32))
    msg.header.frame_id = draw(st.one_of(st.just('world'), st.text(max_size=8), long_text))
    if draw(st.booleans()):
        chosen = list(draw(st.permutations(POSE_NAMES)))
        if draw(st.booleans()):
            k = draw(st.integers(0, 6))
            chosen[k] = draw(names)
    else:
        chosen = draw(st.lists(names, max_size=40))
    msg.name = chosen
    n = len(chosen) + draw(st.sampled_from([0, 0, 0, -1, 1]))
    msg.position = draw(st.lists(values_, min_size=max(n, 0), max_size=max(n, 0)))
    msg.velocity = draw(st.one_of(st.just([]), st.lists(values_, min_size=len(chosen),
                                                        max_size=len(chosen)),
                                  st.lists(values_, max_size=9)))
    msg.effort = draw(st.one_of(st.just([]), st.just([]), st.lists(values_, max_size=3)))
    return msg


# no shrinking while the defect is open (a failing example takes ~20 s to shrink)
@settings(max_examples=300 * SCALE, phases=(Phase.explicit, Phase.generate), **SETTINGS)
@given(msg=joint_states())
def test_joint_state_validation_never_fails_otherwise(msg):
    try:
        command = parse_pose_joint_state(msg, 'world')
    except MalformedCommand as error:
        assert error.reason and '\n' not in error.reason and '\r' not in error.reason
        assert len(error.reason) <= REASON_MAX_CHARS, len(error.reason)
        return
    assert msg.header.frame_id == 'world' and msg.header.stamp.nanosec < 1_000_000_000
    assert sorted(msg.name) == sorted(POSE_NAMES)
    assert np.all(np.isfinite(command.pose)) and command.pose.shape == (7,)
    for k, name in enumerate(POSE_NAMES):
        assert command.pose[k] == msg.position[list(msg.name).index(name)]
    assert command.stamp == (msg.header.stamp.sec, msg.header.stamp.nanosec)


@settings(max_examples=200 * SCALE, phases=(Phase.explicit, Phase.generate), **SETTINGS)
@given(position=st.lists(values_, min_size=3, max_size=3),
       q=st.lists(st.one_of(st.floats(-1.5, 1.5), values_), min_size=4, max_size=4),
       frame=st.one_of(st.just('world'), st.text(max_size=5), long_text), sec=int32,
       nanosec=uint32)
def test_pose_stamped_validation_never_fails_otherwise(position, q, frame, sec, nanosec):
    msg = PoseStamped()
    msg.header.stamp = Time(sec=sec, nanosec=nanosec)
    msg.header.frame_id = frame
    msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = position
    o = msg.pose.orientation
    o.x, o.y, o.z, o.w = q
    try:
        command = parse_pose_stamped(msg, 'world', 3.0)
    except MalformedCommand as error:
        assert error.reason and '\n' not in error.reason and '\r' not in error.reason
        assert len(error.reason) <= REASON_MAX_CHARS, len(error.reason)
        return
    assert np.all(np.isfinite(command.pose))
    assert abs(np.linalg.norm(q) - 1.0) <= 1e-6
    # the angles reproduce the quaternion's rotation (R = Rx Ry Rz)
    expected = Rotation.from_quat(np.array(q) / np.linalg.norm(q)).as_matrix()
    got = Rotation.from_euler('XYZ', command.pose[3:6]).as_matrix()
    assert np.allclose(got, expected, atol=1e-6)
