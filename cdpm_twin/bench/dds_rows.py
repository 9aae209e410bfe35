"""Benchmark rows 4 and 5 over DDS (rows and goals: `bench.suite`): 4, command -> approved
setpoint end to end for the twin against the bare relay chain with the same hops, separate
and composed, plus the rate sweep (100 Hz, 500 Hz, 1 kHz, with and without the recorder);
5, the recorder on every twin topic at 1 kHz. Each row takes `ctx` and returns its figures,
baseline and details.
"""
from __future__ import annotations

import json
import os
import subprocess
import tempfile
import time

import numpy as np

from .scenarios import (PACKAGE_ROOT, LatencyScenario, Processes, bench_domain, chain_summary,
                        latency_run, latency_runs, publish_cost)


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
        summary = chain_summary([run[k] for run in runs])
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
    if s.quick:     # the chains at once (separate domains), as the one-hop runs: a smoke run
        together = latency_runs([LatencyScenario(kind, s.chain_seconds, 'events')
                                 for kind in kinds])
        for kind, run in zip(kinds, together):
            run['concurrent_with_other_chains'] = True
            chain_runs[kind].append(run)
    for _ in range(0 if s.quick else s.chain_runs):
        for kind in kinds:
            chain_runs[kind].append(latency_run(kind, s.chain_seconds, 'events'))
    bare_runs, twin_runs = chain_runs['bare'], chain_runs.get('twin', [])
    bare = chain_summary(bare_runs)
    details['bare_chain'] = bare
    for key in ('p50_ms', 'p99_ms', 'max_ms', 'lost'):
        if key in bare:
            baseline[f'bare_chain_{key}'] = bare[key]
    if have_twin:
        twin = chain_summary(twin_runs)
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
        bare_c, twin_c = (chain_summary(chain_runs[k])
                          for k in ('bare_composed', 'twin_composed'))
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
        procs = Processes(workdir, bench_domain())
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
