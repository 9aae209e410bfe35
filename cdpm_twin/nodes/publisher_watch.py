"""Who else publishes on a topic: DDS's count of matched writers, for the safety monitor's
check that it is the only publisher of approved_setpoints."""
from __future__ import annotations

from rclpy.event_handler import QoSSubscriptionEventType
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState


class PublisherWatch:
    """DDS's count of writers ever matched on a topic, from a best-effort reader of this
    node's own that is never taken from (not in any executor: no wake-ups, no copies) and
    whose subscription-matched status is polled (~5 us)."""

    def __init__(self, node: Node, topic: str):
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                         reliability=ReliabilityPolicy.BEST_EFFORT)
        with node.handle:
            self._reader = _rclpy.Subscription(node.handle, JointState,
                                               node.resolve_topic_name(topic),
                                               qos.get_c_qos_profile())
        with self._reader:
            self._event = _rclpy.EventHandle(self._reader,
                                             QoSSubscriptionEventType.RCL_SUBSCRIPTION_MATCHED)
        self._total = 0
        self._seen = 1        # this node's own writer

    def new_foreign_matches(self) -> int:
        """Writers other than this node's own matched since the last call."""
        with self._event:
            info = self._event.take_event()
        if info is not None:
            self._total = max(self._total, int(info.total_count))
        new = max(0, self._total - self._seen)
        self._seen = max(self._seen, self._total)
        return new

    def destroy(self) -> None:
        """Before the node is destroyed (rcl wants its entities gone first)."""
        self._event.destroy_when_not_in_use()
        self._reader.destroy_when_not_in_use()
