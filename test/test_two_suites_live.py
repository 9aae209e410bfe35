"""Two suites in two namespaces on one DDS domain, each started by bringup with the shared
parameter file params/suite.yaml (a `/**` section with keys for different nodes): both
accept it (each node ignores the keys of the others with one info line), a command to /ns1
is checked and approved by /ns1's monitor only (nothing under /ns2), and the /diagnostics
status names say whose they are ('/ns1/safety_monitor: collision').

The policy's pure parts: test/test_parameters_policy.py.
"""
import time

import pytest

from live_helpers import WARMUP_POSE, Probe, params_path, verdict_values, wait_until
from test_bringup import POSE_ARGS, Bringup
from cdpm_twin.nodes.messages import pose_joint_state, stamp_text

# starts nodes, but nothing here depends on CPU headroom: runs in the parallel phase
# (.ci/test.sh)
pytestmark = [pytest.mark.ros, pytest.mark.timing_free]

SUITE_FILE = params_path('suite.yaml')
NAMESPACES = ('/ns1', '/ns2')


def _send_until_checked(probe, pose, first_stamp_s: int, timeout: float = 60.0):
    """pose_command sent again every 0.5 s until a verdict comes back (the suite is matched
    end to end); the verdict and the stamp it answers."""
    deadline = time.monotonic() + timeout
    k = 0
    while True:
        k += 1
        stamp = (first_stamp_s, k)
        probe.pose_pub.publish(pose_joint_state(pose, stamp))
        try:
            return probe.wait_verdict(stamp_text(stamp), timeout=0.5), stamp
        except TimeoutError:
            assert time.monotonic() < deadline, 'no verdict from the suite'


def test_two_suites_in_two_namespaces_do_not_cross_talk(tmp_path):
    suites = {}
    for ns, record in zip(NAMESPACES, (True, False)):
        folder = tmp_path / ns.strip('/')
        folder.mkdir()
        suites[ns] = Bringup(folder, '--bag-dir', str(folder / 'bag'),
                             '--initial-pose', *POSE_ARGS,
                             *([] if record else ['--no-recorder']),
                             '--ros-args', '-r', f'__ns:={ns}', '--params-file', SUITE_FILE)
    probes = {ns: Probe(f'suite_probe_{ns.strip("/")}', namespace=ns)
              for ns in NAMESPACES}
    try:
        for bringup in suites.values():
            bringup.pids()
        wanted = {(n, ns) for ns in NAMESPACES for n in ('safety_monitor', 'kinematics_node')}
        wanted.add(('recorder', '/ns1'))
        node = probes['/ns1'].node
        wait_until(lambda: wanted <= set(node.get_node_names_and_namespaces()), 60,
                   what='both suites')
        since = time.monotonic()
        verdict, stamp = _send_until_checked(probes['/ns1'], WARMUP_POSE, 100)
        assert verdict.message == 'approved', verdict.message
        assert verdict.name == '/ns1/safety_monitor'
        ns1 = probes['/ns1']
        approved = ns1.wait_for(lambda: [m for t, m in ns1.approved if t >= since
                                         and stamp_text(m.header.stamp) == stamp_text(stamp)],
                                10.0, '/ns1/approved_setpoints')
        assert len(approved) == 1
        # nothing under /ns2: no verdict, no approval, no command checked by its monitor
        ns2 = probes['/ns2']
        checked = stamp_text(stamp)
        collision = {'/ns1': ns1.wait_status(
            '/ns1/safety_monitor: collision',
            lambda s: verdict_values(s).get('stamp') == checked, timeout=20.0),
            '/ns2': ns2.wait_status('/ns2/safety_monitor: collision', lambda s: True,
                                    timeout=20.0, since=time.monotonic())}
        verdicts2 = ns2.wait_status('/ns2/safety_monitor: verdicts', lambda s: True,
                                    timeout=20.0, since=time.monotonic())
        time.sleep(1.0)
        assert ns2.verdicts == [] and ns2.approved == []
        assert verdict_values(verdicts2)['sequence'] == '0'
        assert collision['/ns1'].message == 'no self-collision'
        assert collision['/ns2'].message == 'no command checked yet'
        assert all(v.name.startswith('/ns1/') for _, v in ns1.verdicts)
        # the kinematics nodes' statuses are named by namespace too; no root-namespace names
        for ns in NAMESPACES:
            probes[ns].wait_status(f'{ns}/kinematics_node: commands', lambda s: True,
                                   timeout=20.0)
        names = {s.name for _, array in ns1.diagnostics for s in array.status}
        assert not [n for n in names if not n.startswith(NAMESPACES)], names
    finally:
        for probe in probes.values():
            probe.close()
        codes = {ns: bringup.stop() for ns, bringup in suites.items()}
    for ns, bringup in suites.items():
        output = bringup.output()
        assert codes[ns] == 0, output[-3000:]
        # the shared file was accepted: each node ignored the keys meant for the others
        assert 'ignored 2 key(s) of a shared (wildcard) parameter section' in output, output
        for key in ('stroke_resolution', 'flush_interval_s', 'command_timeout_s'):
            assert key in output, (key, output[-3000:])
        assert 'start-up failed' not in output and 'exited with code' not in output, output
    # the recorder (in /ns1) took the shared file too: it ignored the keys of the gate nodes
    assert 'ignored 3 key(s) of a shared (wildcard) parameter section' in suites['/ns1'].output()
