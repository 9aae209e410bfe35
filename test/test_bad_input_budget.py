"""Bad input costs the nodes little and never silences them (real processes over DDS).

A stream of the worst inputs the fail-safe issue names (100k names, 10 MB payloads, truncated
CDR, a NUL in the frame id), at the kinematics node's `pose_command` and at the monitor's
`pose_to_check`, for several seconds:
- every one of them is answered: a 'rejected: ...' verdict under its stamp;
- the CPU the two node processes spend on each (psutil, all threads, DDS included, less their
  idle CPU) exceeds what a bare raw subscriber process spends on the same bytes in the same
  run (the cost of DDS delivering them to any node: a 10 MB message costs ~20 ms on this VM)
  by at most 10 ms;
- /diagnostics from both nodes keeps arriving: no gap over 1 s from the start of the stream
  to its end (the monitor publishes every 0.5 s, the kinematics node every 1 s).
"""
import collections
import os
import struct
import subprocess
import sys
import threading
import time

import psutil
import pytest

from cdpm_twin.nodes.messages import stamp_text
from live_helpers import (REPO_ROOT, Twin, node_env, status_values, stop_process,
                          verdict_values)
from test_bad_commands import joint_state, serialized, wire_nul

pytestmark = pytest.mark.ros

DOMAIN_ID = None            # the session's (conftest.py)
BUDGET_CODE = 11            # nanosec code of the stamps of this module's bad inputs
ROUNDS = 8                  # rounds of every case below
SEND_PERIOD_S = 0.06        # between two bad inputs
WORK_PER_INPUT_MAX_S = 0.010   # the node's own work per bad input, beyond DDS's delivery
SINK_TOPIC = 'bad_input_sink'
DIAGNOSTICS_GAP_MAX_S = 1.0

# (topic, CDR bytes of the message with stamp (0, 0)): built once, the stamp patched per send
CASES = [
    ('names_100k', 'pose_command',
     serialized(joint_state((0, 0), name=['x'] * 100_000, position=[], velocity=[]))),
    ('names_100k_to_check', 'pose_to_check',
     serialized(joint_state((0, 0), name=['x'] * 100_000, position=[], velocity=[]))),
    ('payload_10mb', 'pose_command', serialized(joint_state((0, 0), effort=[0.0] * 1_310_720))),
    ('payload_10mb_to_check', 'pose_to_check',
     serialized(joint_state((0, 0), effort=[0.0] * 1_310_720))),
    ('truncated_cdr', 'pose_command', serialized(joint_state((0, 0)))[:-20]),
    ('truncated_cdr_to_check', 'pose_to_check', serialized(joint_state((0, 0)))[:-20]),
    ('nul_frame', 'pose_command',
     wire_nul(joint_state((0, 0), frame_id='worldXevil'), 'worldXevil')),
    ('nul_frame_to_check', 'pose_to_check',
     wire_nul(joint_state((0, 0), frame_id='worldXevil'), 'worldXevil')),
]


def with_stamp(cdr: bytes, stamp) -> bytes:
    """CDR bytes of a JointState with header.stamp replaced: it follows the 4-byte
    encapsulation header (int32 sec, uint32 nanosec, little endian)."""
    return cdr[:4] + struct.pack('<iI', *stamp) + cdr[12:]


def process_cpu_s(procs) -> float:
    """User + system CPU time of the processes, every thread (DDS's included) [s]."""
    return sum(sum(psutil.Process(p.pid).cpu_times()[:2]) for p in procs)


def sink_main() -> int:
    """The baseline: a bare rclpy process with a raw JointState subscription that does nothing
    with what it takes (run as `python test_bad_input_budget.py`)."""
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from sensor_msgs.msg import JointState

    from cdpm_twin.nodes.safety_monitor import STREAM_QOS
    rclpy.init()
    node = rclpy.create_node('bad_input_sink')
    node.create_subscription(JointState, SINK_TOPIC, lambda raw: None, STREAM_QOS, raw=True)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    return 0


@pytest.fixture(scope='module')
def twin(tmp_path_factory):
    folder = tmp_path_factory.mktemp('bad_input_budget')
    twin = Twin(folder, {}, DOMAIN_ID)
    from cdpm_twin.nodes.processes import start
    twin.sink = start([sys.executable, os.path.abspath(__file__)], env=node_env(DOMAIN_ID),
                      cwd=REPO_ROOT, stdout=subprocess.DEVNULL)
    try:
        yield twin.start()
    finally:
        stop_process(twin.sink)
        twin.close()


def test_bad_input_stream_is_answered_cheaply_and_diagnostics_never_pause(twin):
    from diagnostic_msgs.msg import DiagnosticStatus
    from sensor_msgs.msg import JointState

    from cdpm_twin.nodes.safety_monitor import STREAM_QOS
    probe = twin.probe
    # verdicts into a deep queue of their own: the probe's latched subscription keeps only 1
    verdicts, lock = {}, threading.Lock()

    def on_verdict(msg):
        with lock:
            verdicts[verdict_values(msg).get('stamp')] = msg
    probe.node.create_subscription(DiagnosticStatus, 'verdict', on_verdict, STREAM_QOS)
    publishers = {topic: probe.node.create_publisher(JointState, topic, STREAM_QOS)
                  for topic in ('pose_command', 'pose_to_check', SINK_TOPIC)}
    probe.wait_for(lambda: all(p.get_subscription_count() >= 1 for p in publishers.values()),
                   10.0, 'the nodes on pose_command and pose_to_check, the sink')
    nodes, sink = (twin.kinematics, twin.monitor), (twin.sink,)
    idle_s = 2.0
    cpu_before_idle = process_cpu_s(nodes), process_cpu_s(sink)
    time.sleep(idle_s)
    idle_cpu_per_s = (process_cpu_s(nodes) - cpu_before_idle[0]) / idle_s
    sink_idle_cpu_per_s = (process_cpu_s(sink) - cpu_before_idle[1]) / idle_s

    def sink_cpu_per_message_s(cdr: bytes) -> float:
        """The sink's CPU per message of these bytes, less its idle CPU [s]."""
        begin, cpu_before = time.monotonic(), process_cpu_s(sink)
        for k in range(ROUNDS):
            publishers[SINK_TOPIC].publish(with_stamp(cdr, (k, 0)))
            time.sleep(SEND_PERIOD_S)
        time.sleep(0.2)   # the last one delivered
        return (process_cpu_s(sink) - cpu_before
                - sink_idle_cpu_per_s * (time.monotonic() - begin)) / ROUNDS

    start = time.monotonic()
    sent, work_per_input_s, delivery_s = {}, {}, {}
    for c, (name, topic, cdr) in enumerate(CASES):
        delivery_s[name] = sink_cpu_per_message_s(cdr)
        case_start, cpu_before = time.monotonic(), process_cpu_s(nodes)
        keys = set()
        for k in range(ROUNDS):
            stamp = (5000 + c * ROUNDS + k, BUDGET_CODE)
            keys.add(stamp_text(stamp))
            sent[stamp_text(stamp)] = name
            publishers[topic].publish(with_stamp(cdr, stamp))
            time.sleep(SEND_PERIOD_S)
        deadline = time.monotonic() + 10.0
        while not keys <= verdicts.keys() and time.monotonic() < deadline:
            time.sleep(0.01)
        elapsed_s = time.monotonic() - case_start
        work_per_input_s[name] = (process_cpu_s(nodes) - cpu_before
                                  - idle_cpu_per_s * elapsed_s) / ROUNDS - delivery_s[name]
    end = time.monotonic()

    with lock:
        answered = dict(verdicts)
    unanswered = collections.Counter(sent[key] for key in sent.keys() - answered.keys())
    assert not unanswered, f'no verdict for {dict(unanswered)} of {ROUNDS} each'
    wrong = {sent[key]: answered[key].message for key in sent
             if not answered[key].message.startswith('rejected: ')}
    assert not wrong, wrong

    gaps = {}
    for suffix in ('safety_monitor: verdicts', 'kinematics_node: commands'):
        arrivals = [start] + [t for t, array in list(probe.diagnostics)
                              if start <= t <= end
                              and any(s.name.endswith(suffix) for s in array.status)] + [end]
        gaps[suffix] = max(b - a for a, b in zip(arrivals, arrivals[1:]))
    print(f'\n{len(sent)} bad inputs in {end - start:.2f} s; node CPU per bad input '
          'beyond what a bare subscriber spends on it: '
          + ', '.join(f'{k} {1e3 * v:.2f} ms (bare {1e3 * delivery_s[k]:.2f} ms)'
                      for k, v in work_per_input_s.items())
          + '; longest /diagnostics gap: ' + ', '.join(f'{k} {v:.2f} s' for k, v in gaps.items()))
    # the process figure is noisy per case (10 ms CPU ticks; DDS resends fragments of a large
    # message at its own pace): its bound holds for the mean over every bad input, and the
    # nodes' own account of each message (from its take to its answer) for every one
    mean_work_s = sum(work_per_input_s.values()) / len(work_per_input_s)
    assert mean_work_s <= WORK_PER_INPUT_MAX_S, work_per_input_s
    for suffix, count in (('safety_monitor: command stream', ROUNDS * len(CASES) // 2),
                          ('kinematics_node: commands', ROUNDS * len(CASES) // 2)):
        values = status_values(probe.wait_for(lambda: next(
            (s for t, array in reversed(probe.diagnostics) if t > end for s in array.status
             if s.name.endswith(suffix)), None), 3.0, f'a status {suffix!r}'))
        print(f'{suffix}: screened_out {values["screened_out"]}, '
              f'screened_work_max_ms {values["screened_work_max_ms"]}')
        assert int(values['screened_out']) >= count
        assert float(values['screened_work_max_ms']) <= 1e3 * WORK_PER_INPUT_MAX_S
    for suffix, gap_s in gaps.items():
        assert gap_s <= DIAGNOSTICS_GAP_MAX_S, (suffix, gap_s)
    twin.assert_alive()


if __name__ == '__main__':
    sys.exit(sink_main())
