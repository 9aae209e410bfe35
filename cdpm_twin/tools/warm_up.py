"""Compile the numba kernels (fast check, motion check) into numba's on-disk cache.

  python -m cdpm_twin.tools.warm_up

A cold compile takes 20-40 s; every node start after it loads the cache in about a second.
The set-up scripts run this once, so that no node's start-up (and no test's discovery wait)
pays for the compile.
"""
import sys
import time


def main() -> int:
    from ..model.command_check import CommandChecker
    from ..model.manipulator import thesis_manipulator
    start = time.perf_counter()
    CommandChecker(thesis_manipulator()).warm_up()
    print(f'numba kernels ready in {time.perf_counter() - start:.1f} s')
    return 0


if __name__ == '__main__':
    sys.exit(main())
