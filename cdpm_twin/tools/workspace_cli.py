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
"""
from __future__ import annotations

import argparse
import contextlib
import csv
import json
import math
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

# The thesis's simulations c/d sample phi_x at (k - 1) pi / 800, k = 1..101 (doc/design.md §9).
THESIS_PHI_STEP_RAD = math.pi / 800
# Published first-collision angles (thesis eqs. 4.2.11, 4.2.12), rad, and their steps.
THESIS_FIRST_COLLISION = {'s23_max': (0.10603, 28), 's23_min': (0.27489, 71)}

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


def thesis_step(angle: float) -> int:
    """The 1-based step of simulations c/d (phi_x = (k - 1) pi / 800) that is the first sampled
    angle at or past `angle` (rad)."""
    return int(math.ceil(angle / THESIS_PHI_STEP_RAD - 1e-12)) + 1


def _fmt(value: float, digits: int = 4) -> str:
    return f'{value:.{digits}f}' if math.isfinite(value) else str(value)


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


def _volume_entry(vol: dict, criterion: str, o: int, strokes: np.ndarray) -> dict:
    v = vol[criterion]
    return {'fixed_m3': {f'{s:.4g}': float(x) for s, x in zip(strokes, v['fixed_m3'][o])},
            'adjustable_m3': float(v['adjustable_m3'][o]),
            'best_fixed_m3': float(v['best_fixed_m3'][o]),
            'best_fixed_stroke_m': float(v['best_fixed_stroke_m'][o]),
            'ratio_adjustable_to_best_fixed': float(v['ratio_adjustable_to_best_fixed'][o]),
            'adjustable_fraction': float(v['adjustable_m3'][o] / v['box_m3']),
            'box_m3': float(v['box_m3'])}


def summarise(manipulator, result: dict) -> dict:
    """The JSON summary and the statements, from the analysis's own numbers."""
    strokes = result['strokes']
    s_lo, s_hi = float(strokes[0]), float(strokes[-1])
    sweep = result['sweep']
    statements = []
    summary = {'manipulator': manipulator.name, 'settings': result['settings'],
               'stroke_range_m': [manipulator.stroke_min_m, manipulator.stroke_max_m],
               'strokes_m': strokes.tolist(), 'frame_levels_m': result['levels'].tolist(),
               'sweep_seconds': sweep.seconds, 'sweep_poses': int(sweep.flags['safe'].size),
               'orientations': []}
    for o, phi in enumerate(result['orientations']):
        entry = {'orientation_rad': phi.tolist(),
                 'volumes': {c: _volume_entry(result['volumes'], c, o, strokes)
                             for c in ws.WORKSPACE_CRITERIA}}
        if result['volumes_below']:
            entry['volumes_below_plane'] = {
                c: _volume_entry(result['volumes_below'], c, o, strokes)
                for c in ws.WORKSPACE_CRITERIA}
        summary['orientations'].append(entry)

    # 1. below the lowest frame plane
    column = result['column']
    z_plane = result['z_plane']
    if column is not None:
        crit = 'collision_free_force_closed'
        lowest = column.lowest[crit]
        reach = {f'{s:.4g}': {'lowest_failure_z_m': float(z), 'lowest_ok_z_m': float(zo),
                              'failed': f}
                 for s, z, zo, f in zip(strokes, lowest, column.lowest_ok[crit],
                                        column.failed_criteria[crit])}
        best = int(np.argmin(column.lowest_ok[crit]))
        depth = z_plane - column.z_bottom_m
        frac = {f'{s:.4g}': float((z_plane - zo) / depth)
                for s, zo in zip(strokes, column.lowest_ok[crit])}
        adj_low = float(column.lowest_ok[crit][best])
        adj_frac = (z_plane - adj_low) / depth
        # every sampled z of the line, below the plane: which strokes work there
        below_line = column.z_samples < z_plane - 1e-12
        line_flags = column.flags[crit][below_line]
        summary['column'] = {
            'x_m': column.x_m, 'y_m': column.y_m, 'z_from_m': z_plane,
            'z_to_m': column.z_bottom_m, 'criterion': crit, 'per_stroke': reach,
            'fraction_of_line_per_stroke': frac,
            'adjustable_lowest_ok_z_m': adj_low, 'adjustable_stroke_there_m': float(strokes[best]),
            'adjustable_fraction_of_line': float(adj_frac),
            'sampled_fraction_fixed_min': float(np.mean(line_flags[:, 0])),
            'sampled_fraction_adjustable': float(np.mean(np.any(line_flags, axis=1))),
            'sample_step_m': float(column.z_samples[0] - column.z_samples[1])
            if len(column.z_samples) > 1 else 0.0}
        lo_key = f'{s_lo:.4g}'
        text = (f'Below the lowest frame points (z = {z_plane:g} m), on the line x = '
                f'{column.x_m:g} m, y = {column.y_m:g} m (orientation 0): with s23 = {s_lo:g} m '
                f'the platform is collision-free and force-closed only down to z = '
                f'{_fmt(column.lowest_ok[crit][0], 6)} m (fails at z = {_fmt(lowest[0], 6)} m: '
                f"{', '.join(column.failed_criteria[crit][0]) or 'never'}), i.e. "
                f'{100 * frac[lo_key]:.1f} % of the line from z = {column.z_bottom_m:g} to '
                f'{z_plane:g} m; with the adjustable platform (some s23 in [{s_lo:g}, {s_hi:g}] '
                f'm) down to z = {_fmt(adj_low, 6)} m (with s23 = {strokes[best]:g} m), '
                f'{100 * adj_frac:.1f} % of the line (sampled every '
                f"{summary['column']['sample_step_m']:g} m: "
                f"{100 * summary['column']['sampled_fraction_adjustable']:.1f} % against "
                f"{100 * summary['column']['sampled_fraction_fixed_min']:.1f} %).")
        statements.append(text)
        vb = result['volumes_below']
        for o, phi in enumerate(result['orientations']):
            if np.any(phi != 0):
                continue
            for c in ('collision_free_force_closed', 'safe'):
                v = vb[c]
                fixed = v['fixed_m3'][o]
                statements.append(
                    f"Region below z = {z_plane:g} m ({v['box_m3']:g} m^3 of the box), "
                    f"orientation 0, {c.replace('_', ' ')}: adjustable {v['adjustable_m3'][o]:.2f}"
                    f" m^3 ({100 * v['adjustable_m3'][o] / v['box_m3']:.1f} %); s23 = {s_lo:g} m: "
                    f'{fixed[0]:.2f} m^3 ({100 * fixed[0] / v["box_m3"]:.1f} %); s23 = {s_hi:g} '
                    f'm: {fixed[-1]:.2f} m^3; best fixed s23 = {v["best_fixed_stroke_m"][o]:g} '
                    f'm: {v["best_fixed_m3"][o]:.2f} m^3 (ratio adjustable / best fixed '
                    f'{v["ratio_adjustable_to_best_fixed"][o]:.3f}).')

    # 2. rotation about x
    rot = result['rotation']
    per_stroke = []
    for i, s in enumerate(rot.strokes):
        row = {'s23_m': float(s)}
        for c in rot.positive:
            pos, neg = rot.positive[c], rot.negative[c]
            row[c] = {'plus_first_fail_rad': float(pos.first_fail[i]),
                      'plus_last_ok_rad': float(pos.last_ok[i]),
                      'minus_first_fail_rad': -float(neg.first_fail[i]),
                      'minus_last_ok_rad': -float(neg.last_ok[i]),
                      'plus_failed': pos.failed_criteria[i],
                      'minus_failed': neg.failed_criteria[i]}
        per_stroke.append(row)
    cf = rot.positive['collision_free']
    summary['rotation_x'] = {'point_m': list(rot.point_m), 'per_stroke': per_stroke,
                             'thesis_step_rad': THESIS_PHI_STEP_RAD}
    if len(rot.strokes) >= 1:
        hi_angle, lo_angle = float(cf.first_fail[-1]), float(cf.first_fail[0])
        neg_cf = rot.negative['collision_free']
        widest = int(np.argmax(np.minimum(cf.last_ok, neg_cf.last_ok)))
        step_hi, step_lo = thesis_step(hi_angle), thesis_step(lo_angle)
        summary['rotation_x'].update({
            'first_collision_at_max_stroke_rad': hi_angle,
            'first_collision_at_min_stroke_rad': lo_angle,
            'thesis_grid_step_at_max_stroke': step_hi,
            'thesis_grid_angle_at_max_stroke_rad': (step_hi - 1) * THESIS_PHI_STEP_RAD,
            'thesis_grid_step_at_min_stroke': step_lo,
            'thesis_grid_angle_at_min_stroke_rad': (step_lo - 1) * THESIS_PHI_STEP_RAD,
            'widest_range_rad': [-float(neg_cf.last_ok[widest]), float(cf.last_ok[widest])],
            'widest_range_stroke_m': float(rot.strokes[widest])})
        pairs = _collision_pairs(manipulator, rot, cf)
        statements.append(
            f'Rotation about x at ({", ".join(f"{v:g}" for v in rot.point_m)}) m: the first '
            f'collision (bisection to 1e-6 rad) is at phi_x = {hi_angle:.6f} rad with s23 = '
            f'{rot.strokes[-1]:g} m and {lo_angle:.6f} rad with s23 = {rot.strokes[0]:g} m '
            f'(-phi_x: {-float(neg_cf.first_fail[-1]):.6f} / {-float(neg_cf.first_fail[0]):.6f} '
            f'rad){pairs}; on the thesis\'s step grid (pi/800 rad) these are steps {step_hi} '
            f'(phi_x = {(step_hi - 1) * THESIS_PHI_STEP_RAD:.5f}) and {step_lo} '
            f'({(step_lo - 1) * THESIS_PHI_STEP_RAD:.5f}): the thesis reports step 28 '
            f'(0.10603) and 71 (0.27489). Collision-free phi_x range: '
            f'[{-float(neg_cf.last_ok[-1]):.4f}, {float(cf.last_ok[-1]):.4f}] rad at s23 = '
            f'{rot.strokes[-1]:g} m, widest [{-float(neg_cf.last_ok[widest]):.4f}, '
            f'{float(cf.last_ok[widest]):.4f}] rad at s23 = {rot.strokes[widest]:g} m.')

    # 3. volume ratios per orientation
    for o, phi in enumerate(result['orientations']):
        for c in ('safe', 'collision_free_force_closed'):
            v = result['volumes'][c]
            statements.append(
                f"Workspace at orientation ({', '.join(f'{a:.4g}' for a in phi)}) rad, "
                f"{c.replace('_', ' ')}: adjustable {v['adjustable_m3'][o]:.2f} m^3 "
                f"({100 * v['adjustable_m3'][o] / v['box_m3']:.1f} % of the box), best fixed "
                f"s23 = {v['best_fixed_stroke_m'][o]:g} m: {v['best_fixed_m3'][o]:.2f} m^3; "
                f"ratio {v['ratio_adjustable_to_best_fixed'][o]:.3f}.")
    # 4. total orientation workspace
    total = result.get('total')
    if total is not None:
        summary['total_orientation'] = total_orientation_summary(total)
        orientations = total.spec.orientations
        for c in ('safe', 'collision_free_force_closed'):
            v = summary['total_orientation']['volumes'][c]
            statements.append(
                f'Total orientation workspace ({len(orientations)} orientations, phi_x in '
                f'[{orientations[:, 0].min():.4g}, {orientations[:, 0].max():.4g}], phi_y in '
                f'[{orientations[:, 1].min():.4g}, {orientations[:, 1].max():.4g}], phi_z in '
                f'[{orientations[:, 2].min():.4g}, {orientations[:, 2].max():.4g}] rad), '
                f"{c.replace('_', ' ')}: best fixed s23 = {v['best_fixed_stroke_m']:g} m "
                f"{v['best_fixed_m3']:.2f} m^3; one stroke for all orientations "
                f"{v['one_stroke_m3']:.2f} m^3; stroke per orientation {v['adjustable_m3']:.2f}"
                f' m^3 (box {v["box_m3"]:g} m^3).')
    summary['statements'] = statements
    return summary


def total_orientation_summary(maps) -> dict:
    """JSON-ready volumes of a total orientation sweep (`SweepMaps.total_orientation_volumes`)."""
    volumes = maps.total_orientation_volumes()
    spec = maps.spec
    return {'orientations_rad': spec.orientations.tolist(), 'strokes_m': spec.strokes.tolist(),
            'poses': spec.pose_count, 'seconds': maps.seconds,
            'volumes': {c: {k: (v.tolist() if isinstance(v, np.ndarray) else v)
                            for k, v in entry.items()} for c, entry in volumes.items()}}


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


def _collision_pairs(manipulator, rot, ff) -> str:
    """' (pairs ...)' colliding at the first-collision angle of the two end strokes."""
    from ..model.collision import collision_model
    from ..model.safety import check_poses
    names = collision_model(manipulator).pair_names
    parts = []
    for i in sorted({0, len(rot.strokes) - 1}):
        if not ff.found[i]:
            continue
        pose = np.array([*rot.point_m, 0.0, 0.0, 0.0, rot.strokes[i]])
        pose[3 + 'xyz'.index(rot.axis)] = ff.first_fail[i]
        report = check_poses(manipulator, pose)
        hit = [names[k] for k in np.flatnonzero(report.colliding_pairs)]
        parts.append(f"s23 = {rot.strokes[i]:g} m: {' and '.join(hit) or 'none'}")
    return f" (pairs {'; '.join(parts)})" if parts else ''


# ------------------------------------------------------------------------------------------
# Plots (matplotlib, headless Agg backend)
# ------------------------------------------------------------------------------------------

# categories of a fixed-stroke slice, drawn in this order of precedence
_CATEGORIES = (('safe', '#4daf4a'), ('collision', '#e41a1c'),
               ('force-closure singular', '#377eb8'), ('other failure', '#ff7f00'))


def _categories(sweep, o: int, k: int) -> np.ndarray:
    """(nx, ny, nz) int: 0 safe, 1 collision, 2 force-closure singular (no collision),
    3 another criterion (wrench, limits, Jacobian)."""
    f = sweep.flags
    cat = np.full(sweep.grid.shape, 3, dtype=int)
    cat[~f['force_closed'][o, ..., k]] = 2
    cat[~f['collision_free'][o, ..., k]] = 1
    cat[f['safe'][o, ..., k]] = 0
    return cat


def _slice_figure(manipulator, result, o: int, axis: str, value: float, path: str) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap
    from matplotlib.patches import Patch

    sweep = result['sweep']
    grid = sweep.grid
    i = grid.index(axis, value)
    take = (lambda a: a[:, i, :]) if axis == 'y' else (lambda a: a[:, :, i])
    h_axis, v_axis = ('x', 'z') if axis == 'y' else ('x', 'y')
    h, v = getattr(grid, h_axis), getattr(grid, v_axis)
    extent = (h[0] - grid.resolution_m / 2, h[-1] + grid.resolution_m / 2,
              v[0] - grid.resolution_m / 2, v[-1] + grid.resolution_m / 2)
    strokes = sweep.strokes
    panels = [(f's23 = {strokes[0]:g} m', 0)]
    if len(strokes) > 1:
        panels.append((f's23 = {strokes[-1]:g} m', len(strokes) - 1))
    panels.append(('adjustable (colour: best s23)', None))
    fig, axes = plt.subplots(1, len(panels), figsize=(4.6 * len(panels), 4.6),
                             sharey=True, squeeze=False)
    cmap = ListedColormap([c for _, c in _CATEGORIES])
    best = sweep.best_stroke()[o]
    image = None
    for ax, (title, k) in zip(axes[0], panels):
        if k is not None:
            cat = take(_categories(sweep, o, k)).T
            ax.imshow(cat, origin='lower', extent=extent, cmap=cmap, vmin=-0.5, vmax=3.5,
                      interpolation='nearest', aspect='auto')
        else:
            ax.imshow(np.ones(take(best).T.shape), origin='lower', extent=extent,
                      cmap=ListedColormap(['#d9d9d9']), interpolation='nearest',
                      aspect='auto')
            image = ax.imshow(np.ma.masked_invalid(take(best).T), origin='lower',
                              extent=extent, cmap='viridis', vmin=strokes[0],
                              vmax=max(strokes[-1], strokes[0] + 1e-9),
                              interpolation='nearest', aspect='auto')
        if axis == 'y':
            for level in result['levels']:
                ax.axhline(level, color='k', ls='--', lw=1)
                ax.text(extent[0] + 0.1, level + 0.08, f'frame points z = {level:g} m',
                        fontsize=7)
        ax.set_title(title, fontsize=10)
        ax.set_xlabel(f'{h_axis} [m]')
    axes[0][0].set_ylabel(f'{v_axis} [m]')
    handles = [Patch(color=c, label=n) for n, c in _CATEGORIES]
    handles.append(Patch(color='#d9d9d9', label='no stroke safe'))
    fig.legend(handles=handles, loc='lower center', ncol=5, fontsize=8)
    if image is not None:
        fig.colorbar(image, ax=axes[0][-1], label='best s23 [m]', shrink=0.8)
    phi = sweep.orientations[o]
    fig.suptitle(f'{manipulator.name}: {axis} = {getattr(grid, axis)[i]:g} m slice, '
                 f"orientation ({', '.join(f'{a:.3g}' for a in phi)}) rad, all criteria",
                 fontsize=10)
    fig.tight_layout(rect=(0, 0.07, 1, 0.95))
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _rotation_figure(result, path: str) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    rot = result['rotation']
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for c, style in (('collision_free', '-o'), ('safe', '--')):
        if c not in rot.positive:
            continue
        ax.plot(rot.strokes, rot.positive[c].first_fail, style, ms=3,
                label=f'+phi_x: first failure, {c.replace("_", " ")}')
        ax.plot(rot.strokes, -rot.negative[c].first_fail, style, ms=3,
                label=f'-phi_x: first failure, {c.replace("_", " ")}')
    for s, (angle, step) in ((rot.strokes[-1], THESIS_FIRST_COLLISION['s23_max']),
                             (rot.strokes[0], THESIS_FIRST_COLLISION['s23_min'])):
        ax.plot([s], [angle], 'kx', ms=8)
        ax.annotate(f'thesis step {step}: {angle}', (s, angle), fontsize=7,
                    xytext=(5, 5), textcoords='offset points')
    ax.axhline(0, color='k', lw=0.5)
    ax.set_xlabel('s23 [m]')
    ax.set_ylabel('phi_x [rad]')
    ax.set_title(f"reachable phi_x at ({', '.join(f'{v:g}' for v in rot.point_m)}) m "
                 '(bisection to 1e-6 rad)', fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _volumes_figure(result, path: str) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    strokes = result['strokes']
    vol = result['volumes']
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.2))
    for ax, c in zip(axes, ('safe', 'collision_free_force_closed')):
        for o, phi in enumerate(result['orientations']):
            label = f"({', '.join(f'{a:.3g}' for a in phi)})"
            line, = ax.plot(strokes, vol[c]['fixed_m3'][o], '-o', ms=3,
                            label=f'fixed s23, orientation {label}')
            ax.axhline(vol[c]['adjustable_m3'][o], color=line.get_color(), ls='--',
                       label=f'adjustable, {label}')
        ax.set_xlabel('s23 [m]')
        ax.set_ylabel('volume [m^3]')
        ax.set_title(c.replace('_', ' '), fontsize=10)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_workspace(manipulator, result: dict, out_dir: str) -> dict:
    """Write the plots into out_dir; returns {name: path}."""
    files = {}
    grid = result['sweep'].grid
    (x0, x1), (y0, y1), (z0, _z1) = grid.bounds
    y_mid = grid.y[grid.index('y', (y0 + y1) / 2)]
    z_plane = result['z_plane']
    z_low = grid.z[grid.index('z', z0 + 0.25 * (z_plane - z0))] if z_plane > z0 else None
    for o in range(len(result['orientations'])):
        suffix = '' if o == 0 else f'_o{o}'
        path = os.path.join(out_dir, f'slices_xz_y{y_mid:g}{suffix}.png')
        _slice_figure(manipulator, result, o, 'y', y_mid, path)
        files[f'plot_slices_xz{suffix}'] = path
        if z_low is not None:
            path = os.path.join(out_dir, f'slices_xy_z{z_low:g}{suffix}.png')
            _slice_figure(manipulator, result, o, 'z', z_low, path)
            files[f'plot_slices_xy{suffix}'] = path
    files['plot_phi_x_range'] = os.path.join(out_dir, 'phi_x_range.png')
    _rotation_figure(result, files['plot_phi_x_range'])
    files['plot_volumes'] = os.path.join(out_dir, 'volumes.png')
    _volumes_figure(result, files['plot_volumes'])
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
