"""Every tolerance and threshold constant of the model and its compiled kernels, once.

The numpy reference and each compiled copy import them from here, so a copy cannot drift
from its reference (test_tolerances.py: every module's name is this module's object, and no
model or kernel module defines a tolerance of its own). numba freezes module globals as
compile-time constants: importing them into a kernel costs nothing at run time.

Relative tolerances are dimensionless; a suffix says the unit otherwise (_M metres, _MPS m/s).
The thresholds of the safety criteria themselves are configuration, not tolerances: they are
`safety.SafetyThresholds` (defaults there, values from the safety parameter file).
"""

# --- statics: force closure and the tension polygon (reference `statics`; the same in the
# kernels of `fast_check`, `batch_check` and `motion`)
# A null-space row whose norm is below this fraction of the largest row norm is treated as
# zero (the cable's tension cannot be changed by the null space).
ZERO_ROW_TOLERANCE = 1e-10
# Two constraint lines are parallel when |det| <= this * |g_i| |g_j|.
PARALLEL_TOLERANCE = 1e-12
# A polygon with |2 area| <= this * extent^2 is degenerate (a point or a segment).
DEGENERATE_AREA_TOLERANCE = 1e-12
# Tolerance on constraints, relative to max(1 N, the largest |bound - particular tension|).
CONSTRAINT_TOLERANCE = 1e-9
# |margin| <= this * sigma_1 / sigma_6 is rounding noise of the null-space basis: set to 0.
MARGIN_NOISE = 1e-12
# Relative rank tolerance of the structure matrix A: rank 6 iff sigma_6 > this * sigma_1.
RANK_TOLERANCE = 1e-9
# Entries of A with |a| <= this * (largest |a| of its row) count as 0 in eq. 2.3.3.
THESIS_ZERO = 1e-12
# LP threshold for the force-closure reference: closed iff the optimal t exceeds this.
LP_CLOSURE_THRESHOLD = 1e-12
# NNLS residual norms below this mean "the least-distance problem is infeasible".
LDP_INFEASIBLE_RESIDUAL = 1e-12
# The least-squares polish of an LDP solution is kept if it violates no constraint by more
# than this * max(1, |x|).
LDP_POLISH_TOLERANCE = 1e-12
# A wrench w is in the range of A when |A A^+ w - w| <= this * max(1 N, max |w|).
WRENCH_RANGE_TOLERANCE = 1e-9

# --- compiled singular values (`fast_check`, `batch_check`, `_batch_generated`)
# One-sided Jacobi: rotate while (x_p . x_q)^2 > this * |x_p|^2 |x_q|^2 (i.e. |cos| > 1e-15).
JACOBI_TOLERANCE2 = 1e-30
JACOBI_MAX_SWEEPS = 40
# Decisions taken from bounds carry this relative slack; inside it the exact path decides.
BOUND_SLACK = 1e-6
# The Gram-shift test of sigma_min(T) adds this * |T|_F^2 to the shift (rounding of the
# computed Gram matrix, ~50 eps |T|_F^2).
GRAM_SHIFT_SLACK = 1e-14
# Jacobi a posteriori bound of the SIMD kernel: a lane whose extreme eigenvalues of C^T C are
# within this (relative, Kato-Temple) of the extreme squared column norms stops rotating ...
JACOBI_BOUND = 1e-14
# ... with the gap of the bound reduced by this * d_max (more than the rounding of G).
JACOBI_EPS_GAP = 1e-13
# SIMD kernel: near-parallel null-space rows (|det| <= this |n_a| |n_b|) and nearly degenerate
# polygons (2 area <= this extent^2) are redone per pose (the reference's own thresholds are
# PARALLEL_TOLERANCE and DEGENERATE_AREA_TOLERANCE).
PARALLEL_REDO = 1e-6
DEGENERATE_REDO = 1e-9

# --- forward kinematics (reference `forward_kinematics`, kernel `fk_kernel`)
# The solve is converged when the Gauss-Newton step (the solver's estimate of its remaining
# error) is at most this in every coordinate (m and rad). Convergence is quadratic for
# consistent lengths, so the pose is then exact to round-off (~1e-14 m).
STEP_TOLERANCE = 1e-11
# Largest |l_meas - l(X)| of a consistent solution, m (default of `residual_tolerance_m`). A
# consistent solve leaves ~1e-14 m; this leaves room for encoder noise of a real winch
# (~0.1 mm) and still exposes a cable that is slack or mis-zeroed by a millimetre or more.
RESIDUAL_TOLERANCE_M = 1e-3
# sigma_min (m per m or m per rad) of dl/dX (m x 6) below which the solution is 'singular'
# (a pose error of 1 mm would change the lengths by less than 1e-9 mm).
SINGULAR_SIGMA_MIN = 1e-6
# Singular values below this fraction of the largest are dropped from the Gauss-Newton step
# (a pseudo-inverse step, so a near-singular start does not throw the pose away).
STEP_RCOND = 1e-12
# A measured stroke may lie outside [stroke_min, stroke_max] by this much (m) before the input
# is invalid (encoder noise at the end stops); the pose keeps the measured value.
STROKE_RANGE_TOLERANCE_M = 1e-3
# ... or when the pose is stationary: |J^T r| <= this * sigma_max |r|, i.e. the residual is
# orthogonal (to 1e-7 rad) to every direction the pose can move the lengths in: the
# least-squares minimum of lengths no pose reproduces exactly. Round-off in the sum of squares
# stops the descent at ~1e-8 (measured: 4e-9 .. 7e-8 where no damped step reduced it).
GRADIENT_TOLERANCE = 1e-7
# Iterations of one solve, at most.
MAX_ITERATIONS = 100
# Levenberg damping mu (lambda = mu sigma_max^2): a warm start begins nearly Gauss-Newton;
# failed steps raise mu (x2, x4, x8 ...), accepted ones lower it by their gain ratio
# (Nielsen 1999); above MAX_DAMPING the step is ~1e-12 of the Gauss-Newton step and the
# solve has stagnated.
INITIAL_DAMPING = 1e-6
MIN_DAMPING = 1e-12
MAX_DAMPING = 1e12
# float64 machine epsilon and smallest normal number (np.finfo(float)), for the kernel's SVD
FLOAT64_EPS = 2.220446049250313e-16
FLOAT64_TINY = 2.2250738585072014e-308
# Sweeps of the kernel's 6-column Jacobi SVD, at most (it converges in ~5-8).
FK_JACOBI_MAX_SWEEPS = 60

# --- motion (`motion`: the reference and its kernels)
# Default `tol` of the motion check (the guarantee of `motion`: every criterion's figure is
# proven on the safe side of its threshold by more than this).
MOTION_TOLERANCE = 1e-6
# Refinement of a located bracket: stop below this fraction of tau ...
REFINE_FRACTION = 1e-3
# ... and a stroke-limit crossing is reported at least this far (in t) past the crossing.
REFINE_MIN_STEP = 1e-12
# A bracket [a, b] of t narrower than this * max(1, |b|) is rounding (~2 ulp): it stops.
BRACKET_ROUNDING = 4e-16

# --- the manipulator file, actuators, measured state, grids
# Two points closer than this are "coincident" (m): a cable or segment of zero length.
COINCIDENT_TOLERANCE_M = 1e-9
# The prismatic axis u23 is a unit vector to within this.
UNIT_AXIS_TOLERANCE = 1e-9
# A step that ends this close to its target (m, short of it or past it) ends on it: 1 nm,
# far below any encoder's resolution and far above the rounding of the arithmetic.
SNAP_M = 1e-9
# On the braking curve the wanted velocity is exactly v - a_max dt in exact arithmetic, and
# within ~1e-15 m/s of it in floating point. A wanted velocity that far outside
# v +- a_max dt (relative to a_max dt) is taken as it is: clipping it would leave the
# velocity above the braking curve, from where a_max can no longer stop on the target.
# So the acceleration limit holds to this relative rounding tolerance.
ACCEL_ROUNDING = 1e-9
# Actuators this slow (m/s) are at rest: an inconsistency is then a fault.
REST_SPEED_MPS = 1e-3
# Numerical slack on the stroke step limit (m): grid strokes are linspace values.
STEP_SLACK_M = 1e-9
# Smallest stroke step (m) the plan divides by.
STEP_FLOOR_M = 1e-12
# Grid sizes: ceil(span / spacing - this) (a span that is a whole number of spacings up to
# rounding gets no extra node); grid nodes within this * max(1, spacing) of a bound are on it.
GRID_ROUNDING = 1e-9
# Default tolerance of the workspace's boundary search along a coordinate (m or rad).
BOUNDARY_TOLERANCE = 1e-6
