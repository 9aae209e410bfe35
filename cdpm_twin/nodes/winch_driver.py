"""The reference winch driver: follows approved_setpoints only while the gate says so.

The pattern a real driver follows (msg_docs/winch_driver.md, which has the rules and why), as
a node: it subscribes `approved_topic` (the safety monitor's approved_setpoints) and
`gate_state` and publishes on `output_topic` every 1/control_rate_hz s what the actuators are
to do (sensor_msgs/JointState, names winch_1..winch_8, prismatic; position m, velocity m/s):
following (every rule of `winch_guard.WinchGuard` passes) the last accepted setpoint; holding
(any rule fails, or no gate_state yet) its positions with zero velocity, or nothing if none
was ever accepted. Parameters (read-only): gate_timeout_s, control_rate_hz, approved_topic,
output_topic; /diagnostics names why it follows or holds. Run:
    python -m cdpm_twin.nodes.winch_driver --ros-args -p output_topic:=actuator_commands
"""
from __future__ import annotations

import math
import sys
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.event_handler import QoSSubscriptionEventType
from rclpy.exceptions import InvalidTopicNameException
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

from .gate_state import (FOLLOW_STATES, GATE_STATE_PERIOD_S, GATE_STATE_QOS, GATE_STATE_TOPIC,
                         GateStateError, gid_hex, parse_gate_state)
from .messages import actuator_names, parse_setpoints
from .parameters import StartupError, declare_table
from .node_runner import spin_node
from .winch_guard import GraphView, WinchGuard

NODE_NAME = 'winch_driver'
CABLE_COUNT = 8
# The monitor's publisher QoS for approved_setpoints (safety_monitor.STREAM_QOS, not imported:
# that module loads the compiled checks); the output uses it too, so that whatever follows
# approved_setpoints (sim_robot) can follow the driver's output instead.
STREAM_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                        reliability=ReliabilityPolicy.RELIABLE)
DIAGNOSTICS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                             reliability=ReliabilityPolicy.RELIABLE)
DIAGNOSTICS_PERIOD_S = 0.5
# name: (default, description, (min, max) or None). Every parameter is read-only.
PARAMETERS = {
    'gate_timeout_s': (0.25, 'Hold when the last gate_state arrived longer ago than this [s] '
                       f'(gate_state comes every {GATE_STATE_PERIOD_S} s)', (0.1, 10.0)),
    'control_rate_hz': (100.0, 'Output (and decision) rate [Hz]', (1.0, 1000.0)),
    'approved_topic': ('approved_setpoints', "The safety monitor's approved setpoints", None),
    'output_topic': ('actuator_commands', 'What the actuators are to do (JointState)', None),
}


def _one_line(error) -> str:
    return ' '.join(line.strip() for line in str(error).splitlines() if line.strip())


class MatchWatch:
    """A subscription's matched publishers: the current count and DDS's cumulative count of
    matches (the subscription-matched status, polled here, ~5 us: as an executor event it
    arrives after the messages of a writer that has already gone)."""

    def __init__(self, subscription):
        self.subscription = subscription
        with subscription.handle:
            self._event = _rclpy.EventHandle(
                subscription.handle, QoSSubscriptionEventType.RCL_SUBSCRIPTION_MATCHED)
        self.total = 0                  # writers ever matched
        self.verified_total = 0         # of those, matched before the last verification

    def poll(self) -> tuple[int, int]:
        """(cumulative matches, currently matched)."""
        with self._event:
            info = self._event.take_event()
        if info is not None:
            self.total = max(self.total, int(info.total_count))
        return self.total, self.subscription.get_publisher_count()

    @property
    def unverified(self) -> bool:
        return self.total > self.verified_total

    def take_backlog(self) -> list:
        """Every message waiting in the reader queue (taken here, not by the executor)."""
        sub, out = self.subscription, []
        while True:
            with sub.handle:
                taken = sub.handle.take_message(sub.msg_type, sub.raw)
            if taken is None:
                return out
            out.append(taken[0])


class WinchDriver(Node):
    """Follows approved_setpoints while the gate is open and the publisher is the announced
    one; holds (zero velocity) otherwise."""

    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        self._declare_parameters()
        self._guard = WinchGuard(self._gate_timeout_s, FOLLOW_STATES)
        self._names = list(actuator_names(CABLE_COUNT))
        self._gate = None                       # GateStateInfo, GateStateError or None
        self._gate_time: float | None = None    # its arrival (monotonic s)
        self._positions: np.ndarray | None = None   # of the last accepted setpoint (m)
        self._velocities: np.ndarray | None = None  # its velocity, m/s (zeros once held)
        self._header = None                     # its header (the command's stamp and frame)
        self._counts = dict.fromkeys(
            ('accepted', 'ignored_while_holding', 'ignored_foreign_publisher',
             'ignored_malformed', 'holds', 'published', 'gate_states', 'gate_states_malformed',
             'gate_states_unverified', 'graph_refreshes', 'verifications'), 0)
        self._graph_us_sum = 0.0
        self._graph_us_max = 0.0
        self._gids: tuple[str, ...] = ()
        self._gate_publishers = 0
        self._graph_key = None                  # matched status the cached graph was read at
        self._decision = None
        self._last_signature = None
        self._last_diagnostics_time = -math.inf
        self._foreign_reason = ''               # the last foreign-publisher finding
        self._status_name = self.get_fully_qualified_name()
        try:
            self._output_pub = self.create_publisher(JointState, self._output_topic,
                                                     STREAM_QOS)
        except InvalidTopicNameException as error:
            raise StartupError(f"parameter 'output_topic': {_one_line(error)}") from None
        try:
            approved_sub = self.create_subscription(JointState, self._approved_topic,
                                                    self._on_setpoint, STREAM_QOS)
        except InvalidTopicNameException as error:
            raise StartupError(f"parameter 'approved_topic': {_one_line(error)}") from None
        self._diagnostics_pub = self.create_publisher(DiagnosticArray, '/diagnostics',
                                                      DIAGNOSTICS_QOS)
        gate_sub = self.create_subscription(DiagnosticStatus, GATE_STATE_TOPIC,
                                            self._on_gate_state, GATE_STATE_QOS)
        self._approved = MatchWatch(approved_sub)
        self._gate_watch = MatchWatch(gate_sub)
        self._approved_name = approved_sub.topic_name
        self._gate_name = gate_sub.topic_name
        self._period_s = 1.0 / self._control_rate_hz
        self.create_timer(self._period_s, self._on_tick)
        self.get_logger().info(
            f'following {self._approved_name} on {self._output_pub.topic_name} while '
            f'{self._gate_name} allows (gate_timeout_s {self._gate_timeout_s} s, '
            f'{self._control_rate_hz} Hz); holding until then')

    # -- parameters ----------------------------------------------------------------------------
    def _declare_parameters(self) -> None:
        values = declare_table(self, PARAMETERS)
        for name in ('approved_topic', 'output_topic'):
            if not values[name]:
                raise StartupError(f"parameter '{name}': must not be empty")
        if values['approved_topic'] == values['output_topic']:
            raise StartupError("parameter 'output_topic': must differ from approved_topic "
                               f"({values['approved_topic']!r}): the driver would be a second "
                               'publisher of what it follows')
        self._gate_timeout_s = values['gate_timeout_s']
        self._control_rate_hz = values['control_rate_hz']
        self._approved_topic = values['approved_topic']
        self._output_topic = values['output_topic']

    # -- the graph -----------------------------------------------------------------------------
    def _graph(self, now: float, force: bool = False) -> GraphView:
        """The GraphView now; the graph itself is read again when `force`d or when a
        subscription's matched status changed since it was last read."""
        total, current = self._approved.poll()
        gate_total, gate_current = self._gate_watch.poll()
        key = (total, current, gate_total, gate_current)
        if force or key != self._graph_key:
            start = time.perf_counter()
            infos = self.get_publishers_info_by_topic(self._approved_name)
            self._gids = tuple(sorted(gid_hex(i.endpoint_gid) for i in infos))
            self._gate_publishers = self.count_publishers(self._gate_name)
            elapsed_us = (time.perf_counter() - start) * 1e6
            self._counts['graph_refreshes'] += 1
            self._graph_us_sum += elapsed_us
            self._graph_us_max = max(self._graph_us_max, elapsed_us)
            self._graph_key = key
        return GraphView(approved_matched=current, approved_gids=self._gids,
                         unverified_match=self._approved.unverified,
                         gate_matched=gate_current, gate_publishers=self._gate_publishers)

    def _announced(self) -> str | None:
        gate = self._gate
        return None if gate is None or isinstance(gate, Exception) \
            else gate.approved_publisher_gid

    def _verify_approved(self, now: float) -> None:
        """Mark the writers matched so far as verified, if the graph shows only the
        announced publisher, exactly one is matched, and no writer was matched while the
        backlog was taken: then every message received from a writer that has gone was
        taken (and ignored) here, and every later message is the announced publisher's."""
        watch = self._approved
        if not watch.unverified:
            return
        graph = self._graph(now, force=True)
        announced = self._announced()
        if not (graph.approved_matched == 1 and graph.approved_gids == (announced,)):
            return
        total = watch.total
        for msg in watch.take_backlog():
            self._on_setpoint(msg, verify=False)     # still unverified: ignored, counted
        total_after, current_after = watch.poll()
        if total_after == total and current_after == 1:
            watch.verified_total = total
            self._counts['verifications'] += 1

    def _verify_gate(self) -> bool:
        """As _verify_approved, for gate_state: exactly one writer matched and on the graph,
        none matched meanwhile; the gate_states taken meanwhile are discarded."""
        watch = self._gate_watch
        total, current = watch.poll()
        if current != 1 or self.count_publishers(self._gate_name) != 1:
            return False
        self._counts['gate_states_unverified'] += len(watch.take_backlog())
        total_after, current_after = watch.poll()
        if total_after == total and current_after == 1:
            watch.verified_total = total
            self._counts['verifications'] += 1
            return True
        return False

    # -- callbacks -----------------------------------------------------------------------------
    def _on_gate_state(self, msg) -> None:
        now = time.monotonic()
        self._gate_watch.poll()
        if self._gate_watch.unverified:
            # from a writer matched since the last verification (possibly one already gone):
            # not used; the next one (GATE_STATE_PERIOD_S later) will be, if verified
            self._counts['gate_states_unverified'] += 1
            self._verify_gate()
            return
        self._counts['gate_states'] += 1
        try:
            self._gate = parse_gate_state(msg)
        except GateStateError as error:
            self._counts['gate_states_malformed'] += 1
            self._gate = error                 # a malformed one counts as none
            self.get_logger().error(f'{error}: holding', throttle_duration_sec=1.0)
        self._gate_time = now
        self._verify_approved(now)
        self._update(now, self._graph(now, force=True))

    def _on_setpoint(self, msg: JointState, verify: bool = True) -> None:
        now = time.monotonic()
        # judged by the matched status polled after its take: a writer that sent it was
        # matched by then, even if it is gone (then the match is unverified)
        decision = self._guard.decide(now, self._gate, self._gate_time, self._graph(now))
        if verify and self._approved.unverified:
            self._verify_approved(now)       # for the next message, not this one
        if not decision.follow:
            if decision.foreign:
                self._counts['ignored_foreign_publisher'] += 1
                self._report_foreign(decision)
            else:
                self._counts['ignored_while_holding'] += 1
            return
        try:
            setpoint = parse_setpoints(msg, CABLE_COUNT)
            velocity = setpoint.rates_mps
            if not np.isfinite(setpoint.positions_m).all() or \
                    (velocity is not None and not np.isfinite(velocity).all()):
                raise ValueError('non-finite position or velocity')
        except ValueError as error:
            self._counts['ignored_malformed'] += 1
            self.get_logger().warning(f'ignored an unreadable setpoint: {error}',
                                      throttle_duration_sec=1.0)
            return
        self._positions = setpoint.positions_m
        self._velocities = np.zeros(len(self._names)) if velocity is None else velocity
        self._header = msg.header
        self._counts['accepted'] += 1

    def _report_foreign(self, decision) -> None:
        reason = '; '.join(r for r in decision.reasons if 'publisher' in r)
        if self._approved.verified_total == 0 and self._approved.subscription \
                .get_publisher_count() <= 1 and len(self._gids) <= 1:
            return     # start-up: the first publisher is not verified yet (no finding)
        if reason != self._foreign_reason:
            self.get_logger().error(f'{self._approved_name}: {reason}: holding, setpoints '
                                    'ignored')
        self._foreign_reason = reason

    def _on_tick(self) -> None:
        now = time.monotonic()
        if self._gate_watch.unverified:
            self._verify_gate()
        self._verify_approved(now)
        decision = self._update(now, self._graph(now, force=True))
        if self._positions is None:
            return                 # nothing accepted yet: nothing to follow or hold
        if not decision.follow:
            self._velocities = np.zeros(len(self._names))   # a hold stays a hold on resume
        msg = JointState()
        msg.header = self._header
        msg.name = self._names
        msg.position = self._positions.tolist()
        msg.velocity = self._velocities.tolist()
        self._output_pub.publish(msg)
        self._counts['published'] += 1

    def _update(self, now: float, graph: GraphView):
        """Decide; log and count a change between following and holding; /diagnostics."""
        decision = self._guard.decide(now, self._gate, self._gate_time, graph)
        previous = self._decision
        if decision.foreign:
            self._report_foreign(decision)
        if previous is None or decision.follow != previous.follow:
            log = self.get_logger()
            if decision.follow:
                log.info(f'following {self._approved_name} (publisher {self._announced()})')
            else:
                if previous is not None:
                    self._counts['holds'] += 1
                held = ('positions of the last accepted setpoint, zero velocity'
                        if self._positions is not None else
                        'no setpoint accepted yet: publishing nothing')
                log.warning(f'holding ({held}): {decision.reason}')
        self._decision = decision
        self._publish_diagnostics(now)
        return decision

    # -- diagnostics ---------------------------------------------------------------------------
    def _publish_diagnostics(self, now: float) -> None:
        decision = self._decision
        signature = (decision.follow, decision.reasons if not decision.follow else (),
                     self._positions is None)
        # the reasons of a stale gate carry its age: compare without the figures
        signature = (signature[0], tuple(r.split(':')[0] for r in signature[1]), signature[2])
        due = now - self._last_diagnostics_time >= DIAGNOSTICS_PERIOD_S
        if not due and signature == self._last_signature:
            return
        self._last_signature = signature
        self._last_diagnostics_time = now
        if decision.follow:
            level, message = DiagnosticStatus.OK, f'following: {decision.reason}'
        else:
            level = DiagnosticStatus.ERROR if decision.foreign or \
                isinstance(self._gate, Exception) else DiagnosticStatus.WARN
            message = f'holding: {decision.reason}'
            if self._positions is None:
                message += ' (no setpoint accepted yet: publishing nothing)'
        gate = self._gate
        values = {
            'state': decision.state, 'reason': decision.reason,
            **{k: str(v) for k, v in self._counts.items()},
            'announced_gid': self._announced() or '',
            'gate_state': '' if gate is None else
            ('malformed' if isinstance(gate, Exception) else gate.state),
            'gate_state_age_s': '' if self._gate_time is None else
            repr(round(now - self._gate_time, 6)),
            'gate_timeout_s': repr(self._gate_timeout_s),
            'approved_publishers_on_graph': ','.join(self._gids),
            'approved_publishers_matched': str(self._approved.subscription.get_publisher_count()),
            'approved_matches_total': str(self._approved.total),
            'approved_matches_verified': str(self._approved.verified_total),
            'last_foreign_publisher': self._foreign_reason,
            'graph_check_mean_us': repr(round(self._graph_us_sum
                                              / max(self._counts['graph_refreshes'], 1), 1)),
            'graph_check_max_us': repr(round(self._graph_us_max, 1)),
            'has_setpoint': 'true' if self._positions is not None else 'false',
        }
        status = DiagnosticStatus(level=level, name=self._status_name, message=message,
                                  hardware_id=NODE_NAME,
                                  values=[KeyValue(key=k, value=v) for k, v in values.items()])
        array = DiagnosticArray(status=[status])
        array.header.stamp = self.get_clock().now().to_msg()
        self._diagnostics_pub.publish(array)


def main(args=None) -> int:
    """Start the driver; exit code 0 on a normal shutdown, 2 when start-up fails (one line on
    stderr naming the key, no traceback)."""
    return spin_node(WinchDriver, NODE_NAME, args)


if __name__ == '__main__':
    sys.exit(main())
