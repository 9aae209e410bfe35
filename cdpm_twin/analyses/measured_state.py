"""The robot's measured state as the gate sees it: forward kinematics, safety, freshness.

`MeasuredState.update(lengths, stroke, received_s)` solves the pose from the 8 measured cable
lengths (m) and the measured stroke (m) (`forward_kinematics`, warm-started), checks it with
the same compiled check as commands (`FastChecker`), and keeps it with its arrival time
(monotonic s). `start_pose(now_s, last_approved)` is the pose a command's motion starts from
(or None: the last approved pose stands); `problem(now_s)` says when a fresh measurement must
stop every approval. The rules: doc/design.md §12.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from ..kernels.fast_checker import FastChecker, FastResult
from ..model.forward_kinematics import (STATUS_CONVERGED, ForwardKinematicsResult,
                                        forward_kinematics)
from ..model.manipulator import Manipulator
from ..model.tolerances import REST_SPEED_MPS


@dataclasses.dataclass(frozen=True)
class MeasuredSample:
    """One processed measurement: the inputs, the solve, the check of its pose."""

    lengths_m: np.ndarray              # (m,) measured cable lengths
    stroke_m: float                    # measured s23
    received_s: float                  # monotonic arrival time
    at_rest: bool                      # no measured actuator speed above REST_SPEED_MPS
    fk: ForwardKinematicsResult
    check: FastResult | None           # None when the solve did not converge

    @property
    def consistent(self) -> bool:
        return self.fk.status == STATUS_CONVERGED and self.check is not None

    @property
    def positions_m(self) -> np.ndarray:
        """(m + 1,) the measured actuator positions, cables then the stroke."""
        return np.append(self.lengths_m, self.stroke_m)


class MeasuredState:
    """The last measured state of one manipulator (not thread-safe)."""

    def __init__(self, manipulator: Manipulator, checker: FastChecker, timeout_s: float,
                 start_tolerance: float):
        self.manipulator = manipulator
        self._checker = checker
        self.timeout_s = float(timeout_s)           # older measurements are not the pose
        self.start_tolerance = float(start_tolerance)   # max |dX| (m, rad) before re-start
        self.last: MeasuredSample | None = None
        self.updates = 0
        self.inconsistent = 0

    def update(self, lengths_m, stroke_m: float, received_s: float,
               speeds_mps=None) -> MeasuredSample:
        """Solve and check one measurement (speeds: the m + 1 measured actuator speeds,
        m/s, or None if not measured); it becomes `last`."""
        warm = None
        if self.last is not None and np.all(np.isfinite(self.last.fk.pose)):
            warm = self.last.fk.pose
        fk = forward_kinematics(self.manipulator, lengths_m, stroke_m, start=warm)
        check = None
        if fk.status == STATUS_CONVERGED:
            check = self._checker.check(fk.pose)
        at_rest = speeds_mps is None or bool(np.all(np.abs(speeds_mps) <= REST_SPEED_MPS))
        sample = MeasuredSample(np.asarray(lengths_m, dtype=float).copy(), float(stroke_m),
                                float(received_s), at_rest, fk, check)
        self.last = sample
        self.updates += 1
        self.inconsistent += 0 if sample.consistent else 1
        return sample

    def fresh(self, now_s: float) -> MeasuredSample | None:
        """The last sample if it arrived within timeout_s of now_s, else None."""
        if self.last is None or now_s - self.last.received_s > self.timeout_s:
            return None
        return self.last

    def problem(self, now_s: float) -> str | None:
        """Why a fresh measurement forbids approvals (forward kinematics failed or the lengths
        are inconsistent), or None."""
        sample = self.fresh(now_s)
        if sample is None or sample.consistent or not sample.at_rest:
            return None
        return (f'measured state at rest: forward kinematics {sample.fk.status}: '
                f'{sample.fk.reason}')

    def start_pose(self, now_s: float, last_approved: np.ndarray | None) -> np.ndarray | None:
        """The measured pose (7,) as the start of the next command's motion, or None."""
        sample = self.fresh(now_s)
        if sample is None or not sample.consistent:
            return None
        if last_approved is None:
            return sample.fk.pose.copy()
        if np.max(np.abs(sample.fk.pose - last_approved)) > self.start_tolerance:
            return sample.fk.pose.copy()
        return None
