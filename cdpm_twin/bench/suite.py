"""`cdpm-twin bench [--quick] [--json FILE] [--repeat N] [--rows 1,2,...]`: the benchmarks.
(`cdpm-twin bench distributed ...`: the workspace sweep serial against Dask workers,
bench/distributed.py.) Rows 1, 2, 3, 6 and 7 (one process) are measured in bench/model_rows.py;
rows 4 and 5 (processes over DDS), the settings and the report here.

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

--quick (CI smoke test): short runs (2 s chains), about 40-60 s with a warm numba cache; the
first run on a machine also compiles fast_check (~20 s; `compile_s` in the JSON) and
motion.py's kernels.
A row that cannot run says why ('not_available'). ROS processes get
ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and a random ROS_DOMAIN_ID in 101..130 per scenario
(CDPM_TWIN_BENCH_DOMAINS='FIRST-LAST' for another range).
"""
from __future__ import annotations

import argparse
import json
import os
import random
import signal
import subprocess
import sys
import tempfile
import threading
import time

import numpy as np

from ..nodes import processes
from .machine import machine_info
from .model_rows import SAFE_POSE, row1, row2, row3, row6, row7
from .timing import median as _median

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
# Rows 4, 5: processes over DDS

class Processes:
    """Subprocesses of one scenario, each with its log file; stopped by pid on exit. Started
    and stopped by the package's one spawner (cdpm_twin/nodes/processes.py)."""

    def __init__(self, workdir: str, domain: int):
        self.workdir = workdir
        prefix = os.environ.get('AMENT_PREFIX_PATH', '')
        extra = {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST',
                 'ROS_LOG_DIR': os.environ.get('ROS_LOG_DIR', os.path.join(workdir, 'ros_log'))}
        if sys.prefix not in prefix.split(os.pathsep):
            extra['AMENT_PREFIX_PATH'] = os.pathsep.join(p for p in (sys.prefix, prefix) if p)
        self.env = processes.node_environment(domain_id=domain, extra=extra)
        self.procs = []

    def start(self, name: str, args: list, stdin=False) -> subprocess.Popen:
        """`python *args` with its stdout piped (the scenario reads it) and its stderr in
        <workdir>/<name>.log."""
        proc = processes.start([sys.executable] + args, os.path.join(self.workdir, f'{name}.log'),
                               env=self.env, cwd=self.workdir, stdout=subprocess.PIPE,
                               stdin=subprocess.PIPE if stdin else subprocess.DEVNULL,
                               log_mode='w', text=True)
        proc.bench_name = name
        self.procs.append(proc)
        return proc

    def start_node(self, node: str, ros_args=(), args=()) -> subprocess.Popen:
        """One of the package's nodes (processes.node_command), named after it."""
        return self.start(node, processes.node_command(node, ros_args=ros_args,
                                                       args=args)[1:])

    def log_tail(self, name: str, lines: int = 5) -> str:
        try:
            with open(os.path.join(self.workdir, f'{name}.log'), encoding='utf-8') as stream:
                return ' | '.join(stream.read().strip().splitlines()[-lines:])
        except OSError:
            return ''

    def stop(self, proc: subprocess.Popen, timeout: float = 10.0) -> None:
        processes.stop(proc, timeout)

    def stop_all(self) -> None:
        """SIGINT to every process still running, then wait for each (kill after 10 s)."""
        for proc in self.procs:
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
        for proc in reversed(self.procs):
            self.stop(proc)


def _wait_line(proc: subprocess.Popen, expected: str, timeout: float) -> bool:
    """Read proc's stdout until a line equal to `expected` (True) or timeout/exit (False)."""
    found = threading.Event()

    def reader():
        for line in proc.stdout:
            if line.strip() == expected:
                found.set()
                return

    thread = threading.Thread(target=reader, daemon=True)
    thread.start()
    found.wait(timeout)
    return found.is_set()


_used_domains: set = set()


def _domain_range() -> range:
    """101..130, or CDPM_TWIN_BENCH_DOMAINS='FIRST-LAST' (the tests give the bench a part of
    their own block of domain ids)."""
    text = os.environ.get('CDPM_TWIN_BENCH_DOMAINS', '')
    first, _, last = text.partition('-')
    if first.isdigit() and last.isdigit() and int(first) <= int(last):
        return range(int(first), int(last) + 1)
    return range(101, 131)


def _domain() -> int:
    domains = _domain_range()
    choices = [d for d in domains if d not in _used_domains] or list(domains)
    domain = random.SystemRandom().choice(choices)
    _used_domains.add(domain)
    return domain


class LatencyScenario:
    """One scenario of row 4, in phases (so that two can run at once). kind: 'one_hop'
    (source -> sink), 'bare' (source -> relay -> relay -> sink) or 'twin'
    (source -> kinematics_node -> safety_monitor -> sink; 'twin_recorded': the same with the
    recorder node subscribed to every twin topic); 'bare_composed' and 'twin_composed': the
    two relays / the two twin nodes in one process (bench_relay relay with two hops,
    nodes/twin_container). Latency = receive wall clock in
    the sink - the command's header.stamp (the source's wall clock at publish)."""

    RELAY = ['-m', 'cdpm_twin.bench.relay']

    def __init__(self, kind: str, seconds: float, executor: str = 'events',
                 rate_hz: float = 1000.0):
        self.kind, self.seconds, self.executor, self.rate_hz = kind, seconds, executor, rate_hz
        self.began = time.monotonic()
        self._tmp = tempfile.TemporaryDirectory(prefix=f'cdpm_bench_{kind}_')
        self.workdir = self._tmp.name
        self.procs = Processes(self.workdir, _domain())
        self.sent_file = os.path.join(self.workdir, 'sent.json')
        self.received_file = os.path.join(self.workdir, 'received.json')
        self.error = None
        self.connect_s = None

    def start(self) -> None:
        from ..model.manipulator import package_share_path
        relay, procs = self.RELAY, self.procs
        source_topic, sink_topic = 'pose_command', 'approved_setpoints'
        if self.kind == 'one_hop':
            source_topic = sink_topic = 'bench_hop'
        self.sink = procs.start('sink', relay + ['sink', '--topic', sink_topic, '--out',
                                                 self.received_file, '--executor',
                                                 self.executor])
        hops = (('pose_command', 'pose_to_check'), ('pose_to_check', 'approved_setpoints'))
        params = {node: ['--params-file', package_share_path('params', f'{node}.yaml')]
                  for node in ('kinematics_node', 'safety_monitor')}
        # commissioned where the source's stream starts, with a state file of its own
        from ..nodes.bringup import commissioning_parameters
        commission = commissioning_parameters(
            SAFE_POSE, os.path.join(self.workdir, 'safety_monitor_state.json'))
        monitor_only = [f'{k}:={v}' for k, v in commission.items()]
        monitor_args = params['safety_monitor'] + [w for pair in monitor_only
                                                   for w in ('-p', pair)]
        if self.kind == 'bare':
            for k, (sub, pub) in enumerate(hops, 1):
                procs.start(f'relay_{k}', relay + ['relay', '--sub', sub, '--pub', pub,
                                                   '--name', f'relay_{k}', '--executor',
                                                   self.executor])
        elif self.kind == 'bare_composed':     # both relays in one process
            procs.start('relays', relay + ['relay', '--sub'] + [h[0] for h in hops]
                        + ['--pub'] + [h[1] for h in hops]
                        + ['--name', 'relay', '--executor', self.executor])
        elif self.kind == 'twin_composed':     # both nodes in one process
            # the monitor's own keys by --node-param: a -p reaches every node in the process,
            # and the kinematics node refuses a key it does not know
            procs.start_node('twin_container',
                             params['kinematics_node'] + params['safety_monitor'],
                             [w for pair in monitor_only
                              for w in ('--node-param', f'safety_monitor:{pair}')])
        elif self.kind in ('twin', 'twin_recorded'):
            for node, args in (('kinematics_node', params['kinematics_node']),
                               ('safety_monitor', monitor_args)):
                procs.start_node(node, args)
            if self.kind == 'twin_recorded':
                # every twin topic subscribed: the lazy outputs (candidates, clearances) are
                # built too, and a recorder process takes its share of the cores
                procs.start_node('recorder',
                                 ['-p', f'output_dir:={os.path.join(self.workdir, "bag")}'])
        self.source = procs.start('source', relay + ['source', '--topic', source_topic,
                                                     '--rate', str(self.rate_hz), '--duration',
                                                     str(self.seconds), '--out',
                                                     self.sent_file], stdin=True)
        self._started = time.monotonic()

    def wait_connected(self, timeout: float = 90.0) -> bool:
        if not _wait_line(self.sink, 'first', timeout):
            dead = [p.bench_name for p in self.procs.procs if p.poll() is not None]
            tails = '; '.join(f'{n}: {self.procs.log_tail(n)}' for n in dead)
            self.error = (f'{self.kind}: no message reached the subscriber within '
                          f'{timeout:.0f} s (exited: {dead or "none"}; {tails})')
            return False
        self.connect_s = time.monotonic() - self._started
        if self.kind == 'twin_recorded':
            time.sleep(2.0)   # the recorder subscribes to each topic it discovers (0.2 s period)
        return True

    def _cpu_seconds(self) -> dict:
        """user + system CPU seconds so far of every process but the source (which exits)."""
        import psutil
        out = {}
        for proc in self.procs.procs:
            if proc is self.source or proc.poll() is not None:
                continue
            try:
                times = psutil.Process(proc.pid).cpu_times()
            except psutil.Error:
                continue
            out[proc.bench_name] = times.user + times.system
        return out

    def go(self) -> None:
        self._cpu_at_go = self._cpu_seconds()
        self.source.stdin.write('go\n')
        self.source.stdin.flush()

    def wait_sent(self) -> None:
        try:
            self.source.wait(self.seconds + 30.0)
        except subprocess.TimeoutExpired:
            self.error = f'{self.kind}: the source did not finish'
        self._cpu_at_end = self._cpu_seconds()

    def finish(self) -> dict:
        """Stop everything and return the figures (or {'not_available': reason})."""
        try:
            if self.error is None:
                self.procs.stop(self.sink)
                with open(self.sent_file, encoding='utf-8') as stream:
                    sent = json.load(stream)
                with open(self.received_file, encoding='utf-8') as stream:
                    received = json.load(stream)['received']
        except (OSError, ValueError, KeyError) as error:
            self.error = f'{self.kind}: no results ({error}); sink: {self.procs.log_tail("sink")}'
        finally:
            self.procs.stop_all()
            self._tmp.cleanup()
        if self.error is not None:
            return {'not_available': self.error}
        arrival = {}
        duplicates = 0
        for stamp, recv in received:
            if stamp in arrival:
                duplicates += 1
            else:
                arrival[stamp] = recv
        stamps = sent['sent']
        latency_ms = np.array([arrival[t] - t for t in stamps if t in arrival],
                              dtype=float) / 1e6
        out = {'sent': len(stamps), 'received': int(len(latency_ms)),
               'lost': int(len(stamps) - len(latency_ms)), 'duplicates': duplicates,
               'seconds': self.seconds, 'executor': self.executor, 'rate_hz': self.rate_hz,
               'connect_s': self.connect_s, 'wall_s': time.monotonic() - self.began,
               'source_schedule_lateness_ms_p99':
                   float(np.percentile(sent['late_ns'], 99) / 1e6) if sent['late_ns'] else None}
        # what each process spends per command (all its threads): what limits the rate
        start, end = getattr(self, '_cpu_at_go', {}), getattr(self, '_cpu_at_end', {})
        if stamps:
            out['cpu_us_per_message'] = {name: round((end[name] - start[name]) * 1e6
                                                     / len(stamps), 1)
                                         for name in end if name in start}
        if len(latency_ms):
            out.update({'p50_ms': float(np.percentile(latency_ms, 50)),
                        'p99_ms': float(np.percentile(latency_ms, 99)),
                        'max_ms': float(np.max(latency_ms))})
        return out


def latency_runs(scenarios: list) -> list:
    """Run scenarios at the same time (one scenario: alone); their figures, in order."""
    try:
        for scenario in scenarios:
            scenario.start()
        ready = [scenario.wait_connected() for scenario in scenarios]
        if all(ready):
            for scenario in scenarios:
                scenario.go()
            for scenario in scenarios:
                scenario.wait_sent()
            # let queued messages arrive (the twin can be hundreds of ms behind)
            time.sleep(1.0 if any(sc.kind.startswith('twin') for sc in scenarios) else 0.5)
    except BaseException:
        for scenario in scenarios:
            scenario.procs.stop_all()
        raise
    return [scenario.finish() for scenario in scenarios]


def _chain_summary(runs: list) -> dict:
    """Runs of one scenario (one-hop or chain latency runs): median p50 / p99 and CPU per
    message, max of max, sum of lost; the runs themselves under 'runs'."""
    ok = [r for r in runs if 'p99_ms' in r]
    if not ok:
        return {'not_available': runs[0].get('not_available', 'no figures') if runs
                else 'no runs', 'runs': runs}
    out = {'runs': runs, 'p50_ms': _median([r['p50_ms'] for r in ok]),
           'p99_ms': _median([r['p99_ms'] for r in ok]),
           'max_ms': max(r['max_ms'] for r in ok), 'lost': sum(r['lost'] for r in ok),
           'sent': sum(r['sent'] for r in ok), 'seconds_per_run': ok[0]['seconds'],
           'p99_ms_per_run': [r['p99_ms'] for r in ok]}
    cpu = [r['cpu_us_per_message'] for r in ok if 'cpu_us_per_message' in r]
    if cpu:
        out['cpu_us_per_message'] = {name: _median([c[name] for c in cpu if name in c])
                                     for name in cpu[0]}
    return out


def latency_run(kind: str, seconds: float, executor: str = 'events',
                rate_hz: float = 1000.0) -> dict:
    return latency_runs([LatencyScenario(kind, seconds, executor, rate_hz)])[0]


def publish_cost(calls: int) -> dict:
    """What building and publishing one approved-setpoint message costs (bench_relay
    publish-cost), back to back and 1 ms apart, with no subscriber and with a sink process
    subscribed: medians and p90 in us. The gap is what the 1 kHz stream leaves between
    callbacks; a call after it runs on cold caches."""
    out = {'calls': calls}
    for case in ('no_subscriber', 'remote_subscriber'):
        with tempfile.TemporaryDirectory(prefix='cdpm_bench_publish_') as workdir:
            procs = Processes(workdir, _domain())
            result = os.path.join(workdir, 'cost.json')
            args = ['-m', 'cdpm_twin.bench.relay', 'publish-cost', '--calls', str(calls),
                    '--out', result]
            try:
                if case == 'remote_subscriber':
                    sink = procs.start('sink', ['-m', 'cdpm_twin.bench.relay', 'sink',
                                                '--out', os.path.join(workdir, 'sink.json')])
                    _wait_line(sink, 'ready', 30.0)
                    args.append('--wait-subscriber')
                cost = procs.start('publish_cost', args)
                code = cost.wait(120 + calls * 0.01)
            except subprocess.TimeoutExpired:
                code = None
            finally:
                procs.stop_all()
            if code != 0 or not os.path.exists(result):
                out[case] = {'not_available': f'publish-cost exited {code}: '
                                              f'{procs.log_tail("publish_cost")}'}
                continue
            with open(result, encoding='utf-8') as stream:
                data = json.load(stream)
            out[case] = {f'{k[:-3]}_{stat}_us': float(np.percentile(data[k], q))
                         for k in ('back_to_back_us', 'paced_us')
                         for stat, q in (('median', 50), ('p90', 90))}
            out[case]['subscribers'] = data['subscribers']
    return out


SWEEP_KINDS = ('bare', 'twin', 'twin_recorded')


def _rate_sweep(s, figures: dict, baseline: dict, details: dict) -> None:
    """The bare chain, the twin, and the twin with the recorder subscribed to every topic,
    at each of `s.sweep_rates_hz`, one after the other within a rate (the same hops, the same
    minutes of the machine's load): p50 / p99 / lost / CPU per command of each, the bare
    chain's as the baseline. CPU per command: every process but the source (the twin's
    with the recorder: both nodes, the recorder separately)."""
    for rate in s.sweep_rates_hz:
        tag = f'{rate:.0f}hz'
        runs = {kind: latency_run(kind, s.chain_seconds, 'events', rate)
                for kind in SWEEP_KINDS}
        details[f'sweep_{tag}'] = runs
        for kind, run in runs.items():
            if 'p99_ms' not in run:
                continue
            cpu = dict(run.get('cpu_us_per_message', {}))
            cpu.pop('sink', None)          # the same sink process in every kind
            recorder = cpu.pop('recorder', None)
            into = baseline if kind == 'bare' else figures
            name = f'{kind}_{tag}'
            for key in ('p50_ms', 'p99_ms', 'lost'):
                into[f'{name}_{key}'] = run[key]
            into[f'{name}_cpu_us_per_command'] = sum(cpu.values())
            if recorder is not None:
                figures[f'{name}_recorder_cpu_us_per_command'] = recorder
        bare = runs['bare']
        for kind in ('twin', 'twin_recorded'):
            if 'p99_ms' in runs[kind] and 'p99_ms' in bare:
                figures[f'{kind}_{tag}_p99_over_bare'] = runs[kind]['p99_ms'] / bare['p99_ms']


def row4(ctx) -> dict:
    s = ctx['s']
    figures, details, baseline = {}, {}, {}
    import importlib.util
    if importlib.util.find_spec('rclpy') is None:
        return {'not_available': 'rclpy is not installed'}
    executors = ('single', 'events')
    if s.quick:     # both one-hop runs at once (separate domains): saves a scenario's start-up
        runs = [latency_runs([LatencyScenario('one_hop', s.hop_seconds, e)
                              for e in executors])]
    else:           # alternating runs, so that a burst of load on the machine hits both
        runs = [[latency_run('one_hop', s.hop_seconds, e) for e in executors]
                for _ in range(s.hop_runs)]
    for k, executor in enumerate(executors):
        summary = _chain_summary([run[k] for run in runs])
        summary['concurrent_with_other_executor'] = s.quick
        if 'p99_ms' in summary:
            figures[f'one_hop_{executor}_p50_ms'] = summary['p50_ms']
            figures[f'one_hop_{executor}_p99_ms'] = summary['p99_ms']
        details[f'one_hop_{executor}'] = summary
    nodes = [os.path.join(PACKAGE_ROOT, 'cdpm_twin', 'nodes', f'{n}.py')
             for n in ('kinematics_node', 'safety_monitor')]
    have_twin = all(os.path.exists(n) for n in nodes)
    # bare and twin, separate and composed, alternate, so that a burst of load on the
    # machine hits all of them; medians
    details['publish_cost'] = publish_cost(s.publish_calls)
    kinds = ('bare', 'twin', 'bare_composed', 'twin_composed') if have_twin else ('bare',)
    chain_runs = {kind: [] for kind in kinds}
    for _ in range(s.chain_runs):
        for kind in kinds:
            chain_runs[kind].append(latency_run(kind, s.chain_seconds, 'events'))
    bare_runs, twin_runs = chain_runs['bare'], chain_runs.get('twin', [])
    bare = _chain_summary(bare_runs)
    details['bare_chain'] = bare
    for key in ('p50_ms', 'p99_ms', 'max_ms', 'lost'):
        if key in bare:
            baseline[f'bare_chain_{key}'] = bare[key]
    if have_twin:
        twin = _chain_summary(twin_runs)
    else:
        twin = {'not_available': 'twin nodes (kinematics_node, safety_monitor) not written yet'}
    details['twin_chain'] = twin
    if s.sweep_rates_hz and 'p99_ms' in twin:
        _rate_sweep(s, figures, baseline, details)
    if 'cpu_us_per_message' in bare:
        baseline['bare_chain_cpu_us_per_command'] = sum(bare['cpu_us_per_message'].values())
    if 'cpu_us_per_message' in twin:
        figures['twin_cpu_us_per_command'] = sum(twin['cpu_us_per_message'].values())
    meets = None
    if 'p99_ms' in twin:
        for key in ('p50_ms', 'p99_ms', 'max_ms', 'lost'):
            figures[f'twin_{key}'] = twin[key]
        if 'p99_ms' in bare:
            figures['twin_p99_over_bare_p99'] = twin['p99_ms'] / bare['p99_ms']
        meets = (twin['p99_ms'] <= 2.0 and twin['lost'] == 0
                 and figures.get('twin_p99_over_bare_p99', np.inf) <= 1.25)
    if have_twin:
        # the same two deployments with both nodes in one process, against a bare chain
        # whose two relays share one process too (the same hops)
        bare_c, twin_c = (_chain_summary(chain_runs[k]) for k in ('bare_composed',
                                                                  'twin_composed'))
        details['bare_chain_composed'], details['twin_chain_composed'] = bare_c, twin_c
        for key in ('p50_ms', 'p99_ms', 'max_ms', 'lost'):
            if key in bare_c:
                baseline[f'bare_composed_{key}'] = bare_c[key]
            if key in twin_c:
                figures[f'twin_composed_{key}'] = twin_c[key]
        for summary, name, into in ((bare_c, 'bare_composed', baseline),
                                    (twin_c, 'twin_composed', figures)):
            if 'cpu_us_per_message' in summary:
                into[f'{name}_cpu_us_per_command'] = sum(
                    summary['cpu_us_per_message'].values())
        if 'p99_ms' in twin_c and 'p99_ms' in bare_c:
            figures['twin_composed_p99_over_bare_composed_p99'] = \
                twin_c['p99_ms'] / bare_c['p99_ms']
            meets_composed = (twin_c['p99_ms'] <= 2.0 and twin_c['lost'] == 0 and
                              figures['twin_composed_p99_over_bare_composed_p99'] <= 1.25)
            # the goal is met if one of the two deployments meets all three parts of it
            meets = bool(meets) or meets_composed
    out = {'figures': figures, 'baseline': baseline, 'meets_goal': meets,
           'details': details}
    missing = {k: v['not_available'] for k, v in details.items() if 'not_available' in v}
    if missing:
        out['partly_not_available'] = missing
    if not figures:
        out = {'not_available': '; '.join(f'{k}: {v.get("not_available")}'
                                          for k, v in details.items()), 'details': details}
    return out


def _count_bag_messages(bag_dir: str) -> dict:
    from mcap.reader import make_reader
    counts = {}
    for root, _dirs, files in os.walk(bag_dir):
        for name in sorted(files):
            if not name.endswith('.mcap'):
                continue
            with open(os.path.join(root, name), 'rb') as stream:
                reader = make_reader(stream)
                for _schema, channel, _message in reader.iter_messages():
                    counts[channel.topic] = counts.get(channel.topic, 0) + 1
    return counts


def row5(ctx) -> dict:
    s = ctx['s']
    if not os.path.exists(os.path.join(PACKAGE_ROOT, 'cdpm_twin', 'nodes', 'recorder.py')):
        return {'not_available': 'cdpm_twin/nodes/recorder.py not written yet'}
    relay = ['-m', 'cdpm_twin.bench.relay']
    with tempfile.TemporaryDirectory(prefix='cdpm_bench_recorder_') as workdir:
        procs = Processes(workdir, _domain())
        bag = os.path.join(workdir, 'bag')
        sent_file = os.path.join(workdir, 'sent.json')
        try:
            import psutil
            from .relay import twin_topic_names
            # the publisher's topics, candidate_setpoints included (not a default topic)
            topics = ','.join(twin_topic_names())
            recorder = procs.start_node('recorder', ['-p', f'output_dir:={bag}',
                                                     '-p', f'topics:=[{topics}]'])
            source = procs.start('topics', relay + ['topics', '--rate', '1000', '--duration',
                                                    str(s.recorder_seconds), '--out',
                                                    sent_file])
            recorder_cpu = psutil.Process(recorder.pid)
            try:
                source.wait(s.recorder_seconds + 60.0)
            except subprocess.TimeoutExpired:
                return {'not_available': 'recorder row: the publisher did not finish'}
            time.sleep(0.5)
            # the recorder's CPU (all its threads) over its whole life: start-up and
            # discovery included, so an upper bound of its cost per message
            cpu = recorder_cpu.cpu_times()
            recorder_cpu_s = cpu.user + cpu.system
            procs.stop(recorder, timeout=30.0)
            if not os.path.exists(sent_file):
                return {'not_available': f'recorder row: publisher failed: '
                                         f'{procs.log_tail("topics")}'}
            with open(sent_file, encoding='utf-8') as stream:
                sent = json.load(stream)
            if not sent['matched']:
                return {'not_available': 'recorder did not subscribe every topic within 30 s: '
                                         f'{procs.log_tail("recorder")}'}
            try:
                written = _count_bag_messages(bag)
            except Exception as error:  # noqa: BLE001 - report, do not crash the bench
                return {'not_available': f'cannot read the bag: {error!r}'}
        finally:
            procs.stop_all()
    written = {(t if t.startswith('/') else '/' + t): n for t, n in written.items()}

    def count(topic):
        return written.get(topic if topic.startswith('/') else '/' + topic, 0)

    total_sent = sum(sent['sent'].values())
    total_written = sum(count(t) for t in sent['sent'])
    lost = {t: n - count(t) for t, n in sent['sent'].items()}
    return {
        'figures': {'messages_per_s_written': total_written / sent['seconds'],
                    'lost': int(sum(max(v, 0) for v in lost.values())),
                    'recorder_cpu_us_per_message':
                        recorder_cpu_s * 1e6 / max(total_written, 1)},
        'baseline': {},
        'meets_goal': sum(max(v, 0) for v in lost.values()) == 0,
        'details': {'topics': len(sent['sent']), 'seconds': sent['seconds'],
                    'sent': total_sent, 'written': total_written,
                    'publish_rate_achieved_per_topic_hz':
                        total_sent / len(sent['sent']) / sent['seconds'],
                    'lost_per_topic': lost, 'written_per_topic': written,
                    'all_acked': sent['all_acked']},
    }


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
