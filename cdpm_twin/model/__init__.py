"""The reference model of the manipulator in numpy, the specification in code (no rclpy,
no numba kernels of its own but segments' distance kernel): frames, poses, kinematics,
collision, statics, loads, the one safety check, forward kinematics, redundancy's
margins, the tolerances of every copy. Importing the package registers the source-keyed
numba cache (`kernels.numba_cache`) before any kernel is defined.
"""
from ..kernels import numba_cache  # noqa: F401
