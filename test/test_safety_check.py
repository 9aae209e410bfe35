"""The combined safety check: every criterion with its figures, tensions and zeta_9 for the
thesis manipulator, bad input, and the `check` command."""
import json
import subprocess
import sys

import numpy as np
import pytest

from cdpm_twin.model.collision import clearances, collision_model
from cdpm_twin.model.kinematics import inverse_kinematics, structure_matrix
from cdpm_twin.model.loads import gravity_wrenches, prismatic_joint_force
from cdpm_twin.model.manipulator import load_manipulator, package_share_path, thesis_manipulator
from cdpm_twin.model.safety import SafetyThresholds, check_poses
from cdpm_twin.model.segments import segment_distance
from cdpm_twin.model.statics import distribute_tensions, wrench_feasible_lp

MANIP = thesis_manipulator()


def test_pair_table_is_84_named_pairs_in_the_documented_order():
    model = collision_model(MANIP)
    assert len(model.capsule_names) == 17 and model.pair_count == 84
    names = model.pair_names
    assert names[0] == 'cable_1/cable_2' and names[27] == 'cable_7/cable_8'
    assert 'cable_1/cable_5' in names and 'cable_4/cable_8' in names
    assert 'cable_3/body2_B1B2' in names and 'cable_7/column' in names
    # a cable is never paired with a platform segment that ends at its own anchor
    assert 'cable_1/body2_B1B2' not in names and 'cable_1/body2_B4B1' not in names
    assert 'cable_5/body3_B5B6' not in names and 'cable_5/body3_B8B5' not in names
    assert sum(n.endswith('/column') for n in names) == 8
    assert sum('/body' in n for n in names) == 48
    assert len(set(names)) == 84


def test_every_clearance_is_the_pairs_distance_minus_radii():
    rng = np.random.default_rng(7)
    poses = np.column_stack([rng.uniform(3, 7, (50, 3)), rng.uniform(-0.5, 0.5, (50, 3)),
                             rng.uniform(2, 4, 50)])
    c = clearances(MANIP, poses)
    kin = inverse_kinematics(MANIP, poses)
    model = collision_model(MANIP)
    # rebuild the capsules by hand from the definitions in the thesis (section 3.1.2)
    for n in range(5):
        B, A = kin.anchors_m[n], MANIP.frame_points_m
        o2, axis = kin.origin_body2_m[n], kin.axis_world[n]
        segs = {f'cable_{i + 1}': (A[i], B[i], 0.1) for i in range(8)}
        for i, j in ((0, 1), (1, 2), (2, 3), (3, 0)):
            segs[f'body2_B{i + 1}B{j + 1}'] = (B[i], B[j], 0.2)
            segs[f'body3_B{i + 5}B{j + 5}'] = (B[i + 4], B[j + 4], 0.2)
        segs['column'] = (o2, o2 + 4.5 * axis, 0.5)
        for k, name in enumerate(model.pair_names):
            first, second = name.split('/')
            (p0, p1, r1), (q0, q1, r2) = segs[first], segs[second]
            assert c.clearance_m[n, k] == pytest.approx(
                float(segment_distance(p0, p1, q0, q1)) - r1 - r2, abs=1e-12)


def test_tensions_balance_gravity_and_zeta9_balances_body3():
    rng = np.random.default_rng(8)
    poses = np.column_stack([rng.uniform(4, 6, (300, 2)), rng.uniform(3, 6, 300),
                             rng.uniform(-0.15, 0.15, (300, 3)), rng.uniform(2, 4, 300)])
    rep = check_poses(MANIP, poses)
    kin = rep.kinematics
    a = structure_matrix(MANIP, kin)
    w2, w3 = gravity_wrenches(MANIP, kin)
    feasible = rep.wrench_feasible
    assert feasible.sum() > 100
    tau = rep.tensions_n[feasible]
    residual = np.einsum('nij,nj->ni', a[feasible], tau) - (w2 + w3)[feasible]
    assert np.max(np.abs(residual)) <= 1e-9
    assert np.all(tau >= MANIP.tension_min_n - 1e-9) and np.all(tau <= MANIP.tension_max_n + 1e-9)
    # total force is zero, so along u23 body 2's side balances body 3's side (eq. 3.3.11)
    u = kin.cable_units[feasible]
    axis = kin.axis_world[feasible]
    lower = -np.einsum('nk,nkj,nj->n', tau[:, :4], u[:, :4], axis) - np.einsum(
        'nj,nj->n', w2[feasible, :3], axis)
    assert np.allclose(rep.prismatic_force_n[feasible], lower, atol=1e-8)
    # infeasible verdicts agree with an LP
    lp = wrench_feasible_lp(a, w2 + w3, MANIP.tension_min_n, MANIP.tension_max_n)
    assert np.array_equal(lp, feasible)


def test_prismatic_force_without_load_is_eq_3_3_11_both_ways():
    kin = inverse_kinematics(MANIP, [5, 5, 5, 0.1, -0.05, 0.2, 3.0])
    a = structure_matrix(MANIP, kin)
    internal = distribute_tensions(a, np.zeros(6), 10.0, 3000.0)   # A tau = 0: no load
    tau = internal.tensions
    zeta9 = prismatic_joint_force(MANIP, kin, tau)
    upper = np.sum(tau[4:, None] * kin.cable_units[4:], axis=0) @ kin.axis_world
    lower = -np.sum(tau[:4, None] * kin.cable_units[:4], axis=0) @ kin.axis_world
    assert zeta9 == pytest.approx(upper, abs=1e-9) and zeta9 == pytest.approx(lower, abs=1e-9)


def test_stroke_outside_range_is_a_limit_violation_not_an_exception():
    rep = check_poses(MANIP, [5, 5, 5, 0, 0, 0, 4.5])
    assert not rep.safe and rep.limit_violation and not rep.collision
    reasons = rep.reasons()
    assert [r['criterion'] for r in reasons] == ['limit']
    assert reasons[0]['figures'] == {'limit': 'stroke', 's23_m': 4.5, 'min_m': 2.0, 'max_m': 4.0}


def test_cable_length_limit_names_the_cable():
    rep = check_poses(MANIP, [9.25, 1.25, 7.8, 0, 0, 0, 2.0])   # B1 0.2 m below A1
    limits = [r for r in rep.reasons() if r['criterion'] == 'limit']
    assert any(r['figures']['limit'] == 'cable_1_length' for r in limits)


def test_collision_reasons_list_pairs_with_clearances():
    pose = np.array([5, 5, 5, 27 / 100 * np.pi / 8, 0, 0, 4.0])   # thesis X_28 of d
    rep = check_poses(MANIP, pose)
    (reason,) = [r for r in rep.reasons() if r['criterion'] == 'collision']
    assert set(reason['figures']['pairs']) == {'cable_1/cable_5', 'cable_4/cable_8'}
    assert all(e <= 0 for e in reason['figures']['pairs'].values())


def test_force_closure_reason_gives_margin_and_threshold():
    rep = check_poses(MANIP, [5, 5, 1.0, 0, 0, 0, 2.0])   # thesis b below z = 2
    (reason,) = [r for r in rep.reasons() if r['criterion'] == 'force_closure_singular']
    assert reason['figures']['margin'] <= 1e-3 and reason['figures']['threshold'] == 1e-3


def test_thresholds_move_the_verdict():
    pose = [5, 5, 5, 0.1, 0, 0, 4.0]   # clearance of cable_1/cable_5 is small but positive
    assert check_poses(MANIP, pose).safe
    strict = SafetyThresholds(clearance_min_m=0.05)
    assert not check_poses(MANIP, pose, strict).safe


def test_batches_of_any_leading_shape():
    rng = np.random.default_rng(9)
    poses = np.column_stack([rng.uniform(4, 6, (12, 3)), np.zeros((12, 3)),
                             rng.uniform(2, 4, 12)]).reshape(3, 4, 7)
    rep = check_poses(MANIP, poses)
    assert rep.safe.shape == (3, 4) and rep.clearances.clearance_m.shape == (3, 4, 84)
    single = check_poses(MANIP, poses[1, 2])
    assert np.array_equal(single.clearances.clearance_m, rep.clearances.clearance_m[1, 2])


@pytest.mark.parametrize('bad', [[5, 5, 5, 0, 0, np.nan, 2], [5, 5, np.inf, 0, 0, 0, 2],
                                 [5, 5, 5, 0, 0, 0], np.ones((2, 8))])
def test_bad_input_raises_value_error(bad):
    with pytest.raises(ValueError, match='poses'):
        check_poses(MANIP, bad)


def test_bad_external_wrench_raises():
    with pytest.raises(ValueError, match='external_wrench'):
        check_poses(MANIP, [5, 5, 5, 0, 0, 0, 3], external_wrench=[0, 0, np.nan, 0, 0, 0])


def test_rigid_robot_runs_through_the_same_check():
    rigid = load_manipulator(package_share_path('params', 'rigid_8cable_robot.yaml'))
    rep = check_poses(rigid, [3, 2, 1.35, 0, 0, 0, 0.3])
    assert rep.safe and rep.clearances.clearance_m.shape[-1] == collision_model(rigid).pair_count


def run_cli(*args):
    return subprocess.run([sys.executable, '-m', 'cdpm_twin.cli', *args],
                          capture_output=True, text=True, timeout=120)


def test_check_command_prints_the_whole_verdict():
    out = run_cli('check', '--pose', '5', '5', '5', str(27 / 100 * np.pi / 8), '0', '0', '4',
                  '--json')
    assert out.returncode == 1, out.stderr
    verdict = json.loads(out.stdout)
    assert verdict['safe'] is False and len(verdict['clearances_m']) == 84
    assert verdict['clearances_m']['cable_1/cable_5'] <= 0
    ok = run_cli('check', '--pose', '5', '5', '5', '0', '0', '0', '3')
    assert ok.returncode == 0 and ok.stdout.startswith('SAFE')


def test_cli_bad_manipulator_file_names_the_key(tmp_path):
    bad = tmp_path / 'bad.yaml'
    bad.write_text(open(package_share_path('params', 'thesis_manipulator.yaml')).read()
                   .replace('tension_max: 3000.0', 'tension_max: .nan'))
    out = run_cli('check', '--manipulator', str(bad), '--pose', '5', '5', '5', '0', '0', '0', '3')
    assert out.returncode == 2 and "'tension_max'" in out.stderr and 'finite' in out.stderr
