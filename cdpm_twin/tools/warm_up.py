"""Compile the nodes' numba kernels (per-pose, motion and forward kinematics) into the cache.

  python -m cdpm_twin.tools.warm_up [--simd] [--threads]

The set-up scripts run it once per machine (and per change of the model's sources): then
every node, test and tool of any clone or install of the same code loads the kernels from the
cache in about a second (`cdpm_twin.kernels.numba_cache`). Cold, the nodes' kernels take about
30 s on 2 cores: the per-pose check with the forward kinematics and the motion check compile
in two processes at once (67 s one after the other). --simd also compiles the optional SIMD
batch kernel (minutes; otherwise compiled on its first use, with a notice), --threads the
threaded per-pose batch variants.
"""
import argparse
import os
import subprocess
import sys
import time

# what each compile process builds: numba compiles one kernel module on one core, and these
# two share little (the motion kernels call a few of fast_check's helpers, compiled twice)
PARTS = ('pose_and_fk', 'motion')


def _compile_part(part: str) -> None:
    import numpy as np

    from ..gate.command_check import CommandChecker
    from ..model.manipulator import thesis_manipulator
    checker = CommandChecker(thesis_manipulator())
    pose = np.array([5.0, 5.0, 4.5, 0.0, 0.0, 0.0, 2.0])
    if part == 'pose_and_fk':
        from ..kernels.fast_checker import FastChecker
        from ..model import forward_kinematics
        fast = FastChecker(checker.manipulator)
        fast.check(pose)
        fast.check_with_motion_figures(pose)       # the gate's end-pose check
        fast.actuator_rates(pose, np.zeros(7))     # the kinematics node's rates
        forward_kinematics.warm_up()
    else:
        from ..analyses.motion import MotionChecker
        MotionChecker(checker.manipulator, checker.thresholds, start_pose=pose).check(
            pose + 1e-4)


def _kernels_cached() -> bool:
    """Every kernel module of the nodes has a cache index for its present sources."""
    from ..kernels import fast_check, fk_kernel, motion_kernel, numba_cache
    return all(numba_cache.cache_is_warm(module.__file__)
               for module in (fast_check, motion_kernel, fk_kernel))


def _compile_in_parallel(parts) -> None:
    """Each part in a process of its own, at once; a part that fails is compiled again (and
    reported) in this process below."""
    procs = [subprocess.Popen([sys.executable, '-m', 'cdpm_twin.tools.warm_up', '--part', part])
             for part in parts]
    for proc in procs:
        proc.wait()


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--simd', action='store_true',
                        help='also the optional SIMD batch kernel (minutes when cold)')
    parser.add_argument('--threads', action='store_true',
                        help='also the threaded variants of the per-pose batch kernels')
    parser.add_argument('--nodes', action='store_true',
                        help='only the nodes\' kernels (the default; kept for old scripts)')
    parser.add_argument('--part', choices=PARTS, help=argparse.SUPPRESS)   # one process's
    options = parser.parse_args(argv)
    import numpy as np
    if options.part:
        _compile_part(options.part)
        return 0
    from ..gate.command_check import CommandChecker
    from ..kernels.fast_checker import warm_up
    from ..kernels.numba_cache import cache_root
    from ..model.manipulator import thesis_manipulator
    start = time.perf_counter()
    if (os.cpu_count() or 1) >= 2 and not _kernels_cached():
        _compile_in_parallel(PARTS)
    from ..model import forward_kinematics
    checker = CommandChecker(thesis_manipulator())
    checker.warm_up()    # loads what the parts compiled
    checker.actuator_rates(np.array([5.0, 5.0, 4.5, 0.0, 0.0, 0.0, 2.0]), np.zeros(7))
    forward_kinematics.warm_up()
    if options.simd or options.threads:
        warm_up(thesis_manipulator(), parallel=options.threads, simd=options.simd)
    print(f'numba kernels ready in {time.perf_counter() - start:.1f} s (cache: {cache_root()})')
    return 0


if __name__ == '__main__':
    sys.exit(main())
