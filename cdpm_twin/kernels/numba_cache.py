"""numba's on-disk cache, keyed on the kernels' source code rather than on where it is installed.

`SourceKeyedCacheLocator` caches a module's functions under `cache_root()/<module>-<digest>/`,
the digest covering the module's own source and every module of this package it imports
(transitively), so identical sources share one cache wherever they are installed and an edit
of any dependency gives a fresh compile. Importing this module registers the locator (the
`kernels` and `analyses` packages do, before any of their kernels is defined). Why numba's
own keying is not enough: doc/design.md §15.
"""
from __future__ import annotations

import contextlib
import hashlib
import os
import re
import sys
import threading
import time

import numba
from numba.core import caching

__all__ = ['SourceKeyedCacheLocator', 'cache_root', 'source_digest', 'cache_is_warm',
           'compile_notice']

NOTICE_PERIOD_S = 30.0     # progress lines on stderr while a kernel compiles

_PACKAGE_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))   # cdpm_twin/
_RELATIVE_IMPORT = re.compile(r'^\s*from\s+(\.+)([\w.]*)\s+import\s+(.+)$', re.MULTILINE)


def cache_root() -> str:
    """Directory of the cdpm_twin kernel caches: $CDPM_TWIN_CACHE_DIR, else
    $NUMBA_CACHE_DIR/cdpm_twin, else $XDG_CACHE_HOME (or ~/.cache)/cdpm_twin; one
    subdirectory per numba and Python version."""
    root = os.environ.get('CDPM_TWIN_CACHE_DIR')
    if not root and os.environ.get('NUMBA_CACHE_DIR'):
        root = os.path.join(os.environ['NUMBA_CACHE_DIR'], 'cdpm_twin')
    if not root:
        base = os.environ.get('XDG_CACHE_HOME') or os.path.join(os.path.expanduser('~'),
                                                                 '.cache')
        root = os.path.join(base, 'cdpm_twin')
    return os.path.join(root, f'numba-{numba.__version__}-py{sys.version_info[0]}'
                              f'{sys.version_info[1]}')


def _imported_files(path: str) -> list[str]:
    """The files of this package that the module at `path` imports with relative imports."""
    with open(path, encoding='utf-8') as handle:
        text = handle.read()
    folder = os.path.dirname(path)
    found = []
    for dots, module, names in _RELATIVE_IMPORT.findall(text):
        base = folder
        for _ in range(len(dots) - 1):
            base = os.path.dirname(base)
        if module:
            base = os.path.join(base, *module.split('.'))
            if os.path.isfile(base + '.py'):
                found.append(base + '.py')
                continue
            found.append(os.path.join(base, '__init__.py'))
        # from . import a, b / from ..package import a, b: modules of a package
        for name in re.split(r'[,\s()]+', names):
            if name and name != 'as':
                found.append(os.path.join(base, name) + '.py')
    return [f for f in found if os.path.isfile(f)]


def _closure(path: str) -> list[str]:
    """`path` and every file of this package it imports, transitively, sorted."""
    seen, todo = set(), [os.path.abspath(path)]
    while todo:
        current = todo.pop()
        if current in seen:
            continue
        seen.add(current)
        todo.extend(os.path.abspath(f) for f in _imported_files(current))
    return sorted(seen)


def _stamp(files) -> tuple:
    stamps = []
    for name in files:
        try:
            stamps.append(os.stat(name).st_mtime_ns)
        except OSError:
            stamps.append(None)
    return tuple(stamps)


# path -> (files of its digest, their modification times, digest): recomputed when one of
# those files changes (a new import changes the importing file, so the closure is current)
_DIGESTS: dict = {}


def source_digest(path: str) -> str:
    """sha256 (hex) of the module at `path` and of every package module it imports."""
    path = os.path.abspath(path)
    memo = _DIGESTS.get(path)
    if memo is not None and _stamp(memo[0]) == memo[1]:
        return memo[2]
    files = _closure(path)
    stamp = _stamp(files)
    hasher = hashlib.sha256()
    for name in files:
        hasher.update(os.path.relpath(name, _PACKAGE_ROOT).encode())
        with open(name, 'rb') as handle:
            hasher.update(hashlib.sha256(handle.read()).digest())
    _DIGESTS[path] = (files, stamp, hasher.hexdigest())
    return _DIGESTS[path][2]


def _cache_dir(path: str) -> str:
    name = os.path.splitext(os.path.basename(path))[0]
    return os.path.join(cache_root(), f'{name}-{source_digest(path)[:24]}')


class SourceKeyedCacheLocator(caching._CacheLocator):
    """numba cache locator for this package's modules: the cache directory and the source
    stamp are the digest of the sources (`source_digest`), not the install path."""

    def __init__(self, py_func, py_file):
        self._py_file = py_file
        self._lineno = py_func.__code__.co_firstlineno
        self._digest = source_digest(py_file)
        self._cache_path = _cache_dir(py_file)

    def get_cache_path(self):
        return self._cache_path

    def get_source_stamp(self):
        return self._digest

    def get_disambiguator(self):
        return str(self._lineno)

    @classmethod
    def from_function(cls, py_func, py_file):
        path = os.path.abspath(py_file)
        if not (path.startswith(_PACKAGE_ROOT + os.sep) and os.path.isfile(path)):
            return None       # not ours: numba's own locators decide
        self = cls(py_func, path)
        try:
            self.ensure_cache_path()
        except OSError:
            return None       # not writable: numba's own locators (e.g. __pycache__)
        return self


def cache_is_warm(module_file: str) -> bool:
    """True if the cache directory of the module at `module_file` holds an index already (its
    kernels were compiled once for these sources; whether for this CPU numba decides)."""
    folder = _cache_dir(module_file)
    try:
        return any(f.endswith('.nbi') for f in os.listdir(folder))
    except OSError:
        return False


def _has_cached_index(dispatcher, module_file: str) -> bool:
    """The dispatcher's own cache index exists (numba internals; if they move, the
    module's cache directory decides)."""
    try:
        return os.path.exists(dispatcher._cache._cache_file._index_path)
    except AttributeError:
        return cache_is_warm(module_file)


@contextlib.contextmanager
def compile_notice(dispatcher, module_file: str, what: str, expected: str, stream=None):
    """Around the first call of a slow-to-compile kernel: if `dispatcher` has no compiled
    version in this process and its cache is cold, say on stderr that `what` compiles (and
    how long it is `expected` to take), with a progress line every NOTICE_PERIOD_S."""
    if dispatcher.signatures or _has_cached_index(dispatcher, module_file):
        yield
        return
    stream = stream or sys.stderr
    start = time.monotonic()
    print(f'cdpm_twin: compiling {what} (first use of this code on this machine: {expected};'
          f' cached for every later run in {cache_root()})', file=stream, flush=True)
    done = threading.Event()

    def progress():
        while not done.wait(NOTICE_PERIOD_S):
            print(f'cdpm_twin: still compiling {what} ({time.monotonic() - start:.0f} s)',
                  file=stream, flush=True)

    threading.Thread(target=progress, daemon=True).start()
    try:
        yield
    finally:
        done.set()
        print(f'cdpm_twin: {what} compiled in {time.monotonic() - start:.0f} s', file=stream,
              flush=True)


def _register() -> None:
    classes = caching.CacheImpl._locator_classes
    if SourceKeyedCacheLocator not in classes:
        classes.insert(0, SourceKeyedCacheLocator)


_register()
