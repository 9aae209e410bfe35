"""Workspace analysis (cdpm_twin.analyses.workspace, `cdpm-twin workspace`): the thesis's two
workspace statements from the module's own numbers, checked against check_poses on either
side, and the adjustable workspace containing every fixed-stroke one (also by brute force)."""
import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest

from cdpm_twin.analyses import workspace as ws
from cdpm_twin.model.collision import collision_model
from cdpm_twin.model.manipulator import load_manipulator, package_share_path, thesis_manipulator
from cdpm_twin.model.safety import SafetyThresholds, check_poses, load_thresholds
from cdpm_twin.tools.workspace_summary import thesis_step


@pytest.fixture(scope='module')
def manip():
    return thesis_manipulator()


@pytest.fixture(scope='module')
def thresholds():
    return load_thresholds(package_share_path('params', 'safety_monitor.yaml'))


def test_grid_volumes_are_exact_for_a_full_box():
    grid = ws.box_grid(((0, 10), (0, 10), (0, 8)), 0.25)
    assert grid.shape == (41, 41, 33)
    assert grid.box_volume_m3() == pytest.approx(800.0)
    assert grid.box_volume_m3((0.0, 4.0)) == pytest.approx(400.0)
    assert ws.default_bounds(thesis_manipulator()) == ((0, 10), (0, 10), (0, 8))
    assert ws.parse_orientation('pi/8, 0,-0.1') == pytest.approx((math.pi / 8, 0, -0.1))
    with pytest.raises(ValueError):
        ws.parse_orientation('__import__("os")')


def test_below_the_lower_frame_plane_only_the_adjustable_platform_is_force_closed(
        manip, thresholds):
    """Thesis 4.2.1: at (5, 5, z), z in [0.5, 2), s23 = 2 is force-closure singular while some
    s23 in [2, 4] is collision-free and force-closed."""
    strokes = ws.stroke_grid(manip, 9)
    column = ws.column_reach(manip, 5.0, 5.0, 4.0, 0.0, strokes, step=0.05,
                             thresholds=thresholds)
    crit = 'collision_free_force_closed'
    z = column.z_samples
    part = (z >= 0.5 - 1e-9) & (z < 2.0 - 1e-9)
    assert part.sum() == 30
    assert not np.any(column.flags['force_closed'][part, 0])          # s23 = 2 singular
    assert np.all(np.any(column.flags[crit][part], axis=1))             # adjustable reaches
    # the module's own boundary: s23 = 2 fails just above z = 2 (margin threshold 1e-3),
    # the longest stroke reaches almost to the floor
    assert 2.0 <= column.lowest[crit][0] < 2.01
    assert column.failed_criteria[crit][0] == ['force_closed']
    assert np.min(column.lowest_ok[crit]) < 0.01
    # the verdicts of check_poses at those poses, independently of the module's flags
    for zk in z[part]:
        rep = check_poses(manip, np.array([5, 5, zk, 0, 0, 0, 2.0]), thresholds)
        assert rep.force_closure_singular
        poses = np.array([[5, 5, zk, 0, 0, 0, s] for s in strokes])
        rep = check_poses(manip, poses, thresholds)
        assert np.any(~rep.collision & ~rep.force_closure_singular)


@pytest.mark.parametrize('stroke, low, high, step', [(4.0, 0.1031, 0.10603, 28),
                                                     (2.0, 0.27096, 0.27489, 71)])
def test_first_collision_phi_x_at_5_5_5(manip, thresholds, stroke, low, high, step):
    """Thesis 4.2.2: the continuous first-collision angle lies between the thesis's step
    before (not colliding) and its first colliding step."""
    rot = ws.rotation_range(manip, (5, 5, 5), [stroke], 'x', thresholds=thresholds,
                            criteria=('collision_free',))
    for result in (rot.positive['collision_free'], rot.negative['collision_free']):
        first, last = float(result.first_fail[0]), float(result.last_ok[0])
        assert low < first <= high
        assert 0 < first - last <= 1e-6
        assert thesis_step(first) == step
    plus = rot.positive['collision_free']
    assert rot.negative['collision_free'].first_fail[0] == pytest.approx(
        plus.first_fail[0], abs=2e-6)            # the manipulator is symmetric in y
    first, last = float(plus.first_fail[0]), float(plus.last_ok[0])
    # either side, by check_poses: nothing collides from 0 up to `last`, `first` collides
    angles = np.append(np.linspace(0.0, last, 400), [last, first])
    poses = np.array([[5, 5, 5, a, 0, 0, stroke] for a in angles])
    rep = check_poses(manip, poses, thresholds)
    assert not np.any(rep.collision[:-1])
    assert rep.collision[-1]
    names = collision_model(manip).pair_names
    hit = sorted(names[k] for k in np.flatnonzero(rep.colliding_pairs[-1]))
    assert hit == ['cable_1/cable_5', 'cable_4/cable_8']
    # and the thesis's own samples: step - 1 collision-free, step colliding
    steps = np.array([[5, 5, 5, (k - 1) * math.pi / 800, 0, 0, stroke] for k in (step - 1, step)])
    assert check_poses(manip, steps, thresholds).collision.tolist() == [False, True]


def test_adjustable_workspace_contains_every_fixed_stroke(manip, thresholds):
    grid = ws.box_grid(((0, 10), (0, 10), (0, 8)), 2.0)
    sweep = ws.sweep_workspace(manip, grid, [(0, 0, 0), (0.2, 0, 0)],
                               ws.stroke_grid(manip, 3), thresholds)
    volumes = sweep.volumes()
    for criterion in ws.WORKSPACE_CRITERIA:
        adjustable = sweep.adjustable(criterion)
        for k in range(len(sweep.strokes)):
            assert np.all(adjustable >= sweep.fixed(criterion, k))
        v = volumes[criterion]
        assert np.all(v['adjustable_m3'][:, None] >= v['fixed_m3'] - 1e-12)
        assert np.all(v['ratio_adjustable_to_best_fixed'][v['best_fixed_m3'] > 0] >= 1.0)
    # a tilt of 0.2 rad: the longest stroke loses more than the shortest (thesis 4.2.2)
    safe = volumes['safe']['fixed_m3'][1]
    assert safe[0] > safe[-1]


def test_volumes_match_a_brute_force_count(manip, thresholds):
    """Independent count: plain loops, one check_poses call per pose, its own weights."""
    bounds = ((0, 10), (0, 10), (0, 7.5))
    grid = ws.box_grid(bounds, 2.5)
    strokes = np.array([2.0, 3.0, 4.0])
    orientation = (0.15, 0.0, 0.0)
    sweep = ws.sweep_workspace(manip, grid, [orientation], strokes, thresholds)
    volumes = sweep.volumes()
    tests = {'safe': lambda r: r.safe, 'collision_free': lambda r: not r.collision,
             'force_closed': lambda r: not r.force_closure_singular}
    fixed = {c: np.zeros(len(strokes)) for c in tests}
    adjustable = {c: 0.0 for c in tests}
    for x in np.arange(0, 10.01, 2.5):
        for y in np.arange(0, 10.01, 2.5):
            for z in np.arange(0, 7.51, 2.5):
                w = 1.0
                for value, (lo, hi) in zip((x, y, z), bounds):
                    w *= 0.5 if value in (lo, hi) else 1.0
                reports = [check_poses(manip, np.array([x, y, z, *orientation, s]),
                                       thresholds) for s in strokes]
                for c, test in tests.items():
                    ok = np.array([bool(test(r)) for r in reports])
                    fixed[c] += w * ok
                    adjustable[c] += w * ok.any()
    cell = 2.5 ** 3
    for c in tests:
        assert volumes[c]['fixed_m3'][0] == pytest.approx(fixed[c] * cell)
        assert volumes[c]['adjustable_m3'][0] == pytest.approx(adjustable[c] * cell)
        assert adjustable[c] >= fixed[c].max()
    assert 0 < volumes['safe']['adjustable_m3'][0] < grid.box_volume_m3()


def test_rigid_robot_has_one_stroke_and_adjustable_equals_fixed(thresholds):
    rigid = load_manipulator(package_share_path('params', 'rigid_8cable_robot.yaml'))
    strokes = ws.stroke_grid(rigid, 9)
    assert strokes.tolist() == [rigid.stroke_min_m]
    grid = ws.box_grid(ws.default_bounds(rigid), 1.0)
    sweep = ws.sweep_workspace(rigid, grid, strokes=strokes, thresholds=thresholds)
    assert np.array_equal(sweep.adjustable('safe'), sweep.fixed('safe', 0))
    assert sweep.volumes()['safe']['adjustable_m3'][0] > 0


def test_quick_command_writes_results_and_states_the_thesis_numbers(tmp_path):
    out = tmp_path / 'ws'
    proc = subprocess.run(
        [sys.executable, '-m', 'cdpm_twin.cli', 'workspace', '--', '--quick', '--json',
         '--out', str(out)], capture_output=True, text=True, timeout=120, check=True)
    summary = json.loads(proc.stdout)
    assert '%' in proc.stderr                     # the progress line
    for key in ('npz', 'volumes_csv', 'summary_json', 'summary_txt', 'plot_slices_xz',
                'plot_slices_xy', 'plot_phi_x_range', 'plot_volumes'):
        assert os.path.getsize(summary['files'][key]) > 0
    rot = summary['rotation_x']
    assert 0.1031 < rot['first_collision_at_max_stroke_rad'] <= 0.10603
    assert 0.27096 < rot['first_collision_at_min_stroke_rad'] <= 0.27489
    assert rot['thesis_grid_step_at_max_stroke'] == 28
    assert rot['thesis_grid_step_at_min_stroke'] == 71
    column = summary['column']
    assert column['fraction_of_line_per_stroke']['2'] == pytest.approx(0.5, abs=0.01)
    assert column['adjustable_fraction_of_line'] > 0.99
    vol = summary['orientations'][0]['volumes']['safe']
    assert vol['adjustable_m3'] >= max(vol['fixed_m3'].values())
    assert len(summary['statements']) >= 4
    with np.load(summary['files']['npz']) as data:
        assert data['flags_safe'].shape == (1, 11, 11, 9, 5)
    header = open(summary['files']['volumes_csv'], encoding='utf-8').readline().strip()
    assert header.split(',')[-3:] == ['s23_m', 'volume_m3', 'fraction']


def test_thresholds_are_used(manip):
    """A larger clearance threshold shrinks the reachable rotation."""
    loose = ws.rotation_range(manip, (5, 5, 5), [4.0], criteria=('collision_free',),
                              step=0.01)
    strict = ws.rotation_range(manip, (5, 5, 5), [4.0], criteria=('collision_free',),
                               step=0.01, thresholds=SafetyThresholds(clearance_min_m=0.05))
    assert strict.positive['collision_free'].first_fail[0] < \
        loose.positive['collision_free'].first_fail[0]
