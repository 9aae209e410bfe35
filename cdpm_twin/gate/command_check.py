"""The safety check of one command, as the safety monitor runs it: the commanded pose itself
(every criterion of `safety.check_poses`, compiled: `fast_checker.FastChecker`) and the motion
to it from a given start pose (`motion.MotionChecker`: no tunnelling).

    checker = CommandChecker(manipulator, thresholds)
    verdict = checker.check(pose, start)     # pure: the caller keeps the start pose

The end pose is evaluated once: the per-pose check also yields the figures the motion check
needs at its end (doc/design.md §8.4). The motion is the straight line from the start to the
pose with the guarantee of doc/design.md §8; without a start pose nothing is approved
('start_pose_unknown'), and which pose a later command starts from is the gate's decision
(`cdpm_twin.gate`, §12). Poses in m and rad (`pose`).
"""
from __future__ import annotations

import dataclasses

import numpy as np

from ..analyses.motion import DEFAULT_TOLERANCE, MotionCheck, MotionChecker
from ..kernels.fast_checker import FastChecker, FastResult
from ..model.collision import collision_model
from ..model.manipulator import Manipulator
from ..model.pose import as_pose_batch
from ..model.safety import SafetyReport, SafetyThresholds, check_poses


@dataclasses.dataclass(eq=False)
class CommandVerdict:
    """The verdict on one command; the figures are those of the commanded (end) pose."""

    pose: np.ndarray                 # (7,) the commanded pose X
    start_pose: np.ndarray | None    # (7,) the pose it moves from, or None (unknown)
    fast: FastResult                 # every figure of the end pose
    motion: MotionCheck | None       # the motion check (None: start unknown, or end unsafe)
    manipulator: Manipulator
    thresholds: SafetyThresholds
    start_source: str = 'approved'   # 'approved', 'measured' (the caller's label) or 'unknown'
    _report: SafetyReport | None = None

    @property
    def start_unknown(self) -> bool:
        return self.start_source == 'unknown'

    @property
    def safe(self) -> bool:
        return (bool(self.fast.safe) and not self.start_unknown
                and (self.motion is None or bool(self.motion.safe)))

    def report(self) -> SafetyReport:
        """The numpy `check_poses` report of the end pose (reasons, closest points for the
        markers); computed on first use (about 1 ms), never on the approval path."""
        if self._report is None:
            self._report = check_poses(self.manipulator, self.pose, self.thresholds)
        return self._report

    def reasons(self) -> list[dict]:
        """Every failed criterion with its figures (`SafetyReport.reasons`); a motion veto is
        one reason with `figures.along_motion` true, the t and the pose where it first fails."""
        if self.start_unknown:
            return [dict(START_POSE_UNKNOWN_REASON)] + (
                [] if self.fast.safe else self.report().reasons())
        if not self.fast.safe:
            return self.report().reasons()
        if self.motion is not None and not self.motion.safe:
            m = self.motion
            return [{'criterion': m.criterion, 'message': m.message,
                     'figures': {'along_motion': True, 't': m.first_failure_t,
                                 'pose': [float(v) for v in m.first_failure_pose],
                                 'from_pose': [float(v) for v in m.start_pose],
                                 'pairs': list(m.pairs), 'limits': list(m.limits),
                                 'located': m.located, 'tolerance': m.tolerance}}]
        return []

    # figures of the end pose, in the monitor's words
    @property
    def actuator_positions(self) -> np.ndarray:
        return self.fast.actuator_positions

    @property
    def clearance_m(self) -> np.ndarray:
        return self.fast.clearance_m

    @property
    def colliding_pairs(self) -> list[str]:
        names = collision_model(self.manipulator).pair_names
        return [names[k] for k in np.flatnonzero(
            self.fast.clearance_m <= self.thresholds.clearance_min_m)]

    @property
    def cable_lengths_m(self) -> np.ndarray:
        return self.fast.actuator_positions[:-1]


START_POSE_UNKNOWN_REASON = {
    'criterion': 'start_pose_unknown',
    'message': 'start pose unknown: no measured state, no last approved pose and no '
               'commissioning pose (msg_docs/safety_monitor.md, commissioning)',
    'figures': {}}


class CommandChecker:
    """Checks commands, each as the motion from the start pose the caller gives; keeps no
    pose of its own (the gate, `cdpm_twin.gate.command_gate`, owns the start pose). Not
    thread-safe."""

    def __init__(self, manipulator: Manipulator, thresholds: SafetyThresholds | None = None,
                 tolerance: float = DEFAULT_TOLERANCE):
        self.manipulator = manipulator
        self.thresholds = thresholds or SafetyThresholds()
        self._fast = FastChecker(manipulator, self.thresholds)
        # a memo, not state: its start is the end pose of the last motion checked safe, so
        # that a stream of approvals costs one new pose evaluation each; any other start is
        # loaded into it first, so a verdict depends on (start, pose) only
        self._motion = MotionChecker(manipulator, self.thresholds, tolerance)

    @property
    def fast_checker(self) -> FastChecker:
        """The compiled per-pose check this checker uses (for other poses of the robot)."""
        return self._fast

    def warm_up(self) -> None:
        """Compile (or load from numba's cache) every kernel before the first real command."""
        pose = np.array([5.0, 5.0, 4.5, 0.0, 0.0, 0.0, 2.0])
        self._fast.check(pose)
        _fast, figures = self._fast.check_with_motion_figures(pose + 1e-4)
        probe = MotionChecker(self.manipulator, self.thresholds, start_pose=pose)
        probe.check(pose + 1e-4, end_figures=figures)

    def actuator_rates(self, pose, pose_rate) -> np.ndarray:
        """q dot (9,), m/s, of pose X (7,) moving at X dot (7,) (compiled, see
        `FastChecker.actuator_rates`)."""
        return self._fast.actuator_rates(pose, pose_rate)

    def check(self, pose, start, start_source: str = 'approved') -> CommandVerdict:
        """Check the command `pose` (7,) as the motion from `start` (7,), labelled
        `start_source` ('approved', 'measured', ...); with start None the start pose is
        unknown and the verdict unsafe (start_pose_unknown). Changes nothing a later check
        can see."""
        pose = as_pose_batch(pose)
        if pose.shape != (7,):
            raise ValueError(f'CommandChecker.check: expected one pose (7,), got {pose.shape}')
        # one evaluation of the end pose serves both checks (doc/design.md §8.4)
        fast, end_figures = self._fast.check_with_motion_figures(pose)
        if start is None:
            start_source = 'unknown'
        else:
            start = as_pose_batch(start).copy()
        motion = None
        if fast.safe and start is not None:
            memo = self._motion.pose
            if memo is None or not np.array_equal(memo, start):
                self._motion.reset(start)
            motion = self._motion.check(pose, advance=True, end_figures=end_figures)
        return CommandVerdict(pose, start, fast, motion, self.manipulator, self.thresholds,
                              start_source)
