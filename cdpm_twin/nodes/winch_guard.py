"""The winch driver's decision, follow or hold, without ROS (unit-tested in-process).

`WinchGuard.decide(now, gate, gate_time, graph)` says whether a driver may follow
approved_setpoints at time `now` (monotonic s), given the last gate_state it received (a
`GateStateInfo`, the `GateStateError` of a malformed one, or None before the first) and its
arrival time, and what the driver sees of the DDS graph (`GraphView`). Unknown means hold:
every rule of msg_docs/winch_driver.md must pass to follow, and a decision lists every rule
that failed (the publisher rules flagged `foreign`). No rclpy here, not even through
gate_state: the gate's information comes in already parsed.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Optional

FOLLOW = 'following'
HOLD = 'holding'


@dataclasses.dataclass(frozen=True)
class GraphView:
    """What the driver sees of the graph when it decides.

    approved_matched: publishers matched with its approved_setpoints subscription (DDS).
    approved_gids: hex GIDs of every approved_setpoints publisher on the graph.
    unverified_match: a writer was matched on approved_setpoints since the graph last showed
        only the announced publisher (it may be gone already).
    gate_matched: publishers matched with its gate_state subscription.
    gate_publishers: gate_state publishers on the graph.
    """

    approved_matched: int
    approved_gids: tuple[str, ...]
    unverified_match: bool = False
    gate_matched: int = 1
    gate_publishers: int = 1


@dataclasses.dataclass(frozen=True)
class Decision:
    """follow, or hold for `reasons` (every rule that failed, in rule order); `foreign`: one
    of them is another publisher on approved_setpoints."""

    follow: bool
    reasons: tuple[str, ...] = ()
    foreign: bool = False

    @property
    def state(self) -> str:
        return FOLLOW if self.follow else HOLD

    @property
    def reason(self) -> str:
        return 'gate open, one announced publisher' if self.follow else '; '.join(self.reasons)


class WinchGuard:
    """Follow or hold (module docstring). gate_timeout_s: hold when the last gate_state
    arrived longer ago than this (s); follow_states: the gate states that may be followed."""

    def __init__(self, gate_timeout_s: float,
                 follow_states=('active', 'holding', 'stream_stale')):
        if not (isinstance(gate_timeout_s, (int, float)) and math.isfinite(gate_timeout_s)
                and gate_timeout_s > 0):
            raise ValueError(f'gate_timeout_s must be a positive finite number of seconds, '
                             f'got {gate_timeout_s!r}')
        self.gate_timeout_s = float(gate_timeout_s)
        self.follow_states = tuple(follow_states)

    def decide(self, now: float, gate, gate_time: Optional[float],
               graph: GraphView) -> Decision:
        """gate: the last GateStateInfo, the exception (GateStateError) a malformed one
        raised, or None; gate_time: its arrival (monotonic s, same clock as now)."""
        reasons = []
        announced = None
        if gate is None:
            reasons.append('no gate_state yet (unknown means hold)')
        elif isinstance(gate, Exception):
            reasons.append(f'gate_state malformed: {gate}')
        else:
            announced = gate.approved_publisher_gid
            age = math.inf if gate_time is None else now - gate_time
            if not age <= self.gate_timeout_s:
                reasons.append(f'gate_state stale: {age:.3f} s old (gate_timeout_s '
                               f'{self.gate_timeout_s} s)')
            if gate.state not in self.follow_states:
                reasons.append(f'gate state {gate.state!r}'
                               + (f': {gate.reason}' if gate.reason else ''))
        if graph.gate_matched != 1 or graph.gate_publishers != 1:
            reasons.append(f'{graph.gate_matched} gate_state publishers matched, '
                           f'{graph.gate_publishers} on the graph (exactly 1 expected)')
        foreign = []
        if graph.approved_matched > 1:
            foreign.append(f'{graph.approved_matched} publishers matched on approved_setpoints')
        if len(graph.approved_gids) > 1:
            foreign.append(f'{len(graph.approved_gids)} approved_setpoints publishers on the '
                           f'graph: {", ".join(graph.approved_gids)}')
        elif announced is not None and graph.approved_gids \
                and graph.approved_gids[0] != announced:
            foreign.append(f'approved_setpoints publisher {graph.approved_gids[0]} is not the '
                           f'announced {announced}')
        if graph.unverified_match:
            foreign.append('a publisher was matched on approved_setpoints since the graph '
                           'was last verified (possibly gone already)')
        if graph.approved_matched == 0:
            reasons.append('no approved_setpoints publisher matched')
        if not graph.approved_gids:
            reasons.append('no approved_setpoints publisher on the graph')
        reasons.extend(foreign)
        if reasons:
            return Decision(False, tuple(reasons), bool(foreign))
        return Decision(True)
