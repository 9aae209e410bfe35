"""Timing helpers of the benchmarks: per-call wall times, interleaved repetitions (so that a
change of load hits every measure alike), medians, the test set of random poses, and numba's
thread count for a block.
"""
from __future__ import annotations

import contextlib
import time

import numpy as np


def per_call_us(function, args_list, calls: int) -> np.ndarray:
    """Per-call wall times (us) of `calls` calls, cycling through args_list."""
    out = np.empty(calls)
    n = len(args_list)
    clock = time.perf_counter
    for k in range(calls):
        args = args_list[k % n]
        start = clock()
        function(args)
        out[k] = clock() - start
    return out * 1e6


def interleaved(measures: dict, repeat: int) -> dict:
    """Run each measure (name -> callable returning a number) `repeat` times, interleaved
    (A B C A B C ...), so that load changes hit all alike; name -> list of results."""
    results = {name: [] for name in measures}
    for _ in range(repeat):
        for name, measure in measures.items():
            results[name].append(float(measure()))
    return results


def median(values) -> float:
    return float(np.median(values))


def random_poses(count: int, seed: int = 20260509) -> np.ndarray:
    """The test set of test_fast_check: positions [3, 7]^2 x [1, 6] m, angles +-0.6 rad,
    s23 in [2, 4] m."""
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.uniform(3, 7, (count, 2)), rng.uniform(1, 6, count),
                            rng.uniform(-0.6, 0.6, (count, 3)), rng.uniform(2, 4, count)])


@contextlib.contextmanager
def numba_threads(count: int):
    import numba
    previous = numba.get_num_threads()
    numba.set_num_threads(min(count, numba.config.NUMBA_NUM_THREADS))
    try:
        yield
    finally:
        numba.set_num_threads(previous)
