"""`cdpm-twin workspace`: the workspace with a fixed and with an adjustable stroke s23.

Sweeps a grid of positions of O2 (m, world frame CS1) at one or more orientations, at every
stroke of a grid over [stroke_min, stroke_max], evaluates each safety criterion separately
and together (`cdpm_twin.analyses.workspace`), and states from its own numbers:

1. below the plane of the lowest frame points (z = 4 m for the thesis manipulator): how far
   down a vertical line through the frame's centre (x = y = 5 m) each fixed stroke and the
   adjustable platform stay collision-free and force-closed (bisection), and the volume of
   the region below the plane that each reaches (thesis section 4.2.1);
2. the reachable rotation about x at a point ((5, 5, 5) m for the thesis manipulator) as a
   function of s23: the first-collision angle in both directions, by bisection to 1e-6 rad,
   with the step of the thesis's simulations c/d (pi/800 rad) it falls in (section 4.2.2);
3. the volume ratio adjustable / best fixed stroke of each constant-orientation workspace;
4. with --total-orientation SET: the total orientation workspace, the positions where every
   orientation of SET is safe (per criterion), at each fixed stroke, with one stroke for all
   orientations, and with a stroke that may differ per orientation.

The sweeps run in chunks on Dask (cdpm_twin.studies): by default on a local cluster of worker
processes started for the run (--workers, default one per core up to 2), on a running
cluster with --scheduler tcp://HOST:8786, or in this process with --workers 0. Every count
is the same either way.

Writes into --out (default out/workspace): workspace.npz (every flag), volumes.csv,
summary.json, summary.txt, total_orientation.json/.csv/.npz (with --total-orientation) and the
plots (slices_xz_*.png, slices_xy_*.png, phi_x_range.png, volumes.png). A progress bar (and
the dashboard's address, if the cluster serves one) goes to stderr.
The statements and the JSON summary are made in `workspace_summary`, the plots in
`workspace_plots`.
"""
from __future__ import annotations

import argparse
import contextlib
import csv
import json
import os
import sys
import time

import numpy as np

from ..analyses import workspace as ws
from ..model.manipulator import load_manipulator, package_share_path
from ..model.safety import load_thresholds
from ..studies import dask_runner
from ..studies.orientation_sets import parse_orientation_set
from ..studies.sweep_chunks import DEFAULT_CHUNK_POSES, SweepSpec
from .workspace_plots import plot_workspace
from .workspace_summary import summarise


QUICK = {'resolution': 1.0, 'strokes': 5, 'phi_strokes': 5, 'column_step': 0.05,
         'phi_step': 0.01}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog='cdpm-twin workspace', description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('--manipulator', help='manipulator parameter file (default: thesis)')
    p.add_argument('--safety-params', help='safety thresholds file '
                   '(default: params/safety_monitor.yaml)')
    p.add_argument('--resolution', type=float, default=None,
                   help='grid spacing, m (default 0.25; --quick: 1.0)')
    p.add_argument('--bounds', type=float, nargs=6, default=None,
                   metavar=('XMIN', 'XMAX', 'YMIN', 'YMAX', 'ZMIN', 'ZMAX'),
                   help="box of O2's positions, m (default: the frame points' x-y extent, "
                        'z from min(0, lowest frame point) to the highest)')
    p.add_argument('--orientations', nargs='+', default=['0,0,0'], metavar='PHX,PHY,PHZ',
                   help="orientations to sweep, rad, e.g. 0,0,0 pi/16,0,0 (default 0,0,0)")
    p.add_argument('--strokes', type=int, default=None,
                   help='strokes of the grid over [stroke_min, stroke_max] (default 9; '
                        '--quick: 5)')
    p.add_argument('--phi-strokes', type=int, default=None,
                   help='strokes at which the rotation range is measured (default 21; '
                        '--quick: 5)')
    p.add_argument('--rotation-point', type=float, nargs=3, default=None,
                   metavar=('X', 'Y', 'Z'),
                   help='where the rotation about x is measured, m (default: the frame '
                        "centre in x-y, a quarter of the way from the lowest to the highest "
                        'frame level: (5, 5, 5) for the thesis manipulator)')
    p.add_argument('--out', default=os.path.join('out', 'workspace'), help='output folder')
    p.add_argument('--json', action='store_true', help='print the summary as JSON on stdout')
    p.add_argument('--quick', action='store_true', help='coarse grids (tests, CI)')
    p.add_argument('--no-plots', action='store_true')
    p.add_argument('--no-progress', action='store_true', help='no progress line on stderr')
    add_cluster_arguments(p)
    p.add_argument('--total-orientation', metavar='SET', default=None,
                   help='also the total orientation workspace of an orientation set: '
                        'grid:PHX_MAX,PHY_MAX,PHZ_MAX,COUNT or '
                        'cone:TILT_MAX,TILT_COUNT,AZIMUTH_COUNT,PHZ_MAX,PHZ_COUNT (rad)')
    return p


def add_cluster_arguments(p: argparse.ArgumentParser) -> None:
    """--scheduler, --workers, --chunk-poses, --kernel (shared with `cdpm-twin design`)."""
    p.add_argument('--scheduler', metavar='ADDRESS', default=None,
                   help='run on this Dask cluster, e.g. tcp://host:8786 (default: a local '
                        'cluster started for the run)')
    p.add_argument('--workers', type=int, default=None,
                   help='worker processes of the local cluster (default: one per core, at '
                        'most 2); 0: no cluster, every chunk in this process')
    p.add_argument('--chunk-poses', type=int, default=DEFAULT_CHUNK_POSES,
                   help=f'poses per chunk (default {DEFAULT_CHUNK_POSES})')
    p.add_argument('--kernel', choices=('per_pose', 'simd'), default='per_pose',
                   help="compiled check of a chunk (default per_pose; simd compiles for "
                        'minutes on first use)')


@contextlib.contextmanager
def cluster_from_arguments(args, stream=None):
    """The Dask client the arguments ask for (None: serial in this process); says where the
    run goes on stderr."""
    stream = stream or sys.stderr
    if args.scheduler is None and args.workers == 0:
        yield None
        return
    if args.workers is not None and args.workers < 0:
        raise ValueError(f'--workers: must be >= 0, got {args.workers}')
    with dask_runner.dask_client(args.scheduler, args.workers) as client:
        workers = len(client.scheduler_info().get('workers', {}))
        where = args.scheduler or 'a local cluster'
        link = dask_runner.dashboard_link(client)
        stream.write(f'dask: {where}, {workers} workers'
                     + (f', dashboard {link}' if link else '') + '\n')
        yield client


def _setting(args, name: str, default):
    value = getattr(args, name, None)
    if value is not None:
        return value
    return QUICK[name] if args.quick and name in QUICK else default


def analyse(manipulator, thresholds, args, progress=None, client=None) -> dict:
    """Run every part of the analysis; returns everything needed for the outputs. The sweeps
    run on `client`'s Dask cluster (None: in this process)."""
    resolution = _setting(args, 'resolution', 0.25)
    n_strokes = _setting(args, 'strokes', 9)
    n_phi = _setting(args, 'phi_strokes', 21)
    column_step = _setting(args, 'column_step', 0.01)
    phi_step = _setting(args, 'phi_step', 0.0025)
    bounds = (tuple(zip(args.bounds[0::2], args.bounds[1::2])) if args.bounds
              else ws.default_bounds(manipulator))
    grid = ws.box_grid(bounds, resolution)
    orientations = np.array([ws.parse_orientation(o) for o in args.orientations])
    strokes = ws.stroke_grid(manipulator, n_strokes)
    levels = ws.frame_levels(manipulator)
    (x0, x1), (y0, y1), (z0, z1) = grid.bounds
    centre = ((x0 + x1) / 2, (y0 + y1) / 2)

    specs = [SweepSpec(manipulator, thresholds, grid, orientations, strokes, label='workspace')]
    total_set = None
    if args.total_orientation:
        total_set = parse_orientation_set(args.total_orientation)
        specs.append(SweepSpec(manipulator, thresholds, grid, total_set, strokes,
                               per_orientation_maps=False, label='total orientation'))
    maps = dask_runner.run_sweeps(specs, client, args.chunk_poses, args.kernel, progress)
    sweep = maps[0].workspace_sweep()
    volumes = sweep.volumes()
    z_plane = float(levels[0])
    below = (z0, z_plane) if z_plane > z0 else None
    volumes_below = sweep.volumes(below) if below else None

    column = None
    if below:
        column = ws.column_reach(manipulator, centre[0], centre[1], z_plane, z0, strokes,
                                 step=column_step, thresholds=thresholds)
    if args.rotation_point is not None:
        point = tuple(args.rotation_point)
    else:
        z_rot = (levels[0] + (levels[-1] - levels[0]) / 4 if len(levels) > 1
                 else (z0 + z1) / 2)
        point = (centre[0], centre[1], float(z_rot))
    phi_strokes = ws.stroke_grid(manipulator, n_phi)
    rotation = ws.rotation_range(manipulator, point, phi_strokes, 'x', step=phi_step,
                                 thresholds=thresholds)
    return {'grid': grid, 'orientations': orientations, 'strokes': strokes, 'levels': levels,
            'sweep': sweep, 'volumes': volumes, 'below': below, 'volumes_below': volumes_below,
            'column': column, 'rotation': rotation, 'z_plane': z_plane, 'centre': centre,
            'total': maps[1] if total_set is not None else None,
            'settings': {'resolution_m': resolution, 'strokes': int(len(strokes)),
                         'phi_strokes': int(len(phi_strokes)), 'column_step_m': column_step,
                         'phi_scan_step_rad': phi_step, 'bisection_tolerance': 1e-6,
                         'bounds_m': [list(b) for b in grid.bounds]}}


def write_total_orientation(out_dir: str, maps) -> dict:
    """total_orientation.csv (one row per criterion and configuration), .npz (the maps)."""
    files = {'total_orientation_csv': os.path.join(out_dir, 'total_orientation.csv'),
             'total_orientation_npz': os.path.join(out_dir, 'total_orientation.npz')}
    volumes = maps.total_orientation_volumes()
    strokes = maps.spec.strokes
    with open(files['total_orientation_csv'], 'w', newline='', encoding='utf-8') as stream:
        writer = csv.writer(stream)
        writer.writerow(['criterion', 'configuration', 's23_m', 'volume_m3', 'fraction',
                         'nodes'])
        for c, v in volumes.items():
            for k, s in enumerate(strokes):
                writer.writerow([c, 'fixed', repr(float(s)), repr(float(v['fixed_m3'][k])),
                                 repr(float(v['fixed_m3'][k] / v['box_m3'])),
                                 v['fixed_nodes'][k]])
            writer.writerow([c, 'one_stroke_for_all', '', repr(v['one_stroke_m3']),
                             repr(v['one_stroke_m3'] / v['box_m3']), v['one_stroke_nodes']])
            writer.writerow([c, 'stroke_per_orientation', '', repr(v['adjustable_m3']),
                             repr(v['adjustable_m3'] / v['box_m3']), v['adjustable_nodes']])
    grid = maps.spec.grid
    arrays = {'x_m': grid.x, 'y_m': grid.y, 'z_m': grid.z, 'strokes_m': strokes,
              'orientations_rad': maps.spec.orientations}
    for c in ws.WORKSPACE_CRITERIA:
        i = ws.WORKSPACE_CRITERIA.index(c)
        arrays[f'all_orientation_stroke_bits_{c}'] = maps.all_orientation_bits[i].reshape(
            grid.shape)
        arrays[f'orientations_passing_{c}'] = maps.orientations_passing[i].reshape(grid.shape)
    np.savez_compressed(files['total_orientation_npz'], **arrays)
    return files


def write_npz(path: str, result: dict) -> None:
    sweep, rot = result['sweep'], result['rotation']
    arrays = {'x_m': sweep.grid.x, 'y_m': sweep.grid.y, 'z_m': sweep.grid.z,
              'strokes_m': sweep.strokes, 'orientations_rad': sweep.orientations,
              'best_stroke_m': sweep.best_stroke(),
              'node_weights': sweep.grid.weights(),
              'cell_volume_m3': np.array(sweep.grid.cell_volume_m3),
              'rotation_point_m': np.array(rot.point_m), 'rotation_strokes_m': rot.strokes}
    for c in ws.WORKSPACE_CRITERIA:
        arrays[f'flags_{c}'] = sweep.flags[c]
    for c in rot.positive:
        arrays[f'rotation_plus_first_fail_{c}_rad'] = rot.positive[c].first_fail
        arrays[f'rotation_minus_first_fail_{c}_rad'] = -rot.negative[c].first_fail
    column = result['column']
    if column is not None:
        for c in column.lowest:
            arrays[f'column_lowest_fail_{c}_z_m'] = column.lowest[c]
            arrays[f'column_flags_{c}'] = column.flags[c]
        arrays['column_z_m'] = column.z_samples
    np.savez_compressed(path, **arrays)


def write_volumes_csv(path: str, result: dict) -> None:
    """One row per (orientation, region, criterion, configuration)."""
    strokes = result['strokes']
    regions = [('box', result['volumes'])]
    if result['volumes_below']:
        regions.append((f"below_z_{result['z_plane']:g}", result['volumes_below']))
    with open(path, 'w', newline='', encoding='utf-8') as stream:
        writer = csv.writer(stream)
        writer.writerow(['orientation', 'phi_x_rad', 'phi_y_rad', 'phi_z_rad', 'region',
                         'criterion', 'configuration', 's23_m', 'volume_m3', 'fraction'])
        for o, phi in enumerate(result['orientations']):
            for region, vol in regions:
                for c in ws.WORKSPACE_CRITERIA:
                    v = vol[c]
                    base = [o, *(repr(float(a)) for a in phi), region, c]
                    for k, s in enumerate(strokes):
                        writer.writerow(base + ['fixed', repr(float(s)),
                                                repr(float(v['fixed_m3'][o, k])),
                                                repr(float(v['fixed_m3'][o, k] / v['box_m3']))])
                    writer.writerow(base + ['best_fixed', repr(float(v['best_fixed_stroke_m'][o])),
                                            repr(float(v['best_fixed_m3'][o])),
                                            repr(float(v['best_fixed_m3'][o] / v['box_m3']))])
                    writer.writerow(base + ['adjustable', '',
                                            repr(float(v['adjustable_m3'][o])),
                                            repr(float(v['adjustable_m3'][o] / v['box_m3']))])


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ['--']:      # `cdpm-twin workspace -- --quick`: the dispatcher's separator
        argv = argv[1:]
    args = build_parser().parse_args(argv)
    try:
        manipulator = load_manipulator(args.manipulator or package_share_path(
            'params', 'thesis_manipulator.yaml'))
        thresholds = load_thresholds(args.safety_params or package_share_path(
            'params', 'safety_monitor.yaml'))
        started = time.monotonic()
        with cluster_from_arguments(args) as client:
            result = analyse(manipulator, thresholds, args, client=client,
                             progress=dask_runner.ProgressBar('workspace sweep',
                                                              not args.no_progress))
        summary = summarise(manipulator, result)
        os.makedirs(args.out, exist_ok=True)
        files = {'npz': os.path.join(args.out, 'workspace.npz'),
                 'volumes_csv': os.path.join(args.out, 'volumes.csv'),
                 'summary_json': os.path.join(args.out, 'summary.json'),
                 'summary_txt': os.path.join(args.out, 'summary.txt')}
        write_npz(files['npz'], result)
        write_volumes_csv(files['volumes_csv'], result)
        if result['total'] is not None:
            files.update(write_total_orientation(args.out, result['total']))
        if not args.no_plots:
            files.update(plot_workspace(manipulator, result, args.out))
        summary['files'] = files
        summary['wall_seconds'] = time.monotonic() - started
        text = '\n'.join(summary['statements']) + '\n'
        with open(files['summary_txt'], 'w', encoding='utf-8') as stream:
            stream.write(text)
        with open(files['summary_json'], 'w', encoding='utf-8') as stream:
            json.dump(summary, stream, indent=2)
    except (ValueError, OSError, TimeoutError) as error:
        print(f'cdpm-twin workspace: error: {error}', file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(summary))
    else:
        print(text, end='')
        print(f"wrote {args.out}/ ({summary['wall_seconds']:.0f} s)")
    return 0


if __name__ == '__main__':
    sys.exit(main())
