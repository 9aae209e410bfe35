"""Automatic stroke (cdpm_twin.analyses.redundancy): a safe s23 on the 6-DOF descent of thesis
trajectory a, collision-free rotation beyond the s23 = 4 limit (trajectories c/d), continuity
between consecutive commands, and the simulate command on a 6-DOF trajectory file."""
import dataclasses
import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest

from cdpm_twin.analyses import redundancy as rd
from cdpm_twin.analyses.trajectory import load_trajectory
from cdpm_twin.model.manipulator import load_manipulator, package_share_path, thesis_manipulator
from cdpm_twin.model.safety import check_poses, load_thresholds

DATA = os.path.join(os.path.dirname(os.path.abspath(__file__)), 'data')
STEP = rd.DEFAULT_MAX_STROKE_STEP_M


@pytest.fixture(scope='module')
def manip():
    return thesis_manipulator()


@pytest.fixture(scope='module')
def thresholds():
    return load_thresholds(package_share_path('params', 'safety_monitor.yaml'))


@pytest.fixture(scope='module')
def checker(manip, thresholds):
    """The compiled check (what the kinematics node resolves strokes with): the long
    trajectories below are resolved with it and checked with the numpy reference;
    test_given_strokes... and test_compiled_check... show that both resolve alike."""
    from cdpm_twin.kernels.fast_checker import FastChecker
    return FastChecker(manip, thresholds)


@pytest.fixture(scope='module')
def rotation_poses():
    """Simulations c/d without s23: phi_x = (k - 1) pi / 800, k = 1..101, at (5, 5, 5)."""
    poses = np.zeros((101, 7))
    poses[:, 0:3] = 5.0
    poses[:, 3] = np.arange(101) / 100 * math.pi / 8
    poses[:, 6] = np.nan
    return poses


@pytest.fixture(scope='module')
def rotation_any_safe(manip, thresholds, rotation_poses):
    """Reference: is ANY stroke of a fine grid (201 strokes, 0.01 m) safe at each step?"""
    strokes = np.linspace(2.0, 4.0, 201)
    poses = np.repeat(rotation_poses[:, None, :], len(strokes), axis=1)
    poses[..., 6] = strokes
    return check_poses(manip, poses, thresholds).safe.any(axis=1)


def test_margin_is_positive_exactly_where_the_safety_check_passes(manip, thresholds):
    rng = np.random.default_rng(7)
    poses = np.zeros((600, 7))
    poses[:, :3] = rng.uniform([0, 0, 0], [10, 10, 8], (600, 3))
    poses[:, 3:6] = rng.normal(0, 0.05, (600, 3))
    poses[:, 6] = rng.uniform(2, 4, 600)
    report = check_poses(manip, poses, thresholds)
    terms = rd.stroke_margins(report)
    assert np.array_equal(terms.safe, report.safe)
    assert np.array_equal(terms.score > 0, report.safe)
    assert np.array_equal(terms.margin > 0, ~report.collision & ~report.jacobian_singular
                          & ~report.force_closure_singular)
    assert 0.1 < report.safe.mean() < 0.9     # both kinds are present
    # the documented normalisation
    scales = rd.MarginScales()
    assert np.allclose(terms.clearance, report.min_clearance_m / scales.clearance_m)
    with pytest.raises(ValueError):
        rd.MarginScales(clearance_m=0.0)


def test_thesis_a_6dof_descent_is_safe_at_every_step(manip, thresholds, checker):
    trajectory = load_trajectory(os.path.join(DATA, 'thesis_a_6dof.yaml'))
    poses = trajectory.poses()
    assert poses.shape == (201, 7) and np.all(np.isnan(poses[:, 6]))
    assert poses[0, 2] == 4.5 and poses[-1, 2] == 0.5
    for method in ('plan', 'greedy'):
        resolved = rd.resolve_trajectory_strokes(manip, poses, thresholds, method=method,
                                                 checker=checker)
        assert np.array_equal(resolved[:, :6], poses[:, :6])
        strokes = resolved[:, 6]
        assert np.all((strokes >= 2.0) & (strokes <= 4.0))
        assert np.max(np.abs(np.diff(strokes))) <= STEP + 1e-9
        report = check_poses(manip, resolved, thresholds)
        assert report.safe.all(), method
        # below z = 2 the shortest stroke is force-closure singular: the platform extends
        assert np.all(strokes[poses[:, 2] <= 2.0] > 2.0)


def test_rotation_beyond_the_s23_4_collision(manip, thresholds):
    """At phi_x = 0.2 rad, (5, 5, 5), s23 = 4 collides (first collision 0.1038 rad); the chosen
    stroke does not."""
    pose = np.array([5, 5, 5, 0.2, 0, 0])
    assert check_poses(manip, np.append(pose, 4.0), thresholds).collision
    choice = rd.resolve_stroke(manip, pose, thresholds)
    assert choice.safe and choice.margin > 0
    report = check_poses(manip, np.append(pose, choice.stroke), thresholds)
    assert not report.collision and report.safe
    assert 2.0 <= choice.stroke < 3.0
    # from s23 = 4 it may move only max_stroke_step_m: the window says so
    limited = rd.resolve_stroke(manip, pose, thresholds, previous_stroke=4.0,
                                max_stroke_step_m=STEP)
    assert limited.window == pytest.approx((4.0 - STEP, 4.0))
    assert 4.0 - STEP - 1e-12 <= limited.stroke <= 4.0
    assert not limited.safe          # honest: no safe stroke within one step of 4


@pytest.mark.parametrize('method', ['plan', 'greedy'])
def test_rotation_c_d_is_safe_wherever_a_stroke_is_reachable(manip, thresholds, rotation_poses,
                                                             rotation_any_safe, method,
                                                             checker):
    resolved = rd.resolve_trajectory_strokes(manip, rotation_poses, thresholds, method=method,
                                             checker=checker)
    strokes = resolved[:, 6]
    assert np.max(np.abs(np.diff(strokes))) <= STEP + 1e-9
    report = check_poses(manip, resolved, thresholds)
    # the first step with no safe stroke at all is step 71: phi_x = 0.27489, where s23 = 2
    # collides (thesis simulation c); before it, every chosen stroke is safe, well past
    # step 28, where s23 = 4 collides (simulation d)
    none_safe = int(np.argmin(rotation_any_safe))
    assert none_safe + 1 == 71
    assert report.safe[:none_safe].all()
    assert not report.collision[:none_safe].any()
    # beyond phi_x ~ 0.36 rad long strokes are collision-free again, but only because
    # cables 1/5 and 4/8 have passed through each other (the thesis's "tunnelling"): not
    # reachable from the start through safe poses, and not within the step limit
    assert rotation_any_safe[95:].all()
    assert not report.safe[70:].any()


def test_independent_resolution_is_safe_wherever_any_stroke_is(manip, thresholds,
                                                               rotation_poses,
                                                               rotation_any_safe):
    """Without a step limit each pose is resolved on its own: safe wherever some stroke is
    (including the crossed-cable poses past phi_x ~ 0.36 rad; see the test above)."""
    resolved = rd.resolve_trajectory_strokes(manip, rotation_poses, thresholds,
                                             max_stroke_step_m=None)
    report = check_poses(manip, resolved, thresholds)
    assert np.array_equal(report.safe, rotation_any_safe)


def test_given_strokes_are_kept_and_reached_within_the_step_limit(manip, thresholds, checker):
    poses = np.zeros((61, 7))
    poses[:, 0:3] = 5.0
    poses[:, 3] = np.linspace(0.0, 0.2, 61)
    poses[:, 6] = np.nan
    poses[0, 6] = 4.0           # starts extended: must retract in time for the rotation
    poses[40, 6] = 2.5          # a given waypoint in the middle
    for method in ('plan', 'greedy'):
        resolved = rd.resolve_trajectory_strokes(manip, poses, thresholds,
                                                 max_stroke_step_m=0.05, method=method)
        assert resolved[0, 6] == 4.0 and resolved[40, 6] == 2.5
        assert np.max(np.abs(np.diff(resolved[:, 6]))) <= 0.05 + 1e-9
        assert check_poses(manip, resolved, thresholds).safe.all(), method
        # the compiled check resolves the same strokes (the trajectories above use it)
        compiled = rd.resolve_trajectory_strokes(manip, poses, thresholds,
                                                 max_stroke_step_m=0.05, method=method,
                                                 checker=checker)
        np.testing.assert_allclose(compiled[:, 6], resolved[:, 6], rtol=0, atol=1e-12)
    bad = np.array([[5, 5, 5, 0, 0, 0, 2.0], [5, 5, 5, 0, 0, 0, np.nan],
                    [5, 5, 5, 0, 0, 0, 4.0]])
    with pytest.raises(ValueError, match='too far apart'):
        rd.resolve_trajectory_strokes(manip, bad, thresholds, max_stroke_step_m=0.05)
    with pytest.raises(ValueError, match='non-finite'):
        rd.resolve_trajectory_strokes(manip, [[5, np.nan, 5, 0, 0, 0, np.nan]], thresholds)


def test_greedy_online_commands_are_continuous(manip, thresholds, rotation_poses):
    """What a node does per 6-DOF command: resolve_stroke with the previous stroke."""
    previous = None
    strokes = []
    for pose in rotation_poses[:60]:
        choice = rd.resolve_stroke(manip, pose[:6], thresholds, previous_stroke=previous,
                                   max_stroke_step_m=0.03)
        if previous is not None:
            assert abs(choice.stroke - previous) <= 0.03 + 1e-12
        assert choice.safe
        strokes.append(choice.stroke)
        previous = choice.stroke
    assert strokes[-1] <= 2.3     # retracted: s23 = 2.3 collides from phi_x ~ 0.23 rad


def test_compiled_check_gives_the_same_strokes(manip, thresholds, rotation_poses):
    """resolve_stroke with the FastChecker (what the kinematics node runs) against the numpy
    check_poses path: the same stroke (1e-12 m), margin and verdict, on the thesis rotation
    (online, step-limited) and on random 6-DOF poses (whole range)."""
    from cdpm_twin.kernels.fast_checker import FastChecker
    checker = FastChecker(manip, thresholds)
    rng = np.random.default_rng(3)
    random6 = np.column_stack([rng.uniform(2, 8, (80, 3)), rng.normal(0, 0.15, (80, 3))])
    previous = None
    cases = [(pose[:6], True) for pose in rotation_poses[:80]] + [(p, False) for p in random6]
    for pose6, online in cases:
        kwargs = dict(previous_stroke=previous, max_stroke_step_m=0.03) if online else {}
        numpy_choice = rd.resolve_stroke(manip, pose6, thresholds, **kwargs)
        fast_choice = rd.resolve_stroke(manip, pose6, thresholds, checker=checker, **kwargs)
        assert abs(fast_choice.stroke - numpy_choice.stroke) <= 1e-12, pose6
        assert fast_choice.safe == numpy_choice.safe
        assert abs(fast_choice.margin - numpy_choice.margin) <= 1e-9
        if online:
            previous = numpy_choice.stroke
    stricter = dataclasses.replace(thresholds, clearance_min_m=0.05)
    with pytest.raises(ValueError, match='thresholds'):    # a checker for other thresholds
        rd.resolve_stroke(manip, random6[0], stricter, checker=checker)


def test_fixed_stroke_manipulator_keeps_its_stroke(thresholds):
    rigid = load_manipulator(package_share_path('params', 'rigid_8cable_robot.yaml'))
    poses = np.array([[3, 2, 1.5, 0, 0, 0, np.nan], [3, 2, 1.4, 0, 0, 0, np.nan]])
    resolved = rd.resolve_trajectory_strokes(rigid, poses, thresholds)
    assert np.all(resolved[:, 6] == rigid.stroke_min_m)
    assert rd.resolve_stroke(rigid, poses[0, :6], thresholds).stroke == rigid.stroke_min_m


def test_simulate_command_resolves_a_6dof_trajectory_file(tmp_path):
    proc = subprocess.run(
        [sys.executable, '-m', 'cdpm_twin.cli', 'simulate', '--trajectory',
         os.path.join(DATA, 'thesis_a_6dof.yaml'), '--json', '--no-plots', '--out',
         str(tmp_path / 'a6')], capture_output=True, text=True, timeout=120, check=True)
    summary = json.loads(proc.stdout)
    assert summary['steps'] == 201
    assert summary['unsafe_steps'] == []
