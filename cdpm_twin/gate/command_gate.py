"""The safety gate of a command stream, in two phases: `check` decides, `commit` adopts.

    gate = CommandGate(manipulator, thresholds, state_file, command_timeout_s=0.5)
    gate.restore(initial_pose)                  # the start pose after a restart
    decision = gate.check(pose, stamp, stamp_s, now_s, pose_rate)   # changes nothing
    decision = gate.persist(decision)           # the state file, before anything is published
    if decision.approved and <the node's publishes succeeded>:
        gate.commit(decision)                   # the start of the next motion
    gate.record(decision, latency_ms)           # the status snapshot's counters

Poses in m and rad, times in s (monotonic for arrivals, the commands' stamps for the rate
limits). Not thread-safe. What `check` checks, the start pose and the state file:
doc/design.md §12, msg_docs/safety_monitor.md.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from ..model.collision import collision_model
from .command_check import CommandChecker
from ..model.manipulator import Manipulator
from ..analyses.measured_state import MeasuredSample, MeasuredState
from ..analyses.rate_limits import ApprovedMotion, RateLimits
from ..model.safety import SafetyThresholds
from .state_file import StateFile, StateFileError, StateWriteError
from .decision import GateDecision, PoseFigures
from .status import GateStatus, StatusSnapshot

# where the start pose of a restarted gate came from (`CommandGate.restored_from`)
RESTORED_STATE_FILE = 'state_file'
RESTORED_INITIAL_POSE = 'initial_pose'
RESTORED_NONE = 'none'


def check_error_reason(error: Exception) -> dict:
    """The veto reason (criterion 'check_error') of a check that raised or a failed write."""
    message = (str(error) if isinstance(error, StateWriteError)
               else f'safety check failed: {error}')
    return {'criterion': 'check_error', 'message': message,
            'figures': {'error': type(error).__name__}}


class CommandGate:
    """The gate of one manipulator: the start pose, the check, the persistence, the status."""

    def __init__(self, manipulator: Manipulator, thresholds: SafetyThresholds | None,
                 state_file: StateFile, command_timeout_s: float,
                 measured_timeout_s: float = 0.25, start_pose_tolerance: float = 0.01):
        self.manipulator = manipulator
        self.checker = CommandChecker(manipulator, thresholds)
        self.thresholds = self.checker.thresholds
        self.state_file = state_file
        self.command_timeout_s = float(command_timeout_s)   # one stream for the rate limits
        self.measured = MeasuredState(manipulator, self.checker.fast_checker,
                                      measured_timeout_s, start_pose_tolerance)
        self.status = GateStatus()
        self.pair_names = list(collision_model(manipulator).pair_names)
        self._rate_limits = RateLimits(manipulator)
        self._approved: np.ndarray | None = None       # the last approved (committed) pose
        self._last_motion: ApprovedMotion | None = None    # for the rate limits
        self.restored_from = RESTORED_NONE
        self.restore_problem = ''          # why the state file gave no pose ('' if it did)
        self.restored_stamp = ''           # the stamp of the state file's approval

    # -- the start pose --------------------------------------------------------------------
    def restore(self, initial_pose=None) -> np.ndarray | None:
        """The last approved pose at start-up: the state file's if it holds a valid one, else
        the commissioning pose `initial_pose` (7,) if given, else none (every command is
        vetoed until a measured state arrives). Sets restored_from, restore_problem and
        restored_stamp; returns the pose."""
        try:
            pose, stamp = self.state_file.read()
        except StateFileError as error:
            self.restore_problem = f'state file {self.state_file.path} {error}'
        else:
            self._approved, self.restored_stamp = pose, stamp
            self.restored_from, self.restore_problem = RESTORED_STATE_FILE, ''
            return pose.copy()
        if initial_pose is not None:
            self._approved = np.array(initial_pose, dtype=float)
            self.restored_from = RESTORED_INITIAL_POSE
            return self._approved.copy()
        return None

    @property
    def last_approved_pose(self) -> np.ndarray | None:
        """X (7,) of the last committed approval (or the restored pose), or None."""
        return None if self._approved is None else self._approved.copy()

    def start_pose(self, now_s: float) -> tuple[np.ndarray | None, str]:
        """(X (7,) or None, 'measured' / 'approved' / 'unknown'): where a command checked at
        now_s starts from."""
        measured = self.measured.start_pose(now_s, self._approved)
        if measured is not None:
            return measured, 'measured'
        if self._approved is None:
            return None, 'unknown'
        return self._approved.copy(), 'approved'

    def start_known(self, now_s: float) -> bool:
        """Whether a command now has a start pose (an approval or a fresh measurement)."""
        return self._approved is not None or self.measured.fresh(now_s) is not None

    def update_measured(self, lengths_m, stroke_m: float, received_s: float,
                        speeds_mps=None) -> MeasuredSample:
        """Solve and check one measured state (`MeasuredState.update`)."""
        return self.measured.update(lengths_m, stroke_m, received_s, speeds_mps)

    # -- the two phases --------------------------------------------------------------------
    def check(self, pose, stamp: str, stamp_s: float, now_s: float, pose_rate=None,
              unchecked_veto: dict | None = None) -> GateDecision:
        """The decision on the command X = pose (7,) stamped `stamp` ('sec.nanosec') /
        stamp_s (s), with rate X dot = pose_rate (7,) or None, arriving at now_s (monotonic
        s). unchecked_veto: a veto reason that stops the command before any check (the
        kernels not ready: criterion 'not_ready'; the measurement failed: 'check_error').
        Changes nothing."""
        pose = np.asarray(pose, dtype=float)
        if unchecked_veto is not None:
            return GateDecision(stamp, stamp_s, now_s, pose, False, (dict(unchecked_veto),),
                                None, '')
        verdict = end = positions = rates = efforts = None
        start, source = None, ''
        approved = False
        try:
            start, source = self.start_pose(now_s)
            measured_problem = self.measured.problem(now_s)
            verdict = self.checker.check(pose, start, source)
            end = PoseFigures(verdict, self.pair_names)
            safe = bool(verdict.safe)
            reasons = [] if safe else verdict.reasons()
            if measured_problem is not None:    # e.g. a slack cable: nothing is approved
                reasons = [{'criterion': 'measured_state', 'message': measured_problem,
                            'figures': {}}] + reasons
                safe = False
            if safe:
                fast = verdict.fast
                positions = fast.actuator_positions
                rates = (None if pose_rate is None
                         else self.checker.actuator_rates(pose, pose_rate))
                violation = self._rate_limits.violation(positions, rates, stamp_s,
                                                        self._last_motion,
                                                        self.command_timeout_s, now_s)
                if violation is not None:
                    reasons, safe = [violation], False
            if safe:
                efforts = np.append(fast.tensions_n, fast.prismatic_force_n)
                # fail safe: an approval rests on finite figures only (a NaN clearance
                # compares as 'no collision'); the row holds every figure of the pose
                if not (np.isfinite(fast.row).all()
                        and (rates is None or np.isfinite(rates).all())):
                    raise ArithmeticError('non-finite figures for a pose found safe')
                approved = True
        except Exception as error:  # noqa: BLE001 - any failure of the check is a veto
            reasons, approved = [check_error_reason(error)], False
        if not approved and not reasons:   # unsafe without a stated reason: still a veto
            reasons = [check_error_reason(ArithmeticError('pose unsafe, no reason given'))]
        if not approved:
            positions = rates = efforts = None
        return GateDecision(stamp, stamp_s, now_s, pose, approved, tuple(reasons), start,
                            source, end, positions, rates, efforts, verdict)

    def persist(self, decision: GateDecision) -> GateDecision:
        """Keep an approved decision's pose in the state file, before the node publishes it;
        the decision as it stands, or (the file not written) a veto 'check_error' saying
        so. The gate's start pose does not change (that is `commit`)."""
        if not decision.approved:
            return decision
        try:
            self.state_file.write(decision.pose, decision.stamp)
        except StateWriteError as error:
            return dataclasses.replace(decision, approved=False,
                                       reasons=(check_error_reason(error),),
                                       positions_m=None, rates_mps=None, efforts_n=None)
        return decision

    def commit(self, decision: GateDecision) -> None:
        """Make an approved (and published) decision's pose the start of the next motion and
        its setpoints the reference of the rate limits."""
        if not decision.approved:
            raise ValueError('CommandGate.commit: the decision is a veto')
        self._approved = decision.pose.copy()
        self._last_motion = ApprovedMotion(
            positions_m=np.array(decision.positions_m, dtype=float),
            rates_mps=None if decision.rates_mps is None
            else np.array(decision.rates_mps, dtype=float),
            stamp_s=decision.stamp_s, arrival_s=decision.arrival_s)

    def record(self, decision: GateDecision, latency_ms: float) -> None:
        """Count a decision (published as a verdict) in the status."""
        self.status.record_check(decision, latency_ms)

    def snapshot(self, now_s: float) -> StatusSnapshot:
        """The status as plain data at now_s (monotonic s): the counters and the latest
        decision (`GateStatus`), with this gate's start pose, state file and measured state."""
        writes = self.state_file.writes
        measured = self.measured
        return StatusSnapshot(
            **self.status.figures(now_s, self.command_timeout_s),
            start_known=self.start_known(now_s), restored_from=self.restored_from,
            restore_problem=self.restore_problem, restored_stamp=self.restored_stamp,
            state_file=self.state_file.path, state_writes=writes,
            state_write_mean_us=self.state_file.write_sum_us / writes if writes else math.nan,
            state_write_max_us=self.state_file.write_max_us if writes else math.nan,
            measured_last=measured.last, measured_fresh=measured.fresh(now_s),
            measured_timeout_s=measured.timeout_s, measured_updates=measured.updates,
            measured_inconsistent=measured.inconsistent, measured_now_s=now_s)
