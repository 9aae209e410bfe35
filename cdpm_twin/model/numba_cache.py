"""numba's on-disk cache, kept honest across files.

numba keys the cache of a module's compiled functions on that module's own source file only.
A kernel that inlines numba functions or freezes constants from another module would, after
an edit of that other module, load stale machine code. `drop_stale_cache` removes a module's
cache index when one of the files it depends on is newer than the index, so numba compiles
it again.
"""
from __future__ import annotations

import glob
import os


def drop_stale_cache(module_file: str, dependencies: tuple[str, ...]) -> None:
    """Delete the numba cache index (`__pycache__/<module>.*.nbi`) of the module at
    `module_file` if any of `dependencies` (file names beside it) was modified after it."""
    here = os.path.dirname(os.path.abspath(module_file))
    name = os.path.splitext(os.path.basename(module_file))[0]
    try:
        source_time = max(os.path.getmtime(os.path.join(here, d)) for d in dependencies)
    except OSError:
        return
    for index in glob.glob(os.path.join(here, '__pycache__', f'{name}.*.nbi')):
        try:
            if os.path.getmtime(index) < source_time:
                os.remove(index)
        except OSError:
            pass
