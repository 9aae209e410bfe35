"""The shared layout of the motion check (`analyses.motion`): the figures, their states in
the advancement, its iteration limits and the packed arrays of the numba kernels
(`kernels.motion_kernel`), used by the numpy reference (`analyses.motion_reference`) and the
kernels alike. No numba here: a module of constants.

Figure index j: the collision pairs (collision_model order), then the cables' minimum
lengths, their maximum lengths, then sigma_min(J), then the force-closure margin of A.
"""
from __future__ import annotations

# Evaluations allowed per figure and step before giving up (a veto, located=False). Only a
# motion that stays within ~1e-5 of a threshold over a long stretch comes near it.
DEFAULT_BUDGET = 20000
# Locating iterations (figure within tol of its threshold, crossing not yet bracketed) allowed
# per figure before the veto is reported as not located (a grazing motion).
LOCATE_ITERATIONS = 400
# The matrix criteria's steps keep every cable length above this fraction of its value.
LENGTH_FRACTION = 0.9
# Refinement of a located bracket: at most this many iterations (stops below REFINE_FRACTION
# of tau).
REFINE_ITERATIONS = 60

# Figure kinds (the figure index j runs over pairs, then cables (min, max), then J, then A).
KIND_COLLISION, KIND_LENGTH_MIN, KIND_LENGTH_MAX, KIND_JACOBIAN, KIND_FORCE_CLOSURE = range(5)
KIND_CRITERION = ('collision', 'limit', 'limit', 'jacobian_singular', 'force_closure_singular')
MOTION_CRITERIA = ('limit', 'collision', 'jacobian_singular', 'force_closure_singular')

# Figure states in the advancement.
ACTIVE, CERTIFIED, FAILED, NEAR, CUT, BUDGET = range(6)

# Raw figures of one pose (`motion_figures.raw_figures`), after the P clearances and m cable
# lengths: sigma_min(J), the force-closure margin, sigma_6(A), sigma_1(A), nu (the smallest
# row norm of the null-space basis of A).
RAW_SIGMA_MIN, RAW_MARGIN, RAW_SIGMA6, RAW_SIGMA1, RAW_NU = range(5)
RAW_SCALARS = 5


def raw_size(n_pairs: int, m: int) -> int:
    """Length of the raw figure vector of one pose: [eps (P), L (m), RAW_SCALARS]."""
    return n_pairs + m + RAW_SCALARS


# rows of the per-step bound array `sb` (5, m) of the numba kernels
SB_SPEED, SB_OFFSET, SB_RATE, SB_ACCEL, SB_SCALARS = range(5)

# Scalars at the end of the packed float vector (see `_Kernel.pack`).
F_COLUMN, F_THR_C, F_THR_S, F_THR_FC, F_LMIN, F_LMAX, F_TOL, F_TCUT, F_BUDGET, \
    F_LOCATE = range(10)
F_SCALARS = 10
FLAG_ACTIVE, FLAG_STRICT = 1, 2
