"""Compile the numba kernels (fast check, motion check, batch kernels) into numba's on-disk cache.

  python -m cdpm_twin.tools.warm_up [--nodes]

A cold compile takes 2-6 min, most of it the SIMD batch kernels (serial and threaded); with
--nodes only what the nodes run (the per-pose check and the motion check, ~30 s). Every start
after it loads the cache in about a second. The set-up scripts run this once, so that no
node's start-up (and no test's discovery wait) pays for the compile.
"""
import argparse
import sys
import time


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--nodes', action='store_true',
                        help="only the nodes' kernels (per-pose and motion check)")
    options = parser.parse_args(argv)
    from ..model.command_check import CommandChecker
    from ..model.fast_check import warm_up
    from ..model.manipulator import thesis_manipulator
    start = time.perf_counter()
    CommandChecker(thesis_manipulator()).warm_up()
    if not options.nodes:
        warm_up(thesis_manipulator(), parallel=True)      # and the batch kernels
    print(f'numba kernels ready in {time.perf_counter() - start:.1f} s')
    return 0


if __name__ == '__main__':
    sys.exit(main())
