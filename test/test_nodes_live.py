"""Live test of kinematics_node and safety_monitor: separate processes over DDS, no mocks.
Every test runs twice: with each node in its own process, and with both composed in one
twin_container process (nodes/twin_container.py; the recorder and the probe stay separate).

The test process (a Probe node) publishes the thesis trajectories as pose_command, stamped
(sec = step, 1-based; nanosec = a code per run) so that every reply maps to its step. A third
process records approved_setpoints and checks every message against the model itself
(test/live_helpers.py). Known results (doc/design.md §9, thesis 4.2): d first collides at step 28
(cable_1/cable_5 and cable_4/cable_8); b is force-closure singular from step 126 to 201; a is
safe throughout.
"""
import collections
import os
import signal
import time

import numpy as np
import pytest

from cdpm_twin.model.collision import collision_model
from cdpm_twin.model.kinematics import inverse_kinematics
from cdpm_twin.model.manipulator import thesis_manipulator
from cdpm_twin.model.safety import check_poses, load_thresholds
from cdpm_twin.analyses.trajectory import thesis_trajectory
from cdpm_twin.nodes.messages import parse_setpoints, pose_joint_state, stamp_text
from live_helpers import Twin, params_path, verdict_values, status_values
from domains import domain

# starts nodes, but nothing here depends on CPU headroom: runs in the parallel phase
# (.ci/test.sh)
pytestmark = [pytest.mark.ros, pytest.mark.timing_free]

CODES = {'a': 1, 'b': 2, 'd': 4, 'a_after_kill': 5}


def stamp(step: int, code: int) -> tuple[int, int]:
    """The stamp (sec, nanosec) of step `step` of the run `code`: later runs have later
    stamps (the monitor refuses a command stamped before the last approved one of a stream)."""
    return code * 1000 + step, code


MAX_IN_FLIGHT = 50
STEP_S = 0.01   # time between two trajectory steps, for the velocities X dot of run a [s]
MANIP = thesis_manipulator()
# A domain of its own (101..200, disjoint from conftest's 1..100): the SIGKILLed monitor of the
# last test stays in its domain's graph for Fast DDS's 20 s lease, which other modules of the
# session must not see.
DOMAIN_ID = domain(5)
# ... and one for the composed run, also in 101..200 (50 apart: no other module's)
COMPOSED_DOMAIN_ID = domain(6)


def poses_of(name):
    return thesis_trajectory(name).poses()


def rates_of(poses):
    rates = np.zeros_like(poses)
    rates[:-1] = np.diff(poses, axis=0) / STEP_S
    return rates


def expected_commands():
    out = {}
    for run, code in CODES.items():
        poses = poses_of(run[0])
        rates = rates_of(poses) if run[0] == 'a' else [None] * len(poses)
        for step, (pose, rate) in enumerate(zip(poses, rates), start=1):
            out[stamp_text(stamp(step, code))] = {
                'pose': pose.tolist(), 'rate': None if rate is None else rate.tolist()}
    return out


@pytest.fixture(scope='module', params=['separate', 'composed'])
def twin(request, tmp_path_factory):
    composed = request.param == 'composed'
    twin = Twin(tmp_path_factory.mktemp(f'live_{request.param}'), expected_commands(),
                COMPOSED_DOMAIN_ID if composed else DOMAIN_ID, composed=composed)
    try:
        yield twin.start()
    finally:
        twin.close()


def run_lockstep(twin, name, code):
    """Send every pose of a thesis trajectory, each after the previous one's verdict."""
    verdicts = {}
    for step, pose in enumerate(poses_of(name), start=1):
        twin.probe.pose_pub.publish(pose_joint_state(pose, stamp(step, code)))
        verdicts[step] = twin.probe.wait_verdict(stamp_text(stamp(step, code)), timeout=5.0)
    return verdicts


def check_recorded(twin, code, approved_steps):
    """The recorder saw exactly the approved steps, and found every message correct."""
    keys = {stamp_text(stamp(k, code)) for k in approved_steps}
    deadline = time.monotonic() + 5.0
    while len(twin.approved(code=code)) < len(keys) and time.monotonic() < deadline:
        time.sleep(0.02)
    time.sleep(0.2)   # anything late (it must not come) would arrive now
    rows = twin.approved(code=code)
    assert {r['stamp'] for r in rows} == keys
    assert len(rows) == len(keys)                      # each approval once
    bad = [r for r in rows if not r['ok']]
    assert not bad, bad[:3]


def test_trajectory_d_first_veto_at_step_28(twin):
    verdicts = run_lockstep(twin, 'd', CODES['d'])
    vetoed = [k for k, v in verdicts.items() if v.level == v.ERROR]
    assert vetoed[0] == 28
    v28 = verdicts[28]
    values = verdict_values(v28)
    assert v28.message.startswith('veto: self-collision')
    assert v28.name == '/safety_monitor' and v28.hardware_id == MANIP.name
    for pair in ('cable_1/cable_5', 'cable_4/cable_8'):
        assert pair in v28.message
        assert float(values[f'reason_1.pairs.{pair}']) < 0
    assert values['stamp'] == stamp_text(stamp(28, CODES['d']))
    assert values['criteria'] == 'collision'
    # the monitor agrees with the model step by step: poses 1-27 approved; 28-92 collide;
    # 93-101 are collision-free again only because cables 1/5 and 4/8 passed through each other
    # (the thesis's tunnelling): the motion from the last approved pose 27 to them is vetoed
    poses = poses_of('d')
    thresholds = load_thresholds(params_path('safety_monitor.yaml'))
    report = check_poses(MANIP, poses, thresholds)
    assert [k for k, v in verdicts.items() if v.level == v.OK] == list(range(1, 28))
    tunnelled = [k + 1 for k in np.flatnonzero(report.safe) if k + 1 > 28]
    assert tunnelled == list(range(93, 102))
    for step in tunnelled:
        assert verdicts[step].message.startswith('veto: motion vetoed: collision'), \
            verdicts[step].message
        # independent of the motion check: dense samples of the straight line from pose 27
        line = poses[26] + np.linspace(0, 1, 2001)[:, None] * (poses[step - 1] - poses[26])
        assert check_poses(MANIP, line, thresholds).collision.any()
    assert all(v.message == 'approved' for v in verdicts.values() if v.level == v.OK)
    check_recorded(twin, CODES['d'], [k for k, v in verdicts.items() if v.level == v.OK])
    # clearances of every checked command, labelled and equal to the model's
    names = list(collision_model(MANIP).pair_names)
    clearances = {stamp_text(m.header.stamp): m for _, m in twin.probe.clearances}
    for step in range(1, 102):
        msg = clearances[stamp_text(stamp(step, CODES['d']))]
        assert list(msg.name) == names and msg.header.frame_id == 'world'
        np.testing.assert_allclose(msg.position, report.clearances.clearance_m[step - 1],
                                   rtol=0, atol=1e-12)


def test_trajectory_b_force_closure_singular_from_step_126(twin):
    verdicts = run_lockstep(twin, 'b', CODES['b'])
    vetoed = [k for k, v in verdicts.items() if v.level == v.ERROR]
    assert vetoed == list(range(126, 202))
    for step in vetoed:
        values = verdict_values(verdicts[step])
        assert 'force_closure_singular' in values['criteria'].split(',')
        assert float(values['force_closure_margin']) <= 1e-3
    assert 'force-closure singular' in verdicts[126].message
    check_recorded(twin, CODES['b'], range(1, 126))
    # candidates are published for every command, vetoed or not, and are the model's IK
    candidates = {stamp_text(m.header.stamp): m for _, m in twin.probe.candidates}
    ik = inverse_kinematics(MANIP, poses_of('b')).actuator_positions
    for step in (1, 125, 126, 201):
        sp = parse_setpoints(candidates[stamp_text(stamp(step, CODES['b']))], 8)
        np.testing.assert_allclose(sp.positions_m, ik[step - 1], rtol=0, atol=1e-12)


def test_trajectory_a_burst_all_approved(twin):
    """201 commands with velocities, 2 ms apart without waiting for verdicts: every one
    approved. At most MAX_IN_FLIGHT commands are unanswered at any time, so that a loaded
    machine cannot overrun the depth-100 queues (an overrun drops the oldest commands, which
    then get no verdict: safe, but not what this test is about)."""
    code, poses = CODES['a'], poses_of('a')
    rates = rates_of(poses)
    keys = [stamp_text(stamp(k, code)) for k in range(1, len(poses) + 1)]

    def answered():
        return sum(1 for _, m in twin.probe.clearances if m.header.stamp.nanosec == code)

    start = time.perf_counter()
    for step, (pose, rate) in enumerate(zip(poses, rates), start=1):
        if step - answered() > MAX_IN_FLIGHT:
            twin.probe.wait_for(lambda: step - answered() <= MAX_IN_FLIGHT, timeout=10.0)
        twin.probe.pose_pub.publish(pose_joint_state(pose, stamp(step, code), pose_rate=rate))
        time.sleep(0.002)
    sent = time.perf_counter()
    twin.probe.wait_for(lambda: {stamp_text(m.header.stamp) for _, m in twin.probe.clearances}
                        >= set(keys), timeout=20.0, what='clearances of all 201 commands')
    done = time.perf_counter()
    check_recorded(twin, code, range(1, len(poses) + 1))
    assert twin.probe.verdict_for(keys[-1]).message == 'approved'
    # check latency as the monitor measured it, from /diagnostics
    since = time.monotonic()
    latency = status_values(twin.probe.wait_status(
        '/safety_monitor: check latency', lambda s: True, timeout=3.0, since=since))
    counts = status_values(twin.probe.wait_status(
        '/safety_monitor: verdicts', lambda s: True, timeout=3.0, since=since))
    thresholds = load_thresholds(params_path('safety_monitor.yaml'))
    unsafe = sum(int(np.sum(~check_poses(MANIP, poses_of(n), thresholds).safe)) for n in 'db')
    assert unsafe == 65 + 76
    # d's 9 tunnelled poses (93-101) are vetoed too, for the motion from pose 27
    veto_kinds = collections.Counter(v.message[:60] for _, v in twin.probe.verdicts
                                     if v.message.startswith('veto'))
    assert int(counts['vetoed']) == unsafe + 9, veto_kinds
    assert int(counts['approved']) >= 101 + 201 + 201 - unsafe - 9   # plus the warm-up(s)
    assert int(counts['rejected']) == 0
    print(f'\nburst of {len(poses)} commands: sent in {sent - start:.3f} s, all checked after '
          f'{done - start:.3f} s ({len(poses) / (done - start):.0f} commands/s); monitor check '
          f"latency mean {float(latency['mean_ms']):.2f} ms, max {float(latency['max_ms']):.2f} "
          f"ms over {latency['checks']} checks")


def test_diagnostics_report_the_stream_and_go_stale(twin):
    name = '/safety_monitor: command stream'
    since = time.monotonic()
    for step in range(1, 21):
        pose = poses_of('a')[step - 1]
        twin.probe.pose_pub.publish(pose_joint_state(pose, stamp(100 + step, CODES['a'])))
        time.sleep(0.01)
    # the status published at the first command (stale -> receiving) still counts 1 command
    # in its 1 s window; one of the later ones must count the 100 Hz stream
    twin.probe.wait_status(name, lambda s: s.level == s.OK
                           and float(status_values(s)['rate_hz']) > 5, timeout=2.0, since=since)
    stale = twin.probe.wait_status(name, lambda s: s.level == s.WARN, timeout=3.0,
                                   since=time.monotonic())
    assert stale.message == 'command stream stale'
    statuses = {s.name for _, a in twin.probe.diagnostics for s in a.status}
    for part in ('collision', 'singularity', 'limits', 'command stream', 'check latency',
                 'verdicts', 'approved_setpoints publishers', 'outputs'):
        assert f'/safety_monitor: {part}' in statuses
    # the monitor's matched subscriptions per output, as the graph counts them
    topics = ('approved_setpoints', 'verdict', 'clearances', 'markers')

    def matches_graph(status):
        counts = status_values(status)
        return all(int(counts[t]) == twin.probe.node.count_subscribers(t) for t in topics)
    outputs = twin.probe.wait_status('/safety_monitor: outputs', matches_graph,
                                     timeout=5.0, since=time.monotonic())
    assert int(status_values(outputs)['verdict']) >= 1     # at least the probe's


def test_markers_show_the_collision(twin):
    """Throttled markers in the world frame; at step 28 of d cables 1, 4, 5, 8 are red."""
    assert twin.probe.markers, 'no markers received'
    _, latest = twin.probe.markers[-1]
    spaces = {m.ns for m in latest.markers}
    assert {'cables', 'platform', 'column', 'closest'} <= spaces
    assert all(m.header.frame_id == 'world' for m in latest.markers)
    times = [t for t, _ in twin.probe.markers]
    assert len(times) < 0.5 * len(twin.probe.clearances)    # throttled, not one per command
    from cdpm_twin.nodes.markers import safety_markers
    pose = poses_of('d')[27]
    report = check_poses(MANIP, pose)
    markers = safety_markers(MANIP, pose, report.clearances.clearance_m, 'world',
                             twin.probe.node.get_clock().now().to_msg()).markers
    cables = next(m for m in markers if m.ns == 'cables')
    # the closest-point segment of the worst pair is as long as that pair's distance
    worst = int(np.argmin(report.clearances.clearance_m))
    closest = next(m for m in markers if m.ns == 'closest')
    length = np.linalg.norm(np.subtract(*[(p.x, p.y, p.z) for p in closest.points[:2]]))
    assert abs(length - report.clearances.distance_m[worst]) <= 1e-12
    assert len(cables.points) == 16 and len(cables.colors) == 16
    red = [k + 1 for k in range(8) if cables.colors[2 * k].g == 0.0]
    assert red == [1, 4, 5, 8]


def test_no_approval_once_the_monitor_is_killed(twin):
    """SIGKILL the monitor: commands keep coming and being resolved, nothing is approved.
    Composed, the kill takes the kinematics node with it: nothing is resolved either."""
    composed = twin.monitor is twin.kinematics
    twin.monitor.send_signal(signal.SIGKILL)
    twin.monitor.wait(5.0)
    code, poses = CODES['a_after_kill'], poses_of('a')
    start = time.monotonic()
    step = 0
    while time.monotonic() - start < 2.0:
        step = step % len(poses) + 1
        twin.probe.pose_pub.publish(pose_joint_state(poses[step - 1], stamp(step, code)))
        time.sleep(0.01)
    time.sleep(0.3)
    candidates = [m for _, m in twin.probe.candidates if m.header.stamp.nanosec == code]
    if composed:
        assert candidates == [] and twin.kinematics.poll() is not None
    else:
        assert len(candidates) > 100          # the kinematics node kept working
        assert twin.kinematics.poll() is None
    assert twin.approved(code=code) == []
    assert twin.recorder.poll() is None
    assert os.path.exists(twin.approved_path)
