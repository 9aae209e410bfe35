"""Faults: every node killed with SIGKILL in turn under a 1 kHz command stream, then restarted.

Real processes over DDS: kinematics_node, safety_monitor (with a state file,
`state_file` parameter), the bag recorder (cdpm_twin.nodes.recorder), the streamer and a
recorder of approved_setpoints (test/reliability_helpers.py), and this test's probe.

Checked:
- nothing unsafe, unknown or stale is ever forwarded: every approved_setpoints message, over
  the whole run, is for a command that was sent, safe per check_poses, IK positions to
  1e-12 m, in strictly increasing command order (nothing from before a crash is replayed);
- kinematics_node down: the monitor's /diagnostics reports the command stream stale; after
  its restart approvals resume;
- safety_monitor killed: approvals stop; its Fast DDS shared-memory files stay in /dev/shm
  (their owner is dead) and do not block the restart; the restarted monitor takes the last
  approved pose from its state file — exactly the pose of the last approval (the file is
  replaced atomically before each approval is published) — and checks the first command's
  motion from there: a command whose pose is safe but whose motion from the last approved pose
  tunnels through a collision is vetoed after the restart; without a state file the
  restarted monitor is conservative and approves nothing until it knows where the machine is;
- recorder killed: its bag recovers with `cdpm_twin.bag_io.recover.recover_bag`, with the
  approved setpoints recorded up to the crash; a new recorder records again.
"""
import json
import os
import time

import numpy as np
import pytest

from cdpm_twin.bag_io.recover import recover_bag
from cdpm_twin.model.manipulator import thesis_manipulator
from cdpm_twin.model.safety import check_poses
from cdpm_twin.nodes.messages import pose_joint_state, stamp_text
from live_helpers import outputs_matched
from reliability_helpers import (MONITOR_STATUS, REPO_ROOT, LightProbe,
                                 approved_rows, kill9, module_domain, read_jsonl, read_log,
                                 shm_files, spawn, spawn_approved_recorder, spawn_kinematics,
                                 spawn_monitor, spawn_streamer, stale_shm_segments, stamp_key,
                                 stop, stream_index, stream_pose, stream_stamp, values,
                                 verify_approved, wait_until)

# The monitor persists its last approved pose in `state_file`; its very first start is
# commissioned with `initial_pose` (the pose the machine is known to be in), because a
# monitor with a state file but no state vetoes everything (conservative).
pytestmark = [pytest.mark.ros]
DOMAIN_ID = module_domain(2)
PARAMS = os.path.join(REPO_ROOT, 'params')
MANIP = thesis_manipulator()
CODE = 301
# At most this long: the test stops the stream once the restarted bag recorder records (three
# restarts take 10-30 s on a loaded 2-core machine; a fixed 20 s stream once ended before the
# last restart was through)
STREAM_S = 120.0


def tunnelling_pose(start):
    """A pose that is safe itself but whose straight-line motion from `start` is not."""
    from cdpm_twin.analyses.motion import check_motion   # the motion check (analyses/motion.py)
    rng = np.random.default_rng(1)
    for _ in range(2000):
        pose = np.array(start, dtype=float)
        pose[3:6] += rng.uniform(-1.2, 1.2, 3)
        pose[:3] += rng.uniform(-1.0, 1.0, 3)
        if bool(check_poses(MANIP, pose).safe) and not check_motion(MANIP, start, pose).safe:
            return pose
    raise AssertionError('no tunnelling pose found')


class Suite:
    def __init__(self, folder):
        self.folder = str(folder)
        self.state_file = os.path.join(self.folder, 'monitor_state.json')
        self.approved_path = os.path.join(self.folder, 'approved.jsonl')
        self.bags = []
        self.kinematics = self.monitor = self.bag_recorder = None
        self.start_kinematics()
        self.start_monitor(initial_pose=stream_pose(0))   # commissioning: the first start
        self.start_bag_recorder()
        self.recorder = spawn_approved_recorder(self.approved_path,
                                                os.path.join(self.folder, 'approved.log'),
                                                DOMAIN_ID)
        self.probe = LightProbe(f'faults_probe_{os.getpid()}', DOMAIN_ID)
        self.sent = {}

    def log(self, name):
        return os.path.join(self.folder, f'{name}.log')

    def start_kinematics(self):
        self.kinematics = spawn_kinematics(os.path.join(PARAMS, 'kinematics_node.yaml'),
                                           self.log('kinematics'), DOMAIN_ID)

    def start_monitor(self, state=True, initial_pose=None):
        parameters = {'state_file': self.state_file} if state else {}
        if initial_pose is not None:
            parameters['initial_pose'] = ('[' + ', '.join(repr(float(v)) for v in initial_pose)
                                          + ']')
        self.monitor = spawn_monitor(os.path.join(PARAMS, 'safety_monitor.yaml'),
                                     self.log('monitor'), DOMAIN_ID, parameters)

    def start_bag_recorder(self):
        bag = os.path.join(self.folder, f'bag_{len(self.bags)}')
        self.bags.append(bag)
        self.bag_recorder = spawn(
            ['-m', 'cdpm_twin.nodes.recorder', '--ros-args', '--params-file',
             os.path.join(PARAMS, 'recorder.yaml'), '-p', f'output_dir:={bag}',
             '-p', 'topics:=[approved_setpoints, verdict, /diagnostics]'],
            self.log('bag_recorder'), DOMAIN_ID)

    def processes(self):
        return {'kinematics_node': self.kinematics, 'safety_monitor': self.monitor,
                'recorder': self.bag_recorder, 'approved recorder': self.recorder}

    def assert_alive(self):
        for name, proc in self.processes().items():
            if proc is not None and proc.poll() is not None:
                raise AssertionError(f'{name} exited with {proc.returncode}:\n'
                                     f'{read_log(proc)[-4000:]}')

    def rows(self):
        return approved_rows(self.approved_path)

    def stream_rows(self):
        return [r for r in self.rows() if r['stamp'].startswith('1000')
                and stream_index(r['stamp'])[1] == CODE]

    def wait_monitor_ready(self, timeout=60.0):
        def ready():
            self.assert_alive()
            return (self.probe.node.count_publishers('approved_setpoints') >= 1
                    and self.probe.check_pub.get_subscription_count() >= 1)
        wait_until(ready, timeout, what='the monitor in the graph')
        self.probe.wait_status(MONITOR_STATUS + 'verdicts', timeout=timeout,
                               since=time.monotonic())

    def wait_monitor_matched(self, timeout=30.0):
        """Until the (restarted) monitor's approved_setpoints publisher is matched by every
        subscriber in the graph: an approval published before that is lost for the
        subscriber (volatile durability), as it would be for an actuator still connecting."""
        self.probe.wait_status(MONITOR_STATUS + 'outputs',
                               lambda status: outputs_matched(self.probe.node, status),
                               timeout=timeout,
                               since=time.monotonic())

    def command(self, pose, stamp, timeout=10.0):
        """Send one pose_command and return its verdict (repeats until the path is up)."""
        key = stamp_text(stamp)
        self.sent[key] = np.array(pose, dtype=float)
        deadline = time.monotonic() + timeout
        while True:
            self.probe.pose_pub.publish(pose_joint_state(pose, stamp))
            try:
                return self.probe.wait_verdict(key, 1.0)
            except TimeoutError:
                if time.monotonic() > deadline:
                    raise

    def close(self):
        self.probe.close()
        for proc in self.processes().values():
            stop(proc)


@pytest.fixture(scope='module')
def suite(tmp_path_factory):
    system = Suite(tmp_path_factory.mktemp('faults'))
    try:
        yield system
    finally:
        system.close()


def wait_recorder_drained(s, quiet_s: float = 0.5, timeout_s: float = 10.0) -> dict:
    """The last stream row once the approved recorder's rows have not grown for quiet_s."""
    deadline = time.monotonic() + timeout_s
    count, since = len(s.stream_rows()), time.monotonic()
    while time.monotonic() - since < quiet_s:
        if time.monotonic() > deadline:
            raise TimeoutError(f'the recorder still receiving approvals after {timeout_s} s '
                               'with the monitor dead')
        time.sleep(0.05)
        now = len(s.stream_rows())
        if now != count:
            count, since = now, time.monotonic()
    return s.stream_rows()[-1]


def restart_killed(s) -> None:
    """Start again the gate nodes this test SIGKILLed and left dead (it failed between a kill
    and the restart), so that the next tests of the module meet a running suite."""
    if s.kinematics.poll() is not None:
        s.start_kinematics()
    if s.monitor.poll() is not None:
        s.start_monitor()


def test_kill_each_node_under_a_1khz_stream(suite):
    s = suite
    s.wait_monitor_ready()
    wait_until(lambda: s.probe.pose_pub.get_subscription_count() >= 1, 30.0,
               what='kinematics node')
    stream_out = os.path.join(s.folder, 'stream.jsonl')
    streamer = spawn_streamer(stream_out, s.log('streamer'), 1000.0, STREAM_S, CODE,
                              DOMAIN_ID, wait_subscribers=1)
    figures = {}
    try:
        wait_until(lambda: len(s.stream_rows()) >= 200, 30.0, what='approvals to flow')

        # 1. kinematics node: SIGKILL -> the command stream goes stale on /diagnostics
        t_kill = time.monotonic()
        kill9(s.kinematics)
        stale = s.probe.wait_status(MONITOR_STATUS + 'command stream',
                                    lambda st: st.level == st.WARN and 'stale' in st.message,
                                    timeout=5.0, since=t_kill)
        figures['stale_after_s'] = round(time.monotonic() - t_kill, 2)
        assert float(values(stale)['last_command_age_s']) > 0
        n_before = len(s.stream_rows())
        s.start_kinematics()
        wait_until(lambda: len(s.stream_rows()) > n_before + 200, 40.0,
                   what='approvals after the kinematics restart')
        s.probe.wait_status(MONITOR_STATUS + 'command stream', lambda st: st.level == st.OK,
                            timeout=5.0, since=time.monotonic())

        # 2. safety monitor: SIGKILL -> nothing approved; shm files stay; restart from state
        shm_before = shm_files()
        kill9(s.monitor)
        t_dead = time.monotonic()
        # the approvals the monitor published before it died, all received: the recorder's
        # rows stop growing (on a loaded 2-core machine it can lag the monitor by > 0.2 s)
        last_before = wait_recorder_drained(s)
        leftovers = set(stale_shm_segments())
        figures['stale_shm_segments'] = len(leftovers)
        assert leftovers & shm_before, 'SIGKILL left no shared-memory segment of a dead owner'
        state = json.load(open(s.state_file, encoding='utf-8'))
        k_state = stream_index(state['stamp'])[0]
        k_last = stream_index(last_before['stamp'])[0]
        # the state is the monitor's last approval: the last one the recorder got, or one the
        # monitor wrote and had not yet sent (or DDS had not yet delivered) when it died (the
        # state is written before the approval is published; at 1 kHz the approvals a loaded
        # 2-core machine has in flight: up to 0.2 s of the stream)
        assert k_last <= k_state <= k_last + 200, (k_last, k_state)
        assert np.allclose(state['pose'], stream_pose(k_state), rtol=0, atol=1e-12)
        assert len(s.stream_rows()) == len([r for r in s.rows()
                                            if r['stamp'].startswith('1000')
                                            and stream_index(r['stamp'])[1] == CODE])
        s.start_monitor()
        s.wait_monitor_ready()
        figures['monitor_restart_s'] = round(time.monotonic() - t_dead, 2)
        assert f"last approved pose from {s.state_file}" in read_log(s.monitor)
        n_before = len(s.stream_rows())
        wait_until(lambda: len(s.stream_rows()) > n_before + 200, 40.0,
                   what='approvals after the monitor restart')

        # 3. recorder: SIGKILL -> the bag recovers; a new recorder records
        time.sleep(1.0)
        kill9(s.bag_recorder)
        recovered = recover_bag(s.bags[-1])
        figures['recovered_messages'] = recovered.messages_per_topic
        assert recovered.messages_per_topic.get('/approved_setpoints', 0) > 100
        t_recorder = time.monotonic()
        s.start_bag_recorder()
        time.sleep(1.5)    # the SIGKILLed recorder's endpoints leave the graph (1 s lease)

        def bag_recorder_subscribed():
            return any(info.node_name == 'recorder' for info in
                       s.probe.node.get_subscriptions_info_by_topic('/approved_setpoints'))
        wait_until(bag_recorder_subscribed, 30.0, what='the restarted bag recorder')
        n_before = len(s.stream_rows())
        wait_until(lambda: len(s.stream_rows()) > n_before + 500, 40.0,
                   what='approvals while the restarted recorder records')
        figures['recorder_restart_s'] = round(time.monotonic() - t_recorder, 2)
        s.assert_alive()
    finally:
        stop(streamer)
        restart_killed(s)
    time.sleep(1.0)
    stop(s.bag_recorder)
    s.bag_recorder = None
    from cdpm_twin.bag_io.reader import read_bag_messages
    later = list(read_bag_messages(s.bags[-1], '/approved_setpoints', decode=False))
    assert later, 'the restarted recorder recorded no approved setpoints'

    # nothing unsafe, unknown or stale over the whole run
    summary = [r for r in read_jsonl(stream_out) if r.get('done')][-1]
    ks = np.arange(0, summary['sent'])
    commanded = {stamp_key(stream_stamp(int(k), CODE)): p
                 for k, p in zip(ks, stream_pose(ks))}
    rows = s.stream_rows()
    assert verify_approved(rows, commanded) == []
    order = [stream_index(r['stamp'])[0] for r in rows]
    assert order == sorted(set(order)), 'an approval repeated or out of order'
    figures['sent'] = summary['sent']
    figures['approved'] = len(rows)
    print('faults:', figures)


def test_restarted_monitor_checks_the_motion_from_the_last_approved_pose(suite):
    s = suite
    s.wait_monitor_ready()
    # the monitor's own last approval (its state file), not the recorder's last row: a row
    # the recorder lost or has yet to write would make "home" a jump along no approved path
    with open(s.state_file, encoding='utf-8') as stream:
        home = np.array(json.load(stream)['pose'], dtype=float)
    verdict = s.command(home, (9000, 1))
    assert verdict.message == 'approved', verdict.message
    # the verdict may overtake the setpoint (separate writers): kill only once it arrived
    wait_until(lambda: '9000.000000001' in {r['stamp'] for r in s.rows()}, 10.0,
               what='the approval before the kill')
    target = tunnelling_pose(home)
    kill9(s.monitor)
    s.start_monitor()
    s.wait_monitor_ready()
    s.wait_monitor_matched()
    # safe on its own, but the straight motion from the last approved pose collides
    verdict = s.command(target, (9000, 2))
    assert verdict.message.startswith('veto: '), verdict.message
    assert 'motion' in verdict.message, verdict.message
    # the monitor is not simply vetoing everything: staying at the last approved pose is fine
    assert s.command(home, (9000, 3)).message == 'approved'
    wait_until(lambda: {'9000.000000001', '9000.000000003'}
               <= {r['stamp'] for r in s.rows()}, 10.0, what='the approvals')
    assert '9000.000000002' not in {r['stamp'] for r in s.rows()}
    assert verify_approved([r for r in s.rows() if r['stamp'].startswith('9000.')],
                           s.sent) == []


def test_restarted_monitor_without_state_is_conservative(suite):
    s = suite
    s.wait_monitor_ready()
    home = s.sent['9000.000000003']
    kill9(s.monitor)
    os.remove(s.state_file)
    s.start_monitor()
    s.wait_monitor_ready()
    verdict = s.command(home, (9001, 1))
    assert verdict.message.startswith('veto: '), verdict.message
    assert verdict.message.startswith('veto: start pose unknown'), verdict.message
    time.sleep(0.5)
    assert '9001.000000001' not in {r['stamp'] for r in s.rows()}
    status = s.probe.wait_status(MONITOR_STATUS + 'start pose', timeout=5.0,
                                 since=time.monotonic())
    assert status.level == status.ERROR and 'start pose unknown' in status.message
    assert 'missing' in values(status)['state_file_problem']
