"""Fuzzing the running nodes: random and malformed commands into every input topic.

Real processes over DDS, no mocks: kinematics_node, safety_monitor, a recorder process
(test/reliability_helpers.py) that writes down every approved_setpoints and pose_to_check
message, and this test's probe, which publishes the commands and listens to `verdict` (deep
queue) and /diagnostics.

Commands (deterministic per seed) on pose_command, pose_command_6dof and, bypassing the
kinematics node, pose_to_check: valid poses near the centre and anywhere, NaN / inf in
position or velocity, huge (1e300, 1.8e308) and tiny (1e-300, 5e-324) coordinates, empty
arrays, mismatched lengths, duplicate, unknown, missing and unicode names, efforts, wrong,
empty and unicode frame ids, stamps from the far past and future (and nanosec >= 1e9), zero,
tiny, huge and slightly non-unit quaternions. What the nodes receive is what the test
classifies: each message is serialised and deserialised here and run through the same
validation (`cdpm_twin.nodes.messages`).

The commands go lock-step (the next one when the verdict of the last has arrived), so that
every command's verdict is seen. Checked:
- no node crashes (no exit, no traceback in the logs);
- every command gets exactly the verdict it must: malformed -> 'rejected: <reason>' with the
  topic it came on; well-formed -> 'approved' or 'veto: ...', and a veto whenever the pose
  fails check_poses (its failed criteria among the verdict's);
- the counters on /diagnostics: the monitor's rejected (per topic), approved + vetoed, the
  kinematics node's dropped (per topic) grow by exactly what was sent;
- every approved_setpoints message the recorder got is for a well-formed command whose pose is
  safe per check_poses, with the IK positions (1e-12 m), the model's rates and tensions; and
  every approval verdict has its approved_setpoints message.
CI: 2,000 commands; CDPM_TWIN_LONG=1: 100,000 more (marked slow).
"""
import math
import os
import time

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState

from cdpm_twin.model.manipulator import thesis_manipulator
from cdpm_twin.model.pose import POSE_NAMES
from cdpm_twin.model.safety import check_poses, load_thresholds
from cdpm_twin.nodes.messages import (MalformedCommand, parse_pose_joint_state,
                                      parse_pose_stamped, stamp_text)
from reliability_helpers import (KINEMATICS_STATUS, LONG, MONITOR_STATUS, NODE_START_TIMEOUT_S,
                                 REPO_ROOT,
                                 LightProbe, approved_rows, module_domain, read_log,
                                 rejections_connected,
                                 spawn_approved_recorder, spawn_kinematics, spawn_monitor, stop,
                                 values, verify_approved, wait_ready, wait_until)

# starts nodes, but nothing here depends on CPU headroom: runs in the parallel phase
# (.ci/test.sh)
pytestmark = [pytest.mark.ros, pytest.mark.timing_free]
DOMAIN_ID = module_domain(0)
PARAMS = os.path.join(REPO_ROOT, 'params')
MONITOR_PARAMS = os.path.join(PARAMS, 'safety_monitor.yaml')
MANIP = thesis_manipulator()
THRESHOLDS = load_thresholds(MONITOR_PARAMS)
CI_COUNT = 2000
LONG_COUNT = 100_000
VERDICT_TIMEOUT_S = 10.0

TOPICS = ('pose_command', 'pose_command_6dof', 'pose_to_check')
HUGE = [1e300, -1e300, 1.7976931348623157e308, -1.7976931348623157e308, 1e200]
TINY = [1e-300, -1e-300, 5e-324, -5e-324, 1e-200]
NON_FINITE = [math.nan, math.inf, -math.inf]
STRANGE_NAMES = ['X', 'φ_x', 'x\u0301', 'ｘ', '𝑥', 's23\u200b', ' x', 'x ', '', 'phi-x',
                 'phi_x\t', 'ß', 's२३', '\U0001f916']
BAD_FRAMES = ['', 'map', '/world', 'world ', 'World', 'wörld', 'world\u200b', 'w' * 1000,
              'base_link', '世界']
FAR_SECONDS = [-2**31, -1, 0, 1, 2**31 - 1, 2**31 - 2]


class Fuzzer:
    """Deterministic command generator: `command(i)` -> (topic, message)."""

    def __init__(self, seed: int, base_sec: int):
        self.rng = np.random.default_rng(seed)
        self.base_sec = base_sec

    def near_pose(self):
        r = self.rng
        return np.array([r.uniform(3.8, 6.2), r.uniform(3.8, 6.2), r.uniform(2.5, 5.5),
                         r.uniform(-0.2, 0.2), r.uniform(-0.2, 0.2), r.uniform(-0.2, 0.2),
                         r.uniform(2.0, 4.0)])

    def any_pose(self):
        r = self.rng
        return np.concatenate([r.uniform(-3, 13, 2), r.uniform(-3, 11, 1),
                               r.uniform(-math.pi, math.pi, 3), r.uniform(-1, 7, 1)])

    def stamp(self, i, sec=None, nanosec=None):
        return Time(sec=self.base_sec if sec is None else sec,
                    nanosec=i if nanosec is None else nanosec)

    def joint_state(self, i):
        r = self.rng
        kind = r.choice(['near', 'near', 'any', 'huge', 'tiny', 'nonfinite', 'empty',
                         'length', 'names', 'effort', 'frame', 'stamp', 'velocity'])
        pose = self.near_pose() if kind != 'any' else self.any_pose()
        names = list(POSE_NAMES)
        if r.random() < 0.5:
            names = list(r.permutation(names))
        position = [float(pose[POSE_NAMES.index(n)]) for n in names]
        velocity = [] if r.random() < 0.5 else r.uniform(-0.5, 0.5, 7).tolist()
        effort, frame, stamp = [], 'world', self.stamp(i)
        if kind == 'huge':
            for k in r.choice(7, r.integers(1, 4), replace=False):
                position[k] = float(r.choice(HUGE))
        elif kind == 'tiny':
            for k in r.choice(7, r.integers(1, 7), replace=False):
                position[k] = float(r.choice(TINY))
        elif kind == 'nonfinite':
            target = position if r.random() < 0.7 or not velocity else velocity
            target[int(r.integers(len(target)))] = float(r.choice(NON_FINITE))
        elif kind == 'empty':
            choice = r.integers(4)
            if choice == 0:
                names, position, velocity = [], [], []
            elif choice == 1:
                position, velocity = [], []
            elif choice == 2:
                names = []
            else:
                names, position, velocity, frame = [], [], [], ''
        elif kind == 'length':
            if r.random() < 0.5:
                position = position[:int(r.integers(0, 7))] if r.random() < 0.5 else \
                    position + r.uniform(0, 1, int(r.integers(1, 4))).tolist()
            else:
                velocity = r.uniform(0, 1, int(r.choice([1, 2, 6, 8, 20]))).tolist()
        elif kind == 'names':
            choice = r.integers(4)
            k = int(r.integers(7))
            if choice == 0:                               # duplicate
                names[k] = names[(k + 1) % 7]
            elif choice == 1:                             # unicode / look-alike / unknown
                names[k] = str(r.choice(STRANGE_NAMES))
            elif choice == 2:                             # missing
                del names[k], position[k]
                velocity = velocity[:6] if velocity else []
            else:                                         # one too many
                names.append(str(r.choice(STRANGE_NAMES + list(POSE_NAMES))))
                position.append(1.0)
                velocity = velocity + [0.0] if velocity else []
        elif kind == 'effort':
            effort = r.uniform(0, 100, int(r.choice([1, 7, 9]))).tolist()
        elif kind == 'frame':
            frame = str(r.choice(BAD_FRAMES))
        elif kind == 'stamp':
            sec = int(r.choice(FAR_SECONDS))
            if r.random() < 0.4:
                stamp = self.stamp(i, sec, 1_000_000_000 + i)      # nanosec out of range
            else:
                stamp = self.stamp(i, sec)
        elif kind == 'velocity':
            velocity = [float(r.choice(HUGE + TINY + [0.0])) for _ in range(7)]
        msg = JointState()
        msg.header.stamp = stamp
        msg.header.frame_id = frame
        msg.name = names
        msg.position = position
        msg.velocity = velocity
        msg.effort = effort
        return msg

    def pose_stamped(self, i):
        r = self.rng
        kind = r.choice(['valid', 'valid', 'valid', 'scaled', 'nonfinite', 'huge', 'frame',
                         'stamp', 'near_unit'])
        q = r.normal(size=4)
        q /= np.linalg.norm(q)
        if r.random() < 0.7:                     # mostly small rotations
            q = np.array([*(0.1 * q[:3]), 1.0])
            q /= np.linalg.norm(q)
        position = self.near_pose()[:3]
        frame, stamp = 'world', self.stamp(i)
        if kind == 'scaled':
            q = q * float(r.choice([0.0, 1e-300, 0.5, 0.999, 1.001, 2.0, 1e300]))
        elif kind == 'near_unit':
            q = q * (1.0 + float(r.choice([-1e-5, -2e-6, -1e-7, 1e-7, 2e-6, 1e-5])))
        elif kind == 'nonfinite':
            if r.random() < 0.5:
                q[int(r.integers(4))] = float(r.choice(NON_FINITE))
            else:
                position[int(r.integers(3))] = float(r.choice(NON_FINITE))
        elif kind == 'huge':
            position[int(r.integers(3))] = float(r.choice(HUGE + TINY))
        elif kind == 'frame':
            frame = str(r.choice(BAD_FRAMES))
        elif kind == 'stamp':
            sec = int(r.choice(FAR_SECONDS))
            stamp = self.stamp(i, sec, 1_000_000_000 + i if r.random() < 0.4 else i)
        msg = PoseStamped()
        msg.header.stamp = stamp
        msg.header.frame_id = frame
        msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = map(float, position)
        o = msg.pose.orientation
        o.x, o.y, o.z, o.w = map(float, q)
        return msg

    def command(self, i):
        topic = TOPICS[int(self.rng.choice(3, p=[0.55, 0.25, 0.20]))]
        msg = self.pose_stamped(i) if topic == 'pose_command_6dof' else self.joint_state(i)
        return topic, msg


def received(msg):
    """The message as a subscriber gets it (serialised and deserialised)."""
    return deserialize_message(serialize_message(msg), type(msg))


def classify(topic, msg):
    """The PoseCommand the nodes will parse, or the MalformedCommand they will raise."""
    got = received(msg)
    try:
        if topic == 'pose_command_6dof':
            return parse_pose_stamped(got, 'world', 3.0), got
        return parse_pose_joint_state(got, 'world'), got
    except MalformedCommand as error:
        return error, got


def static_failures(pose):
    """Criteria that check_poses fails for the pose (check_error if it raises)."""
    return static_failures_batch(np.asarray(pose, dtype=float)[None, :])[0]


def static_failures_batch(poses, chunk: int = 512):
    """static_failures of each pose of (n, 7): check_poses batched (a batch that raises is
    checked in halves, so that a pose that raises gets check_error and the others their
    criteria)."""
    import warnings
    out = []
    with warnings.catch_warnings():
        warnings.simplefilter('ignore', RuntimeWarning)
        for start in range(0, len(poses), chunk):
            batch = poses[start:start + chunk]
            try:
                report = check_poses(MANIP, batch, THRESHOLDS)
            except (ValueError, ArithmeticError, np.linalg.LinAlgError):
                if len(batch) == 1:
                    out.append({'check_error'})
                else:           # halves, until the poses that raise are alone
                    out += static_failures_batch(batch, (len(batch) + 1) // 2)
                continue
            finite = np.ones(len(batch), dtype=bool)
            for a in (report.clearances.clearance_m, report.sigma_min,
                      report.force_closure_margin, report.actuator_positions):
                a = np.asarray(a, dtype=float).reshape(len(batch), -1)
                finite &= np.all(np.isfinite(a), axis=1)
            safe = np.asarray(report.safe, dtype=bool).reshape(len(batch))
            for k in range(len(batch)):
                if safe[k] and not finite[k]:
                    out.append({'check_error'})
                else:
                    out.append({r['criterion'] for r in report.reasons(k)})
    return out


class Running:
    def __init__(self, folder):
        self.folder = str(folder)
        self.kinematics = spawn_kinematics(os.path.join(PARAMS, 'kinematics_node.yaml'),
                                           os.path.join(self.folder, 'kinematics.log'),
                                           DOMAIN_ID)
        self.monitor = spawn_monitor(MONITOR_PARAMS, os.path.join(self.folder, 'monitor.log'),
                                     DOMAIN_ID)
        self.recorded = os.path.join(self.folder, 'recorded.jsonl')
        self.recorder = spawn_approved_recorder(self.recorded,
                                                os.path.join(self.folder, 'recorder.log'),
                                                DOMAIN_ID, also=('pose_to_check',))
        self.probe = LightProbe(f'fuzz_probe_{os.getpid()}', DOMAIN_ID)
        self.publishers = {'pose_command': self.probe.pose_pub,
                           'pose_command_6dof': self.probe.pose6_pub,
                           'pose_to_check': self.probe.check_pub}
        self.warmups = 0

    def start(self):
        p = self.probe
        wait_until(lambda: p.pose_pub.get_subscription_count() >= 1
                   and p.pose6_pub.get_subscription_count() >= 1
                   and p.check_pub.get_subscription_count() >= 2
                   and rejections_connected(p.node)
                   and p.node.count_publishers('verdict') >= 1, NODE_START_TIMEOUT_S,
                   what='discovery')
        wait_ready(self.recorded)
        from cdpm_twin.nodes.messages import pose_joint_state
        deadline = time.monotonic() + NODE_START_TIMEOUT_S
        while True:
            self.assert_alive()
            self.warmups += 1
            stamp = (7, self.warmups)
            p.pose_pub.publish(pose_joint_state([5.0, 5.0, 4.0, 0, 0, 0, 3.0], stamp))
            try:
                p.wait_verdict(stamp_text(stamp), 0.5)
                # and the recorder has matched the kinematics node's pose_to_check writer
                # (the 6-DOF commands' resolved poses are taken from its rows)
                wait_until(lambda: stamp_text(stamp) in {
                    r['stamp'] for r in approved_rows(self.recorded, 'pose_to_check')},
                    0.5, what='the warm-up pose_to_check recorded')
                break
            except TimeoutError:
                if time.monotonic() > deadline:
                    raise
        return self

    def processes(self):
        return (('kinematics_node', self.kinematics), ('safety_monitor', self.monitor),
                ('recorder', self.recorder))

    def assert_alive(self):
        for name, proc in self.processes():
            if proc.poll() is not None:
                raise AssertionError(f'{name} exited with {proc.returncode}:\n'
                                     f'{read_log(proc)[-5000:]}')

    def counters(self, since):
        monitor = values(self.probe.wait_status(MONITOR_STATUS + 'verdicts', timeout=5.0,
                                                since=since))
        kinematics = values(self.probe.wait_status(KINEMATICS_STATUS, timeout=5.0,
                                                   since=since))
        return {**{f'monitor.{k}': int(v) for k, v in monitor.items()
                   if v.lstrip('-').isdigit()},
                **{f'kinematics.{k}': int(v) for k, v in kinematics.items()
                   if v.lstrip('-').isdigit()}}

    def close(self):
        self.probe.close()
        for _, proc in self.processes():
            stop(proc)


@pytest.fixture(scope='module')
def running(tmp_path_factory):
    system = Running(tmp_path_factory.mktemp('fuzz'))
    try:
        yield system.start()
    finally:
        system.close()


def run_fuzz(running, count, seed, base_sec):
    probe = running.probe
    fuzzer = Fuzzer(seed, base_sec)
    before = running.counters(time.monotonic() - 0.01)
    sent = {t: {'malformed': 0, 'wellformed': 0} for t in TOPICS}
    commanded, rates, six_dof = {}, {}, {}
    verdict_kinds = {'approved': 0, 'veto': 0, 'rejected': 0}
    problems = []
    to_check = []       # (i, topic, pose, approved, verdict criteria) of pose commands
    t0 = time.monotonic()
    for i in range(count):
        topic, msg = fuzzer.command(i)
        parsed, got = classify(topic, msg)
        key = stamp_text(got.header.stamp)
        running.publishers[topic].publish(msg)
        try:
            verdict = probe.wait_verdict(key, VERDICT_TIMEOUT_S)
        except TimeoutError:
            running.assert_alive()
            problems.append(f'{i} ({topic}): no verdict for {key}')
            if len(problems) > 20:
                break
            continue
        v = values(verdict)
        kind = verdict.message.split(':')[0]
        verdict_kinds[kind if kind in verdict_kinds else 'veto'] += 1
        if isinstance(parsed, MalformedCommand):
            sent[topic]['malformed'] += 1
            if not (verdict.level == verdict.ERROR and verdict.message.startswith('rejected: ')
                    and v.get('topic') == topic and v.get('reason')):
                problems.append(f'{i} ({topic}, malformed: {parsed.reason}): verdict '
                                f'{verdict.message!r} topic {v.get("topic")!r}')
            continue
        sent[topic]['wellformed'] += 1
        if verdict.message == 'approved':
            if verdict.level != verdict.OK:
                problems.append(f'{i}: approved with level {verdict.level}')
        elif not (verdict.message.startswith('veto: ') and verdict.level == verdict.ERROR
                  and v.get('criteria')):
            problems.append(f'{i} ({topic}): verdict {verdict.message!r} for a well-formed '
                            'command')
        if topic == 'pose_command_6dof':
            six_dof[key] = parsed.pose
            continue
        commanded[key] = parsed.pose
        rates[key] = None if parsed.pose_rate is None else parsed.pose_rate
        # checked against check_poses after the run, batched (~3 ms per pose one by one)
        to_check.append((i, topic, parsed.pose, verdict.message == 'approved',
                         v.get('criteria', '')))
    running.assert_alive()
    elapsed = time.monotonic() - t0
    failures = static_failures_batch(np.array([c[2] for c in to_check]).reshape(-1, 7))
    for (i, topic, pose, approved, criteria), failed in zip(to_check, failures):
        if failed:
            criteria = set(criteria.split(','))
            if approved:
                problems.append(f'{i} ({topic}): pose {pose.tolist()} fails {failed} '
                                'but was approved')
            elif not failed <= criteria and 'check_error' not in criteria:
                problems.append(f'{i} ({topic}): fails {failed}, verdict criteria {criteria}')
    # every approval verdict's setpoints reach the recorder
    approvals = verdict_kinds['approved']
    wait_until(lambda: len({r['stamp'] for r in approved_rows(running.recorded)
                            if r['stamp'].startswith(f'{base_sec}.')
                            or r['stamp'] in commanded or r['stamp'] in six_dof})
               >= approvals, 15.0, what='approved_setpoints of every approval')
    rows = approved_rows(running.recorded)
    checked = {r['stamp']: r for r in approved_rows(running.recorded, 'pose_to_check')}
    # a 6-DOF command's pose is what the kinematics node resolved (its s23), with the command's
    # position and orientation
    for key, pose in six_dof.items():
        if key in checked:
            resolved = np.array(checked[key]['p'])
            if np.max(np.abs(resolved[:6] - pose[:6])) > 1e-12:
                problems.append(f'{key}: pose_to_check {resolved.tolist()} is not the 6-DOF '
                                f'command {pose[:6].tolist()}')
            commanded[key] = resolved
    warm = {stamp_text((7, k)): [5.0, 5.0, 4.0, 0, 0, 0, 3.0]
            for k in range(1, running.warmups + 1)}
    problems += verify_approved(rows, {**warm, **commanded}, MANIP, THRESHOLDS, rates)
    fuzz_rows = [r for r in rows if r['stamp'] not in warm]
    assert len(fuzz_rows) == len({r['stamp'] for r in fuzz_rows})   # each approval once
    if len(fuzz_rows) != approvals:
        problems.append(f'{approvals} approval verdicts but {len(fuzz_rows)} approved '
                        'setpoints')
    # the counters on /diagnostics
    time.sleep(0.3)
    after = running.counters(time.monotonic())
    delta = {k: after.get(k, 0) - before.get(k, 0) for k in after}
    malformed = sum(s['malformed'] for s in sent.values())
    wellformed = sum(s['wellformed'] for s in sent.values())
    expected = {'monitor.rejected': malformed,
                'monitor.rejected_pose_command': sent['pose_command']['malformed'],
                'monitor.rejected_pose_command_6dof': sent['pose_command_6dof']['malformed'],
                'monitor.rejected_pose_to_check': sent['pose_to_check']['malformed'],
                'kinematics.dropped_pose_command': sent['pose_command']['malformed'],
                'kinematics.dropped_pose_command_6dof': sent['pose_command_6dof']['malformed']}
    for key, value in expected.items():
        if delta.get(key) != value:
            problems.append(f'/diagnostics {key} grew by {delta.get(key)}, expected {value}')
    checks = delta.get('monitor.approved', 0) + delta.get('monitor.vetoed', 0)
    if checks != wellformed:
        problems.append(f'/diagnostics approved + vetoed grew by {checks}, expected {wellformed}')
    for _, proc in running.processes():
        if 'Traceback' in read_log(proc):
            problems.append(f'traceback in {proc.log_path}')
    summary = {'sent': count, 'malformed': malformed, 'wellformed': wellformed,
               'per_topic': sent, 'verdicts': verdict_kinds,
               'approved_setpoints': len(fuzz_rows), 'commands_s': round(elapsed, 1),
               'rate_hz': round(count / elapsed, 1) if elapsed > 0 else 0.0}
    print('fuzz summary:', summary)
    return summary, problems


def test_fuzzed_commands_ci(running):
    summary, problems = run_fuzz(running, CI_COUNT, seed=20260101, base_sec=60000)
    assert problems == [], '\n'.join(problems[:30])
    # the mix covers every class
    assert summary['malformed'] > CI_COUNT // 4 and summary['wellformed'] > CI_COUNT // 4
    assert summary['verdicts']['approved'] > 0 and summary['verdicts']['veto'] > 0
    assert all(s['malformed'] > 0 and s['wellformed'] > 0 for s in summary['per_topic'].values())


@pytest.mark.slow
@pytest.mark.skipif(not LONG, reason='long run: set CDPM_TWIN_LONG=1')
def test_fuzzed_commands_long(running):
    summary, problems = run_fuzz(running, LONG_COUNT, seed=20260202, base_sec=61000)
    assert problems == [], '\n'.join(problems[:30])
    assert summary['sent'] == LONG_COUNT
