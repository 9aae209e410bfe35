"""The replay node in its own process, over real DDS, on a bag written with our writer:
200 pose commands recorded at 100 Hz, replayed at rate 2, arrive complete, in order,
unchanged and about 5 ms apart."""
import os
import statistics
import subprocess
import sys
import threading
import time

import pytest
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

from cdpm_twin.bag_io.cdr import serialize
from cdpm_twin.bag_io.qos import make_qos
from cdpm_twin.bag_io.writer import BagWriter
from cdpm_twin.nodes.processes import start

pytestmark = pytest.mark.ros

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
NAMES = ['x', 'y', 'z', 'phi_x', 'phi_y', 'phi_z', 's23']
T0 = 1_700_000_000_000_000_000  # ns


def command(k):
    m = JointState(name=NAMES, position=[0.01 * k, 0.0, 2.0, 0.0, 0.0, 0.05, 0.4],
                   velocity=[0.1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    m.header.stamp.sec, m.header.stamp.nanosec = divmod(T0 + k * 10_000_000, 1_000_000_000)
    m.header.frame_id = 'world'
    return m


@pytest.fixture(scope='module')
def bag(tmp_path_factory):
    """200 pose commands at 100 Hz, plus a topic that must not be replayed by default."""
    path = str(tmp_path_factory.mktemp('replay') / 'commands')
    with BagWriter(path) as w:
        w.add_topic('pose_command', 'sensor_msgs/msg/JointState',
                    offered_qos_profiles=[make_qos(history='unknown', depth=0)])
        w.add_topic('approved_setpoints', 'sensor_msgs/msg/JointState',
                    offered_qos_profiles=[make_qos(history='unknown', depth=0)])
        for k in range(200):
            log = T0 + k * 10_000_000
            w.write('pose_command', serialize(command(k)), log)
            w.write('approved_setpoints', serialize(JointState(name=['winch_1'])), log + 1)
    return path


class Listener:
    """Subscriptions in the test process, spun in a thread; keeps (receive time, msg)."""

    def __init__(self, topics):
        self.ctx = Context()
        rclpy.init(context=self.ctx)
        self.node = Node('replay_test_listener', context=self.ctx)
        self.got = {t: [] for t in topics}
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        for t in topics:
            self.node.create_subscription(
                JointState, t, lambda m, t=t: self.got[t].append((time.monotonic(), m)), qos)
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)
        self.running = True
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self):
        while self.running:
            self.executor.spin_once(timeout_sec=0.05)

    def close(self):
        self.running = False
        self.thread.join(timeout=5)
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.ctx)


def start_replay(*args):
    """`python -m cdpm_twin.nodes.replay *args` (nodes/processes.py), its output piped."""
    return start([sys.executable, '-m', 'cdpm_twin.nodes.replay', *args], cwd=REPO_ROOT,
                 stdout=subprocess.PIPE, text=True)


def run_replay(*args, timeout=60):
    proc = start_replay(*args)
    try:
        out, _ = proc.communicate(timeout=timeout)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return proc.returncode, out


def test_replay_at_rate_2_delivers_everything_in_order_5ms_apart(bag):
    listener = Listener(['pose_command', 'approved_setpoints'])
    try:
        rc, out = run_replay(bag, '--rate', '2', '--wait-subscribers', '1',
                             '--wait-timeout', '20')
        deadline = time.monotonic() + 5
        while len(listener.got['pose_command']) < 200 and time.monotonic() < deadline:
            time.sleep(0.05)
    finally:
        listener.close()
    assert rc == 0, out
    got = listener.got['pose_command']
    assert [m for _t, m in got] == [command(k) for k in range(200)]
    assert listener.got['approved_setpoints'] == []  # not a default replay topic
    gaps = [b[0] - a[0] for a, b in zip(got, got[1:])]
    median = statistics.median(gaps)
    span = got[-1][0] - got[0][0]
    print(f'\nreplay rate 2: median spacing {median * 1e3:.2f} ms, '
          f'199 gaps in {span:.3f} s (ideal 0.995 s)')
    assert 0.003 < median < 0.008
    assert 0.8 < span < 1.6


def test_replay_remap_and_topic_selection(bag):
    listener = Listener(['replayed_setpoints'])
    try:
        rc, out = run_replay(bag, '--rate', '10', '--topics', 'approved_setpoints',
                             '--remap', 'approved_setpoints:=replayed_setpoints',
                             '--wait-subscribers', '1', '--wait-timeout', '20')
        deadline = time.monotonic() + 5
        while len(listener.got['replayed_setpoints']) < 200 and time.monotonic() < deadline:
            time.sleep(0.05)
    finally:
        listener.close()
    assert rc == 0, out
    assert len(listener.got['replayed_setpoints']) == 200
    assert all(list(m.name) == ['winch_1'] for _t, m in listener.got['replayed_setpoints'])


def test_loop_until_sigint_exits_0(bag):
    import signal
    listener = Listener(['pose_command'])
    proc = start_replay(bag, '--rate', '10', '--loop', '--wait-subscribers', '1',
                        '--wait-timeout', '20')
    try:
        deadline = time.monotonic() + 30
        while len(listener.got['pose_command']) < 300 and time.monotonic() < deadline:
            time.sleep(0.05)
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=15)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        listener.close()
    assert proc.returncode == 0, out
    assert 'interrupted' in out
    got = [m for _t, m in listener.got['pose_command']]
    assert len(got) >= 300
    assert got[200:300] == [command(k) for k in range(100)]  # second pass starts over


@pytest.mark.timing_free     # starts nodes; no figure depends on CPU headroom
def test_replay_rejects_a_missing_bag(tmp_path):
    rc, out = run_replay(str(tmp_path / 'nope'), timeout=30)
    assert rc == 2 and 'no bag' in out
