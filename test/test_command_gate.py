"""The safety gate's logic in-process, without ROS (cdpm_twin.gate): the two phases (check
decides and changes nothing, commit moves the start), the start pose (unknown, restored,
measured), the state file and the status snapshot.

References independent of the gate: the numpy reference `safety.check_poses` for the end
pose's figures and for a brute-force sampling of the straight-line motion, the thesis
manipulator, and the state file's JSON read back with `json`. The same behaviour through real
processes: test_fail_safe_gate.py, test_faults.py, test_nodes_live.py.
"""
import json
import os

import numpy as np
import pytest

from cdpm_twin.gate.command_gate import CommandGate
from cdpm_twin.gate.state_file import (STATE_FORMAT, StateFile, StateFileError,
                                       read_state_file)
from cdpm_twin.gate.recent_set import RecentSet
from cdpm_twin.gate.status import (ERROR, OK, check_statuses, measured_verdict,
                                   start_pose_status)
from cdpm_twin.gate.command_check import CommandChecker
from cdpm_twin.model.manipulator import thesis_manipulator
from cdpm_twin.model.safety import SafetyThresholds, check_poses

TIMEOUT_S = 0.5          # command_timeout_s: one stream for the rate limits
APART_S = 10.0           # commands this far apart are separate streams (no implied speed)


def d_pose(phi):
    """Thesis trajectory d: body 2 tilted by phi_x (rad); collision for phi_x in about
    [0.104, 0.361] (test_motion.py locates it), safe on either side."""
    return np.array([5.0, 5.0, 5.0, phi, 0.0, 0.0, 4.0])


@pytest.fixture(scope='module')
def manip():
    return thesis_manipulator()


@pytest.fixture(scope='module')
def thr():
    return SafetyThresholds()


@pytest.fixture
def state_path(tmp_path):
    return str(tmp_path / 'state' / 'monitor.json')


def make_gate(manip, thr, path, initial=None, restore=True):
    state_file = StateFile(path, manip.name, 'world')
    assert state_file.make_folder() is None
    gate = CommandGate(manip, thr, state_file, TIMEOUT_S, measured_timeout_s=0.25,
                       start_pose_tolerance=0.01)
    if restore:
        gate.restore(initial)
    return gate


def check(gate, pose, k, now_s=None, stamp_s=None, pose_rate=None):
    """The k-th command of a test: stamp k s, checked at k * APART_S unless given."""
    stamp_s = float(k) if stamp_s is None else stamp_s
    now_s = k * APART_S if now_s is None else now_s
    return gate.check(pose, f'{int(stamp_s)}.{round((stamp_s % 1) * 1e9):09d}', stamp_s,
                      now_s, pose_rate)


def approve(gate, decision):
    decision = gate.persist(decision)
    assert decision.approved, decision.reasons
    gate.commit(decision)
    return decision


# -- the two phases -----------------------------------------------------------------------------

def test_check_changes_nothing(manip, thr, state_path):
    x0, x1 = d_pose(0.0), d_pose(0.05)
    gate = make_gate(manip, thr, state_path, initial=x0)
    first = check(gate, x1, 1)
    assert first.approved and first.reasons == () and first.start_source == 'approved'
    np.testing.assert_array_equal(first.start_pose, x0)
    # nothing moved: the start, the state file, the status
    np.testing.assert_array_equal(gate.last_approved_pose, x0)
    assert not os.path.exists(state_path)
    snap = gate.snapshot(APART_S)
    assert snap.checks == 0 and snap.last is None and snap.state_writes == 0
    # the same command again gets the same decision, bit for bit
    again = check(gate, x1, 1)
    np.testing.assert_array_equal(again.positions_m, first.positions_m)
    np.testing.assert_array_equal(again.start_pose, first.start_pose)
    assert again.end.min_clearance_m == first.end.min_clearance_m


def test_the_decision_carries_the_setpoints_and_figures_of_check_poses(manip, thr, state_path):
    x0, x1 = d_pose(0.0), d_pose(0.05)
    gate = make_gate(manip, thr, state_path, initial=x0)
    rate = np.array([0.01, 0.0, 0.0, 0.02, 0.0, 0.0, 0.0])
    decision = check(gate, x1, 1, pose_rate=rate)
    ref = check_poses(manip, x1, thr)
    assert decision.approved and bool(ref.safe)
    np.testing.assert_allclose(decision.positions_m, ref.actuator_positions, atol=1e-12)
    np.testing.assert_allclose(decision.end.clearance_m, ref.clearances.clearance_m,
                               atol=1e-12)
    assert decision.end.min_clearance_m == pytest.approx(
        float(np.min(ref.clearances.clearance_m)), abs=1e-12)
    assert decision.end.sigma_min == pytest.approx(float(ref.sigma_min), rel=1e-9)
    assert decision.end.force_closure_margin == pytest.approx(
        float(ref.force_closure_margin), abs=1e-9)
    assert decision.end.s23_m == 4.0 and decision.end.colliding_pairs == ()
    np.testing.assert_allclose(decision.efforts_n[:-1], ref.tensions_n, rtol=1e-6, atol=1e-6)
    # q dot = dq/dX X dot, against a central difference of check_poses' actuator positions
    h = 1e-6
    dq = (check_poses(manip, x1 + h * rate, thr).actuator_positions
          - check_poses(manip, x1 - h * rate, thr).actuator_positions) / (2 * h)
    np.testing.assert_allclose(decision.rates_mps, dq, atol=1e-8)
    assert set(decision.end.key_figures()) == {
        'min_clearance_m', 'min_clearance_pair', 'sigma_min', 'condition_number',
        'force_closure_margin'}


def test_commit_moves_the_start_and_persist_keeps_it(manip, thr, state_path):
    x0, x1, x2 = d_pose(0.0), d_pose(0.05), d_pose(0.08)
    gate = make_gate(manip, thr, state_path, initial=x0)
    approve(gate, check(gate, x1, 1))
    np.testing.assert_array_equal(gate.last_approved_pose, x1)
    pose, stamp = read_state_file(state_path, manip.name)
    np.testing.assert_array_equal(pose, x1)          # repr round-trips exactly
    assert stamp == '1.000000000'
    nxt = check(gate, x2, 2)
    assert nxt.approved
    np.testing.assert_array_equal(nxt.start_pose, x1)
    np.testing.assert_array_equal(nxt.verdict.motion.start_pose, x1)


def test_a_decision_never_committed_leaves_the_old_start(manip, thr, state_path):
    """A failed publish: the node does not commit. The next command is checked from the old
    start, and the rate limits' reference is the old approval too."""
    x0, x1, x2 = d_pose(0.0), d_pose(0.05), d_pose(0.06)
    gate = make_gate(manip, thr, state_path, initial=x0)
    lost = check(gate, x1, 1, now_s=100.0, stamp_s=1.0)
    assert lost.approved                                 # ... but never committed
    nxt = check(gate, x2, 2, now_s=100.01, stamp_s=1.0)
    np.testing.assert_array_equal(nxt.start_pose, x0)
    np.testing.assert_array_equal(nxt.verdict.motion.start_pose, x0)
    # the same stamp as the lost approval is no duplicate: nothing was approved
    assert nxt.approved, nxt.reasons
    # had it been committed, the same stamp within one stream is refused (rate_limit)
    gate.commit(lost)
    dup = check(gate, x2, 2, now_s=100.01, stamp_s=1.0)
    assert not dup.approved and dup.criteria == ('rate_limit',)
    np.testing.assert_array_equal(dup.start_pose, x1)


def test_commit_refuses_a_veto(manip, thr, state_path):
    gate = make_gate(manip, thr, state_path, initial=d_pose(0.0))
    veto = check(gate, d_pose(0.2), 1)                   # in collision
    assert not veto.approved
    with pytest.raises(ValueError):
        gate.commit(veto)
    assert gate.persist(veto) is veto and not os.path.exists(state_path)


def test_a_tunnelling_command_is_vetoed_as_brute_force_sampling_finds(manip, thr, state_path):
    x0, x1 = d_pose(0.0), d_pose(0.37)
    ends = check_poses(manip, np.stack([x0, x1]), thr)
    assert ends.safe.all()                               # both ends safe
    ts = np.linspace(0.0, 1.0, 2001)
    samples = check_poses(manip, (1 - ts)[:, None] * x0 + ts[:, None] * x1, thr)
    hit = int(np.argmax(samples.collision))
    assert samples.collision[hit] and not samples.collision[:hit].any()
    gate = make_gate(manip, thr, state_path, initial=x0)
    decision = check(gate, x1, 1)
    assert not decision.approved and decision.criteria == ('collision',)
    figures = decision.reasons[0]['figures']
    assert figures['along_motion'] is True
    assert ts[hit - 1] <= figures['t'] <= ts[hit]        # the first contact, bracketed
    assert decision.message.startswith('veto: ') and 'collision' in decision.message
    # the end pose itself is fine: its figures say so
    assert decision.end.colliding_pairs == () and decision.positions_m is None


def test_an_unsafe_end_pose_gives_the_reasons_of_check_poses(manip, thr, state_path):
    gate = make_gate(manip, thr, state_path, initial=d_pose(0.0))
    x1 = d_pose(0.2)
    decision = check(gate, x1, 1)
    ref = check_poses(manip, x1, thr)
    assert not ref.safe and not decision.approved
    assert [r['criterion'] for r in ref.reasons()] == list(decision.criteria)
    assert set(decision.end.colliding_pairs) == set(
        ref.reasons()[0]['figures']['pairs'])
    statuses = {s.name: s for s in check_statuses(_recorded(gate, decision), thr)}
    assert statuses['collision'].level == ERROR
    assert statuses['collision'].message.startswith('self-collision: ')


def test_checker_verdict_depends_on_start_and_pose_only(manip, thr):
    """CommandChecker keeps no start pose: an interleaved check from elsewhere changes
    nothing of a repeated one."""
    checker = CommandChecker(manip, thr)
    x0, x1 = d_pose(0.0), d_pose(0.05)
    a = checker.check(x1, x0)
    checker.check(d_pose(0.37), d_pose(0.45))
    b = checker.check(x1, x0)
    assert a.safe and b.safe
    assert a.motion.evaluations == b.motion.evaluations
    np.testing.assert_array_equal(a.motion.start_pose, b.motion.start_pose)
    unknown = checker.check(x1, None)
    assert not unknown.safe and unknown.start_source == 'unknown'
    assert unknown.reasons()[0]['criterion'] == 'start_pose_unknown'


# -- the start pose -----------------------------------------------------------------------------

def test_unknown_start_is_a_veto_until_a_measured_pose_is_adopted(manip, thr, state_path):
    gate = make_gate(manip, thr, state_path)             # no state file, no initial_pose
    assert gate.restored_from == 'none' and 'missing' in gate.restore_problem
    assert not gate.start_known(0.0)
    veto = check(gate, d_pose(0.05), 1, now_s=0.0)
    assert not veto.approved and veto.criteria == ('start_pose_unknown',)
    assert veto.start_pose is None and veto.start_source == 'unknown'
    assert 'start pose unknown' in veto.message
    # the robot measured at x0 (its actuator positions from check_poses)
    x0 = d_pose(0.0)
    q = check_poses(manip, x0, thr).actuator_positions
    sample = gate.update_measured(q[:-1], q[-1], received_s=1.0)
    assert sample.consistent
    assert gate.start_known(1.1)
    decision = check(gate, d_pose(0.05), 2, now_s=1.1)
    assert decision.approved and decision.start_source == 'measured'
    np.testing.assert_allclose(decision.start_pose, x0, atol=1e-9)
    # stale again after measured_timeout_s: unknown again (nothing was committed)
    assert not gate.start_known(2.0)
    assert check(gate, d_pose(0.05), 3, now_s=2.0).criteria == ('start_pose_unknown',)


def test_the_measured_pose_is_the_start_only_when_the_robot_is_elsewhere(
        manip, thr, state_path):
    x0 = d_pose(0.0)
    gate = make_gate(manip, thr, state_path, initial=x0)
    near = x0 + np.array([0.005, 0, 0, 0, 0, 0, 0])      # within start_pose_tolerance
    q = check_poses(manip, near, thr).actuator_positions
    gate.update_measured(q[:-1], q[-1], received_s=10.0)
    decision = check(gate, d_pose(0.05), 1, now_s=10.05)
    assert decision.start_source == 'approved'
    np.testing.assert_array_equal(decision.start_pose, x0)
    far = d_pose(0.45)                                    # beyond the collision region
    q = check_poses(manip, far, thr).actuator_positions
    gate.update_measured(q[:-1], q[-1], received_s=10.1)
    decision = check(gate, d_pose(0.05), 2, now_s=10.15)
    # from where the robot is, the motion crosses the collision region: vetoed
    assert decision.start_source == 'measured' and not decision.approved
    np.testing.assert_allclose(decision.start_pose, far, atol=1e-9)
    assert decision.criteria == ('collision',)
    assert decision.reasons[0]['figures']['along_motion'] is True


def test_slack_cable_at_rest_vetoes_every_command(manip, thr, state_path):
    x0 = d_pose(0.0)
    gate = make_gate(manip, thr, state_path, initial=x0)
    q = check_poses(manip, x0, thr).actuator_positions.copy()
    q[2] += 0.05                                          # 5 cm slack on cable 3
    sample = gate.update_measured(q[:-1], q[-1], received_s=10.0)
    assert not sample.consistent
    decision = check(gate, d_pose(0.05), 1, now_s=10.05)
    assert not decision.approved and decision.criteria[0] == 'measured_state'
    verdict = measured_verdict(sample, gate.pair_names, '10.000000000')
    assert verdict.level == ERROR and verdict.message.startswith('forward kinematics: ')
    assert verdict.values['residual_max_m'] > 1e-3 and 'safe' not in verdict.values


def test_measured_verdict_of_a_consistent_pose_has_the_figures_of_check_poses(
        manip, thr, state_path):
    gate = make_gate(manip, thr, state_path)
    for phi, level in ((0.0, OK), (0.2, ERROR)):           # safe, then in collision
        ref = check_poses(manip, d_pose(phi), thr)
        q = ref.actuator_positions
        sample = gate.update_measured(q[:-1], q[-1], received_s=1.0)
        verdict = measured_verdict(sample, gate.pair_names, '1.000000000')
        assert verdict.level == level and verdict.values['safe'] is bool(ref.safe)
        assert verdict.values['min_clearance_m'] == pytest.approx(
            float(np.min(ref.clearances.clearance_m)), abs=1e-9)
        assert verdict.values['stamp'] == '1.000000000'


def test_recent_set_keeps_the_latest_items():
    recent = RecentSet(3)
    for item in ('a', 'b', 'c', 'a', 'd'):
        recent.add(item)
    assert 'a' not in recent and all(x in recent for x in 'bcd')


# -- the state file -----------------------------------------------------------------------------

def test_state_file_round_trip_and_format(manip, thr, state_path):
    x1 = np.array([5.123456789012345, 4.9, 4.5, 0.01, -0.02, 0.03, 2.5])
    state_file = StateFile(state_path, manip.name, 'world')
    assert state_file.make_folder() is None
    state_file.write(x1, '12.000000345')
    state_file.write(x1 + 1e-3, '13.000000000')          # replaced in place
    with open(state_path, encoding='utf-8') as handle:
        record = json.loads(handle.read())
    assert record == {'format': STATE_FORMAT, 'manipulator': manip.name, 'frame_id': 'world',
                      'stamp': '13.000000000', 'pose': (x1 + 1e-3).tolist()}
    assert os.path.getsize(state_path) == 4096
    pose, stamp = state_file.read()
    np.testing.assert_array_equal(pose, x1 + 1e-3)
    assert stamp == '13.000000000' and state_file.writes == 2
    gate = make_gate(manip, thr, state_path, initial=d_pose(0.0))
    assert gate.restored_from == 'state_file' and gate.restore_problem == ''
    assert gate.restored_stamp == '13.000000000'
    np.testing.assert_array_equal(gate.last_approved_pose, x1 + 1e-3)


@pytest.mark.parametrize('content, problem', [
    (None, 'missing'),
    ('{"pose": [1, 2', 'invalid: not JSON'),
    ('[1, 2, 3]', 'invalid: not a JSON object'),
    ('{"manipulator": "other_robot", "pose": [5, 5, 4.5, 0, 0, 0, 2]}',
     "invalid: for the manipulator 'other_robot'"),
    ('{"manipulator": "%s", "pose": [5, 5, 4.5, 0, 0, 2]}', 'invalid: pose is not 7'),
    ('{"manipulator": "%s", "pose": [5, 5, 4.5, 0, 0, 0, NaN]}', 'invalid: pose is not 7'),
    ('{"manipulator": "%s", "pose": [5, 5, 4.5, 0, 0, 0, true]}', 'invalid: pose is not 7'),
])
def test_bad_state_files_give_no_start(manip, thr, state_path, content, problem):
    os.makedirs(os.path.dirname(state_path), exist_ok=True)
    if content is not None:
        with open(state_path, 'w', encoding='utf-8') as handle:
            handle.write(content.replace('%s', manip.name))
    with pytest.raises(StateFileError) as error:
        read_state_file(state_path, manip.name)
    assert str(error.value).startswith(problem)
    gate = make_gate(manip, thr, state_path)
    assert gate.restored_from == 'none' and gate.last_approved_pose is None
    assert gate.restore_problem == f'state file {state_path} {error.value}'
    veto = check(gate, d_pose(0.05), 1)
    assert veto.criteria == ('start_pose_unknown',)
    status = start_pose_status(gate.snapshot(APART_S), start_pose_unknown=True)
    assert status.level == ERROR and problem in status.values['state_file_problem']
    # commissioning: initial_pose is the start then, and the problem is still reported
    commissioned = make_gate(manip, thr, state_path, initial=d_pose(0.0))
    assert commissioned.restored_from == 'initial_pose'
    assert problem in commissioned.restore_problem
    assert check(commissioned, d_pose(0.05), 1).approved


def test_an_unwritable_state_file_turns_the_approval_into_a_veto(manip, thr, tmp_path):
    """The state file's path is a directory (root may write anywhere else): the write
    fails, so nothing is approved, and the gate stays where it was."""
    path = tmp_path / 'monitor.json'
    path.mkdir()
    x0 = d_pose(0.0)
    gate = make_gate(manip, thr, str(path), initial=x0)
    assert 'unreadable' in gate.restore_problem and gate.restored_from == 'initial_pose'
    decision = check(gate, d_pose(0.05), 1)
    assert decision.approved
    refused = gate.persist(decision)
    assert not refused.approved and refused.criteria == ('check_error',)
    assert refused.positions_m is None
    message = refused.reasons[0]['message']
    assert message.startswith(f'state file {path} not written (') and message.endswith(
        '): not approved')
    np.testing.assert_array_equal(gate.last_approved_pose, x0)
    assert gate.state_file.writes == 0


# -- the status snapshot ------------------------------------------------------------------------

def _recorded(gate, decision, latency_ms=0.1):
    gate.record(decision, latency_ms)
    return gate.snapshot(decision.arrival_s)


def test_status_snapshot_counts(manip, thr, state_path):
    gate = make_gate(manip, thr, state_path, initial=d_pose(0.0))
    snap = gate.snapshot(0.0)
    assert snap.checks == 0 and snap.stream_stale and snap.last_command_age_s is None
    assert np.isnan(snap.latency_mean_ms) and np.isnan(snap.state_write_mean_us)
    assert [s.message for s in check_statuses(snap, thr)] == ['no command checked yet'] * 3
    approved = approve(gate, check(gate, d_pose(0.05), 1, now_s=100.0))
    gate.record(approved, 2.0)
    vetoed = check(gate, d_pose(0.2), 2, now_s=100.1)     # collision
    gate.record(vetoed, 4.0)
    not_ready = gate.check(d_pose(0.05), '3.000000000', 3.0, 100.2,
                           unchecked_veto={'criterion': 'not_ready', 'message': 'compiling',
                                           'figures': {}})
    assert not_ready.end is None and not_ready.verdict is None
    gate.record(not_ready, 0.5)
    gate.status.record_rejected('pose_command')
    gate.status.record_inactive_veto()
    snap = gate.snapshot(100.3)
    assert snap.counts['approved'] == 1 and snap.counts['vetoed'] == 3
    assert snap.counts['vetoed_collision'] == 1 and snap.counts['vetoed_not_ready'] == 1
    assert snap.counts['vetoed_inactive'] == 1
    assert snap.counts['rejected'] == 1 and snap.counts['rejected_pose_command'] == 1
    assert snap.checks == 4
    assert snap.rate_hz == 3.0                            # three checks within the last 1 s
    assert snap.last_command_age_s == pytest.approx(0.1) and not snap.stream_stale
    assert snap.latency_max_ms == 4.0 and snap.latency_last_ms == 0.5
    assert snap.latency_mean_ms == pytest.approx(6.5 / 4)
    assert snap.state_writes == 1 and snap.state_write_max_us > 0
    assert snap.last is not_ready
    assert [s.message for s in check_statuses(snap, thr)] == [
        'last command not checked: kernels not ready'] * 3
    assert gate.snapshot(100.9).stream_stale and gate.snapshot(101.5).rate_hz == 0.0
    status = start_pose_status(snap, start_pose_unknown=False)
    assert status.level == OK and status.values['source'] == 'initial_pose'
