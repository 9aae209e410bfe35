"""What one square root and one division cost on this machine, vectorised (bench row 2).

The batched check (kernels.batch_check) is bound by its square roots and divisions: a pose
takes >= 317 square roots and >= 230 divisions (README, Benchmarks). This module measures
their price in the same kind of code the kernel is: a numba loop that LLVM vectorises
(error_model='numpy', no fastmath), over a cache-resident array, best of several passes,
in ns per element. It also measures the mixed-precision way round them: a float32 seed
(vsqrtps / vdivps, twice the lanes of the double instructions) refined by two Newton steps
in double, which is as accurate as the double instruction (the errors are returned too), and
prices one Jacobi rotation both ways (2 square roots and 1 division, as in
gen_batch_kernels._sweep, against 2 seeded reciprocal square roots and 1 seeded
reciprocal).
"""
from __future__ import annotations

import math
import time

import numba
import numpy as np

# cache=False: six tiny kernels, compiled in ~2 s at each bench run
_JIT = dict(cache=False, fastmath=False, error_model='numpy', boundscheck=False, nogil=True)
ELEMENTS = 4096          # 32 KiB of doubles: stays in L1/L2, so arithmetic, not memory, bounds


@numba.njit(**_JIT)
def _sqrt(x, out):
    for i in range(x.size):
        out[i] = math.sqrt(x[i])


@numba.njit(**_JIT)
def _divide(x, out):
    for i in range(x.size):
        out[i] = 1.0 / x[i]


@numba.njit(**_JIT)
def _rsqrt(x, out):
    for i in range(x.size):
        out[i] = 1.0 / math.sqrt(x[i])


@numba.njit(**_JIT)
def _rsqrt_seeded(x, out):
    # float32 seed (~2^-23), two Newton steps y <- y (3 - x y^2) / 2: ~2^-46, then ~2^-53
    for i in range(x.size):
        xi = x[i]
        y = np.float64(np.float32(1.0) / math.sqrt(np.float32(xi)))
        y = y * (1.5 - 0.5 * xi * y * y)
        out[i] = y * (1.5 - 0.5 * xi * y * y)


@numba.njit(**_JIT)
def _reciprocal_seeded(x, out):
    # float32 seed, two Newton steps y <- y (2 - x y)
    for i in range(x.size):
        xi = x[i]
        y = np.float64(np.float32(1.0) / np.float32(xi))
        y = y * (2.0 - xi * y)
        out[i] = y * (2.0 - xi * y)


KERNELS = {'sqrt_f64': _sqrt, 'division_f64': _divide, 'reciprocal_sqrt_f64': _rsqrt,
           'reciprocal_sqrt_f32_seed_2_newton': _rsqrt_seeded,
           'reciprocal_f32_seed_2_newton': _reciprocal_seeded}


def _best_ns_per_element(kernel, x, out, passes: int) -> float:
    kernel(x, out)    # compiled before timing
    best = math.inf
    for _ in range(passes):
        start = time.perf_counter()
        kernel(x, out)
        best = min(best, time.perf_counter() - start)
    return best / x.size * 1e9


def arithmetic_costs(passes: int = 2000, seed: int = 7) -> dict:
    """ns per element of each kernel (best of `passes`), the largest relative error of the
    seeded kernels against the double instruction, and one Jacobi rotation's square roots
    and divisions priced both ways (ns)."""
    x = np.random.default_rng(seed).uniform(0.25, 4.0, ELEMENTS)
    out = np.empty_like(x)
    ns = {name: _best_ns_per_element(kernel, x, out, passes)
          for name, kernel in KERNELS.items()}
    _rsqrt_seeded(x, out)
    rsqrt_error = float(np.max(np.abs(out * np.sqrt(x) - 1.0)))
    _reciprocal_seeded(x, out)
    reciprocal_error = float(np.max(np.abs(out * x - 1.0)))
    exact = 2 * ns['sqrt_f64'] + ns['division_f64']
    seeded = 2 * ns['reciprocal_sqrt_f32_seed_2_newton'] + ns['reciprocal_f32_seed_2_newton']
    return {'ns_per_element': ns, 'elements': ELEMENTS, 'passes': passes,
            'max_relative_error': {'reciprocal_sqrt_f32_seed_2_newton': rsqrt_error,
                                   'reciprocal_f32_seed_2_newton': reciprocal_error},
            'jacobi_rotation_ns': {'two_sqrt_one_division_f64': exact,
                                   'seeded_two_rsqrt_one_reciprocal': seeded},
            'vectorised': {name: _vectorised(kernel) for name, kernel in KERNELS.items()}}


def _vectorised(kernel) -> bool:
    """Whether LLVM emitted packed square-root or division instructions for the loop."""
    asm = ''.join(kernel.inspect_asm().values())
    return any(op in asm for op in ('sqrtpd', 'divpd', 'sqrtps', 'divps'))   # v...: VEX
