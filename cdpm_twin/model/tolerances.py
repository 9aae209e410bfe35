"""Tolerances shared by the compiled safety check's modules (`fast_check`, `batch_check`,
`_batch_generated`), in a module of their own so that none of them imports another for them.

Relative tolerances, dimensionless.
"""

# Tolerances of `statics` (mirrored; test_fast_check.py asserts that they still match).
ZERO_ROW_TOLERANCE = 1e-10
PARALLEL_TOLERANCE = 1e-12
DEGENERATE_AREA_TOLERANCE = 1e-12
CONSTRAINT_TOLERANCE = 1e-9
MARGIN_NOISE = 1e-12
RANK_TOLERANCE = 1e-9
# One-sided Jacobi: rotate while (x_p . x_q)^2 > this * |x_p|^2 |x_q|^2 (i.e. |cos| > 1e-15).
JACOBI_TOLERANCE2 = 1e-30
JACOBI_MAX_SWEEPS = 40
# Decisions taken from bounds carry this relative slack; inside it the exact path decides.
BOUND_SLACK = 1e-6
