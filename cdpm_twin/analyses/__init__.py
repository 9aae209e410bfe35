"""Analyses built on the reference and the kernels (no rclpy): the workspace, the automatic
stroke (`redundancy`), trajectories, rate limits, the motion check between commands
(`motion`: its numpy reference and its kernels) and the measured state of the gate.
"""
from ..kernels import numba_cache  # noqa: F401
