"""The shared memory layout of the compiled safety check: one result row, the geometry vector
and the pair tables, used by the per-pose kernels (`fast_check`), the SIMD batch kernel
(`batch_check`) and its generator (`gen_batch_kernels`).

A result row is float64 (flags 0.0 / 1.0); O_* are the offsets of its fields (`ROW_FIELDS`:
name -> (offset, size)), the clearances (m, `collision.collision_model` pair order) from
O_CLEAR on. The geometry vector `geo` packs the manipulator and the thresholds (G_*: CS1, m,
kg, N). No numba here: a module of constants, so that every kernel module can import it.
"""
from __future__ import annotations

import numpy as np

from ..model.safety import CRITERIA

# Layout of one result row (float64). Flags are 0.0 / 1.0.
M_CABLES = 8
O_Q = 0                      # q (9)
O_SIGMA = 9
O_COND = 10
O_MARGIN = 11
O_RANK = 12
O_TAU = 13                   # tensions (8)
O_ZETA = 21
O_FEASIBLE = 22
O_STROKE_OK = 23
O_LENGTH_OK = 24             # (8)
O_FALLBACK = 32              # rank(A) < 6: tensions need the numpy reference
O_BITS = 33                  # verdict bits (CRITERIA order)
O_MIN_CLEAR = 34
O_CLEAR = 35                 # clearances (n_pairs)
ROW_FIELDS = {'q': (O_Q, 9), 'sigma_min': (O_SIGMA, 1), 'condition_number': (O_COND, 1),
              'force_closure_margin': (O_MARGIN, 1), 'force_closure_rank': (O_RANK, 1),
              'tensions_n': (O_TAU, 8), 'prismatic_force_n': (O_ZETA, 1),
              'wrench_feasible': (O_FEASIBLE, 1), 'stroke_within': (O_STROKE_OK, 1),
              'cable_length_within': (O_LENGTH_OK, 8), 'reference_fallback': (O_FALLBACK, 1),
              'verdict_bits': (O_BITS, 1), 'min_clearance_m': (O_MIN_CLEAR, 1)}

# Layout of the geometry vector `geo`.
G_FRAME = 0          # A_i (8, 3), CS1
G_LOCAL = 24         # r_i in the own body's frame (8, 3)
G_UPPER = 48         # 1.0 if cable i ends on body 3 (8)
G_AXIS = 56          # u23 in CS2 (3)
G_COM2 = 59
G_COM3 = 62
G_MASS2 = 65
G_MASS3 = 66
G_GRAV = 67          # (3)
G_COLUMN = 70
G_SMIN = 71
G_SMAX = 72
G_LMIN = 73
G_LMAX = 74
G_TMIN = 75
G_TMAX = 76
G_THR_CLEAR = 77
G_THR_SIGMA = 78
G_THR_FC = 79
G_EXT = 80           # constant external wrench (6)
G_SIZE = 86

BIT_LIMIT, BIT_COLLISION, BIT_JACOBIAN, BIT_FORCE_CLOSURE, BIT_WRENCH = 1, 2, 4, 8, 16
assert CRITERIA == ('limit', 'collision', 'jacobian_singular', 'force_closure_singular',
                    'wrench_infeasible')

# The 28 row pairs (a < b) of the tension polygon, in the order of statics._slab_pairs(8);
# each gives 4 candidate vertices (bounds lo/lo, lo/hi, hi/lo, hi/hi): 112.
PAIR_A, PAIR_B = (np.ascontiguousarray(v, dtype=np.int64) for v in np.triu_indices(8, k=1))
N_VERTICES = 4 * PAIR_A.size


def round_robin(n: int) -> np.ndarray:
    """All pairs (p < q) of n columns (n = 6 or 7) in rounds of 3 disjoint pairs (circle
    method): the rotations of a round are independent, so the CPU overlaps them."""
    size = n + n % 2
    players = list(range(size))
    order = []
    for _ in range(size - 1):
        for i in range(size // 2):
            a, b = players[i], players[size - 1 - i]
            if a < n and b < n:
                order.append((min(a, b), max(a, b)))
        players = [players[0], players[-1]] + players[1:-1]
    return np.array(order, dtype=np.int64)


ORDER_7 = round_robin(7)      # 7 rounds of 3
ORDER_6 = round_robin(6)      # 5 rounds of 3
assert ORDER_7.shape == (21, 2) and ORDER_6.shape == (15, 2)
