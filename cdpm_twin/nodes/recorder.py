"""Recorder node: records the twin's topics into a rosbag2 bag (MCAP storage).

``ros2 run cdpm_twin recorder --ros-args -p output_dir:=/data/run1``
(or ``python -m cdpm_twin.nodes.recorder --ros-args ...``). The ROS glue only: subscribing
each wanted topic once a publisher appears (``raw=True``, with a QoS that matches every
offered profile) and signals; the bag format and its crash guarantees live in
:mod:`cdpm_twin.bag_io.writer` (doc/design.md §14.4). Parameters and behaviour, exit codes:
msg_docs/recorder.md. After SIGKILL run ``python -m cdpm_twin.bag_io.recover BAG``.
"""
from __future__ import annotations

import os
import sys
import time
from typing import Dict, List, Optional

from rclpy.node import Node
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile,
                       ReliabilityPolicy)

from cdpm_twin.bag_io.qos import make_qos
from cdpm_twin.bag_io.reader import message_class
from cdpm_twin.bag_io.writer import BagExistsError, BagWriter
from .node_runner import spin_node
from .parameters import StartupError, declare_table, file_parameters

#: Every topic of the twin's contract (root namespace) but candidate_setpoints: a lazy output
#: that the kinematics node builds and publishes for every command while it is subscribed
#: (~150-250 us of its CPU per command at 1 kHz, and a message per command for the recorder);
#: each command's outcome is in approved_setpoints / verdict / clearances. Recorded when
#: listed in `topics`.
DEFAULT_TOPICS = [
    'pose_command', 'pose_command_6dof', 'pose_to_check',
    'approved_setpoints', 'verdict', 'clearances', '/diagnostics', 'markers',
    'gate_state', 'measured_joint_states', 'measured_pose', 'measured_verdict',
    'tracking_error',
]

_INT64_MAX = 2**63 - 1
NODE_NAME = 'recorder'

# name: (default, description, bounds): nodes/parameters.py; all read-only.
# params/recorder.yaml holds the same defaults (a test checks that).
PARAMETERS = {
    'topics': (DEFAULT_TOPICS, 'topics to record (relative names resolve in the node '
               'namespace)', None),
    'output_dir': ('', 'bag directory to create; empty = ./bags_out/cdpm_twin_<time>; must '
                   'not exist', None),
    'split_size_bytes': (0, 'start a new .mcap file at this size [bytes]; 0 = never',
                         (0, _INT64_MAX)),
    'split_duration_s': (0.0, 'start a new .mcap file after this much recorded time [s]; '
                         '0 = never', (0.0, 1e9)),
    'chunk_size_bytes': (32 * 1024, 'MCAP chunk size [bytes]', (1024, 64 * 1024 * 1024)),
    'flush_interval_s': (0.25, 'close, write and fsync the open chunk at least this often '
                         '[s]: bounds what kill -9 loses', (0.0, 10.0)),
    'discovery_period_s': (0.2, 'graph poll period for new topics [s]', (0.01, 10.0)),
    'queue_depth': (1000, 'subscription queue depth [messages]', (1, 100000)),
    'compression': ('none', 'MCAP chunk compression', ('none', 'zstd', 'lz4')),
    'executor': ('events', 'single (SingleThreadedExecutor) or events (EventsExecutor)',
                 ('single', 'events')),
}
#: The defaults of PARAMETERS, name -> value.
DEFAULTS = {name: entry[0] for name, entry in PARAMETERS.items()}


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


def load_defaults(path: str) -> dict:
    """The recorder's defaults overlaid with what the parameter file ``path`` gives a root
    namespace recorder (bringup: where the recorder of a params dir writes)."""
    given = file_parameters(path, '/' + NODE_NAME)
    return {**DEFAULTS, **{k: v for k, v in given.items() if k in DEFAULTS}}


class Recorder(Node):
    """Node 'recorder': subscribes raw to ``topics`` as they appear and writes a bag."""

    def __init__(self, **kwargs) -> None:
        super().__init__(NODE_NAME, **kwargs)
        self.writer = None      # until the bag is open (destroy_node closes it)
        p = declare_table(self, PARAMETERS)
        self.output_dir = os.path.abspath(p['output_dir'] or default_output_dir())
        if os.path.exists(self.output_dir):
            raise StartupError(f'output_dir {self.output_dir} exists already; '
                               f'choose a new directory (a bag is never overwritten)')
        self.queue_depth = p['queue_depth']
        self.executor_kind = p['executor']
        try:
            writer = BagWriter(
                self.output_dir, chunk_size_bytes=p['chunk_size_bytes'],
                flush_interval_s=p['flush_interval_s'], split_size_bytes=p['split_size_bytes'],
                split_duration_s=p['split_duration_s'], compression=p['compression'],
                custom_data={'recorder': 'cdpm_twin'})
            writer.open()
        except (BagExistsError, ValueError, OSError) as error:
            raise StartupError(f'output_dir {self.output_dir}: {error}') from None
        self.writer = writer
        self._wanted: List[str] = []
        for t in p['topics']:
            name = self.resolve_topic_name(t)
            if name not in self._wanted:
                self._wanted.append(name)
        self._subs: Dict[str, object] = {}
        self._drains: Dict[str, object] = {}     # topic -> records what waits, returns count
        self._publisher_counts: Dict[str, int] = {}
        self._discover()
        self._discovery_timer = self.create_timer(p['discovery_period_s'], self._discover)
        # Sparse traffic must reach the disk too: flush by time, not only on writes.
        self._flush_timer = self.create_timer(
            max(0.02, min(0.1, p['flush_interval_s'] / 2)), self.writer.maybe_flush)
        self.get_logger().info(f'recording {len(self._wanted)} topics into {self.output_dir}')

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
        write_batch = self.writer.write_batch
        now = time.time_ns
        taken_max = self.queue_depth
        handle = None                       # the subscription's, once it exists

        def on_message(data) -> int:
            # One wake-up records every message waiting on the topic: the executor hands
            # over one, the rest are taken here (take_message inside the callback, as
            # nodes/draining.py does) and written as one batch; per message this saves
            # the executor's dispatch and the writer's per-call lock and checks.
            # Log time = when the recorder took it [ns since the epoch], so that log-time
            # order is arrival order (DDS's reception time of the messages taken here would
            # precede the time of the one handed over). data None: only what waits (the
            # drain at shutdown).
            batch = [] if data is None else [(data, now())]
            for _ in range(taken_max):
                with handle:
                    taken = handle.take_message(cls, True)
                if taken is None:
                    break
                batch.append((taken[0], now()))
            if batch:
                write_batch(key, batch)
            return len(batch)

        qos = subscription_qos(offered, self.queue_depth)
        sub = self.create_subscription(cls, name, on_message, qos, raw=True)
        handle = sub.handle
        self._subs[name] = sub
        self._drains[name] = lambda: on_message(None)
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
    def drain(self) -> int:
        """Record what still waits in the subscriptions' queues (a stop signal while the
        recorder is behind must not drop up to `queue_depth` messages a topic); the count.
        One pass a topic: it takes up to `queue_depth`, the depth of the reader's history,
        so a publisher that goes on publishing cannot keep the stop waiting."""
        total = 0
        for drain in self._drains.values():
            try:
                total += drain()
            except Exception:  # noqa: BLE001 - e.g. the context already shut down
                pass
        return total

    def close_bag(self) -> int:
        """Close the bag (summary, final metadata.yaml); returns the message count."""
        self.writer.close()
        return self.writer.message_count

    def destroy_node(self) -> None:
        """Close the bag (node_runner destroys the node after the executor stopped), then
        the node."""
        if self.writer is not None:
            self.drain()        # the executor has stopped: nothing else takes now
            n = self.close_bag()
            self.writer = None
            print(f'recorder: closed {self.output_dir} with {n} messages', file=sys.stderr,
                  flush=True)
        super().destroy_node()


def make_executor(nodes):
    """The executor of the recorder's `executor` parameter (node_runner spins it)."""
    if nodes[0].executor_kind == 'events':
        from rclpy.experimental import EventsExecutor
        return EventsExecutor()
    from rclpy.executors import SingleThreadedExecutor
    return SingleThreadedExecutor()


def main(args: Optional[List[str]] = None) -> int:
    """Entry point of ``ros2 run cdpm_twin recorder``; returns the exit status."""
    return spin_node(Recorder, NODE_NAME, args, make_executor)


if __name__ == '__main__':
    sys.exit(main())
