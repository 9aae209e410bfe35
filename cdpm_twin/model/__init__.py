"""The reference model of the manipulator in numpy, the specification in code (no rclpy,
no numba kernels of its own but `segments.segment_distance_kernel`, the scalar form of the
segment distance that the kernels' tests hold `kernels.segment_distance` and the SIMD kernel
to): frames, poses, kinematics, collision, statics, loads, the one safety check, forward
kinematics, redundancy's margins, the tolerances of every copy.

The source-keyed numba cache is registered by the packages that define cached kernels
(`kernels`, `analyses`), not here: a node that only needs the manipulator's parameters (the
recorder, sim_robot, the winch driver, replay, bringup) then starts without importing numba,
about 1 s of CPU per process.
"""
