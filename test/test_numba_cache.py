"""The source-keyed numba cache (cdpm_twin.kernels.numba_cache): what its key covers, and the
notice a slow kernel's first compile gives. That a colcon install in another prefix shares the
source tree's cache is shown in test_colcon_install.py."""
import os
import subprocess
import sys
import textwrap
import time

from cdpm_twin.kernels import fast_check, motion_kernel, numba_cache

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _write(path, text):
    path.write_text(textwrap.dedent(text))
    # a new mtime for every write, even within the file system's timestamp resolution
    stamp = time.time_ns() + 10**9 * (1 + len(list(path.parent.iterdir())))
    os.utime(path, ns=(stamp, stamp))


def test_digest_covers_the_modules_relative_imports_and_nothing_else(tmp_path):
    for name in ('kernel', 'helper', 'constants', 'unrelated'):
        _write(tmp_path / f'{name}.py', f'VALUE = "{name}"\n')
    _write(tmp_path / 'kernel.py', '''
        from .helper import VALUE
        from . import constants  # noqa
        ''')
    _write(tmp_path / 'helper.py', 'from .constants import VALUE\n')
    kernel = str(tmp_path / 'kernel.py')
    first = numba_cache.source_digest(kernel)
    _write(tmp_path / 'unrelated.py', 'VALUE = 2\n')
    assert numba_cache.source_digest(kernel) == first
    _write(tmp_path / 'constants.py', 'VALUE = 3\n')       # imported through helper
    second = numba_cache.source_digest(kernel)
    assert second != first
    _write(tmp_path / 'kernel.py', (tmp_path / 'kernel.py').read_text() + '# edited\n')
    assert numba_cache.source_digest(kernel) not in (first, second)


def test_digest_follows_imports_into_sibling_packages(tmp_path):
    """A kernel in one subpackage that imports the reference's modules from another
    (`from ..model.x import`, `from ..model import y`): an edit of those is a new digest, also
    within one process (the memo watches every file of the digest)."""
    for package in ('kernels', 'model'):
        (tmp_path / package).mkdir()
        _write(tmp_path / package / '__init__.py', '')
    _write(tmp_path / 'model' / 'tolerances.py', 'TOL = 1e-9\n')
    _write(tmp_path / 'model' / 'statics.py', 'X = 1\n')
    _write(tmp_path / 'kernels' / 'kernel.py', '''
        from ..model.tolerances import TOL
        from ..model import statics  # noqa
        ''')
    kernel = str(tmp_path / 'kernels' / 'kernel.py')
    seen = {os.path.relpath(p, tmp_path) for p in numba_cache._imported_files(kernel)}
    assert {os.path.join('model', 'tolerances.py'), os.path.join('model', 'statics.py')} <= seen
    first = numba_cache.source_digest(kernel)
    _write(tmp_path / 'model' / 'tolerances.py', 'TOL = 1e-10\n')
    second = numba_cache.source_digest(kernel)
    assert second != first
    _write(tmp_path / 'model' / 'statics.py', 'X = 2\n')
    assert numba_cache.source_digest(kernel) not in (first, second)


def test_the_kernels_dependencies_are_in_their_digest():
    """fast_check inlines segments' arithmetic and freezes statics' tolerances; motion inlines
    segments' kernel: an edit of any of them must give a new cache."""
    seen = {}
    for module in (fast_check, motion_kernel):
        todo, closure = [module.__file__], set()
        while todo:
            path = os.path.abspath(todo.pop())
            if path not in closure:
                closure.add(path)
                todo.extend(numba_cache._imported_files(path))
        seen[module.__name__] = {os.path.basename(p) for p in closure}
    assert {'statics.py', 'segments.py', 'collision.py'} <= seen['cdpm_twin.kernels.fast_check']
    assert 'segments.py' in seen['cdpm_twin.kernels.motion_kernel']


def test_kernels_are_cached_outside_the_source_tree():
    locator = fast_check.check_one._cache._impl.locator
    assert isinstance(locator, numba_cache.SourceKeyedCacheLocator)
    assert locator.get_cache_path().startswith(numba_cache.cache_root())
    # by path components: a cache folder named like the clone plus a suffix is outside it
    path = locator.get_cache_path()
    assert os.path.commonpath([path, REPO_ROOT]) != REPO_ROOT, path


NOTICE_SCRIPT = '''
import io, sys
import numba
sys.path.insert(0, {folder!r})
from cdpm_twin.kernels.numba_cache import compile_notice
import slow_kernel
stream = io.StringIO()
with compile_notice(slow_kernel.twice, slow_kernel.__file__, 'the test kernel',
                    'a moment', stream=stream):
    assert slow_kernel.twice(2.0) == 4.0
print(stream.getvalue(), end='')
'''


def test_first_compile_is_announced_and_a_cached_load_is_not(tmp_path):
    (tmp_path / 'slow_kernel.py').write_text(
        'import numba\n\n\n@numba.njit(cache=True)\ndef twice(x):\n    return 2.0 * x\n')
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / 'cache'),
               PYTHONPATH=os.pathsep.join([REPO_ROOT, os.environ.get('PYTHONPATH', '')]))
    script = NOTICE_SCRIPT.format(folder=str(tmp_path))

    def run():
        return subprocess.run([sys.executable, '-c', script], env=env, capture_output=True,
                              text=True, timeout=120, check=True).stdout

    first = run()
    assert 'compiling the test kernel (first use of this code on this machine: a moment' \
        in first, first
    assert 'the test kernel compiled in' in first
    assert run() == ''        # loaded from the cache: nothing to announce
