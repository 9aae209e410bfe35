"""A subscription that takes its DDS backlog itself and counts every command it does not handle.

Used by the kinematics node (pose_command, pose_command_6dof) and the safety monitor
(pose_to_check, and its own pose_command / pose_command_6dof subscriptions): a reader queue
that does not overflow (`RECEIVE_QOS`), losses DDS reports counted in `lost`, and at most
`keep_newest` taken messages waiting (the older ones counted in `overload`), so that no
command is lost uncounted. Where a command can be lost and how each loss is counted, with the
measurements behind it: doc/design.md §14.3.
"""
from __future__ import annotations

import collections
import time

from rclpy.event_handler import QoSSubscriptionEventType, UnsupportedEventTypeError
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message

# The QoS of a draining subscription: reliable (only reliable writers match, so every loss is
# the writer's, and DDS reports it) and a reader queue so deep that it never overflows (that
# would be silent): 10 s of a 10 kHz flood that the process takes nothing of. (KEEP_ALL was
# measured to lose 5-7 % uncounted when the process took nothing for 1.5 s of a 10 kHz flood.)
RECEIVE_DEPTH = 100_000
RECEIVE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=RECEIVE_DEPTH,
                         reliability=ReliabilityPolicy.RELIABLE)
# Overload: at most this many commands wait (the newest: 1 s at 1 kHz, so a process that got
# no CPU for a while loses nothing of a 1 kHz stream), and one callback works off its backlog
# for at most this long before timers get their turn.
BACKLOG_KEEP_NEWEST = 1000
BACKLOG_BUDGET_S = 0.05


# While a backlog waits (overload), the /diagnostics status is due at this fraction of its
# period: under a flood on a loaded 2-core machine a node's main thread was measured runnable
# and not run for 0.88 s, and a status every 0.25 s (period 0.5 s) keeps its 1 s liveness
# bound through such a stall; a status costs 0.1-0.3 ms.
BACKLOG_STATUS_FACTOR = 0.5


def status_due_s(period_s: float, subscriptions) -> float:
    """How long after the last /diagnostics status the next one is due [s]: `period_s`, or
    BACKLOG_STATUS_FACTOR of it while any of the draining `subscriptions` has a backlog."""
    if any(sub.waiting for sub in subscriptions):
        return period_s * BACKLOG_STATUS_FACTOR
    return period_s


class DrainingSubscription:
    """A subscription that takes the whole backlog of its DDS queue inside its callback.

    The callback takes every waiting message itself (`take_message`; the EventsExecutor cannot
    run callbacks that take the message info, but a take inside a callback works) into a queue
    of at most `keep_newest` messages, hands them to `handler` oldest first, and takes the
    backlog again after each one, so the DDS queue stays short. When more than `keep_newest`
    wait, the oldest are discarded unhandled and counted. After `budget_s` the callback returns
    (timers get their turn); what is still queued is handled by the first callback after
    `resume_period_s` or by a timer every `resume_period_s`.

        received  - messages taken from DDS
        overload  - of those, discarded unhandled (never passed to `handler`)
        lost      - messages published to this subscription that DDS discarded before they
                    could be taken: the `message_lost` event (`lost_source` 'message_lost'), or
                    where the RMW has none, sequence gaps while one publisher is matched
                    (`lost_source` 'sequence_gaps')

    Messages are taken deserialised: with rclpy 7.1.6 a take of a JointState costs ~16 us, a
    serialised take ~18 us plus ~35 us for deserialize_message, so a serialised take would not
    even make a discarded message cheaper (measured in-process). With `yield_to` (another
    draining subscription of the node,
    e.g. the monitor's pose_to_check for its command-topic subscriptions), this one takes (and
    counts) but handles nothing while the other has messages waiting: it never delays the
    other's work by more than one handled message.

    With `due_work` (a function of the node that does its periodic work if it is due: the
    /diagnostics status, the monitor's gate_state), that work runs from the message path as
    well: after every message the executor hands over and every handled one. Under a flood the
    EventsExecutor queues one event per arriving message, and a timer's event waits behind all
    of them (measured: statuses 1.3 s apart, and a paused subscription not resumed for 0.9 s,
    in a 10 kHz flood); so a paused subscription also resumes from the message path once
    `resume_period_s` has passed, not only from its timer.

    So received = handled + overload + waiting, and with `RECEIVE_QOS` every message a matched
    reliable writer published is in received or lost. Order is kept (oldest first); nothing
    is handled twice.
    """

    def __init__(self, node: Node, msg_type, topic: str, handler, qos=RECEIVE_QOS,
                 keep_newest: int = BACKLOG_KEEP_NEWEST, budget_s: float = BACKLOG_BUDGET_S,
                 resume_period_s: float = 0.02,
                 yield_to: 'DrainingSubscription | None' = None,
                 screen=None, on_screened=None, due_work=None):
        """screen(data: bytes) / on_screened(error): with `screen`, messages are taken
        serialised and screened before they are deserialised (messages.
        screen_serialized_command: an oversize message costs no deserialisation, a NUL byte
        in a string is seen before the C layer cuts the string there); one that fails goes
        to on_screened(MalformedCommand) instead of `handler`. Costs a deserialize_message
        per handled message (~35 us, see above)."""
        self.received = 0
        self.overload = 0
        self.lost = 0
        self._lost_total = 0                    # the message_lost event's total_count
        self._lost_event = None
        self._last_sequence: int | None = None   # of the last taken message with its info
        self._without_info = 0                  # taken since then by the executor (no info)
        self._single_publisher = False
        self._handler = handler
        self._yield_to = yield_to
        self._budget_s = float(budget_s)
        self._queue = collections.deque(maxlen=int(keep_newest))
        self._paused = False                    # budget used up: resumed after resume_period_s
        self._paused_at = 0.0                   # time.monotonic() when it paused
        self._resume_period_s = float(resume_period_s)
        self._due_work = due_work if due_work is not None else (lambda: None)
        self._screen, self._on_screened = screen, on_screened
        self.screened_out = 0                   # handed to on_screened instead of handler
        self.screened_work_max_s = 0.0          # the most CPU one of those took [s] (below)
        self._context = node.context
        self.subscription = node.create_subscription(msg_type, topic, self._on_message, qos,
                                                     raw=screen is not None)
        # The message_lost event is taken by this subscription's timer, not by the executor:
        # with it as an executor event (SubscriptionEventCallbacks) the EventsExecutor of rclpy
        # 7.1.6 missed some of the last losses of a flood, and a node sometimes stopped running
        # any callback after a flood (measured: 4 of 17 floods; none of 5 without it).
        try:
            with self.subscription.handle:
                self._lost_event = _rclpy.EventHandle(
                    self.subscription.handle,
                    QoSSubscriptionEventType.RCL_SUBSCRIPTION_MESSAGE_LOST)
            self.lost_source = 'message_lost'
        except UnsupportedEventTypeError:
            self.lost_source = 'sequence_gaps'
        node.create_timer(resume_period_s, self._on_timer)

    @property
    def waiting(self) -> int:
        return len(self._queue)

    def _note_lost(self, total: int) -> None:
        if total > self._lost_total:
            self.lost += total - self._lost_total
            self._lost_total = total

    def _poll_lost(self) -> None:
        event = self._lost_event
        if event is None:
            return
        with event:
            info = event.take_event()
        if info is not None:
            self._note_lost(int(info.total_count))

    def _on_timer(self) -> None:
        try:
            self._poll_lost()
            self._work()
        except Exception:
            self._raise_unless_shut_down()

    def _raise_unless_shut_down(self) -> None:
        """Re-raise the error being handled unless the context is shut down: then a take or
        a handler's publish failed only because the process is stopping (node_runner stops
        the executor before it shuts the context down; another executor may not)."""
        if self._context.ok():
            raise

    def _put(self, msg) -> None:
        self.received += 1
        if len(self._queue) == self._queue.maxlen:
            self.overload += 1            # the oldest waiting one makes room (deque maxlen)
        self._queue.append(msg)

    def _take_backlog(self) -> None:
        """Take what waits in the DDS queue, at most `keep_newest` messages a call: after a
        stall the deep reader queue can hold tens of thousands, and taking them all in one
        callback (~10 us each) would keep timers (/diagnostics) waiting for a second; the rest
        stays queued in DDS (not lost) for the next call."""
        sub = self.subscription
        handle = sub.handle
        for _ in range(self._queue.maxlen):
            with handle:
                taken = handle.take_message(sub.msg_type, sub.raw)
            if taken is None:
                return
            if self.lost_source == 'sequence_gaps':
                self._count_gap(taken[1])
            self._put(taken[0])

    def _count_gap(self, info) -> None:
        sequence = info.get('publication_sequence_number') if isinstance(info, dict) else None
        if not isinstance(sequence, int) or sequence <= 0:
            self._last_sequence = None             # not supported by this RMW
            return
        last, between = self._last_sequence, self._without_info
        self._last_sequence, self._without_info = sequence, 0
        if last is not None and self._single_publisher and sequence > last:
            # messages published between the two minus those the executor handed over
            self.lost += max(sequence - last - 1 - between, 0)
        # sequence <= last: another (or a restarted) publisher: a new baseline

    def _on_message(self, msg) -> None:
        self._without_info += 1
        self._put(msg)
        try:
            if (self._paused
                    and time.monotonic() - self._paused_at < self._resume_period_s):
                # a callback used up its budget: for resume_period_s message events only
                # queue (cheap), so that the executor reaches what is queued behind them
                self._due_work()
                return
            self._work()
        except Exception:
            self._raise_unless_shut_down()

    def _handle(self, msg) -> None:
        if self._screen is None:
            self._handler(msg)
            return
        from .messages import MalformedCommand, serialized_stamp
        start = time.thread_time()     # CPU of this thread: work, not time preempted
        try:
            self._screen(msg)
            try:
                msg = deserialize_message(msg, self.subscription.msg_type)
            except Exception as error:  # noqa: BLE001 - rclpy raises RMWError for bad CDR
                raise MalformedCommand(
                    f'does not deserialise as {self.subscription.msg_type.__name__} '
                    f'({type(error).__name__})', serialized_stamp(msg)) from None
        except MalformedCommand as error:
            self._on_screened(error)
            # what a bad message costs the node beyond its take (the fail-safe issue's bound
            # is 10 ms; test_bad_input_budget.py)
            self.screened_out += 1
            self.screened_work_max_s = max(self.screened_work_max_s,
                                           time.thread_time() - start)
            return
        self._handler(msg)

    def _work(self) -> None:
        other = self._yield_to
        if other is not None and other.waiting:
            self._take_backlog()      # counted; handled once the other one has caught up
            self._due_work()
            return
        deadline = time.monotonic() + self._budget_s
        if self.lost_source == 'sequence_gaps':
            single = self.subscription.get_publisher_count() == 1
            if not single:
                self._last_sequence = None
            self._single_publisher = single
        self._take_backlog()
        queue = self._queue
        due_work = self._due_work
        while queue:
            self._handle(queue.popleft())
            due_work()
            now = time.monotonic()
            if now > deadline:
                self._paused, self._paused_at = True, now
                return
            self._take_backlog()
        self._paused = False
