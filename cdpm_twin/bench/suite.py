"""`cdpm-twin bench [--quick] [--json FILE] [--repeat N] [--rows 1,2,...]`: the benchmarks.
(`cdpm-twin bench distributed ...`: the workspace sweep serial against Dask workers,
bench/distributed.py.) Rows 1, 2, 3, 6 and 7 (one process) are measured in bench/model_rows.py,
rows 4 and 5 (processes over DDS) in bench/dds_rows.py with the scenarios of
bench/scenarios.py; the settings, the report and the command are here.

Every figure is measured in the same run as its baseline (interleaved repetitions, medians),
and the JSON records the machine (CPU model, cores, load, versions, OPENBLAS_CORETYPE).
Timing on a shared 2-core machine is noisy: compare figures of one run with each other, not
across runs. Rows:

1. full safety check of one pose, time per call (median): `fast_checker.FastChecker.check`
   against the straightforward way (check_poses' pipeline with scipy HiGHS force closure,
   statics.force_closure_lp) and check_poses itself. Goal <= 20 us.
2. batched full check on ONE core (numba threads = 1), poses/s: `FastChecker.check_rows`
   (the SIMD kernel `batch_check`, vectorised across poses) and the verdict-only
   `safe_batch`, against the plain per-pose loop of the same compiled check
   (`check_rows(kernel='per_pose')`), the fast single-pose check in a Python loop and the
   numpy batched check_poses; plus the cost of each stage of the SIMD kernel (ns and
   cycles per pose) and the price of a vectorised square root and division on this machine
   (bench/arithmetic.py), which bound it. Goal >= 1,000,000 poses/s.
3. motion check of one 1 kHz step (no tunnelling): `motion.MotionChecker.check` along a
   1 kHz command stream, against the end-pose-only check. Goal <= 100 us and <= 5x.
4. end to end over DDS, 1 kHz, reliable QoS: command published -> approved setpoint received
   by a separate subscriber process; p50 / p99 / max latency and lost messages, for the twin
   (kinematics_node -> safety_monitor) and a bare relay chain with the same hops
   (cdpm_twin.bench.relay); plus one hop with SingleThreadedExecutor vs
   EventsExecutor, and what one publish of an approved setpoint costs back to back and 1 ms
   apart (`publish_cost`). Goals p99 <= 2 ms, 0 lost, twin p99 <= 1.25x bare. Nobody subscribes
   to the twin's lazy outputs (candidate_setpoints, clearances) there, as in the bare chain;
   the full run adds a rate sweep: at 100 Hz, 500 Hz and 1 kHz, the bare chain
   (`bare_<rate>_*`, baseline), the twin (`twin_<rate>_*`) and the twin with the recorder
   subscribed to every topic it records by default (`twin_recorded_<rate>_*`: clearances
   built, a fourth process on the cores), one run each, side by side: p50, p99, lost, CPU per
   command (every process but source and sink; the recorder's apart).
   Bare and twin chains: 3 alternating runs of 60 s each (medians of p50, p99, CPU);
   `--chain-seconds S` sets the length of every chain run (the sweep's too).
5. recorder, every twin topic at 1 kHz: messages/s written, lost, and the recorder's CPU
   per message (over its whole life: an upper bound). Goal 0 lost.
6. workspace sweep with every criterion: poses/s (workspace.sweep_workspace, numpy) and the
   fast batch check on the same poses.
7. forward kinematics of one set of measured lengths, warm-started 1-5 cm / 0.02 rad off,
   time per call (median, p99): `forward_kinematics.forward_kinematics` (the compiled
   single-start kernel) against the numpy path it replaced (`solve_batch` behind the same
   wrapper) and scipy's least_squares (MINPACK LM) with the same analytic Jacobian on the same
   lengths and starts; also without a start (the three fallback starts). Goal <= 150 us.

--quick (CI smoke test): short runs (row 4's 2 s chains at the same time), about 45 s with a
warm numba cache; the first run on a machine also compiles the kernels (`compile_s` in the
JSON).
A row that cannot run says why ('not_available'). ROS processes get
ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and a random ROS_DOMAIN_ID in 101..130 per scenario
(CDPM_TWIN_BENCH_DOMAINS='FIRST-LAST' for another range).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

from .machine import machine_info
from .dds_rows import row4, row5
from .model_rows import row1, row2, row3, row6, row7

ROWS = ('1', '2', '3', '4', '5', '6', '7')
TITLES = {
    '1': 'full safety check of one pose (time per call)',
    '2': 'batched full check, one core (poses/s)',
    '3': 'motion check of one 1 kHz step (no tunnelling)',
    '4': 'end to end DDS at 1 kHz: command -> approved setpoint (latency, lost)',
    '5': 'recorder, every twin topic at 1 kHz (messages/s written, lost)',
    '6': 'workspace sweep with every criterion (poses/s)',
    '7': 'forward kinematics from measured lengths, warm start (time per call)',
}
GOALS = {
    '1': '<= 20 us',
    '2': '>= 1,000,000 poses/s',
    '3': '<= 100 us and <= 5x end-pose check',
    '4': 'p99 <= 2 ms, 0 lost, twin p99 <= 1.25x bare',
    '5': '0 lost',
    '6': 'report',
    '7': '<= 150 us warm-started',
}
PACKAGE_ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


# ---------------------------------------------------------------------------------------------
# Settings

class Settings:
    def __init__(self, quick: bool, repeat: int | None):
        self.quick = quick
        self.repeat = repeat or (3 if quick else 7)
        self.single_calls = 300 if quick else 2000          # fast single-pose calls / rep
        self.baseline_calls = 20 if quick else 200          # slow single-pose calls / rep
        self.batch_poses = 20_000 if quick else 200_000
        self.loop_poses = 2_000 if quick else 20_000
        self.numpy_batch_poses = 2_048 if quick else 8_192
        self.motion_steps = 300 if quick else 3_000
        self.hop_seconds = 1.0 if quick else 5.0
        self.hop_runs = 1 if quick else 4                  # per executor, alternating
        self.chain_seconds = 2.0 if quick else 60.0
        self.chain_runs = 1 if quick else 3                  # bare / twin, alternating
        # row 4's rate sweep (not in quick mode): the bare chain, the twin and the twin with
        # the recorder at each rate, one run each, side by side
        self.sweep_rates_hz = () if quick else (100.0, 500.0, 1000.0)
        self.recorder_seconds = 1.0 if quick else 60.0
        self.workspace_resolution_m = 1.0 if quick else 0.5
        self.publish_calls = 200 if quick else 2000          # per case of publish_cost
        self.arithmetic_passes = 200 if quick else 2000


# ---------------------------------------------------------------------------------------------
# Table and entry point

def _fmt(value) -> str:
    if isinstance(value, bool) or value is None:
        return str(value)
    if isinstance(value, (int, np.integer)):
        return f'{value:,}'
    if isinstance(value, float):
        if abs(value) >= 1e3:
            return f'{value:,.0f}'
        return f'{value:.3g}'
    return str(value)


def table(result: dict) -> str:
    lines = [f"cdpm-twin bench{' --quick' if result['quick'] else ''}: "
             f"{result['machine']['cpu_model']}, {result['machine']['cpus_available']} cpus, "
             f"load {result['machine']['load_average_at_start'][0]:.2f}, "
             f"numba {result['machine']['numba']}, compile/cache load "
             f"{result['compile_s']:.1f} s"]
    for key in ROWS:
        row = result['rows'].get(key)
        if row is None:
            continue
        lines.append(f'| {key} | {TITLES[key]} | goal {GOALS[key]} |')
        if 'not_available' in row:
            lines.append(f'|   | not available: {row["not_available"]} |')
            continue
        for name, value in row.get('figures', {}).items():
            lines.append(f'|   | {name} | {_fmt(value)} |')
        for name, value in row.get('baseline', {}).items():
            lines.append(f'|   | baseline {name} | {_fmt(value)} |')
        for name, reason in row.get('partly_not_available', {}).items():
            lines.append(f'|   | {name}: not available: {reason} |')
        if 'speedup_vs_baseline' in row:
            lines.append(f"|   | speed-up vs baseline | {row['speedup_vs_baseline']:.0f}x |")
        lines.append(f"|   | meets goal | {row.get('meets_goal')} |")
    return '\n'.join(lines)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog='cdpm-twin bench', description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--quick', action='store_true', help='short runs (CI smoke test)')
    parser.add_argument('--json', metavar='FILE', help='write the results as JSON')
    parser.add_argument('--repeat', type=int, metavar='N',
                        help='repetitions per timing, median taken (default 7, quick 3)')
    parser.add_argument('--no-simd', action='store_true',
                        help='skip the optional SIMD batch kernel (compiled for minutes on '
                             'first use): row 2 reports the per-pose batch path only')
    parser.add_argument('--chain-seconds', type=float, metavar='S',
                        help="row 4: seconds per chain run (default 60, quick 2)")
    parser.add_argument('--rows', default=','.join(ROWS),
                        help='comma-separated rows to run (default all)')
    return parser


def run(quick: bool = False, repeat: int | None = None, rows=ROWS, simd: bool = True,
        chain_seconds: float | None = None) -> dict:
    from ..kernels.fast_checker import FastChecker, warm_up
    from ..model.manipulator import package_share_path, thesis_manipulator
    from ..model.safety import load_thresholds
    began = time.perf_counter()
    settings = Settings(quick, repeat)
    if chain_seconds is not None:
        settings.chain_seconds = chain_seconds
    manipulator = thesis_manipulator()
    thresholds = load_thresholds(package_share_path('params', 'safety_monitor.yaml'))
    compile_s = warm_up(manipulator, parallel=True, simd=simd)
    ctx = {'manipulator': manipulator, 'thresholds': thresholds, 's': settings,
           'checker': FastChecker(manipulator, thresholds), 'simd': simd}
    result = {'command': 'cdpm-twin bench' + (' --quick' if quick else '')
              + (f' --repeat {repeat}' if repeat else '') + ('' if simd else ' --no-simd')
              + (f' --chain-seconds {chain_seconds:g}' if chain_seconds is not None else ''),
              'quick': quick, 'repeat': settings.repeat, 'machine': machine_info(),
              'compile_s': compile_s, 'rows': {}, 'goals': GOALS, 'titles': TITLES,
              'started_unix': time.time()}
    functions = {'1': row1, '2': row2, '3': row3, '4': row4, '5': row5, '6': row6,
                 '7': row7}
    for key in rows:
        start = time.perf_counter()
        try:
            row = functions[key](ctx)
        except Exception as error:  # noqa: BLE001 - one broken row must not hide the others
            row = {'not_available': f'row {key} failed: {type(error).__name__}: {error}'}
        row['title'] = TITLES[key]
        row['goal'] = GOALS[key]
        row['seconds'] = time.perf_counter() - start
        result['rows'][key] = row
        print(f'[bench] row {key} done in {row["seconds"]:.1f} s', file=sys.stderr, flush=True)
    result['machine']['load_average_at_end'] = list(os.getloadavg())
    result['total_s'] = time.perf_counter() - began
    return result


def _jsonable(value):
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, (np.bool_,)):
        return bool(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, (float, np.floating)):
        value = float(value)
        return value if np.isfinite(value) else str(value)
    return value


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ['distributed']:     # `cdpm-twin bench distributed`: the Dask sweep
        from .distributed import main as distributed_main
        return distributed_main(argv[1:])
    args = build_parser().parse_args(argv)
    rows = [r.strip() for r in args.rows.split(',') if r.strip()]
    unknown = [r for r in rows if r not in ROWS]
    if unknown:
        print(f'cdpm-twin bench: unknown rows {unknown} (known: {", ".join(ROWS)})',
              file=sys.stderr)
        return 2
    if args.repeat is not None and args.repeat < 1:
        print('cdpm-twin bench: --repeat must be >= 1', file=sys.stderr)
        return 2
    if args.chain_seconds is not None and not args.chain_seconds > 0:
        print('cdpm-twin bench: --chain-seconds must be > 0', file=sys.stderr)
        return 2
    result = _jsonable(run(args.quick, args.repeat, rows, simd=not args.no_simd,
                           chain_seconds=args.chain_seconds))
    print(table(result))
    print(f"[bench] total {result['total_s']:.1f} s", file=sys.stderr)
    if args.json:
        with open(args.json, 'w', encoding='utf-8') as stream:
            json.dump(result, stream, indent=1)
    return 0


if __name__ == '__main__':
    sys.exit(main())
