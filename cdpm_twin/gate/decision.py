"""The gate's decision on one command (`GateDecision`) and the figures of its end pose
(`PoseFigures`): plain data that `CommandGate.check` returns and the node publishes."""
from __future__ import annotations

import dataclasses
import functools

import numpy as np

from .command_check import CommandVerdict


class PoseFigures:
    """The figures of a checked command's end pose that the node publishes: the verdict's
    key figures at once (every command), the rest when first asked (/diagnostics)."""

    def __init__(self, verdict: CommandVerdict, pair_names):
        fast = self._fast = verdict.fast
        self._verdict = verdict
        self.clearance_m: np.ndarray = fast.clearance_m     # (n_pairs,) pair clearances, m
        worst = int(np.argmin(self.clearance_m))
        self.min_clearance_m = float(self.clearance_m[worst])
        self.min_clearance_pair: str = pair_names[worst]
        self.sigma_min = float(fast.sigma_min)               # sigma_min(J)
        self.condition_number = float(fast.condition_number)
        self.force_closure_margin = float(fast.force_closure_margin)   # in [-1, 1]
        self.collision = bool(fast.collision)
        self.jacobian_singular = bool(fast.jacobian_singular)
        self.force_closure_singular = bool(fast.force_closure_singular)
        self.wrench_feasible = bool(fast.wrench_feasible)
        self.wrench_infeasible = bool(fast.wrench_infeasible)   # the criterion 'wrench' failed

    @functools.cached_property
    def colliding_pairs(self) -> tuple[str, ...]:
        """The pairs with clearance <= clearance_min_m."""
        return tuple(self._verdict.colliding_pairs)

    @property
    def tension_max_n(self) -> float:
        """The largest cable tension, N (NaN when the wrench is infeasible)."""
        return float(np.max(self._fast.tensions_n)) if self.wrench_feasible else float('nan')

    @property
    def s23_m(self) -> float:
        """The stroke, m."""
        return float(self._verdict.pose[6])

    @property
    def cable_length_min_m(self) -> float:
        """The shortest cable, m."""
        return float(np.min(self._verdict.cable_lengths_m))

    @property
    def cable_length_max_m(self) -> float:
        """The longest cable, m."""
        return float(np.max(self._verdict.cable_lengths_m))

    def key_figures(self) -> dict:
        """The key figures a verdict carries (name: value)."""
        return {'min_clearance_m': self.min_clearance_m,
                'min_clearance_pair': self.min_clearance_pair,
                'sigma_min': self.sigma_min, 'condition_number': self.condition_number,
                'force_closure_margin': self.force_closure_margin}


@dataclasses.dataclass(frozen=True, eq=False)
class GateDecision:
    """The gate's decision on one command; nothing of the gate changes until `commit`."""

    stamp: str                       # the command's stamp, 'sec.nanosec'
    stamp_s: float                   # the same in s
    arrival_s: float                 # monotonic time it was checked at
    pose: np.ndarray                 # (7,) the commanded pose X
    approved: bool
    reasons: tuple[dict, ...]        # every veto reason (criterion, message, figures)
    start_pose: np.ndarray | None    # (7,) the pose its motion was checked from
    start_source: str                # 'approved', 'measured', 'unknown' ('' not checked)
    end: PoseFigures | None = None   # None: not checked (kernels not ready, or it raised)
    positions_m: np.ndarray | None = None   # (m + 1,) setpoints: cable lengths, stroke
    rates_mps: np.ndarray | None = None     # (m + 1,) q dot, or None (the command gave none)
    efforts_n: np.ndarray | None = None     # (m + 1,) tensions then zeta_9 (NaN: infeasible)
    verdict: CommandVerdict | None = None   # the check itself (reports for markers, tests)

    @property
    def criteria(self) -> tuple[str, ...]:
        """The failed criteria, in the order of `reasons`."""
        return tuple(r['criterion'] for r in self.reasons)

    @property
    def message(self) -> str:
        """'approved', or 'veto: <the first reason's message>'."""
        return 'approved' if self.approved else f'veto: {self.reasons[0]["message"]}'
