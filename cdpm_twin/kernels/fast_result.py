"""The figures of one pose's compiled safety check (`fast_checker.FastChecker.check`) as named
properties of its packed row (layout `check_layout.ROW_FIELDS`; names and units as in
`safety.SafetyReport`).
"""
from __future__ import annotations

import dataclasses

import numpy as np

from ..model.safety import CRITERIA, SafetyThresholds
from .check_layout import (BIT_COLLISION, BIT_FORCE_CLOSURE, BIT_JACOBIAN, BIT_LIMIT, BIT_WRENCH,
                           O_BITS, O_CLEAR, O_COND, O_FALLBACK, O_FEASIBLE, O_LENGTH_OK,
                           O_MARGIN, O_MIN_CLEAR, O_Q, O_RANK, O_SIGMA, O_STROKE_OK, O_TAU,
                           O_ZETA)


@dataclasses.dataclass(frozen=True, eq=False)
class FastResult:
    """Every figure of the safety check of one pose (names and units as in `SafetyReport`).

    row: the packed float64 result (layout `ROW_FIELDS`, clearances from index O_CLEAR on).
    """

    row: np.ndarray
    thresholds: SafetyThresholds

    @property
    def actuator_positions(self) -> np.ndarray:
        """q (9,): cable lengths then the stroke s23, m."""
        return self.row[O_Q:O_Q + 9]

    @property
    def clearance_m(self) -> np.ndarray:
        """(n_pairs,) eps of every pair (collision_model order), m."""
        return self.row[O_CLEAR:]

    @property
    def min_clearance_m(self) -> float:
        return float(self.row[O_MIN_CLEAR])

    @property
    def sigma_min(self) -> float:
        return float(self.row[O_SIGMA])

    @property
    def condition_number(self) -> float:
        return float(self.row[O_COND])

    @property
    def force_closure_margin(self) -> float:
        return float(self.row[O_MARGIN])

    @property
    def force_closure_rank(self) -> int:
        return int(self.row[O_RANK])

    @property
    def tensions_n(self) -> np.ndarray:
        """(8,) N, NaN where infeasible."""
        return self.row[O_TAU:O_TAU + 8]

    @property
    def prismatic_force_n(self) -> float:
        return float(self.row[O_ZETA])

    @property
    def wrench_feasible(self) -> bool:
        return bool(self.row[O_FEASIBLE])

    @property
    def stroke_within(self) -> bool:
        return bool(self.row[O_STROKE_OK])

    @property
    def cable_length_within(self) -> np.ndarray:
        return self.row[O_LENGTH_OK:O_LENGTH_OK + 8] != 0.0

    @property
    def reference_fallback(self) -> bool:
        """True when rank(A) < 6 and tensions/zeta_9/feasibility came from check_poses."""
        return bool(self.row[O_FALLBACK])

    @property
    def verdict_bits(self) -> int:
        """Bit k set = criterion safety.CRITERIA[k] failed."""
        return int(self.row[O_BITS])

    @property
    def failed(self) -> tuple[str, ...]:
        bits = self.verdict_bits
        return tuple(c for k, c in enumerate(CRITERIA) if bits >> k & 1)

    @property
    def limit_violation(self) -> bool:
        return bool(self.verdict_bits & BIT_LIMIT)

    @property
    def collision(self) -> bool:
        return bool(self.verdict_bits & BIT_COLLISION)

    @property
    def jacobian_singular(self) -> bool:
        return bool(self.verdict_bits & BIT_JACOBIAN)

    @property
    def force_closure_singular(self) -> bool:
        return bool(self.verdict_bits & BIT_FORCE_CLOSURE)

    @property
    def wrench_infeasible(self) -> bool:
        return bool(self.verdict_bits & BIT_WRENCH)

    @property
    def safe(self) -> bool:
        return self.verdict_bits == 0
