"""The safety monitor as a managed (lifecycle) node, with real processes over DDS.

The monitor starts with autostart:=false in its own process; this process drives it through
the standard lifecycle_msgs services (`/safety_monitor/change_state`, `get_state`,
`get_available_transitions`) and sends a command in every state: nothing is approved
outside `active`, an inactive monitor vetoes 'inactive' (a verdict, never silence) and says
`inactive` on gate_state, and deactivate and shutdown put the hold (the last approved
positions, zero velocity) on approved_setpoints. A bad key with autostart false makes
configure fail (the log names the key) and leaves the node unconfigured.
"""
import os
import time

import pytest
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetAvailableTransitions, GetState

from live_helpers import (NODE_START_TIMEOUT_S, WARMUP_POSE, Probe, params_path, read_log,
                          spawn_node, stop_process,
                          verdict_values, wait_until)
from cdpm_twin.nodes.messages import pose_joint_state, stamp_text

# starts nodes, but nothing here depends on CPU headroom: runs in the parallel phase
# (.ci/test.sh)
pytestmark = [pytest.mark.ros, pytest.mark.timing_free]

MONITOR = '/safety_monitor'
SERVICE_TIMEOUT_S = 30.0     # configure loads the kernels (from the cache: ~1 s; loaded: ~10 s)


class LifecycleClient:
    """The lifecycle_msgs services of one node, called from the probe's node (its executor
    spins in the probe's thread: a call waits on the future)."""

    def __init__(self, probe, node_name: str):
        node = probe.node
        self.change = node.create_client(ChangeState, f'{node_name}/change_state')
        self.get = node.create_client(GetState, f'{node_name}/get_state')
        self.transitions = node.create_client(GetAvailableTransitions,
                                              f'{node_name}/get_available_transitions')
        for client in (self.change, self.get, self.transitions):
            assert client.wait_for_service(timeout_sec=SERVICE_TIMEOUT_S), client.srv_name

    @staticmethod
    def _call(client, request):
        future = client.call_async(request)
        wait_until(future.done, SERVICE_TIMEOUT_S, what=f'{client.srv_name} response')
        return future.result()

    def state(self) -> str:
        return self._call(self.get, GetState.Request()).current_state.label

    def available(self) -> set:
        response = self._call(self.transitions, GetAvailableTransitions.Request())
        return {t.transition.label for t in response.available_transitions}

    def transition(self, transition_id: int) -> bool:
        request = ChangeState.Request(transition=Transition(id=transition_id))
        return self._call(self.change, request).success


@pytest.fixture
def probe():
    p = Probe('lifecycle_probe')      # the session's domain (ROS_DOMAIN_ID)
    yield p
    p.close()


def send(probe, stamp):
    """pose_to_check of the commissioning pose (safe, zero motion) straight to the monitor."""
    probe.check_pub.publish(pose_joint_state(WARMUP_POSE, stamp))
    return probe.wait_verdict(stamp_text(stamp), timeout=10.0)


def approved_since(probe, since):
    return [m for t, m in probe.approved if t >= since]


def wait_gate_state(probe, state, since):
    return probe.wait_gate(lambda g: g.state == state, timeout=10.0, since=since)


def test_transitions_from_another_process_gate_every_approval(probe, tmp_path):
    # a long command timeout: the hold seen after deactivate is the deactivation's, not the
    # stale stream's
    monitor = spawn_node('safety_monitor', params_path('safety_monitor.yaml'),
                         str(tmp_path / 'monitor.log'),
                         extra_args=['-p', 'autostart:=false', '-p', 'command_timeout_s:=30.0'])
    try:
        life = LifecycleClient(probe, MONITOR)
        assert life.state() == 'unconfigured'
        assert 'configure' in life.available()
        # unconfigured: no topics at all (nothing is subscribed, nothing can be approved)
        since = time.monotonic()
        probe.check_pub.publish(pose_joint_state(WARMUP_POSE, (1, 1)))
        time.sleep(1.0)
        assert probe.verdict_for(stamp_text((1, 1))) is None
        assert approved_since(probe, since) == []

        since = time.monotonic()
        assert life.transition(Transition.TRANSITION_CONFIGURE)
        assert life.state() == 'inactive'
        assert wait_gate_state(probe, 'inactive', since).reason.startswith(
            'lifecycle state inactive')
        wait_until(lambda: probe.check_pub.get_subscription_count() >= 1, NODE_START_TIMEOUT_S,
                   what='the monitor subscribing to pose_to_check')
        verdict = send(probe, (2, 1))
        assert verdict.message.startswith('veto: inactive'), verdict.message
        assert verdict_values(verdict)['criteria'] == 'inactive'
        assert verdict.name == MONITOR

        since = time.monotonic()
        assert life.transition(Transition.TRANSITION_ACTIVATE)
        assert life.state() == 'active'
        assert send(probe, (3, 1)).message == 'approved'
        approvals = probe.wait_for(lambda: approved_since(probe, since), 5.0, 'approval')
        approved = approvals[0]
        assert len(approvals) == 1

        since = time.monotonic()
        assert life.transition(Transition.TRANSITION_DEACTIVATE)
        assert life.state() == 'inactive'
        hold = probe.wait_for(lambda: approved_since(probe, since), 5.0, 'the hold')[0]
        assert list(hold.position) == list(approved.position)
        assert list(hold.velocity) == [0.0] * len(approved.position)
        wait_gate_state(probe, 'inactive', since)
        verdict = send(probe, (4, 1))
        assert verdict.message.startswith('veto: inactive'), verdict.message
        time.sleep(0.5)
        assert len(approved_since(probe, since)) == 1       # the hold, nothing after it

        # cleanup is refused (read-only parameters: a new configuration is a new process)
        assert not life.transition(Transition.TRANSITION_CLEANUP)
        assert life.state() == 'inactive'

        assert life.transition(Transition.TRANSITION_ACTIVATE)
        assert send(probe, (5, 1)).message == 'approved'
        since = time.monotonic()
        assert life.transition(Transition.TRANSITION_ACTIVE_SHUTDOWN)
        assert life.state() == 'finalized'
        hold = probe.wait_for(lambda: approved_since(probe, since), 5.0, 'the hold')[0]
        assert list(hold.velocity) == [0.0] * len(hold.position)
        verdict = send(probe, (6, 1))
        assert verdict.message.startswith('veto: inactive: the monitor is finalized')
        time.sleep(0.5)
        assert len(approved_since(probe, since)) == 1
        assert monitor.poll() is None
    finally:
        assert stop_process(monitor) == 0, read_log(monitor)


def test_a_bad_key_fails_configure_naming_it_and_changes_nothing(probe, tmp_path):
    monitor = spawn_node('safety_monitor', params_path('safety_monitor.yaml'),
                         str(tmp_path / 'monitor.log'),
                         extra_args=['-p', 'autostart:=false', '-p', 'sigma_min_treshold:=1.0'])
    try:
        life = LifecycleClient(probe, MONITOR)
        assert not life.transition(Transition.TRANSITION_CONFIGURE)
        assert life.state() == 'unconfigured'
        assert not life.transition(Transition.TRANSITION_CONFIGURE)    # the same, again
        assert life.state() == 'unconfigured'
        assert monitor.poll() is None
        assert probe.node.count_publishers('approved_setpoints') == 0
    finally:
        assert stop_process(monitor) == 0
    log = read_log(monitor)
    assert "configure failed: parameter 'sigma_min_treshold': unknown" in log, log


def test_with_autostart_a_bad_key_still_stops_start_up(tmp_path):
    log_path = str(tmp_path / 'monitor.log')
    monitor = spawn_node('safety_monitor', params_path('safety_monitor.yaml'), log_path,
                         extra_args=['-p', 'sigma_min_treshold:=1.0'])
    assert monitor.wait(60) == 2
    lines = [line for line in read_log(monitor).splitlines() if line.strip()]
    assert lines == ["[safety_monitor] start-up failed: parameter 'sigma_min_treshold': "
                     'unknown (a typo?); known: ' + lines[0].split('known: ')[1]], lines
    assert os.path.exists(log_path)
