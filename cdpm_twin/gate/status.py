"""The gate's status as plain data: counters, the latest decision's figures, the start pose.

`GateStatus` counts what the gate decided (approved, vetoed and vetoed_<criterion>, rejected
and rejected_<topic>) and keeps the latest decision, the check latency and the arrival times
of the last RATE_WINDOW_S; `CommandGate.snapshot` freezes it, with the gate's start pose and
measured state, into a `StatusSnapshot`. The `*_status` functions turn a snapshot into the
gate's /diagnostics statuses as `Status` (name, level, message, values): the node formats
them into diagnostic_msgs/DiagnosticStatus (msg_docs/topics.md, /diagnostics). Levels are
those of DiagnosticStatus (OK 0, WARN 1, ERROR 2). Times in monotonic s.
"""
from __future__ import annotations

import collections
import dataclasses
import math
from typing import TYPE_CHECKING

from .decision import GateDecision

if TYPE_CHECKING:     # annotations only
    from ..analyses.measured_state import MeasuredSample
    from ..model.safety import SafetyThresholds

OK, WARN, ERROR = 0, 1, 2       # the levels of diagnostic_msgs/DiagnosticStatus
RATE_WINDOW_S = 1.0             # the command rate is counted over this window


@dataclasses.dataclass(frozen=True)
class Status:
    """One /diagnostics status before formatting: name (without the node's prefix), level,
    message, values (key: number, bool or text)."""

    name: str
    level: int
    message: str
    values: dict


@dataclasses.dataclass(frozen=True)
class StatusSnapshot:
    """The gate's status at one moment (`CommandGate.snapshot`)."""

    counts: dict                     # approved, vetoed, vetoed_<criterion>, rejected, ...
    checks: int                      # commands checked (approved + vetoed)
    rate_hz: float                   # checks in the last RATE_WINDOW_S, per s
    last_command_age_s: float | None   # since the last check, None before the first
    stream_stale: bool               # no check for command_timeout_s (or none yet)
    command_timeout_s: float
    latency_mean_ms: float           # NaN before the first check
    latency_max_ms: float
    latency_last_ms: float
    last: GateDecision | None        # the latest decision on a checked command
    start_known: bool                # a last approved pose or a fresh measurement
    restored_from: str               # 'state_file', 'initial_pose' or 'none'
    restore_problem: str             # why the state file gave no pose ('' if it did)
    restored_stamp: str
    state_file: str
    state_writes: int
    state_write_mean_us: float       # NaN before the first write
    state_write_max_us: float
    measured_last: MeasuredSample | None
    measured_fresh: MeasuredSample | None   # the last one while younger than its timeout
    measured_timeout_s: float
    measured_updates: int
    measured_inconsistent: int
    measured_now_s: float            # the snapshot's time, for the measurement's age


class GateStatus:
    """The counters and latest figures of one gate (not thread-safe)."""

    def __init__(self):
        self.counts: collections.Counter = collections.Counter()
        self.last: GateDecision | None = None
        self.last_check_time: float | None = None
        self._arrivals: collections.deque = collections.deque()
        self.latency_sum_ms = 0.0
        self.latency_max_ms = 0.0
        self.latency_last_ms = float('nan')

    @property
    def checks(self) -> int:
        """Commands checked (approved + vetoed, the inactive vetoes included)."""
        return self.counts['approved'] + self.counts['vetoed']

    def record_check(self, decision: GateDecision, latency_ms: float) -> None:
        """A decision published as a verdict, `latency_ms` after its command arrived."""
        self.last_check_time = decision.arrival_s
        self._arrivals.append(decision.arrival_s)
        self.counts['approved' if decision.approved else 'vetoed'] += 1
        for criterion in decision.criteria:
            self.counts[f'vetoed_{criterion}'] += 1
        self.last = decision
        self.latency_sum_ms += latency_ms
        self.latency_max_ms = max(self.latency_max_ms, latency_ms)
        self.latency_last_ms = latency_ms

    def record_inactive_veto(self) -> None:
        """A command vetoed unchecked: the monitor is not active (lifecycle)."""
        self.counts['vetoed'] += 1
        self.counts['vetoed_inactive'] += 1

    def record_rejected(self, topic: str) -> None:
        """A malformed message of `topic` got the verdict 'rejected'."""
        self.counts['rejected'] += 1
        self.counts[f'rejected_{topic}'] += 1

    def command_age_s(self, now_s: float) -> float | None:
        """Seconds since the last check, or None before the first."""
        return None if self.last_check_time is None else now_s - self.last_check_time

    def stream_stale(self, now_s: float, command_timeout_s: float) -> bool:
        """No command checked within command_timeout_s (or none yet)."""
        age = self.command_age_s(now_s)
        return age is None or age > command_timeout_s

    def rate_hz(self, now_s: float) -> float:
        """Checks per s over the last RATE_WINDOW_S."""
        while self._arrivals and now_s - self._arrivals[0] > RATE_WINDOW_S:
            self._arrivals.popleft()
        return len(self._arrivals) / RATE_WINDOW_S

    def figures(self, now_s: float, command_timeout_s: float) -> dict:
        """The counters' part of a `StatusSnapshot` at now_s (`CommandGate.snapshot` adds
        the start pose, the state file and the measured state)."""
        checks = self.checks
        return dict(
            counts=dict(self.counts), checks=checks, rate_hz=self.rate_hz(now_s),
            last_command_age_s=self.command_age_s(now_s),
            stream_stale=self.stream_stale(now_s, command_timeout_s),
            command_timeout_s=command_timeout_s,
            latency_mean_ms=self.latency_sum_ms / checks if checks else math.nan,
            latency_max_ms=self.latency_max_ms if checks else math.nan,
            latency_last_ms=self.latency_last_ms, last=self.last)


def check_statuses(snap: StatusSnapshot, thresholds: SafetyThresholds) -> list[Status]:
    """'collision', 'singularity', 'limits' of the last checked command."""
    last = snap.last
    if last is None or last.end is None:
        text = 'no command checked yet' if last is None else 'last check failed'
        if last is not None and last.criteria[:1] == ('not_ready',):
            text = 'last command not checked: kernels not ready'
        level = OK if last is None else ERROR
        return [Status(n, level, text, {}) for n in ('collision', 'singularity', 'limits')]
    end, thr = last.end, thresholds
    colliding = end.colliding_pairs
    out = [Status('collision', ERROR if colliding else OK,
                  'self-collision: ' + ', '.join(colliding) if colliding
                  else 'no self-collision',
                  {'stamp': last.stamp, 'min_clearance_m': end.min_clearance_m,
                   'min_clearance_pair': end.min_clearance_pair,
                   'clearance_min_m': thr.clearance_min_m,
                   'colliding_pairs': len(colliding)})]
    singular = [text for flag, text in ((end.jacobian_singular, 'Jacobian singular'),
                                        (end.force_closure_singular, 'force-closure singular'))
                if flag]
    out.append(Status('singularity', ERROR if singular else OK,
                      ' and '.join(singular) if singular else 'not singular',
                      {'stamp': last.stamp, 'sigma_min': end.sigma_min,
                       'sigma_min_threshold': thr.sigma_min_threshold,
                       'condition_number': end.condition_number,
                       'force_closure_margin': end.force_closure_margin,
                       'force_closure_margin_min': thr.force_closure_margin_min}))
    limits = [r['figures'].get('limit') or 'along the motion: '
              + ', '.join(r['figures'].get('limits', ()))
              for r in last.reasons if r['criterion'] == 'limit']
    if end.wrench_infeasible:
        limits.append('tensions')
    out.append(Status('limits', ERROR if limits else OK,
                      'limit: ' + ', '.join(limits) if limits else 'within limits',
                      {'stamp': last.stamp, 's23_m': end.s23_m,
                       'cable_length_min_m': end.cable_length_min_m,
                       'cable_length_max_m': end.cable_length_max_m,
                       'wrench_feasible': end.wrench_feasible,
                       'tension_max_n': end.tension_max_n}))
    return out


def latency_status(snap: StatusSnapshot) -> Status:
    """'check latency' per command (ms)."""
    return Status('check latency', OK, 'check latency per command',
                  {'mean_ms': snap.latency_mean_ms, 'max_ms': snap.latency_max_ms,
                   'last_ms': snap.latency_last_ms, 'checks': snap.checks})


def start_pose_status(snap: StatusSnapshot, start_pose_unknown: bool) -> Status:
    """'start pose': where the next command starts from; ERROR while the gate state is
    start_pose_unknown (`start_pose_unknown`: the node's gate state says so)."""
    if start_pose_unknown:
        level, text = ERROR, 'start pose unknown: every command is vetoed'
    elif snap.measured_fresh is not None:
        level, text = OK, 'the robot\'s measured state'
    elif snap.restored_from == 'state_file':
        level, text = OK, f'last approved pose from {snap.state_file}'
    elif snap.restored_from == 'initial_pose':
        level, text = OK, 'start pose from the commissioning pose initial_pose'
    else:
        level, text = OK, 'last approved pose of this run'
    return Status('start pose', level, text, {
        'source': snap.restored_from, 'state_file': snap.state_file,
        'state_file_problem': snap.restore_problem, 'state_stamp': snap.restored_stamp,
        'state_writes': snap.state_writes, 'state_write_mean_us': snap.state_write_mean_us,
        'state_write_max_us': snap.state_write_max_us})


def measured_status(snap: StatusSnapshot, topic: str, ignored: int) -> Status:
    """'measured state': the last measurement on `topic` (`ignored`: malformed ones)."""
    sample, fresh = snap.measured_last, snap.measured_fresh
    if sample is None:
        level, text = OK, f'no measured state on {topic}'
    elif fresh is None:
        level, text = WARN, f'measured state stale (> {snap.measured_timeout_s} s)'
    elif not fresh.consistent:
        level, text = ERROR, f'forward kinematics: {fresh.fk.status}'
    elif not fresh.check.safe:
        level, text = ERROR, 'measured state unsafe: ' + ', '.join(fresh.check.failed)
    else:
        level, text = OK, 'measured state safe'
    return Status('measured state', level, text, {
        'updates': snap.measured_updates, 'inconsistent': snap.measured_inconsistent,
        'ignored': ignored,
        'age_s': '' if sample is None else snap.measured_now_s - sample.received_s,
        'fk_status': '' if sample is None else sample.fk.status,
        'residual_max_m': '' if sample is None else sample.fk.residual_max_m})


def check_signature(last: GateDecision | None) -> tuple:
    """What the levels and messages of `check_statuses` depend on (cheap, for every
    command: building the statuses costs ~0.3 ms)."""
    if last is None or last.end is None:
        return (last is None,)
    end = last.end
    return (end.colliding_pairs if end.collision else (), end.jacobian_singular,
            end.force_closure_singular, last.criteria, end.wrench_infeasible)


def measured_verdict(sample: MeasuredSample, pair_names, stamp: str) -> Status:
    """'measured state' of one processed measurement (the `measured_verdict` topic): its
    forward kinematics and, when consistent, the safety figures of its pose."""
    fk = sample.fk
    values = {'stamp': stamp, 'fk_status': fk.status, 'fk_reason': fk.reason,
              'residual_rms_m': fk.residual_rms_m, 'residual_max_m': fk.residual_max_m,
              'fk_sigma_min': fk.sigma_min, 'fk_iterations': fk.iterations}
    if not sample.consistent:
        return Status('measured state', ERROR, f'forward kinematics: {fk.status}', values)
    check = sample.check
    eps = check.clearance_m
    worst = int(eps.argmin())
    values.update({'safe': bool(check.safe), 'failed': ','.join(check.failed),
                   'min_clearance_m': float(eps[worst]),
                   'min_clearance_pair': pair_names[worst],
                   'sigma_min': float(check.sigma_min),
                   'force_closure_margin': float(check.force_closure_margin)})
    if check.safe:
        return Status('measured state', OK, 'measured state safe', values)
    return Status('measured state', ERROR,
                  'measured state unsafe: ' + ', '.join(check.failed), values)
