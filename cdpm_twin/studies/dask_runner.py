"""Sweeps on Dask (`dask.distributed`): a local cluster of worker processes by default, or
any running cluster by its scheduler address.

`dask_client(scheduler=None, workers=2)` yields a `distributed.Client` (and closes what it
started); `run_sweeps(specs, client)` submits every chunk of every spec
(`sweep_chunks.plan_chunks`), reduces the results as they arrive (`SweepReduction`: only
the per-position maps and counts travel, never per-pose rows) and returns one `SweepMaps`
per spec, equal count for count to `sweep_chunks.run_serial`. A worker lost mid-run costs
only time: its chunks' futures are still wanted, so the scheduler runs them again elsewhere
(or on the nanny's replacement process).

Workers of a cluster of many machines need this package (same version: the chunks are
pickled by reference to `cdpm_twin.studies.sweep_chunks.check_chunk`) and a warm numba cache
(`python -m cdpm_twin.tools.warm_up`), or each compiles the kernels on its first chunk.
"""
from __future__ import annotations

import contextlib
import logging
import os
import sys
import time

from .sweep_chunks import (DEFAULT_CHUNK_POSES, SweepMaps, SweepReduction, check_chunk,
                           plan_chunks, run_serial)

DEFAULT_LOCAL_WORKERS = 2


def default_worker_count() -> int:
    """Local worker processes: one per core, at most DEFAULT_LOCAL_WORKERS (a shared
    2-core machine)."""
    return max(1, min(DEFAULT_LOCAL_WORKERS, os.cpu_count() or 1))


@contextlib.contextmanager
def dask_client(scheduler: str | None = None, workers: int | None = None):
    """A Client of the cluster at `scheduler` (e.g. 'tcp://host:8786'), or of a new
    LocalCluster of `workers` processes x 1 thread (with a nanny each, which restarts a
    worker that dies), closed on exit; its HTTP service (the dashboard when bokeh is
    installed) on a random port."""
    from distributed import Client, LocalCluster
    if scheduler:
        client = Client(scheduler, timeout='30s')
        try:
            yield client
        finally:
            client.close()
        return
    workers = default_worker_count() if workers is None else int(workers)
    if workers < 1:
        raise ValueError(f'workers: a local cluster needs >= 1, got {workers}')
    # the HTTP service on a random port: 8787 may be taken on a shared machine
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                           dashboard_address=':0', silence_logs=logging.ERROR)
    try:
        client = Client(cluster)
        try:
            yield client
        finally:
            client.close()
    finally:
        cluster.close()


def dashboard_link(client) -> str | None:
    """The cluster's dashboard address, or None when it serves none (the scheduler's HTTP
    service without bokeh serves no dashboard pages)."""
    try:
        services = client.scheduler_info().get('services', {})
        has_bokeh = client.run_on_scheduler(_has_bokeh)
    except Exception:       # noqa: BLE001  (informational only)
        return None
    return client.dashboard_link if 'dashboard' in services and has_bokeh else None


def _has_bokeh() -> bool:
    import importlib.util
    return importlib.util.find_spec('bokeh') is not None


def warm_workers(client) -> dict:
    """Load the compiled kernels on every worker now (from the numba cache; compiled there if
    cold), so that timing excludes it; {worker address: seconds}."""
    return client.run(_warm_kernels)


def _warm_kernels() -> float:
    import numpy as np

    from ..kernels.fast_checker import FastChecker
    from ..model.manipulator import thesis_manipulator
    started = time.perf_counter()
    FastChecker(thesis_manipulator()).check_rows(np.array([[5.0, 5.0, 4.5, 0, 0, 0, 3.0]]))
    return time.perf_counter() - started


class ProgressBar:
    """A bar on stderr, rewritten in place on a terminal; one line per 10 % otherwise."""

    def __init__(self, label: str, enabled: bool = True, stream=None, width: int = 30):
        self.label, self.enabled, self.width = label, enabled, width
        self.stream = stream or sys.stderr
        self.tty = hasattr(self.stream, 'isatty') and self.stream.isatty()
        self.started = time.monotonic()
        self.last_time, self.last_decile = 0.0, -1

    def __call__(self, done: int, total: int) -> None:
        if not self.enabled or total <= 0:
            return
        now = time.monotonic()
        elapsed = now - self.started
        fraction = done / total
        filled = int(round(self.width * fraction))
        rate = done / elapsed if elapsed > 0 else 0.0
        left = (total - done) / rate if rate > 0 else float('nan')
        text = (f"{self.label} [{'#' * filled}{'.' * (self.width - filled)}] "
                f'{100 * fraction:5.1f} % {done:,}/{total:,} poses, {rate:,.0f} poses/s, '
                f'~{left:.0f} s left')
        if self.tty:
            if now - self.last_time >= 0.25 or done == total:
                self.stream.write('\r' + text + ('\n' if done == total else ''))
                self.stream.flush()
                self.last_time = now
        elif int(10 * fraction) != self.last_decile or done == total:
            self.last_decile = int(10 * fraction)
            self.stream.write(text + '\n')
            self.stream.flush()


def run_sweeps(specs, client=None, chunk_poses: int = DEFAULT_CHUNK_POSES,
               kernel: str = 'per_pose', progress=None) -> list[SweepMaps]:
    """Every chunk of every spec on the cluster of `client` (None: `run_serial` in this
    process); results reduced as they complete. progress(done_poses, total_poses) after each
    chunk."""
    specs = list(specs)
    if client is None:
        return run_serial(specs, chunk_poses, kernel, progress)
    from distributed import as_completed
    started = time.monotonic()
    reductions = [SweepReduction(spec) for spec in specs]
    total = sum(spec.pose_count for spec in specs)
    futures, meta = [], {}
    for index, spec in enumerate(specs):
        for n, chunk in enumerate(plan_chunks(spec, chunk_poses)):
            # explicit keys: Dask need not hash the spec; pure=False: each chunk is one task
            future = client.submit(check_chunk, spec, chunk, kernel, pure=False,
                                   key=f'cdpm-chunk-{spec.key}-{n}')
            futures.append(future)
            meta[future.key] = (index, chunk)
    done = 0
    for future, result in as_completed(futures, with_results=True):
        index, chunk = meta[future.key]
        reductions[index].add(result)
        done += chunk.pose_count(len(specs[index].strokes))
        if progress is not None:
            progress(done, total)
    del futures
    seconds = time.monotonic() - started
    return [r.finish(seconds) for r in reductions]
