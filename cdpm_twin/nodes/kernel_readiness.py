"""A node's numba kernels: loaded from the cache before the node works, or compiled while it runs.

With the kernels in the cache (`kernels.numba_cache`: keyed on the sources, so any clone or
install of the same code shares it) loading takes about a second and happens in the node's
constructor: the node is ready when it appears. With a cold cache (first start of these
sources on a machine) the compile takes about a minute; the node then comes up at once,
compiles in a background thread, says so in its log (with a progress line every
PROGRESS_PERIOD_S) and on /diagnostics, and the caller answers every command that needs the
kernels with `not_ready_reason()` instead of silence.
"""
from __future__ import annotations

import threading
import time
from typing import Callable, Iterable

from ..kernels.numba_cache import cache_is_warm

PROGRESS_PERIOD_S = 10.0
# what a cold compile of the nodes' kernels takes on the 2-core reference machine (benchmark
# page); only quoted in the log so that an operator knows how long to wait
EXPECTED_COLD_COMPILE_S = '40-90 s'


class KernelReadiness:
    """Runs `warm_up()` (compile or load every kernel the node uses) once; `ready` when done.

    kernel_modules: the files of the modules whose cache decides whether to load in the
    constructor (all warm) or to compile in the background. log: e.g. node.get_logger()."""

    def __init__(self, warm_up: Callable[[], None], kernel_modules: Iterable[str], log):
        self._warm_up = warm_up
        self._log = log
        self._done = threading.Event()
        self.error: BaseException | None = None
        self.started = time.monotonic()
        self.elapsed_s: float | None = None
        self.cached = all(cache_is_warm(m) for m in kernel_modules)
        if self.cached:
            self._run()
            return
        log.warning(f'compiling numba kernels (first start of this code on this machine, '
                    f'about {EXPECTED_COLD_COMPILE_S}; cached for every later start): '
                    'nothing is approved until they are ready')
        threading.Thread(target=self._run, name='kernel-compile', daemon=True).start()
        threading.Thread(target=self._progress, name='kernel-progress', daemon=True).start()

    def _run(self) -> None:
        try:
            self._warm_up()
        except Exception as error:  # noqa: BLE001 - reported, and the node stays not ready
            self.error = error
            self._log.error(f'numba kernels failed to compile: {type(error).__name__}: '
                            f'{error}; every command is refused')
        self.elapsed_s = time.monotonic() - self.started
        self._done.set()
        if self.error is None:
            how = 'loaded from the cache' if self.cached else 'compiled'
            self._log.info(f'numba kernels {how} in {self.elapsed_s:.1f} s: ready')

    def _progress(self) -> None:
        while not self._done.wait(PROGRESS_PERIOD_S):
            self._log.info(f'still compiling numba kernels ({self.age_s():.0f} s so far)')

    def age_s(self) -> float:
        return time.monotonic() - self.started

    @property
    def ready(self) -> bool:
        return self._done.is_set() and self.error is None

    @property
    def state(self) -> str:
        """'ready', 'compiling' or 'failed'."""
        if not self._done.is_set():
            return 'compiling'
        return 'ready' if self.error is None else 'failed'

    def message(self) -> str:
        state = self.state
        if state == 'compiling':
            return (f'compiling numba kernels ({self.age_s():.0f} s so far, about '
                    f'{EXPECTED_COLD_COMPILE_S} in all): not ready')
        if state == 'failed':
            return f'numba kernels failed: {type(self.error).__name__}: {self.error}'
        return 'kernels ready'

    def values(self) -> dict:
        return {'state': self.state, 'from_cache': self.cached,
                'elapsed_s': '' if self.elapsed_s is None else round(self.elapsed_s, 3)}

    def not_ready_reason(self) -> dict:
        """A veto reason (criterion 'not_ready') for a command that came before the kernels."""
        return {'criterion': 'not_ready', 'message': self.message(),
                'figures': {'kernel_state': self.state, 'age_s': round(self.age_s(), 3)}}
