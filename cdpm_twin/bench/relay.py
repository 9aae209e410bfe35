"""The rclpy processes of the DDS rows of `cdpm-twin bench` (started by cdpm_twin.bench.suite).

    python -m cdpm_twin.bench.relay source --topic T --rate 1000 --duration 5 --out F
    python -m cdpm_twin.bench.relay relay  --sub A [A2 ...] --pub B [B2 ...]
                                                  [--executor events|single]
    python -m cdpm_twin.bench.relay sink   --topic T --out F [--executor events|single]
    python -m cdpm_twin.bench.relay topics --rate 1000 --duration 5 --out F

source: publishes sensor_msgs/JointState 7-DOF pose commands (names x y z phi_x phi_y phi_z
    s23, frame 'world', header.stamp = the wall-clock send time, a safe pose of the thesis
    manipulator moving by a few mm). Until it reads `go` on stdin it sends probes at 20 Hz
    (so that the harness can see the chain is connected end to end); then it sends
    rate x duration commands on an absolute schedule, waits until every reliable sample is
    acknowledged, writes {"sent": [stamp_ns, ...], "late_ns": [...]} to F and exits.
relay: republishes every JointState of A unchanged on B (no computation): the bare baseline
    of a node hop. Several --sub / --pub pairs: one relay node per pair, all in this process
    (one participant, one executor): the bare baseline of composed nodes (twin_container).
sink: records (stamp_ns, receive_ns) of every message of T; prints `first` on stdout at the
    first message; writes {"received": [[stamp_ns, recv_ns], ...]} to F on SIGINT/SIGTERM.
topics: for the recorder row: publishes every twin topic (its message type) at `rate` each,
    once every topic has a matched subscriber; writes {"sent": {topic: count}} to F.
publish-cost: what building and publishing one approved-setpoint message (the monitor's
    `messages.setpoint_message`, 9 actuators) costs in this process, back to back and with
    `--gap` s between calls (the 1 kHz stream's gap, in which the other processes run on
    the cores), each `--calls` times; with --wait-subscriber, first waits until a subscriber
    (a sink process) is matched. Writes {"back_to_back_us": [...], "paced_us": [...]} to F.

QoS everywhere: reliable, keep last 100, volatile (the twin's stream QoS). Executors:
`events` is rclpy.experimental.EventsExecutor, spun in 0.2 s slices of
spin_until_future_complete (its spin() runs no callbacks in rclpy 7.1.6, see
nodes/safety_monitor.py), `single` the SingleThreadedExecutor. Every process must be started
with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and the run's ROS_DOMAIN_ID (the harness does).
"""
from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import threading
import time

POSE_NAMES = ('x', 'y', 'z', 'phi_x', 'phi_y', 'phi_z', 's23')
# A pose the thesis manipulator's safety check passes with margin (cdpm-twin check --pose ...)
SAFE_POSE = (5.0, 5.0, 4.5, 0.0, 0.0, 0.0, 3.0)
# the commanded motion: x and z oscillate by this much (m) at 0.5 Hz
WIGGLE_M = 0.005
PROBE_PERIOD_S = 0.05


def _qos():
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


class _Stop:
    """SIGINT/SIGTERM set a flag; the spin loops poll it (rclpy's own handler is off)."""

    def __init__(self):
        self.requested = False
        signal.signal(signal.SIGINT, self._handle)
        signal.signal(signal.SIGTERM, self._handle)

    def _handle(self, _signum, _frame):
        self.requested = True


def _init():
    import rclpy
    from rclpy.signals import SignalHandlerOptions
    rclpy.init(args=None, signal_handler_options=SignalHandlerOptions.NO)
    return rclpy


def _spin(rclpy, node, kind: str, stop: _Stop) -> None:
    """Spin `node` (or a list of nodes, in one executor) until a stop is requested."""
    if kind == 'events':
        from rclpy.experimental import EventsExecutor
        executor = EventsExecutor()
    else:
        from rclpy.executors import SingleThreadedExecutor
        executor = SingleThreadedExecutor()
    for each in (node if isinstance(node, list) else [node]):
        executor.add_node(each)
    never = rclpy.Future()
    try:
        while not stop.requested and rclpy.ok():
            if kind == 'events':
                executor.spin_until_future_complete(never, timeout_sec=0.2)
            else:
                executor.spin_once(timeout_sec=0.2)
    finally:
        executor.shutdown()


def _command(msg, k: int, rate: float):
    """Fill a JointState command for step k; stamp = now (wall clock)."""
    phase = 2.0 * math.pi * 0.5 * k / rate
    pose = list(SAFE_POSE)
    pose[0] += WIGGLE_M * math.sin(phase)
    pose[2] += WIGGLE_M * math.cos(phase)
    now = time.time_ns()
    msg.header.stamp.sec = now // 1_000_000_000
    msg.header.stamp.nanosec = now % 1_000_000_000
    msg.position = pose
    return now


def run_source(args) -> int:
    stop = _Stop()
    rclpy = _init()
    from sensor_msgs.msg import JointState
    node = rclpy.create_node('bench_source')
    pub = node.create_publisher(JointState, args.topic, _qos())
    msg = JointState()
    msg.header.frame_id = 'world'
    msg.name = list(POSE_NAMES)
    go = threading.Event()

    def read_stdin():
        for line in sys.stdin:
            if line.strip() == 'go':
                go.set()
                return
        stop.requested = True

    threading.Thread(target=read_stdin, daemon=True).start()
    while not go.is_set() and not stop.requested:
        _command(msg, 0, args.rate)
        pub.publish(msg)
        go.wait(PROBE_PERIOD_S)
    count = int(round(args.rate * args.duration))
    sent = []
    late = []
    period = 1.0 / args.rate
    start = time.monotonic() + 0.01
    for k in range(count):
        if stop.requested:
            break
        target = start + k * period
        delay = target - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        late.append(int((time.monotonic() - target) * 1e9))
        sent.append(_command(msg, k, args.rate))
        pub.publish(msg)
    from rclpy.duration import Duration
    acked = pub.wait_for_all_acked(Duration(seconds=5.0))
    with open(args.out, 'w', encoding='utf-8') as stream:
        json.dump({'sent': sent, 'late_ns': late, 'all_acked': bool(acked)}, stream)
    print('done', flush=True)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


def run_relay(args) -> int:
    stop = _Stop()
    rclpy = _init()
    from sensor_msgs.msg import JointState
    if len(args.sub) != len(args.pub):
        print('relay: as many --sub as --pub topics', file=sys.stderr)
        return 2
    nodes = []
    for k, (sub, pub) in enumerate(zip(args.sub, args.pub), 1):
        node = rclpy.create_node(args.name if len(args.sub) == 1 else f'{args.name}_{k}')
        publisher = node.create_publisher(JointState, pub, _qos())
        node.create_subscription(JointState, sub, publisher.publish, _qos())
        nodes.append(node)
    try:
        _spin(rclpy, nodes, args.executor, stop)
    finally:
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


def run_sink(args) -> int:
    stop = _Stop()
    rclpy = _init()
    from sensor_msgs.msg import JointState
    node = rclpy.create_node('bench_sink')
    stamps = []
    received = []

    def on_message(msg):
        now = time.time_ns()
        if not received:
            print('first', flush=True)
        stamps.append(msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec)
        received.append(now)

    node.create_subscription(JointState, args.topic, on_message, _qos())
    print('ready', flush=True)
    try:
        _spin(rclpy, node, args.executor, stop)
    finally:
        with open(args.out, 'w', encoding='utf-8') as stream:
            json.dump({'received': list(zip(stamps, received))}, stream)
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def _twin_topic_messages():
    """(topic, message class, a representative message) for every twin topic."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from geometry_msgs.msg import PoseStamped
    from sensor_msgs.msg import JointState
    from visualization_msgs.msg import Marker, MarkerArray

    def joint_state(names, values):
        msg = JointState()
        msg.header.frame_id = 'world'
        msg.name = list(names)
        msg.position = [float(v) for v in values]
        return msg

    actuators = [f'winch_{i}' for i in range(1, 9)] + ['prismatic']
    setpoint = joint_state(actuators, range(9))
    setpoint.velocity = [0.0] * 9
    setpoint.effort = [100.0] * 9
    pose6 = PoseStamped()
    pose6.header.frame_id = 'world'
    pose6.pose.orientation.w = 1.0
    status = DiagnosticStatus(level=DiagnosticStatus.OK, name='/safety_monitor',
                              message='approved',
                              values=[KeyValue(key=f'k{i}', value='0.0') for i in range(6)])
    diagnostics = DiagnosticArray(status=[status] * 5)
    markers = MarkerArray()
    for i in range(17):
        marker = Marker()
        marker.header.frame_id = 'world'
        marker.ns = 'capsules'
        marker.id = i
        marker.type = Marker.CYLINDER
        marker.scale.x = marker.scale.y = 0.2
        marker.scale.z = 5.0
        marker.color.a = 1.0
        markers.markers.append(marker)
    return [
        ('pose_command', JointState, joint_state(POSE_NAMES, SAFE_POSE)),
        ('pose_command_6dof', PoseStamped, pose6),
        ('candidate_setpoints', JointState, setpoint),
        ('pose_to_check', JointState, joint_state(POSE_NAMES, SAFE_POSE)),
        ('approved_setpoints', JointState, setpoint),
        ('verdict', DiagnosticStatus, status),
        ('clearances', JointState, joint_state([f'pair_{i}' for i in range(84)], range(84))),
        ('/diagnostics', DiagnosticArray, diagnostics),
        ('markers', MarkerArray, markers),
    ]


def twin_topic_names() -> list:
    """The topics `topics` publishes (the recorder of row 5 records exactly these)."""
    return [topic for topic, _cls, _msg in _twin_topic_messages()]


def run_topics(args) -> int:
    stop = _Stop()
    rclpy = _init()
    node = rclpy.create_node('bench_topics')
    entries = [(topic, node.create_publisher(cls, topic, _qos()), msg)
               for topic, cls, msg in _twin_topic_messages()]
    deadline = time.monotonic() + args.match_timeout
    while not stop.requested and time.monotonic() < deadline:
        if all(pub.get_subscription_count() > 0 for _t, pub, _m in entries):
            break
        time.sleep(0.05)
    matched = all(pub.get_subscription_count() > 0 for _t, pub, _m in entries)
    time.sleep(0.5)
    count = int(round(args.rate * args.duration))
    sent = {topic: 0 for topic, _p, _m in entries}
    period = 1.0 / args.rate
    start = time.monotonic()
    began = time.time()
    for k in range(count if matched else 0):
        if stop.requested:
            break
        delay = start + k * period - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        for topic, pub, msg in entries:
            if hasattr(msg, 'header'):
                now = time.time_ns()
                msg.header.stamp.sec = now // 1_000_000_000
                msg.header.stamp.nanosec = now % 1_000_000_000
            pub.publish(msg)
            sent[topic] += 1
    seconds = time.time() - began
    from rclpy.duration import Duration
    acked = all(pub.wait_for_all_acked(Duration(seconds=5.0)) for _t, pub, _m in entries)
    with open(args.out, 'w', encoding='utf-8') as stream:
        json.dump({'sent': sent, 'matched': matched, 'seconds': seconds, 'all_acked': acked},
                  stream)
    print('done', flush=True)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


def run_publish_cost(args) -> int:
    rclpy = _init()
    import numpy as np
    from builtin_interfaces.msg import Time
    from sensor_msgs.msg import JointState
    from ..nodes.messages import setpoint_message
    node = rclpy.create_node('bench_publish_cost')
    pub = node.create_publisher(JointState, args.topic, _qos())
    deadline = time.monotonic() + args.match_timeout
    while args.wait_subscriber and pub.get_subscription_count() == 0:
        if time.monotonic() > deadline:
            print('publish-cost: no subscriber matched', file=sys.stderr)
            return 1
        time.sleep(0.05)
    lengths = np.linspace(3.0, 7.0, 9)
    stamp = Time(sec=1, nanosec=0)

    def one_call() -> float:
        start = time.perf_counter()
        pub.publish(setpoint_message(stamp, 'world', lengths, lengths * 0.01, lengths * 100))
        return (time.perf_counter() - start) * 1e6

    for _ in range(100):   # warm-up: first calls build type support and caches
        one_call()
    back_to_back = [one_call() for _ in range(args.calls)]
    paced = []
    for _ in range(args.calls):
        time.sleep(args.gap)
        paced.append(one_call())
    with open(args.out, 'w', encoding='utf-8') as stream:
        json.dump({'back_to_back_us': back_to_back, 'paced_us': paced,
                   'subscribers': pub.get_subscription_count()}, stream)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog='python -m cdpm_twin.bench.relay',
                                     description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest='mode', required=True)
    p = sub.add_parser('source')
    p.add_argument('--topic', default='pose_command')
    p.add_argument('--rate', type=float, default=1000.0)
    p.add_argument('--duration', type=float, default=5.0)
    p.add_argument('--out', required=True)
    p.set_defaults(func=run_source)
    p = sub.add_parser('relay')
    p.add_argument('--sub', required=True, nargs='+')
    p.add_argument('--pub', required=True, nargs='+')
    p.add_argument('--name', default='bench_relay')
    p.add_argument('--executor', choices=('events', 'single'), default='events')
    p.set_defaults(func=run_relay)
    p = sub.add_parser('sink')
    p.add_argument('--topic', default='approved_setpoints')
    p.add_argument('--out', required=True)
    p.add_argument('--executor', choices=('events', 'single'), default='events')
    p.set_defaults(func=run_sink)
    p = sub.add_parser('topics')
    p.add_argument('--rate', type=float, default=1000.0)
    p.add_argument('--duration', type=float, default=5.0)
    p.add_argument('--match-timeout', type=float, default=30.0)
    p.add_argument('--out', required=True)
    p.set_defaults(func=run_topics)
    p = sub.add_parser('publish-cost')
    p.add_argument('--topic', default='approved_setpoints')
    p.add_argument('--calls', type=int, default=2000)
    p.add_argument('--gap', type=float, default=0.001)
    p.add_argument('--wait-subscriber', action='store_true')
    p.add_argument('--match-timeout', type=float, default=30.0)
    p.add_argument('--out', required=True)
    p.set_defaults(func=run_publish_cost)
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    return args.func(args)


if __name__ == '__main__':
    sys.exit(main())
