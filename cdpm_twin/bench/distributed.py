"""`cdpm-twin bench distributed [--quick] [--json FILE] [--scheduler ADDRESS]`: the chunked
workspace sweep (cdpm_twin.studies) serial in this process against 1 and 2 local Dask
workers (or the workers of --scheduler), and the cost of one chunk on the cluster.

- poses/s of the same sweep (thesis manipulator, 0.5 m grid x 3 orientations x 9 strokes,
  202,419 poses; --quick: 1 m grid x 1 orientation x 5 strokes), chunks of
  DEFAULT_CHUNK_POSES; each cluster's workers first load the kernels and check one small
  sweep (excluded), and every run's counts are compared with the serial run's;
- chunk overhead: many one-position chunks (9 poses each) on the cluster: the workers' wall
  time per chunk (wall x workers / chunks) minus the time spent in check_chunk (measured on
  the worker): what Dask adds per chunk;
- poses/s in chunk: poses / time in check_chunk summed over the workers (below the serial
  figure when the workers share the cores with other processes).
Workers are processes x 1 thread; numba one thread each.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

from ..analyses import workspace as ws
from ..model.manipulator import thesis_manipulator
from ..model.safety import SafetyThresholds
from ..studies import dask_runner
from ..studies.sweep_chunks import DEFAULT_CHUNK_POSES, SweepSpec, run_serial
from .machine import machine_info

FIELDS = ('all_orientation_bits', 'orientations_passing', 'pose_counts', 'stroke_bits')


def _specs(quick: bool):
    manip = thesis_manipulator()
    thr = SafetyThresholds()
    if quick:
        grid, orientations, strokes = (ws.box_grid(ws.default_bounds(manip), 1.0),
                                       [(0, 0, 0)], ws.stroke_grid(manip, 5))
    else:
        grid, orientations, strokes = (ws.box_grid(ws.default_bounds(manip), 0.5),
                                       [(0, 0, 0), (0.1, 0, 0), (0, 0.1, 0)],
                                       ws.stroke_grid(manip, 9))
    main = SweepSpec(manip, thr, grid, orientations, strokes, label='bench')
    warm = SweepSpec(manip, thr, ws.box_grid(((4, 6), (4, 6), (4, 6)), 1.0), [(0, 0, 0)],
                     strokes, label='warm')
    small = SweepSpec(manip, thr, ws.box_grid(((0, 10), (0, 10), (2, 6)), 1.0),
                      [(0, 0, 0)], ws.stroke_grid(manip, 9), label='overhead')
    return main, warm, small


def _same(a, b) -> bool:
    return all(np.array_equal(getattr(a, f), getattr(b, f)) for f in FIELDS)


def _timed(function):
    start = time.perf_counter()
    value = function()
    return time.perf_counter() - start, value


def run(quick: bool, scheduler: str | None, chunk_poses: int) -> dict:
    main, warm, small = _specs(quick)
    one_chunk = len(small.strokes)              # one position x one orientation per chunk
    run_serial([warm], chunk_poses)             # kernels loaded in this process
    serial_s, (reference,) = _timed(lambda: run_serial([main], chunk_poses))
    small_serial_s, (small_reference,) = _timed(lambda: run_serial([small], one_chunk))
    n_chunks = -(-main.pose_count // chunk_poses)
    result = {'machine': machine_info(), 'poses': main.pose_count, 'chunk_poses': chunk_poses,
              'chunks': n_chunks, 'serial': {'seconds': serial_s,
                                             'poses_per_s': main.pose_count / serial_s},
              'clusters': []}
    small_chunks = small.position_count
    configurations = [(scheduler, None)] if scheduler else [(None, 1), (None, 2)]
    for address, workers in configurations:
        start_s, _ = 0.0, None
        t0 = time.perf_counter()
        with dask_runner.dask_client(address, workers) as client:
            start_s = time.perf_counter() - t0
            n_workers = len(client.scheduler_info()['workers'])
            dask_runner.warm_workers(client)        # every worker, not only the first
            dask_runner.run_sweeps([warm], client, chunk_poses)
            seconds, (maps,) = _timed(lambda: dask_runner.run_sweeps([main], client,
                                                                     chunk_poses))
            small_s, (small_maps,) = _timed(lambda: dask_runner.run_sweeps([small], client,
                                                                           one_chunk))
        # per chunk: the workers' wall time not spent in check_chunk
        overhead_ms = 1e3 * (small_s * n_workers - small_maps.compute_s) / small_chunks
        result['clusters'].append({
            'scheduler': address or 'LocalCluster', 'workers': n_workers,
            'start_s': start_s, 'seconds': seconds, 'poses_per_s': main.pose_count / seconds,
            'speed_up': serial_s / seconds, 'counts_equal_serial': _same(maps, reference),
            'worker_compute_s': maps.compute_s,
            'worker_poses_per_compute_s': main.pose_count / maps.compute_s,
            'overhead_chunks': small_chunks, 'overhead_chunk_poses': one_chunk,
            'chunk_overhead_ms': overhead_ms,
            'overhead_counts_equal_serial': _same(small_maps, small_reference),
            'overhead_share_at_default_chunk': overhead_ms * 1e-3 / (
                chunk_poses / (main.pose_count / serial_s))})
    # the machine is shared: the serial run again, after the clusters, shows the drift
    after_s, _ = _timed(lambda: run_serial([main], chunk_poses))
    result['serial_after'] = {'seconds': after_s, 'poses_per_s': main.pose_count / after_s}
    result['load_average_at_end'] = list(os.getloadavg())
    return result


def table(result: dict) -> str:
    m = result['machine']
    lines = [f"workspace sweep, {result['poses']:,} poses in {result['chunks']} chunks of "
             f"{result['chunk_poses']:,} (machine: {m.get('cpu_model')}, "
             f"{m.get('cpus_available')} cpus)",
             f"{'run':<26}{'poses/s':>12}{'speed-up':>10}{'wall s':>9}{'start s':>9}"
             f"{'chunk overhead':>16}{'poses/s in chunk':>18}{'counts = serial':>17}",
             f"{'serial (this process)':<26}{result['serial']['poses_per_s']:>12,.0f}"
             f"{1.0:>10.2f}{result['serial']['seconds']:>9.2f}{'':>9}{'':>16}"
             f"{result['serial']['poses_per_s']:>18,.0f}{'(reference)':>17}"]
    after = result['serial_after']
    for c in result['clusters']:
        name = f"{c['scheduler']} x {c['workers']}"
        lines.append(f"{name:<26}{c['poses_per_s']:>12,.0f}{c['speed_up']:>10.2f}"
                     f"{c['seconds']:>9.2f}{c['start_s']:>9.1f}"
                     f"{c['chunk_overhead_ms']:>13.1f} ms"
                     f"{c['worker_poses_per_compute_s']:>18,.0f}"
                     f"{str(c['counts_equal_serial'] and c['overhead_counts_equal_serial']):>17}")
    speed = result['serial']['seconds'] / after['seconds']
    lines.append(f"{'serial again, after':<26}{after['poses_per_s']:>12,.0f}"
                 f"{speed:>10.2f}{after['seconds']:>9.2f}")
    lines.append(f"load average at start {m.get('load_average_at_start')}, at end "
                 f"{[round(v, 2) for v in result['load_average_at_end']]}")
    return '\n'.join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog='cdpm-twin bench distributed', description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('--quick', action='store_true', help='a small sweep (smoke test)')
    p.add_argument('--json', metavar='FILE', help='write the results as JSON')
    p.add_argument('--scheduler', metavar='ADDRESS', default=None,
                   help='measure this cluster instead of 1 and 2 local workers')
    p.add_argument('--chunk-poses', type=int, default=DEFAULT_CHUNK_POSES)
    args = p.parse_args(argv)
    result = run(args.quick, args.scheduler, args.chunk_poses)
    print(table(result))
    if args.json:
        with open(args.json, 'w', encoding='utf-8') as stream:
            json.dump(result, stream, indent=1, default=str)
    return 0 if all(c['counts_equal_serial'] for c in result['clusters']) else 1


if __name__ == '__main__':
    sys.exit(main())
