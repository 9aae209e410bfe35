"""The recorder node in its own process, over real DDS: a clean stop (SIGINT) keeps every
message; a SIGKILL at 1 kHz loses at most the last second, and recovery makes the bag whole.
"""
import os
import signal
import subprocess
import time
from pathlib import Path

import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rclpy.context import Context
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rosbags.highlevel import AnyReader
from sensor_msgs.msg import JointState
from visualization_msgs.msg import Marker, MarkerArray

from cdpm_twin.bag_io.qos import parse_qos_yaml
from cdpm_twin.bag_io.reader import bag_files, read_bag_messages
from cdpm_twin.bag_io.recover import recover_bag
from cdpm_twin.nodes.processes import node_command, start

pytestmark = pytest.mark.ros

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
NAMES = ['x', 'y', 'z', 'phi_x', 'phi_y', 'phi_z', 's23']


def start_recorder(tmp_path, out_dir, topics, *extra):
    """The recorder as `python -m cdpm_twin.nodes.recorder`, inheriting the test environment
    (ROS_DOMAIN_ID, discovery range, ROS_LOG_DIR)."""
    cmd = node_command('recorder', extra_parameters={'output_dir': out_dir,
                                                     'topics': f'[{",".join(topics)}]'},
                       ros_args=extra)
    return start(cmd, str(tmp_path / f'recorder_{os.path.basename(out_dir)}.log'),
                 cwd=REPO_ROOT, log_mode='w')


def log_text(proc):
    with open(proc.log_path) as f:
        return f.read()


def stop(proc, sig=signal.SIGINT, timeout=15):
    if proc.poll() is None:
        proc.send_signal(sig)
        try:
            proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return proc.returncode


@pytest.fixture
def ros_node():
    """A node of the test process in its own context, shut down afterwards."""
    ctx = Context()
    rclpy.init(context=ctx)
    node = Node('recorder_test_client', context=ctx)
    try:
        yield node
    finally:
        node.destroy_node()
        rclpy.shutdown(context=ctx)


def wait_matched(publishers, proc, timeout=20.0):
    """Until the recorder subscribed to every publisher (discovery + graph poll)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if all(p.get_subscription_count() > 0 for p in publishers):
            return
        assert proc.poll() is None, log_text(proc)
        time.sleep(0.02)
    raise AssertionError('recorder did not subscribe in time:\n' + log_text(proc))


def joint_state(k):
    m = JointState(name=NAMES, position=[k * 1e-3, 0.0, 2.0, 0.0, 0.0, 0.0, 0.4])
    m.header.stamp.sec, m.header.stamp.nanosec = 1000 + k // 1000, (k % 1000) * 1_000_000
    m.header.frame_id = 'world'
    return m


def stamp_ns(m):
    return m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec


def test_record_every_type_then_sigint(tmp_path, ros_node):
    out = str(tmp_path / 'bag')
    reliable = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    best_effort = QoSProfile(depth=100, reliability=ReliabilityPolicy.BEST_EFFORT)
    node = ros_node
    pubs = {
        '/pose_command': node.create_publisher(JointState, 'pose_command', reliable),
        '/pose_command_6dof': node.create_publisher(PoseStamped, 'pose_command_6dof', reliable),
        '/verdict': node.create_publisher(DiagnosticStatus, 'verdict', latched),
        '/diagnostics': node.create_publisher(DiagnosticArray, '/diagnostics', reliable),
        '/clearances': node.create_publisher(JointState, 'clearances', best_effort),
    }
    # Latched before the recorder exists: transient_local must still deliver it.
    first_verdict = DiagnosticStatus(level=b'\x00', name='verdict', message='ok before start',
                                     values=[KeyValue(key='stamp', value='0')])
    pubs['/verdict'].publish(first_verdict)
    topics = [t.lstrip('/') if t != '/diagnostics' else t for t in pubs] + ['markers']
    proc = start_recorder(tmp_path, out, topics)
    try:
        wait_matched(list(pubs.values()), proc)
        # A topic that appears only after the recorder runs is picked up by the graph poll.
        pubs['/markers'] = node.create_publisher(MarkerArray, 'markers', reliable)
        wait_matched([pubs['/markers']], proc)
        sent = {t: [] for t in pubs}
        sent['/verdict'].append(first_verdict)
        time.sleep(0.3)  # best effort has no acknowledgement: give the match a moment
        for k in range(1, 101):
            js = joint_state(k)
            pubs['/pose_command'].publish(js)
            sent['/pose_command'].append(js)
            ps = PoseStamped()
            ps.header.stamp.sec, ps.pose.position.x = 2000 + k, k * 0.01
            pubs['/pose_command_6dof'].publish(ps)
            sent['/pose_command_6dof'].append(ps)
            da = DiagnosticArray(status=[DiagnosticStatus(name=f'twin {k}')])
            da.header.stamp.sec = 3000 + k
            pubs['/diagnostics'].publish(da)
            sent['/diagnostics'].append(da)
            ma = MarkerArray(markers=[Marker(id=k, ns='cables')])
            pubs['/markers'].publish(ma)
            sent['/markers'].append(ma)
            if k % 10 == 0:
                v = DiagnosticStatus(level=b'\x00', name='verdict', message=f'ok {k}')
                pubs['/verdict'].publish(v)
                sent['/verdict'].append(v)
            cl = JointState(name=['cable1-cable2'], position=[0.1 * k])
            cl.header.stamp.sec = 4000 + k
            pubs['/clearances'].publish(cl)
            sent['/clearances'].append(cl)
            time.sleep(0.004)
        for p in pubs.values():
            p.wait_for_all_acked(Duration(seconds=5))
        time.sleep(0.3)
        assert stop(proc) == 0, log_text(proc)
    finally:
        stop(proc, signal.SIGKILL)

    # Our reader: every message, equal to what was sent, in order.
    got = {}
    for m in read_bag_messages(out):
        got.setdefault(m.topic, []).append(m.message)
    for t in pubs:
        if t == '/clearances':  # best effort over loopback: nearly always all, never more
            assert 90 <= len(got[t]) <= 100 and all(g in sent[t] for g in got[t])
        else:
            assert got[t] == sent[t], t

    # rosbags: same counts, types and the recorded offered QoS.
    with AnyReader([Path(out)]) as reader:
        conns = {c.topic: c for c in reader.connections}
        counts = {}
        for conn, _log, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            counts[conn.topic] = counts.get(conn.topic, 0) + 1
            if conn.topic == '/pose_command':
                assert list(msg.name) == NAMES
    assert counts == {t: len(v) for t, v in got.items()}
    assert conns['/verdict'].ext.offered_qos_profiles[0].durability.name == 'TRANSIENT_LOCAL'
    assert conns['/clearances'].ext.offered_qos_profiles[0].reliability.name == 'BEST_EFFORT'
    assert conns['/pose_command'].ext.offered_qos_profiles[0].reliability.name == 'RELIABLE'
    assert conns['/pose_command'].msgtype == 'sensor_msgs/msg/JointState'

    # mcap + mcap_ros2: header stamps as publish_time, QoS in the channel metadata.
    stamps = []
    for f in bag_files(out):
        with open(f, 'rb') as stream:
            for schema, channel, message, decoded in make_reader(
                    stream, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
                if channel.topic == '/pose_command':
                    assert schema.name == 'sensor_msgs/msg/JointState'
                    assert message.publish_time == stamp_ns(decoded)
                    stamps.append(message.publish_time)
                    qos = parse_qos_yaml(channel.metadata['offered_qos_profiles'])
                    assert qos[0]['reliability'] == 'reliable'
    assert stamps == [stamp_ns(m) for m in sent['/pose_command']]


def test_kill_9_at_1khz_loses_at_most_the_last_second(tmp_path, ros_node):
    out = str(tmp_path / 'crash')
    node = ros_node
    pub = node.create_publisher(JointState, 'pose_command',
                                QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
    proc = start_recorder(tmp_path, out, ['pose_command'])
    try:
        wait_matched([pub], proc)
        t0 = time.monotonic()
        k = sent_before_kill = 0
        while True:  # 1 kHz for 3 s, SIGKILL after 2 s
            k += 1
            pub.publish(joint_state(k))
            elapsed = time.monotonic() - t0
            if not sent_before_kill and elapsed >= 2.0:
                os.kill(proc.pid, signal.SIGKILL)
                sent_before_kill = k
            if elapsed >= 3.0:
                break
            delay = t0 + k / 1000.0 - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        proc.wait(timeout=10)
        assert proc.returncode == -signal.SIGKILL
    finally:
        stop(proc, signal.SIGKILL)

    report = recover_bag(out)
    recovered = [m.message for m in read_bag_messages(out)]
    assert report.total_messages == len(recovered)
    lost = sent_before_kill - len(recovered)
    print(f'\nkill -9 at 1 kHz: sent {sent_before_kill} before the kill, recovered '
          f'{len(recovered)}, lost {lost} (= {lost} ms of traffic)')
    assert len(recovered) >= sent_before_kill - 1000 - 20
    # In order, from the first message on, undamaged.
    assert recovered == [joint_state(i) for i in range(1, len(recovered) + 1)]
    with AnyReader([Path(out)]) as reader:
        assert sum(1 for _ in reader.messages()) == len(recovered)


TWIN_TOPICS = {
    'pose_command': JointState, 'pose_command_6dof': PoseStamped,
    'candidate_setpoints': JointState, 'pose_to_check': JointState,
    'approved_setpoints': JointState, 'verdict': DiagnosticStatus, 'clearances': JointState,
    '/diagnostics': DiagnosticArray, 'markers': MarkerArray,
}
LONG = os.environ.get('CDPM_TWIN_LONG') == '1'


@pytest.mark.parametrize('executor', [
    'events',
    pytest.param('single', marks=[pytest.mark.slow, pytest.mark.skipif(
        not LONG, reason='comparison run: CDPM_TWIN_LONG=1')]),
])
def test_keeps_up_with_every_twin_topic_at_1khz(tmp_path, ros_node, executor):
    """9 topics x 1 kHz for 2 s = 18000 messages, none lost (reliable, queue depth 1000)."""
    import psutil
    out = str(tmp_path / f'rate_{executor}')
    node = ros_node
    qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    pubs = {t: node.create_publisher(cls, t, qos) for t, cls in TWIN_TOPICS.items()}
    msgs = {t: cls() for t, cls in TWIN_TOPICS.items()}
    msgs['pose_command'] = joint_state(0)
    msgs['markers'] = MarkerArray(markers=[Marker(id=i) for i in range(8)])
    msgs['clearances'] = JointState(name=[f'pair{i}' for i in range(84)], position=[0.1] * 84)
    proc = start_recorder(tmp_path, out, list(TWIN_TOPICS), '-p', f'executor:={executor}')
    try:
        wait_matched(list(pubs.values()), proc)
        cpu0 = psutil.Process(proc.pid).cpu_times()
        t0 = time.monotonic()
        n = 0
        while time.monotonic() - t0 < 2.0:
            n += 1
            for t, p in pubs.items():
                p.publish(msgs[t])
            delay = t0 + n / 1000.0 - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        wall = time.monotonic() - t0
        for p in pubs.values():
            p.wait_for_all_acked(Duration(seconds=5))
        time.sleep(0.3)
        cpu1 = psutil.Process(proc.pid).cpu_times()
        assert stop(proc) == 0, log_text(proc)
    finally:
        stop(proc, signal.SIGKILL)
    counts = {}
    for m in read_bag_messages(out, decode=False):
        counts[m.topic] = counts.get(m.topic, 0) + 1
    cpu = (cpu1.user + cpu1.system) - (cpu0.user + cpu0.system)
    print(f'\n{executor} executor: {n} rounds of 9 topics in {wall:.2f} s '
          f'({9 * n / wall:.0f} msg/s), recorder CPU {cpu / wall * 100:.0f} % of a core')
    assert counts == {('/' + t).replace('//', '/'): n for t in TWIN_TOPICS}


@pytest.mark.timing_free     # starts nodes; no figure depends on CPU headroom
def test_existing_output_dir_is_refused_with_a_clear_message(tmp_path):
    out = tmp_path / 'exists'
    out.mkdir()
    proc = start_recorder(tmp_path, str(out), ['pose_command'])
    try:
        assert proc.wait(timeout=30) == 2
    finally:
        stop(proc, signal.SIGKILL)
    assert 'exists already' in log_text(proc)
    assert os.listdir(out) == []


@pytest.mark.timing_free     # no node at all
def test_params_file_matches_the_built_in_defaults():
    from cdpm_twin.nodes.recorder import DEFAULTS, load_defaults
    assert load_defaults(os.path.join(REPO_ROOT, 'params', 'recorder.yaml')) == DEFAULTS
