"""The model of the manipulator: numpy reference, numba kernels and the analyses on them (no
rclpy). Importing the package registers the source-keyed numba cache (`numba_cache`) before
any kernel is defined."""
from . import numba_cache  # noqa: F401
