"""The compiled (numba) kernels, each held to the reference function it must equal:
`fast_check` (safety.check_poses, per pose), `batch_check` and the generated
`_batch_generated` (the same across poses, SIMD; `gen_batch_kernels` writes the latter),
`fk_kernel` (forward_kinematics.solve_batch from one start), `motion_figures` and
`motion_kernel` (analyses.motion_reference, the motion check), the shared layouts
`check_layout` and `motion_layout`, and `numba_cache`, the on-disk cache keyed on their
sources. Importing the package registers that cache before any kernel is defined.
"""
from . import numba_cache  # noqa: F401
