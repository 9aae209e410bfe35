"""Analyses built on the reference and the kernels (no rclpy): the workspace, the automatic
stroke (`redundancy`), trajectories, rate limits, the motion check between commands
(`motion`, on its numpy reference `motion_bounds` and `motion_reference`; its kernels
are `kernels.motion_figures` and `kernels.motion_kernel`) and the measured state of the gate.
"""
from ..kernels import numba_cache  # noqa: F401
