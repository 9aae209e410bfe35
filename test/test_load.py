"""Load: a 1 kHz command stream with zero loss, and a 10 kHz flood.

Real processes over DDS: kinematics_node, safety_monitor, a streamer process that publishes
pose_command at a fixed rate (a slow loop of safe poses, test/reliability_helpers.py), a
recorder process of approved_setpoints, and this test's probe on /diagnostics. The RSS of both
nodes is sampled with psutil during the run.

- 500 Hz for 5 s (CI) and 1 kHz for 60 s (CDPM_TWIN_LONG=1): every command is checked and
  approved (the stream is safe and continuous): zero loss end to end, in order; /diagnostics
  published and arriving at least once a second; RSS bounded. 1 kHz for 5 s (CI): every
  command received, what the monitor skips counted and never approved, the rest in order.
- 100 Hz for 5 s with the recorder node subscribed to its default topics (CI): zero loss, and
  every command in the bag with its resolved pose, approval, verdict and clearances. (1 kHz
  with the recorder is not lossless on this 2-core machine: doc/benchmarks.md row 4.)
- 10 kHz flood (CI 2 s, long: 10 s), more than the twin can check: both nodes stay responsive
  (each publishes its /diagnostics status at least once a second throughout), RSS bounded,
  what is dropped is counted and reported on /diagnostics (received + dropped = sent,
  checked + unchecked = forwarded), also what DDS itself loses (`lost_in_dds`, in those
  counts) while the probe's idle publishers make two writers on each command topic, and
  nothing unchecked is forwarded: every approved_setpoints message is for a command that was
  sent, safe per check_poses, with the IK positions, in command order. A status more than
  1 s after the previous one under the flood, by when it was published (header stamps) or
  when it arrived at the probe, fails the test (CI and long run).
No timing assertion beyond these liveness bounds.
"""
import gc
import os
import time

import numpy as np
import psutil
import pytest

from reliability_helpers import (KINEMATICS_STATUS, LONG, MONITOR_STATUS, NODE_START_TIMEOUT_S,
                                 REPO_ROOT,
                                 LightProbe, approved_rows, diagnostics_gaps, module_domain,
                                 read_jsonl, read_log, spawn, spawn_approved_recorder,
                                 spawn_kinematics, spawn_monitor, spawn_streamer, stamp_key,
                                 stop, stream_index, stream_pose, stream_stamp, values,
                                 verify_approved, wait_ready, wait_until)

pytestmark = pytest.mark.ros
DOMAIN_ID = module_domain(1)
PARAMS = os.path.join(REPO_ROOT, 'params')
LIVENESS_S = 1.0          # /diagnostics at least this often, from each node
RSS_GROWTH_MAX = 150 * 2**20
QUIET_S = 1.0             # a run is over when nothing has changed for this long


class Twin:
    def __init__(self, folder):
        self.folder = str(folder)
        self.kinematics = spawn_kinematics(os.path.join(PARAMS, 'kinematics_node.yaml'),
                                           os.path.join(self.folder, 'kinematics.log'),
                                           DOMAIN_ID)
        self.monitor = spawn_monitor(os.path.join(PARAMS, 'safety_monitor.yaml'),
                                     os.path.join(self.folder, 'monitor.log'), DOMAIN_ID)
        self.approved_path = os.path.join(self.folder, 'approved.jsonl')
        self.recorder = spawn_approved_recorder(self.approved_path,
                                                os.path.join(self.folder, 'recorder.log'),
                                                DOMAIN_ID)
        self.probe = LightProbe(f'load_probe_{os.getpid()}', DOMAIN_ID, verdicts=False)
        self.runs = 0
        self.next_k = 0
        self.recorder_lost = 0     # the recorder's lost total after the last run

    def start(self):
        wait_until(lambda: self.probe.pose_pub.get_subscription_count() >= 1
                   and self.probe.node.count_publishers('approved_setpoints') >= 1,
                   NODE_START_TIMEOUT_S, what='discovery')
        wait_ready(self.approved_path)
        self.probe.wait_status(MONITOR_STATUS + 'verdicts', timeout=10.0)
        self.probe.wait_status(KINEMATICS_STATUS, timeout=10.0)
        return self

    def assert_alive(self):
        for proc in (self.kinematics, self.monitor, self.recorder):
            if proc.poll() is not None:
                raise AssertionError(f'{proc.args} exited with {proc.returncode}:\n'
                                     f'{read_log(proc)[-4000:]}')

    def counters(self, since):
        monitor = {**values(self.probe.wait_status(MONITOR_STATUS + 'verdicts', since=since)),
                   **values(self.probe.wait_status(MONITOR_STATUS + 'command stream',
                                                   since=since))}
        kinematics = values(self.probe.wait_status(KINEMATICS_STATUS, since=since))
        return ({k: int(v) for k, v in monitor.items() if v.lstrip('-').isdigit()},
                {k: int(v) for k, v in kinematics.items() if v.lstrip('-').isdigit()})

    def settled(self, code, timeout=30.0):
        """The counters and this run's approved rows once nothing has changed for QUIET_S."""
        last, since = None, time.monotonic()
        deadline = since + timeout
        while True:
            time.sleep(0.25)
            m1, k1 = self.counters(time.monotonic())
            rows = [r for r in approved_rows(self.approved_path)
                    if stream_index(r['stamp'])[1] == code]
            state = (m1, k1, len(rows))
            now = time.monotonic()
            if state != last:
                last, since = state, now
            elif now - since >= QUIET_S or now > deadline:
                return m1, k1, rows

    def run(self, rate_hz, duration_s):
        """Stream for duration_s at rate_hz; returns the figures of the run."""
        self.runs += 1
        code = 100 + self.runs
        start_k = self.next_k
        out = os.path.join(self.folder, f'stream_{self.runs}.jsonl')
        m0, k0 = self.counters(time.monotonic())
        rss = {'kinematics': [], 'monitor': []}
        procs = {'kinematics': psutil.Process(self.kinematics.pid),
                 'monitor': psutil.Process(self.monitor.pid)}
        streamer = spawn_streamer(out, os.path.join(self.folder, f'streamer_{self.runs}.log'),
                                  rate_hz, duration_s, code, DOMAIN_ID, start_k=start_k,
                                  wait_subscribers=1)
        try:
            wait_until(lambda: any(r.get('start') for r in read_jsonl(out)), 30.0,
                       what='the stream to start')
            t_start, wall_start = time.monotonic(), time.time()
            while streamer.poll() is None:
                for name, proc in procs.items():
                    rss[name].append(proc.memory_info().rss)
                self.assert_alive()
                time.sleep(0.25)
                if time.monotonic() - t_start > duration_s + 60:
                    raise AssertionError('the streamer did not finish')
            t_end, wall_end = time.monotonic(), time.time()
        finally:
            stop(streamer)
        summary = [r for r in read_jsonl(out) if r.get('done')][-1]
        sent = summary['sent']
        self.next_k = summary['last_k'] + 1
        # let the twin work off its queues (on a loaded machine that takes more than a
        # fixed wait): the counters read once the nodes' counts and the recorder's rows have
        # not changed for QUIET_S
        m1, k1, rows = self.settled(code)
        monitor_times = [t for t, _ in self.probe.statuses(MONITOR_STATUS + 'verdicts',
                                                           t_start)]
        kinematics_times = [t for t, _ in self.probe.statuses(KINEMATICS_STATUS, t_start)]
        # when each node published (its header stamps, wall clock): its own liveness, apart
        # from the delivery to the probe
        published = {name: self.probe.status_stamps(status, t_start - 5.0)
                     for name, status in (('monitor', MONITOR_STATUS + 'verdicts'),
                                          ('kinematics', KINEMATICS_STATUS))}
        delta_m = {k: m1.get(k, 0) - m0.get(k, 0) for k in m1}
        delta_k = {k: k1.get(k, 0) - k0.get(k, 0) for k in k1}
        lost_total = max([r['lost'] for r in read_jsonl(self.approved_path) if 'lost' in r],
                         default=0)
        recorder_lost, self.recorder_lost = lost_total - self.recorder_lost, lost_total
        return {'code': code, 'start_k': start_k, 'sent': sent, 'summary': summary,
                'rows': rows, 'monitor': delta_m, 'kinematics': delta_k,
                'recorder_lost': recorder_lost,
                'rss': {n: (v[0], max(v), v[-1]) for n, v in rss.items() if v},
                'gap_monitor_s': diagnostics_gaps(monitor_times, t_start, t_end),
                'gap_kinematics_s': diagnostics_gaps(kinematics_times, t_start, t_end),
                'published_gap_s': {name: diagnostics_gaps(stamps, wall_start, wall_end)
                                    for name, stamps in published.items()}}

    def close(self):
        self.probe.close()
        for proc in (self.kinematics, self.monitor, self.recorder):
            stop(proc)


@pytest.fixture(scope='module')
def twin(tmp_path_factory):
    # The probe that times the /diagnostics arrivals is a thread of this pytest process,
    # whose heap holds every earlier module's objects: its full collections stalled every
    # thread for 50-600 ms (measured with gc.callbacks, 3 modules before this one). Frozen,
    # those objects are out of the collector's way for this module, as in the nodes.
    gc.collect()
    gc.freeze()
    system = Twin(tmp_path_factory.mktemp('load'))
    try:
        yield system.start()
    finally:
        system.close()
        gc.unfreeze()


def commanded(run):
    ks = np.arange(run['start_k'], run['start_k'] + run['sent'])
    poses = stream_pose(ks)
    return {stamp_key(stream_stamp(int(k), run['code'])): p for k, p in zip(ks, poses)}


def check_forwarded(run):
    """Nothing unchecked or unknown: each approval is a sent, safe command, once, in order."""
    rows = run['rows']
    problems = verify_approved(rows, commanded(run))
    ks = [stream_index(r['stamp'])[0] for r in rows]
    assert problems == [], problems[:10]
    assert len(set(ks)) == len(ks), 'a command was approved twice'
    assert ks == sorted(ks), 'approvals out of command order'
    return ks


def report(name, run):
    figures = {k: run[k] for k in ('sent', 'gap_monitor_s', 'gap_kinematics_s',
                                   'published_gap_s')}
    figures['approved'] = len(run['rows'])
    figures['recorder_lost'] = run['recorder_lost']
    figures['rate_hz'] = round(run['summary'].get('rate_hz', 0.0), 1)
    figures['rss_mib'] = {n: [round(x / 2**20, 1) for x in v] for n, v in run['rss'].items()}
    figures['monitor'] = run['monitor']
    figures['kinematics'] = run['kinematics']
    print(f'{name}:', figures)


def assert_no_rejections(run):
    """Every streamed command is well-formed: none is dropped as malformed, so the monitor
    gets no rejection notice and rejects nothing."""
    assert run['kinematics'].get('dropped') == 0, run['kinematics']
    assert run['monitor'].get('rejection_notices') == 0, run['monitor']
    assert run['monitor'].get('rejected') == 0, run['monitor']


def assert_bounded(run):
    for name, (first, peak, _) in run['rss'].items():
        assert peak - first <= RSS_GROWTH_MAX, f'{name} RSS grew {first} -> {peak}'
    assert run['gap_monitor_s'] <= LIVENESS_S, run['gap_monitor_s']
    assert run['gap_kinematics_s'] <= LIVENESS_S, run['gap_kinematics_s']
    assert max(run['published_gap_s'].values()) <= LIVENESS_S, run['published_gap_s']


def stream(twin, rate_hz, duration_s, zero_loss=True):
    """A stream at rate_hz for duration_s. Always: every command received, and every one the
    monitor did not check counted (unchecked_overload), approvals in command order, nothing
    rejected, memory and liveness bounded. zero_loss: also every command checked and approved
    and delivered."""
    run = twin.run(rate_hz, duration_s)
    report(f'{rate_hz:.0f} Hz for {duration_s} s', run)
    sent = run['sent']
    assert sent == int(rate_hz * duration_s) + 1
    # the streamer really ran at the rate (otherwise this test tests nothing)
    assert run['summary']['elapsed_s'] <= duration_s * 1.1 + 0.5
    ks = check_forwarded(run)
    kinematics, monitor = run['kinematics'], run['monitor']
    # what a node did not take or check is counted, and nothing unchecked was approved
    assert kinematics.get('received') + kinematics.get('dropped_overload', 0) == sent
    assert kinematics.get('forwarded') == kinematics.get('received')
    assert monitor.get('checked') + monitor.get('unchecked_overload', 0) == \
        kinematics.get('forwarded'), monitor
    assert monitor.get('approved') == monitor.get('checked'), monitor
    assert ks == sorted(ks) and len(ks) == monitor.get('approved')
    assert set(ks) <= set(range(run['start_k'], run['start_k'] + sent))
    # nobody here subscribes to clearances or markers: neither is built (lazy outputs)
    assert monitor.get('clearances_not_subscribed') == monitor.get('checked'), monitor
    assert_no_rejections(run)
    assert_bounded(run)
    if zero_loss:
        assert kinematics.get('forwarded') == sent
        assert monitor.get('checked') == sent
        assert ks == list(range(run['start_k'], run['start_k'] + sent))
        assert monitor.get('markers_not_subscribed', 0) >= 0.5 * duration_s / 0.1, monitor


def test_500hz_stream_has_zero_loss(twin):
    stream(twin, 500.0, 5.0)


def test_1khz_stream_is_checked_or_counted(twin):
    """At 1 kHz the monitor on this 2-core machine may fall behind (the fail-safe gate's
    per-command work: doc/benchmarks.md row 4); whatever it skips is counted, never approved.
    Zero loss at 1 kHz is the goal of the long run."""
    stream(twin, 1000.0, 5.0, zero_loss=False)


@pytest.mark.slow
@pytest.mark.skipif(not LONG, reason='long run: set CDPM_TWIN_LONG=1')
def test_1khz_stream_for_a_minute_has_zero_loss(twin):
    stream(twin, 1000.0, 60.0)


class BagRecorder:
    """The package's recorder node with its default topics (params/recorder.yaml), for one
    run: started before the stream, matched by the monitor's outputs, stopped after it (the
    bag closed), then read back."""

    TOPICS = ('/pose_command', '/pose_to_check', '/approved_setpoints', '/verdict',
              '/clearances')

    def __init__(self, twin, name):
        from cdpm_twin.nodes.processes import node_command
        self.twin = twin
        self.bag = os.path.join(twin.folder, name)
        self.log = os.path.join(twin.folder, f'{name}.log')
        command = node_command('recorder', os.path.join(PARAMS, 'recorder.yaml'),
                               {'output_dir': self.bag})
        self.proc = spawn(command[1:], self.log, DOMAIN_ID)

    def wait_subscribed(self):
        def subscribed():
            text = open(self.log, encoding='utf-8', errors='replace').read()
            return all(f'recording {t} [' in text for t in self.TOPICS)
        wait_until(subscribed, NODE_START_TIMEOUT_S, what='the recorder to subscribe')
        # the monitor builds clearances only for a matched subscriber (lazy output)
        wait_until(lambda: int(values(self.twin.probe.wait_status(
            MONITOR_STATUS + 'outputs', since=time.monotonic())).get('clearances', 0)) >= 1,
            10.0, what='the monitor to match the recorder')

    def close(self):
        assert stop(self.proc) == 0, read_log(self.proc)[-2000:]

    def stamps(self, code):
        """{topic: [stamp text]} of this run's commands in the bag: verdicts by their 'stamp'
        value, the rest by header.stamp."""
        from cdpm_twin.bag_io.reader import read_bag_messages
        out = {t: [] for t in self.TOPICS}
        for topic, _type, _t, msg in read_bag_messages(self.bag, self.TOPICS):
            if topic == '/verdict':
                key = next((kv.value for kv in msg.values if kv.key == 'stamp'), '')
            else:
                key = stamp_key((msg.header.stamp.sec, msg.header.stamp.nanosec))
            if key and stream_index(key)[1] == code:
                out[topic].append(key)
        return out


def recorded_stream(twin, rate_hz, duration_s):
    """A stream at rate_hz for duration_s with the recorder subscribed to its default
    topics: zero loss (every command checked, approved, delivered) and every command in the
    bag with its resolved pose, its approval, its verdict and its clearances, once each."""
    recorder = BagRecorder(twin, f'bag_{twin.runs + 1}')
    try:
        recorder.wait_subscribed()
        run = twin.run(rate_hz, duration_s)
    finally:
        recorder.close()
    report(f'{rate_hz:.0f} Hz for {duration_s} s, recorded', run)
    sent = run['sent']
    assert sent == int(rate_hz * duration_s) + 1
    assert run['summary']['elapsed_s'] <= duration_s * 1.1 + 0.5
    ks = check_forwarded(run)
    kinematics, monitor = run['kinematics'], run['monitor']
    assert kinematics.get('forwarded') == sent, kinematics
    assert monitor.get('checked') == sent and monitor.get('approved') == sent, monitor
    assert ks == list(range(run['start_k'], run['start_k'] + sent))
    # subscribed: every clearance built (none skipped as not subscribed)
    assert monitor.get('clearances_not_subscribed') == 0, monitor
    assert_no_rejections(run)
    assert_bounded(run)
    expected = sorted(stamp_key(stream_stamp(k, run['code']))
                      for k in range(run['start_k'], run['start_k'] + sent))
    in_bag = recorder.stamps(run['code'])
    missing = {t: len(set(expected) - set(v)) for t, v in in_bag.items()}
    assert all(n == 0 for n in missing.values()), missing
    assert all(sorted(v) == expected for v in in_bag.values()), \
        {t: len(v) for t, v in in_bag.items()}
    return run


def test_100hz_stream_recorded_has_every_verdict_in_the_bag(twin):
    """The rate users run today, with the recorder: nothing lost, everything in the bag."""
    recorded_stream(twin, 100.0, 5.0)


def flood(twin, duration_s):
    run = twin.run(10_000.0, duration_s)
    report(f'10 kHz flood for {duration_s} s', run)
    sent = run['sent']
    # a flood: several times what the nodes take (a loaded 2-core machine sent 4,400 Hz)
    assert run['summary'].get('rate_hz', 0) >= 3000, 'the flood was not a flood'
    check_forwarded(run)
    kin, mon = run['kinematics'], run['monitor']
    # what was not handled is counted and reported: nothing vanishes silently
    assert kin['received'] + kin['dropped_overload'] == sent, kin
    assert kin['forwarded'] == kin['received']
    assert mon['checked'] + mon['unchecked_overload'] == kin['forwarded'], (mon, kin)
    assert_no_rejections(run)
    # the test's recorder is a plain subscriber: what the monitor's writer overwrote before
    # the recorder acknowledged it, DDS reports to the recorder as lost
    lost = run['recorder_lost']
    assert len(run['rows']) <= mon['approved'] <= len(run['rows']) + lost, (mon, lost)
    for name, (first, peak, _) in run['rss'].items():
        assert peak - first <= RSS_GROWTH_MAX, f'{name} RSS grew {first} -> {peak}'
    # Each node's status at least every LIVENESS_S throughout the flood, by when it was
    # published (its header stamps) and by when it arrived at the probe.
    published = run['published_gap_s']
    gaps = {'monitor': run['gap_monitor_s'], 'kinematics': run['gap_kinematics_s']}
    assert max(*gaps.values(), *published.values()) <= LIVENESS_S, (published, gaps)
    return run


def test_10khz_flood_stays_responsive_and_counts_drops(twin):
    flood(twin, 2.0)
    # and the twin goes on working: a stream right after is lossless again
    stream(twin, 500.0, 1.0)


@pytest.mark.slow
@pytest.mark.skipif(not LONG, reason='long run: set CDPM_TWIN_LONG=1')
def test_10khz_flood_for_10_s(twin):
    flood(twin, 10.0)
    stream(twin, 1000.0, 2.0)
