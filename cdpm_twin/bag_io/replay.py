"""Replay a bag's messages on ROS 2 topics with their recorded timing: ``replay_bag``.

The one module of :mod:`cdpm_twin.bag_io` that needs rclpy: it publishes through a node the
caller owns. Messages are published as the recorded CDR bytes (no deserialisation) by a
publisher of the recorded type, at ``wall_start + (log_time - first_log_time) / rate_factor``.
Publishing does not need the node to be spun.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable, Dict, Iterable, Mapping, Optional

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from .reader import bag_topics, message_class, read_bag_records
from .writer import fully_qualified

#: What the twin replays by default: the clients' commands, not the twin's own outputs.
DEFAULT_TOPICS = ('pose_command', 'pose_command_6dof')


@dataclass
class ReplayResult:
    """Counts of a replay."""

    counts: Dict[str, int] = field(default_factory=dict)   #: published per output topic
    loops: int = 0               #: complete passes over the bag
    duration_s: float = 0.0      #: wall time spent publishing [s]
    interrupted: bool = False    #: stopped by ``should_stop``

    @property
    def total(self) -> int:
        return sum(self.counts.values())


def publisher_qos(offered: Iterable[Mapping], depth: int = 100) -> QoSProfile:
    """Publisher QoS like the recorded publishers': reliable / transient_local only if every
    offered profile was (none recorded: reliable, volatile)."""
    offered = list(offered)
    reliable = not offered or all(p.get('reliability') == 'reliable' for p in offered)
    latched = bool(offered) and all(p.get('durability') == 'transient_local' for p in offered)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


def _sleep_until(target: float, clock, sleep, should_stop) -> bool:
    """Sleep until ``clock() >= target`` in slices of <= 0.1 s; False if asked to stop."""
    while True:
        if should_stop is not None and should_stop():
            return False
        remaining = target - clock()
        if remaining <= 0:
            return True
        sleep(min(remaining, 0.1))


def replay_bag(node, bag_path: str, topics: Optional[Iterable[str]] = DEFAULT_TOPICS, *,
               rate_factor: float = 1.0, loop: bool = False,
               remap: Optional[Mapping[str, str]] = None, qos_depth: int = 100,
               wait_for_subscribers: int = 0, wait_timeout_s: float = 5.0,
               start_delay_s: float = 0.0,
               should_stop: Optional[Callable[[], bool]] = None,
               ack_timeout_s: float = 2.0,
               clock: Callable[[], float] = time.monotonic,
               sleep: Callable[[float], None] = time.sleep) -> ReplayResult:
    """Publish the messages of ``bag_path`` through ``node`` with their recorded spacing.

    :param node: an rclpy Node (its context must be initialised).
    :param topics: bag topics to replay (with or without leading '/'); None = all.
    :param rate_factor: speed-up; 2.0 plays twice as fast (spacing / 2). Must be > 0.
    :param loop: start again after the last message until ``should_stop`` returns True.
    :param remap: bag topic -> published topic (relative names resolve in the node's
        namespace).
    :param qos_depth: publisher history depth [messages].
    :param wait_for_subscribers: before the first message, wait until every publisher has at
        least this many matched subscriptions (discovery takes a moment) ...
    :param wait_timeout_s: ... but no longer than this [s]; then start anyway.
    :param start_delay_s: extra wait before the first message [s].
    :param should_stop: polled between messages (and every 0.1 s while waiting).
    :param ack_timeout_s: at the end, wait up to this long for reliable subscribers to
        acknowledge every message [s].
    :returns: :class:`ReplayResult` with messages published per output topic.
    """
    if rate_factor <= 0:
        raise ValueError('rate_factor must be > 0')
    remap = {fully_qualified(k): v for k, v in (remap or {}).items()}
    known = bag_topics(bag_path)
    wanted = list(known) if topics is None else [fully_qualified(t) for t in topics]
    publishers = {}
    out_names: Dict[str, str] = {}
    for name in wanted:
        t = known.get(name)
        if t is None:
            node.get_logger().warn(f'{name} is not in {bag_path}: nothing to replay there')
            continue
        out = remap.get(name, name)
        publishers[name] = node.create_publisher(
            message_class(t.typename), out, publisher_qos(t.offered_qos_profiles, qos_depth))
        out_names[name] = publishers[name].topic_name
    result = ReplayResult(counts={out_names[n]: 0 for n in publishers})
    if not publishers:
        return result

    if wait_for_subscribers > 0:
        deadline = clock() + wait_timeout_s
        while any(p.get_subscription_count() < wait_for_subscribers
                  for p in publishers.values()):
            if clock() >= deadline:
                missing = [out_names[n] for n, p in publishers.items()
                           if p.get_subscription_count() < wait_for_subscribers]
                node.get_logger().warn(f'no subscriber on {missing} after {wait_timeout_s} s; '
                                       f'replaying anyway')
                break
            if should_stop is not None and should_stop():
                result.interrupted = True
                return result
            sleep(0.01)
    if start_delay_s > 0 and not _sleep_until(clock() + start_delay_s, clock, sleep,
                                              should_stop):
        result.interrupted = True
        return result

    started = clock()
    while True:
        first_ns = None
        wall0 = clock()
        for topic, _typename, rec in read_bag_records(bag_path, list(publishers)):
            if first_ns is None:
                first_ns = rec.log_time
            target = wall0 + (rec.log_time - first_ns) / 1e9 / rate_factor
            if not _sleep_until(target, clock, sleep, should_stop):
                result.interrupted = True
                result.duration_s = clock() - started
                return result
            publishers[topic].publish(rec.data)  # bytes: published as-is (raw CDR)
            result.counts[out_names[topic]] += 1
        result.loops += 1
        if not loop or first_ns is None:
            break
        if should_stop is not None and should_stop():
            result.interrupted = True
            break
    result.duration_s = clock() - started
    _drain(publishers.values(), ack_timeout_s)
    return result


def _drain(publishers, timeout_s: float) -> None:
    """Wait (bounded) until reliable subscribers acknowledged everything: destroying a
    publisher right after its last message could lose messages still being resent."""
    if timeout_s <= 0:
        return
    from rclpy.duration import Duration
    for pub in publishers:
        pub.wait_for_all_acked(Duration(nanoseconds=int(timeout_s * 1e9)))
