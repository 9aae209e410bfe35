"""`cdpm-twin design STUDY.yaml`: the workspace of every design of a design study.

For each design (a combination of the study's parameter values applied to the base
manipulator, `cdpm_twin.studies.design_study`) the constant-orientation workspace (fixed
strokes, best fixed, adjustable) and, if the study names an orientation set, the total
orientation workspace, every criterion; all designs' chunks go to one Dask cluster (a local
one by default, --scheduler tcp://HOST:8786 for a running one, --workers 0 for none).

Writes into --out (default out/design/<study name>): designs.csv, designs.json (the table:
parameters, volumes in m^3, best fixed strokes in m, ratios) and designs.png (volume against
each parameter, adjustable against best fixed).
"""
from __future__ import annotations

import argparse
import os
import sys
import time

from ..model.manipulator import ManipulatorFileError, package_share_path
from ..model.safety import load_thresholds
from ..studies import dask_runner, design_study
from .workspace_cli import add_cluster_arguments, cluster_from_arguments


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog='cdpm-twin design', description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('study', help='design study YAML (e.g. params/design_study_thesis.yaml)')
    p.add_argument('--safety-params', help='safety thresholds file '
                   '(default: params/safety_monitor.yaml)')
    p.add_argument('--out', default=None, help='output folder (default out/design/<name>)')
    p.add_argument('--no-plots', action='store_true')
    p.add_argument('--no-progress', action='store_true')
    add_cluster_arguments(p)
    return p


def run(args) -> dict:
    study = design_study.load_study(args.study)
    thresholds = load_thresholds(args.safety_params or package_share_path(
        'params', 'safety_monitor.yaml'))
    entries = design_study.build_specs(study, thresholds)
    specs = [e[3] for e in entries] + [e[4] for e in entries if e[4] is not None]
    poses = sum(s.pose_count for s in specs)
    sys.stderr.write(f'design study {study.name}: {len(entries)} designs, {poses:,} poses\n')
    started = time.monotonic()
    with cluster_from_arguments(args) as client:
        workers = 0 if client is None else len(client.scheduler_info().get('workers', {}))
        maps = dask_runner.run_sweeps(specs, client, args.chunk_poses, args.kernel,
                                      dask_runner.ProgressBar('design study',
                                                              not args.no_progress))
    seconds = time.monotonic() - started
    constant, totals = maps[:len(entries)], iter(maps[len(entries):])
    rows = []
    for (design, label, manipulator, _c, total_spec), cmaps in zip(entries, constant):
        row = {'design': label, **design}
        row.update(design_study.design_measures(
            cmaps, next(totals) if total_spec is not None else None))
        rows.append(row)
    out = args.out or os.path.join('out', 'design', study.name)
    os.makedirs(out, exist_ok=True)
    files = {'csv': os.path.join(out, 'designs.csv'), 'json': os.path.join(out, 'designs.json')}
    design_study.write_table(rows, files['csv'], files['json'], study,
                             {'poses': poses, 'seconds': seconds, 'workers': workers,
                              'scheduler': args.scheduler or ('local' if workers else None)})
    if not args.no_plots:
        files['png'] = os.path.join(out, 'designs.png')
        design_study.plot_study(study, rows, files['png'])
    return {'rows': rows, 'files': files, 'seconds': seconds, 'poses': poses}


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ['--']:
        argv = argv[1:]
    args = build_parser().parse_args(argv)
    try:
        result = run(args)
    except (ManipulatorFileError, ValueError, OSError, TimeoutError) as error:
        print(f'cdpm-twin design: error: {error}', file=sys.stderr)
        return 2
    for row in result['rows']:
        print(f"{row['design']}: safe adjustable {row['safe_adjustable_m3']:.2f} m^3, best "
              f"fixed {row['safe_best_fixed_m3']:.2f} m^3 (s23 = "
              f"{row['safe_best_fixed_stroke_m']:g} m)"
              + (f", total orientation: per orientation {row['total_safe_adjustable_m3']:.2f},"
                 f" one stroke {row['total_safe_one_stroke_m3']:.2f}, best fixed "
                 f"{row['total_safe_best_fixed_m3']:.2f} m^3"
                 if 'total_safe_adjustable_m3' in row else ''))
    print(f"wrote {', '.join(result['files'].values())} ({result['poses']:,} poses, "
          f"{result['seconds']:.0f} s)")
    return 0


if __name__ == '__main__':
    sys.exit(main())
