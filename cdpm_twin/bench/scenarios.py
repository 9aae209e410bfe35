"""The processes of benchmark rows 4 and 5: `LatencyScenario` starts a command source, the twin
(kinematics node + safety monitor, separate or composed), a bare relay chain with the same
hops (bench/relay.py) or the recorder, and a sink, each in a process of its own on a DDS
domain of its own (CDPM_TWIN_BENCH_DOMAINS), and measures latency, loss and CPU per command;
`publish_cost` times one publish back to back and 1 ms apart.
"""
from __future__ import annotations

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
from .model_rows import SAFE_POSE
from .timing import median

PACKAGE_ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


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


def bench_domain() -> int:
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
        self.procs = Processes(self.workdir, bench_domain())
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


def chain_summary(runs: list) -> dict:
    """Runs of one scenario (one-hop or chain latency runs): median p50 / p99 and CPU per
    message, max of max, sum of lost; the runs themselves under 'runs'."""
    ok = [r for r in runs if 'p99_ms' in r]
    if not ok:
        return {'not_available': runs[0].get('not_available', 'no figures') if runs
                else 'no runs', 'runs': runs}
    out = {'runs': runs, 'p50_ms': median([r['p50_ms'] for r in ok]),
           'p99_ms': median([r['p99_ms'] for r in ok]),
           'max_ms': max(r['max_ms'] for r in ok), 'lost': sum(r['lost'] for r in ok),
           'sent': sum(r['sent'] for r in ok), 'seconds_per_run': ok[0]['seconds'],
           'p99_ms_per_run': [r['p99_ms'] for r in ok]}
    cpu = [r['cpu_us_per_message'] for r in ok if 'cpu_us_per_message' in r]
    if cpu:
        out['cpu_us_per_message'] = {name: median([c[name] for c in cpu if name in c])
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
            procs = Processes(workdir, bench_domain())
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
