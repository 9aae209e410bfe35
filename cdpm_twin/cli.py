"""`cdpm-twin`: the offline tools (no ROS needed).

  cdpm-twin simulate [--trajectory a|b|c|d|FILE] [--manipulator FILE] [--out DIR] [--json]
  cdpm-twin check --pose x y z phi_x phi_y phi_z s23 [--manipulator FILE] [--json]
  cdpm-twin bag recover DIR
  cdpm-twin workspace ...   (see `cdpm-twin workspace --help`)
  cdpm-twin design STUDY.yaml ...  (see `cdpm-twin design --help`)
  cdpm-twin bench ...       (see `cdpm-twin bench --help`)
"""
from __future__ import annotations

import argparse
import importlib
import json
import os
import sys

import numpy as np

from .model.manipulator import ManipulatorFileError, load_manipulator, package_share_path
from .model.safety import SafetyThresholds, load_thresholds


def _manipulator(path: str | None):
    return load_manipulator(path or package_share_path('params', 'thesis_manipulator.yaml'))


def _thresholds(path: str | None) -> SafetyThresholds:
    return load_thresholds(path or package_share_path('params', 'safety_monitor.yaml'))


def _trajectory(spec: str):
    from .analyses.trajectory import THESIS_TRAJECTORY_NAMES, load_trajectory, thesis_trajectory
    if spec in THESIS_TRAJECTORY_NAMES:
        return thesis_trajectory(spec)
    return load_trajectory(spec)


def cmd_simulate(args) -> int:
    from .tools.simulate import simulate, summary_text, write_outputs
    manipulator = _manipulator(args.manipulator)
    thresholds = _thresholds(args.safety_params)
    trajectory = _trajectory(args.trajectory)
    poses = trajectory.poses()
    if np.isnan(poses[:, 6]).any():
        from .analyses.redundancy import resolve_trajectory_strokes
        poses = resolve_trajectory_strokes(manipulator, poses, thresholds)
    sim = simulate(manipulator, poses, trajectory.name, thresholds)
    out_dir = args.out or os.path.join('out', 'simulate', trajectory.name)
    render = [int(s) for s in args.render_steps.split(',')] if args.render_steps else None
    summary = write_outputs(sim, out_dir, plots=not args.no_plots, render_steps=render)
    if args.json:
        print(json.dumps(summary))
    else:
        print(summary_text(summary), end='')
        print(f'wrote {out_dir}/')
    return 0


def cmd_check(args) -> int:
    from .model.collision import collision_model
    from .model.safety import check_poses
    manipulator = _manipulator(args.manipulator)
    report = check_poses(manipulator, np.array(args.pose), _thresholds(args.safety_params))
    names = collision_model(manipulator).pair_names
    verdict = {
        'pose': list(args.pose),
        'safe': bool(report.safe),
        'reasons': report.reasons(),
        'actuator_positions_m': report.actuator_positions.tolist(),
        'tensions_n': report.tensions_n.tolist(),
        'prismatic_force_n': float(report.prismatic_force_n),
        'sigma_min': float(report.sigma_min),
        'condition_number': float(report.condition_number),
        'force_closure_margin': float(report.force_closure_margin),
        'min_clearance_m': float(report.min_clearance_m),
        'clearances_m': {n: float(e) for n, e in zip(names, report.clearances.clearance_m)},
    }
    if args.json:
        print(json.dumps(verdict))
    else:
        print('SAFE' if verdict['safe'] else 'VETO')
        for reason in verdict['reasons']:
            print(f"  - {reason['message']}")
        print(f"sigma_min(J) {verdict['sigma_min']:.4g}, force-closure margin "
              f"{verdict['force_closure_margin']:.4g}, min clearance "
              f"{verdict['min_clearance_m']:.4f} m")
        for name, eps in verdict['clearances_m'].items():
            print(f'  {name:28s} {eps: .6f} m')
    return 0 if verdict['safe'] else 1


def cmd_bag(args) -> int:
    from .bag_io.recover import main_recover
    return main_recover([args.directory])


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog='cdpm-twin', description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest='command', required=True)

    def common(p):
        p.add_argument('--manipulator', help='manipulator parameter file (default: thesis)')
        p.add_argument('--safety-params', help='safety thresholds file '
                       '(default: params/safety_monitor.yaml)')

    p = sub.add_parser('simulate', help='check every pose of a trajectory (CONTROL.m)')
    common(p)
    p.add_argument('--trajectory', default='a', help='a, b, c, d (thesis 4.2) or a YAML/CSV file')
    p.add_argument('--out', help='output folder (default out/simulate/<trajectory>)')
    p.add_argument('--json', action='store_true', help='print one JSON summary on stdout')
    p.add_argument('--no-plots', action='store_true')
    p.add_argument('--render-steps', help='comma-separated 1-based steps to render in 3D')
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser('check', help='check one pose and print the whole verdict')
    common(p)
    p.add_argument('--pose', type=float, nargs=7, required=True,
                   metavar=('X', 'Y', 'Z', 'PHI_X', 'PHI_Y', 'PHI_Z', 'S23'))
    p.add_argument('--json', action='store_true')
    p.set_defaults(func=cmd_check)

    p = sub.add_parser('bag', help='bag tools')
    bag_sub = p.add_subparsers(dest='bag_command', required=True)
    r = bag_sub.add_parser('recover', help='turn a crashed bag into a complete, readable one')
    r.add_argument('directory')
    r.set_defaults(func=cmd_bag)

    for name, module in (('workspace', 'workspace_cli'), ('design', 'design_cli'),
                         ('bench', 'bench')):
        p = sub.add_parser(name, help=f'see cdpm-twin {name} --help', add_help=False)
        p.add_argument('rest', nargs=argparse.REMAINDER)
        p.set_defaults(func=lambda args, module=module: __import__(
            f'cdpm_twin.tools.{module}', fromlist=['main']).main(args.rest))
    return parser


# the commands that parse their own options: command -> the module whose main() runs it
PASS_THROUGH = {'workspace': 'cdpm_twin.tools.workspace_cli',
                'design': 'cdpm_twin.tools.design_cli',
                'bench': 'cdpm_twin.bench.suite'}


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in PASS_THROUGH:
        # these commands parse their own options (argparse REMAINDER would refuse them)
        module = importlib.import_module(PASS_THROUGH[argv[0]])
        return module.main(argv[1:])
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (ManipulatorFileError, ValueError, OSError) as error:
        print(f'cdpm-twin: error: {error}', file=sys.stderr)
        return 2


if __name__ == '__main__':
    sys.exit(main())
