"""The fail-safe gate with real processes over DDS: the safety monitor never approves from an
unknown start, knows where the robot is after a restart (state file, on by default) and from
its measured state, holds the rate limits, and tells drivers what it does (`gate_state`, the
hold); the kinematics node notices a dead monitor within a second; a forged rejection notice
cannot overwrite a verdict.

The dangerous motion of the restart scenario: from x = y = z = 5 m, phi_x = 0.076 rad,
s23 = 4 m (trajectory d before its collision) straight to step 95 of trajectory d
(phi_x = 94/100 pi/8): cables 1/5 and 4/8 pass through each other on the way (checked here
independently, on 2,001 samples of the line, with the numpy reference check_poses).
"""
import math
import os
import signal
import time

import numpy as np
import pytest

from live_helpers import (REPO_ROOT, Probe, node_env, params_path, read_log, stop_process,
                          verdict_values, wait_until)
from cdpm_twin.model.manipulator import thesis_manipulator
from cdpm_twin.model.safety import check_poses
from cdpm_twin.nodes.messages import pose_joint_state, stamp_text
from domains import per_test_domain

pytestmark = pytest.mark.ros

MANIP = thesis_manipulator()
SAFE_D = np.array([5.0, 5.0, 5.0, 0.076, 0.0, 0.0, 4.0])          # before d's collision
STEP_95 = np.array([5.0, 5.0, 5.0, 94 / 100 * math.pi / 8, 0.0, 0.0, 4.0])
COMMISSION = np.array([5.0, 5.0, 5.0, 0.0, 0.0, 0.0, 4.0])         # d's first pose


def test_the_dangerous_motion_collides_and_its_end_pose_does_not():
    line = SAFE_D + np.linspace(0.0, 1.0, 2001)[:, None] * (STEP_95 - SAFE_D)
    report = check_poses(MANIP, line)
    assert report.collision.sum() > 1000
    assert not check_poses(MANIP, STEP_95).collision.any()   # only the motion is unsafe
    assert check_poses(MANIP, SAFE_D).safe.all()


class Monitor:
    """safety_monitor with the shipped parameter file, its per-user state in `state_home`
    (as XDG_STATE_HOME: the default state file), in its own process."""

    def __init__(self, folder, state_home, domain_id, extra=()):
        from cdpm_twin.nodes.processes import node_command, start
        self.log_path = os.path.join(folder, f'monitor_{time.monotonic_ns()}.log')
        env = node_env(domain_id)
        env['XDG_STATE_HOME'] = str(state_home)
        self.proc = start(
            node_command('safety_monitor', params_path('safety_monitor.yaml')) + list(extra),
            self.log_path, env=env, cwd=REPO_ROOT, log_mode='w')

    def kill(self):
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(10)

    def stop(self):
        if self.proc.poll() is None:
            stop_process(self.proc)


@pytest.fixture
def probe(request):
    domain = per_test_domain(request.node.name)
    p = Probe('gate_probe', domain_id=domain)
    p.domain = domain
    yield p
    p.close()


def send(probe, pose, stamp, rate=None):
    """pose_to_check straight to the monitor (it trusts no input: checked like any other)."""
    probe.check_pub.publish(pose_joint_state(pose, stamp, pose_rate=rate))
    return probe.wait_verdict(stamp_text(stamp), timeout=10.0)


def wait_monitor(probe, timeout=30.0):
    """Until a (new) monitor answers: a malformed pose_to_check (frame 'ping') gets its
    'rejected' verdict. Sent again every 0.5 s: what is published before the new monitor's
    reader is matched is lost, and a killed monitor's reader stays matched for ~1 s."""
    deadline = time.monotonic() + timeout
    while True:
        probe.pings = getattr(probe, 'pings', 0) + 1
        stamp = (1, probe.pings)
        probe.check_pub.publish(pose_joint_state(COMMISSION, stamp, frame_id='ping'))
        try:
            probe.wait_verdict(stamp_text(stamp), timeout=0.5)
            break
        except TimeoutError:
            assert time.monotonic() < deadline, 'no monitor answered'
    probe.wait_gate(lambda g: g.state != 'not_ready', timeout=timeout)


def approvals_since(probe, since):
    return [m for t, m in probe.approved if t >= since]


def test_restart_after_kill_vetoes_the_jump_and_a_first_start_knows_nothing(probe, tmp_path):
    state_home = tmp_path / 'state'
    first = Monitor(tmp_path, state_home, probe.domain)
    try:
        wait_monitor(probe)
        gate = probe.wait_gate(lambda g: True)
        assert gate.state == 'start_pose_unknown', gate
        since = time.monotonic()
        verdict = send(probe, SAFE_D, (10, 1))
        assert verdict.message.startswith('veto: start pose unknown'), verdict.message
        assert verdict_values(verdict)['criteria'].startswith('start_pose_unknown')
        time.sleep(0.3)
        assert approvals_since(probe, since) == []
    finally:
        first.stop()
    # commissioning: the pose the machine is in, once; the state file remembers from then on
    commissioned = Monitor(tmp_path, state_home, probe.domain,
                           ['-p', 'initial_pose:=[5.0, 5.0, 5.0, 0.0, 0.0, 0.0, 4.0]'])
    try:
        wait_monitor(probe)
        assert send(probe, SAFE_D, (20, 1)).message == 'approved'
    finally:
        commissioned.kill()
    state_file = state_home / 'cdpm_twin' / 'safety_monitor.json'
    assert state_file.exists()
    restarted = Monitor(tmp_path, state_home, probe.domain)    # the shipped parameters only
    try:
        wait_monitor(probe)
        since = time.monotonic()
        verdict = send(probe, STEP_95, (30, 1))
        values = verdict_values(verdict)
        assert verdict.message.startswith('veto: motion vetoed: collision'), verdict.message
        assert values['reason_1.along_motion'] == 'True'
        time.sleep(0.3)
        assert approvals_since(probe, since) == []
        assert f'last approved pose from {state_file}' in read_log(restarted.proc)
    finally:
        restarted.stop()


def test_measured_state_gives_the_start_and_the_jump_is_vetoed_from_it(probe, tmp_path):
    from cdpm_twin.nodes.processes import node_command, start
    robot = start(
        node_command('sim_robot', params_path('sim_robot.yaml'))
        + ['-p', 'initial_pose:=[' + ', '.join(repr(float(v)) for v in SAFE_D) + ']'],
        str(tmp_path / 'sim_robot.log'), env=node_env(probe.domain), cwd=REPO_ROOT,
        log_mode='w')
    monitor = Monitor(tmp_path, tmp_path / 'state', probe.domain)   # no state, no commissioning
    try:
        wait_monitor(probe)
        gate = probe.wait_gate(lambda g: g.state != 'start_pose_unknown', timeout=20.0)
        assert gate.state == 'stream_stale', gate       # knows the pose, no command yet
        measured = probe.wait_for(lambda: probe.measured_verdicts, 10.0, 'measured verdict')
        values = verdict_values(measured[-1][1])
        assert values['fk_status'] == 'converged' and values['safe'] == 'True', values
        assert float(values['residual_max_m']) < 1e-9
        since = time.monotonic()
        verdict = send(probe, STEP_95, (40, 1))
        values = verdict_values(verdict)
        assert verdict.message.startswith('veto: motion vetoed: collision'), values
        start = [float(v) for v in values['reason_1.from_pose'].strip('[]').split(',')]
        np.testing.assert_allclose(start, SAFE_D, atol=1e-9)      # from the measured pose
        time.sleep(0.3)
        assert approvals_since(probe, since) == []
    finally:
        monitor.stop()
        stop_process(robot)


@pytest.mark.parametrize('speed', [1e3, 1e308])
def test_absurd_velocities_are_vetoed_by_the_rate_limit(probe, tmp_path, speed):
    monitor = Monitor(tmp_path, tmp_path / 'state', probe.domain,
                      ['-p', 'initial_pose:=[5.0, 5.0, 5.0, 0.0, 0.0, 0.0, 4.0]'])
    try:
        wait_monitor(probe)
        since = time.monotonic()
        rate = np.zeros(7)
        rate[0] = speed
        verdict = send(probe, COMMISSION + [0.001, 0, 0, 0, 0, 0, 0], (50, 1), rate=rate)
        values = verdict_values(verdict)
        assert values['criteria'] == 'rate_limit', (verdict.message, values)
        assert verdict.message.startswith('veto: rate limit'), verdict.message
        time.sleep(0.3)
        assert approvals_since(probe, since) == []
        # the same pose at a sane speed passes: it was the speed
        assert send(probe, COMMISSION + [0.001, 0, 0, 0, 0, 0, 0], (51, 1),
                    rate=np.array([0.1, 0, 0, 0, 0, 0, 0])).message == 'approved'
    finally:
        monitor.stop()


def test_implied_speed_and_stamp_order_are_held(probe, tmp_path):
    monitor = Monitor(tmp_path, tmp_path / 'state', probe.domain,
                      ['-p', 'initial_pose:=[5.0, 5.0, 5.0, 0.0, 0.0, 0.0, 4.0]'])
    try:
        wait_monitor(probe)
        assert send(probe, COMMISSION, (60, 0)).message == 'approved'
        # 0.5 m in x within 10 ms: ~50 m/s of cable speed
        far = COMMISSION + [0.5, 0, 0, 0, 0, 0, 0]
        verdict = send(probe, far, (60, 10_000_000))
        assert verdict.message.startswith('veto: rate limit'), verdict.message
        assert 'would move at' in verdict.message
        # the same step 1 s later (stamp): 0.5 m/s, within the limits
        assert send(probe, far, (61, 10_000_000)).message == 'approved'
        # a command stamped before the last approved one of the stream
        verdict = send(probe, COMMISSION, (61, 0))
        assert 'not after the last approved command' in verdict.message, verdict.message
    finally:
        monitor.stop()


def test_hold_after_a_veto_and_gate_states(probe, tmp_path):
    monitor = Monitor(tmp_path, tmp_path / 'state', probe.domain,
                      ['-p', 'initial_pose:=[5.0, 5.0, 5.0, 0.0, 0.0, 0.0, 4.0]'])
    try:
        wait_monitor(probe)
        probe.wait_gate(lambda g: g.state == 'stream_stale')
        rate = np.array([0.01, 0, 0, 0, 0, 0, 0])
        assert send(probe, COMMISSION, (70, 0), rate=rate).message == 'approved'
        probe.wait_gate(lambda g: g.state == 'active' and not g.hold)
        approval = probe.approved[-1][1]
        assert any(v != 0.0 for v in approval.velocity)
        since = time.monotonic()
        veto = send(probe, STEP_95, (70, 1))
        assert veto.message.startswith('veto')
        hold = probe.wait_for(lambda: approvals_since(probe, since), 5.0, 'the hold')[0]
        assert list(hold.position) == list(approval.position)
        assert list(hold.velocity) == [0.0] * 9
        gate = probe.wait_gate(lambda g: g.state == 'holding', since=since)
        assert gate.hold and gate.last_approval_stamp == '70.000000000'
        assert len(gate.approved_publisher_gid) == 32
        probe.wait_gate(lambda g: g.state == 'stream_stale', timeout=3.0)
        time.sleep(0.3)
        assert len(approvals_since(probe, since)) == 1       # one hold, not one per tick
        # periodic: at least 10 Hz
        t0 = time.monotonic()
        time.sleep(1.0)
        stamps = [t for t, _m in probe.gate_states if t >= t0]
        assert len(stamps) >= 10, len(stamps)
    finally:
        monitor.stop()


def test_a_forged_rejection_notice_cannot_overwrite_a_verdict(probe, tmp_path):
    from cdpm_twin.nodes.messages import rejection_notice
    monitor = Monitor(tmp_path, tmp_path / 'state', probe.domain,
                      ['-p', 'initial_pose:=[5.0, 5.0, 5.0, 0.0, 0.0, 0.0, 4.0]'])
    try:
        wait_monitor(probe)
        assert send(probe, COMMISSION, (80, 0)).message == 'approved'
        wait_until(lambda: probe.rejection_pub.get_subscription_count() >= 1, 10.0,
                   what='the monitor subscribing to rejected_commands')
        count = len(probe.verdicts)
        rejected_before = int(verdict_values(probe.wait_status(
            '/safety_monitor: verdicts', lambda s: True))['rejected'])   # the pings
        probe.rejection_pub.publish(rejection_notice('pose_command', (80, 0), 'forged',
                                                     MANIP.name))
        status = probe.wait_status('/safety_monitor: verdicts', lambda s: int(
            verdict_values(s).get('rejection_notices_for_checked_commands', 0)) >= 1,
            timeout=5.0)
        assert int(verdict_values(status)['rejected']) == rejected_before
        assert len(probe.verdicts) == count
        assert 'ignored a rejection notice' in read_log(monitor.proc)
    finally:
        monitor.stop()


def test_kinematics_node_reports_a_killed_monitor_within_a_second(probe, tmp_path):
    from cdpm_twin.nodes.processes import node_command, start
    kinematics = start(node_command('kinematics_node', params_path('kinematics_node.yaml')),
                       str(tmp_path / 'kinematics.log'), env=node_env(probe.domain),
                       cwd=REPO_ROOT, log_mode='w')
    monitor = Monitor(tmp_path, tmp_path / 'state', probe.domain,
                      ['-p', 'initial_pose:=[5.0, 5.0, 5.0, 0.0, 0.0, 0.0, 4.0]'])
    name = '/kinematics_node: commands'
    try:
        wait_monitor(probe)
        probe.wait_status(name, lambda s: verdict_values(s)['monitor_alive'] == 'True'
                          and int(verdict_values(s)['pose_to_check_subscribers']) >= 1,
                          timeout=20.0)
        killed = time.monotonic()
        monitor.kill()
        gone = probe.wait_status(name, lambda s: verdict_values(s)['monitor_alive'] == 'False',
                                 timeout=5.0, since=killed)
        gone_s = min(t for t, array in list(probe.diagnostics) if t >= killed
                     for st in array.status if st.name == name
                     and verdict_values(st)['monitor_alive'] == 'False') - killed
        assert gone.message.startswith('safety monitor gone'), gone.message
        assert gone.level == gone.ERROR
        unmatched = probe.wait_status(name, lambda s: int(
            verdict_values(s)['pose_to_check_subscribers']) == 0, timeout=5.0, since=killed)
        unmatched_s = time.monotonic() - killed
        print(f'\nmonitor killed: reported gone after {gone_s:.2f} s, its pose_to_check '
              f'subscription dropped after <= {unmatched_s:.2f} s')
        assert gone_s <= 1.0
        assert unmatched is not None
    finally:
        monitor.stop()
        stop_process(kinematics)
