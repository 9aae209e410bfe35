"""Recorder node: records the twin's topics into a rosbag2 bag (MCAP storage).

``ros2 run cdpm_twin recorder --ros-args -p output_dir:=/data/run1``
(or ``python -m cdpm_twin.nodes.recorder --ros-args ...``). Parameters and behaviour:
msg_docs/recorder.md. The ROS glue only: subscribing, QoS matching and signals; the bag
format and its crash guarantees live in :mod:`cdpm_twin.bag_io.writer`.

Each wanted topic is subscribed as soon as a publisher of it is discovered (the graph is
polled every ``discovery_period_s``), with the type that publisher offers and a QoS that
matches every offered profile: reliable only if all publishers are reliable, transient_local
only if all are (so the latched ``verdict`` is received on joining). Subscriptions are
``raw=True``: CDR bytes go to the writer without deserialising. SIGINT and SIGTERM close the
bag properly (last chunk, summary, final metadata.yaml); after SIGKILL run
``python -m cdpm_twin.bag_io.recover BAG``.
"""
from __future__ import annotations

import os
import signal
import sys
import time
from typing import Dict, List, Optional

import rclpy
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                ParameterType)
from rclpy.node import Node
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile,
                       ReliabilityPolicy)
from rclpy.signals import SignalHandlerOptions

from cdpm_twin.bag_io.qos import make_qos
from cdpm_twin.bag_io.reader import message_class
from cdpm_twin.bag_io.writer import BagExistsError, BagWriter
from .node_runner import StartupError, use_participant_profile
from .parameters import check_unknown_overrides, set_process_arguments

#: Every topic of the twin's contract (root namespace).
DEFAULT_TOPICS = [
    'pose_command', 'pose_command_6dof', 'candidate_setpoints', 'pose_to_check',
    'approved_setpoints', 'verdict', 'clearances', '/diagnostics', 'markers',
    'gate_state', 'measured_joint_states', 'measured_pose', 'measured_verdict',
    'tracking_error',
]

#: Built-in defaults; params/recorder.yaml holds the same values (a test checks that).
DEFAULTS = {
    'topics': DEFAULT_TOPICS,
    'output_dir': '',
    'split_size_bytes': 0,
    'split_duration_s': 0.0,
    'chunk_size_bytes': 32 * 1024,
    'flush_interval_s': 0.25,
    'discovery_period_s': 0.2,
    'queue_depth': 1000,
    'compression': 'none',
    'executor': 'events',
}

_INT64_MAX = 2**63 - 1


def default_output_dir(now: Optional[float] = None) -> str:
    """``./bags_out/cdpm_twin_YYYYmmdd_HHMMSS`` (local time) under the working directory."""
    stamp = time.strftime('%Y%m%d_%H%M%S', time.localtime(now))
    return os.path.join(os.getcwd(), 'bags_out', f'cdpm_twin_{stamp}')


def qos_to_dict(qos: QoSProfile) -> dict:
    """rclpy QoSProfile -> rosbag2 offered-QoS dict (:func:`cdpm_twin.bag_io.qos.make_qos`)."""
    def name(policy, default):
        try:
            return policy.name.lower()
        except AttributeError:
            return default
    return make_qos(
        history=name(qos.history, 'unknown'), depth=qos.depth,
        reliability=name(qos.reliability, 'unknown'),
        durability=name(qos.durability, 'unknown'),
        deadline_ns=qos.deadline.nanoseconds, lifespan_ns=qos.lifespan.nanoseconds,
        liveliness=name(qos.liveliness, 'unknown'),
        liveliness_lease_duration_ns=qos.liveliness_lease_duration.nanoseconds,
        avoid_ros_namespace_conventions=qos.avoid_ros_namespace_conventions)


def subscription_qos(offered: List[QoSProfile], depth: int) -> QoSProfile:
    """A QoS compatible with every offered profile, as strict as they all allow."""
    reliable = bool(offered) and all(
        q.reliability == ReliabilityPolicy.RELIABLE for q in offered)
    latched = bool(offered) and all(
        q.durability == DurabilityPolicy.TRANSIENT_LOCAL for q in offered)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
        liveliness=LivelinessPolicy.AUTOMATIC)


def _package_params_file() -> Optional[str]:
    """params/recorder.yaml of the installed package, else of the source tree."""
    candidates = []
    try:
        from ament_index_python.packages import get_package_share_directory
        candidates.append(os.path.join(get_package_share_directory('cdpm_twin'),
                                       'params', 'recorder.yaml'))
    except Exception:  # not installed with colcon: fall back to the source tree
        pass
    here = os.path.dirname(os.path.abspath(__file__))
    candidates.append(os.path.join(here, '..', '..', 'params', 'recorder.yaml'))
    return next((c for c in candidates if os.path.isfile(c)), None)


def load_defaults(path: Optional[str] = None) -> dict:
    """Built-in defaults overlaid with the ``recorder.ros__parameters`` of ``path``
    (default: the package's params/recorder.yaml). Parameters given on the command line or
    with --params-file still override these."""
    values = dict(DEFAULTS)
    path = path or _package_params_file()
    if path:
        import yaml
        try:
            with open(path, encoding='utf-8') as f:
                data = yaml.safe_load(f) or {}
            # keyed by the node's name, fully qualified, /**/recorder (any namespace) or /**
            entry = next((data[k] for k in ('recorder', '/recorder', '/**/recorder', '/**')
                          if k in data), {})
            params = entry.get('ros__parameters') or {}
            values.update({k: v for k, v in params.items() if k in DEFAULTS})
        except (OSError, yaml.YAMLError, AttributeError):
            pass
    return values


class Recorder(Node):
    """Node 'recorder': subscribes raw to ``topics`` as they appear and writes a bag."""

    def __init__(self, **kwargs) -> None:
        super().__init__('recorder', **kwargs)
        d = load_defaults()
        p = self._declare(d)
        self.output_dir = os.path.abspath(p['output_dir'] or default_output_dir())
        if os.path.exists(self.output_dir):
            raise BagExistsError(f'output_dir {self.output_dir} exists already; '
                                 f'choose a new directory (a bag is never overwritten)')
        self.queue_depth = p['queue_depth']
        self.executor_kind = p['executor']
        self.writer = BagWriter(
            self.output_dir, chunk_size_bytes=p['chunk_size_bytes'],
            flush_interval_s=p['flush_interval_s'], split_size_bytes=p['split_size_bytes'],
            split_duration_s=p['split_duration_s'], compression=p['compression'],
            custom_data={'recorder': 'cdpm_twin'})
        self.writer.open()
        self._wanted: List[str] = []
        for t in p['topics']:
            name = self.resolve_topic_name(t)
            if name not in self._wanted:
                self._wanted.append(name)
        self._subs: Dict[str, object] = {}
        self._publisher_counts: Dict[str, int] = {}
        self._discover()
        self._discovery_timer = self.create_timer(p['discovery_period_s'], self._discover)
        # Sparse traffic must reach the disk too: flush by time, not only on writes.
        self._flush_timer = self.create_timer(
            max(0.02, min(0.1, p['flush_interval_s'] / 2)), self.writer.maybe_flush)
        self.get_logger().info(f'recording {len(self._wanted)} topics into {self.output_dir}')

    def _declare(self, d: dict) -> dict:
        def desc(text, ptype, **rng):
            kw = {}
            if 'int_range' in rng:
                lo, hi = rng['int_range']
                kw['integer_range'] = [IntegerRange(from_value=lo, to_value=hi, step=0)]
            if 'float_range' in rng:
                lo, hi = rng['float_range']
                kw['floating_point_range'] = [FloatingPointRange(from_value=lo, to_value=hi,
                                                                 step=0.0)]
            return ParameterDescriptor(description=text, type=ptype, read_only=True, **kw)
        S, I, F, SA = (ParameterType.PARAMETER_STRING, ParameterType.PARAMETER_INTEGER,
                       ParameterType.PARAMETER_DOUBLE, ParameterType.PARAMETER_STRING_ARRAY)
        spec = [
            ('topics', SA, 'topics to record (relative names resolve in the node namespace)',
             {}),
            ('output_dir', S, 'bag directory to create; empty = ./bags_out/cdpm_twin_<time>; '
             'must not exist', {}),
            ('split_size_bytes', I, 'start a new .mcap file at this size [bytes]; 0 = never',
             {'int_range': (0, _INT64_MAX)}),
            ('split_duration_s', F, 'start a new .mcap file after this much recorded time '
             '[s]; 0 = never', {'float_range': (0.0, 1e9)}),
            ('chunk_size_bytes', I, 'MCAP chunk size [bytes]',
             {'int_range': (1024, 64 * 1024 * 1024)}),
            ('flush_interval_s', F, 'close, write and fsync the open chunk at least this '
             'often [s]: bounds what kill -9 loses', {'float_range': (0.0, 10.0)}),
            ('discovery_period_s', F, 'graph poll period for new topics [s]',
             {'float_range': (0.01, 10.0)}),
            ('queue_depth', I, 'subscription queue depth [messages]',
             {'int_range': (1, 100000)}),
            ('compression', S, 'MCAP chunk compression: none, zstd or lz4', {}),
            ('executor', S, 'single (SingleThreadedExecutor) or events (EventsExecutor)', {}),
        ]
        # a key the recorder does not know stops it, unless it comes from a shared /**
        # section (nodes/parameters.py)
        check_unknown_overrides(self, [entry[0] for entry in spec])
        values = {}
        for name, ptype, text, rng in spec:
            self.declare_parameter(name, d[name], desc(text, ptype, **rng))
            values[name] = self.get_parameter(name).value
        if values['compression'] not in ('none', 'zstd', 'lz4'):
            raise ValueError(f'compression must be none, zstd or lz4, not '
                             f'{values["compression"]!r}')
        if values['executor'] not in ('single', 'events'):
            raise ValueError(f'executor must be single or events, not {values["executor"]!r}')
        values['topics'] = list(values['topics'])
        return values

    # -- discovery -------------------------------------------------------------------------
    def _discover(self) -> None:
        for name in self._wanted:
            infos = self.get_publishers_info_by_topic(name)
            if name in self._subs:
                if len(infos) != self._publisher_counts.get(name):
                    self._publisher_counts[name] = len(infos)
                    self._check_late_publishers(name, infos)
                continue
            if infos:
                self._subscribe(name, infos)

    def _subscribe(self, name: str, infos) -> None:
        types = sorted({i.topic_type for i in infos})
        typename = types[0]
        if len(types) > 1:
            self.get_logger().warn(f'{name} is published with several types {types}; '
                                   f'recording {typename} only')
        infos = [i for i in infos if i.topic_type == typename]
        try:
            cls = message_class(typename)
        except (ImportError, AttributeError, ValueError) as exc:
            self.get_logger().error(f'cannot record {name}: type {typename} not importable '
                                    f'({exc})')
            self._wanted.remove(name)
            return
        offered = [i.qos_profile for i in infos]
        key = self.writer.add_topic(
            name, typename, offered_qos_profiles=[qos_to_dict(q) for q in offered],
            type_description_hash=str(infos[0].topic_type_hash))
        write = self.writer.write
        now = time.time_ns

        def on_message(data: bytes) -> None:
            write(key, data, now())  # log time = receive time [ns since the epoch]

        qos = subscription_qos(offered, self.queue_depth)
        self._subs[name] = self.create_subscription(cls, name, on_message, qos, raw=True)
        self._publisher_counts[name] = len(infos)
        self.get_logger().info(
            f'recording {name} [{typename}] {qos.reliability.name.lower()}/'
            f'{qos.durability.name.lower()}')

    def _check_late_publishers(self, name: str, infos) -> None:
        sub = self._subs[name]
        for i in infos:
            if (sub.qos_profile.reliability == ReliabilityPolicy.RELIABLE
                    and i.qos_profile.reliability != ReliabilityPolicy.RELIABLE):
                self.get_logger().warn(f'{name}: publisher {i.node_name} is best effort, '
                                       f'the reliable recorder subscription cannot match it')

    # -- shutdown --------------------------------------------------------------------------
    def close_bag(self) -> int:
        """Close the bag (summary, final metadata.yaml); returns the message count."""
        self.writer.close()
        return self.writer.message_count


def _make_executor(kind: str, context):
    if kind == 'events':
        from rclpy.experimental import EventsExecutor
        return EventsExecutor(context=context)
    from rclpy.executors import SingleThreadedExecutor
    return SingleThreadedExecutor(context=context)


def main(args: Optional[List[str]] = None) -> int:
    """Entry point of ``ros2 run cdpm_twin recorder``; returns the exit status."""
    argv = sys.argv if args is None else args
    # Own signal handling: the bag must be closed in the main flow, not torn down by rclpy.
    use_participant_profile()   # a 1 s DDS lease: peers notice this process die
    set_process_arguments(argv)
    rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    stop = {'signal': None}

    def on_signal(signum, _frame):
        stop['signal'] = signum
        # stopping: a second signal (Ctrl-C to the group, then bringup's SIGINT) must not
        # kill the process while it closes the bag, nor at exit, when Python resets handlers
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    node = None
    status = 0
    try:
        try:
            node = Recorder()
        except (BagExistsError, ValueError, StartupError) as exc:
            print(f'recorder: {exc}', file=sys.stderr)
            return 2
        executor = _make_executor(node.executor_kind, node.context)
        executor.add_node(node)
        try:
            # spin_once returns at least every 0.1 s, so the Python signal handler runs.
            while stop['signal'] is None and rclpy.ok(context=node.context):
                executor.spin_once(timeout_sec=0.1)
        finally:
            executor.shutdown(timeout_sec=1.0)
    except Exception as exc:  # keep what was recorded even if a callback failed
        print(f'recorder: error: {exc!r}', file=sys.stderr)
        status = 1
    finally:
        if node is not None:
            n = node.close_bag()
            print(f'recorder: closed {node.output_dir} with {n} messages', file=sys.stderr,
                  flush=True)
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return status


if __name__ == '__main__':
    sys.exit(main())
