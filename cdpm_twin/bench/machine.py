"""The machine a benchmark ran on, recorded beside its figures (CPU model, cores, load,
versions, OPENBLAS_CORETYPE): every bench's JSON carries it."""
from __future__ import annotations

import os
import platform

import numpy as np


def _cpu_model() -> str:
    try:
        with open('/proc/cpuinfo', encoding='utf-8') as stream:
            for line in stream:
                if line.startswith('model name'):
                    return line.split(':', 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or 'unknown'


def _version(*distributions) -> str:
    from importlib import metadata
    for name in distributions:
        try:
            return metadata.version(name)
        except metadata.PackageNotFoundError:
            continue
    return 'unknown'


def machine_info() -> dict:
    """The machine and the library versions, now (the load average at the call)."""
    import numba
    import scipy
    try:
        affinity = len(os.sched_getaffinity(0))
    except AttributeError:
        affinity = os.cpu_count()
    return {
        'cpu_model': _cpu_model(),
        'logical_cpus': os.cpu_count(),
        'cpus_available': affinity,
        'load_average_at_start': list(os.getloadavg()),
        'platform': platform.platform(),
        'python': platform.python_version(),
        'numpy': np.__version__,
        'scipy': scipy.__version__,
        'numba': numba.__version__,
        'numba_threads_default': numba.config.NUMBA_NUM_THREADS,
        'rclpy': _version('ros-jazzy-rclpy', 'rclpy'),
        'rmw_implementation': os.environ.get('RMW_IMPLEMENTATION', '(default)'),
        'openblas_coretype_set': 'OPENBLAS_CORETYPE' in os.environ,
        'openblas_coretype': os.environ.get('OPENBLAS_CORETYPE'),
        'openblas_l2_size': os.environ.get('OPENBLAS_L2_SIZE'),
    }
