"""Compile the nodes' numba kernels (per-pose, motion and forward kinematics) into the cache.

  python -m cdpm_twin.tools.warm_up [--simd] [--threads]

The set-up scripts run it once per machine (and per change of the model's sources): then
every node, test and tool of any clone or install of the same code loads the kernels from the
cache in about a second (`cdpm_twin.model.numba_cache`). Cold, the nodes' kernels take about
40-90 s on 2 cores. --simd also compiles the optional SIMD batch kernel (minutes; otherwise
compiled on its first use, with a notice), --threads the threaded per-pose batch variants.
"""
import argparse
import sys
import time


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--simd', action='store_true',
                        help='also the optional SIMD batch kernel (minutes when cold)')
    parser.add_argument('--threads', action='store_true',
                        help='also the threaded variants of the per-pose batch kernels')
    parser.add_argument('--nodes', action='store_true',
                        help='only the nodes\' kernels (the default; kept for old scripts)')
    options = parser.parse_args(argv)
    from ..model.command_check import CommandChecker
    from ..model.fast_check import warm_up
    from ..model.manipulator import thesis_manipulator
    from ..model.numba_cache import cache_root
    start = time.perf_counter()
    from ..model import forward_kinematics
    CommandChecker(thesis_manipulator()).warm_up()
    forward_kinematics.warm_up()
    if options.simd or options.threads:
        warm_up(thesis_manipulator(), parallel=options.threads, simd=options.simd)
    print(f'numba kernels ready in {time.perf_counter() - start:.1f} s (cache: {cache_root()})')
    return 0


if __name__ == '__main__':
    sys.exit(main())
