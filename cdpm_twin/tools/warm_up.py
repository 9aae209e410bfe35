"""Compile the numba kernels (fast check, motion check) into numba's on-disk cache.

  python -m cdpm_twin.tools.warm_up

A cold compile takes 2-4 min (most of it the SIMD batch kernel); every node start after it loads the cache in about a second.
The set-up scripts run this once, so that no node's start-up (and no test's discovery wait)
pays for the compile.
"""
import sys
import time


def main() -> int:
    from ..model.command_check import CommandChecker
    from ..model.manipulator import thesis_manipulator
    start = time.perf_counter()
    from ..model.fast_check import warm_up
    CommandChecker(thesis_manipulator()).warm_up()
    warm_up(thesis_manipulator(), parallel=True)      # and the batch kernels
    print(f'numba kernels ready in {time.perf_counter() - start:.1f} s')
    return 0


if __name__ == '__main__':
    sys.exit(main())
