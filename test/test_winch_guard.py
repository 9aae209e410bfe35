"""Unit tests of cdpm_twin.nodes.winch_guard: the winch driver's follow-or-hold rules, in-process
(no DDS, no clock: times are plain numbers). One test per rule, each also checking that the
same inputs with that one rule satisfied follow (so no test passes because of another rule)."""
import dataclasses
import os
import subprocess
import sys

import pytest

from cdpm_twin.nodes import gate_state
from cdpm_twin.nodes.gate_state import GateStateError, GateStateInfo, parse_gate_state
from cdpm_twin.nodes.winch_guard import Decision, GraphView, WinchGuard

GID = '01f78fd0493a2b4f0000000000001303'
OTHER_GID = '01f78fd0493a2b4f0000000000001a03'
REPO_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TIMEOUT = 0.25
NOW = 100.0


def gate(state=gate_state.ACTIVE, gid=GID, reason='checking commands') -> GateStateInfo:
    """A gate_state as the monitor sends it, through the contract's own builder and parser."""
    return parse_gate_state(gate_state.gate_state_message(
        '/safety_monitor', 'thesis', state, reason, 7, 3, '12.000000000', False, gid))


GOOD = GraphView(approved_matched=1, approved_gids=(GID,))


def decide(gate_info=None, age=0.01, graph=GOOD) -> Decision:
    if gate_info is None:
        gate_info = gate()
    return WinchGuard(TIMEOUT).decide(NOW, gate_info, NOW - age, graph)


def test_all_rules_pass_follow():
    decision = decide()
    assert decision.follow and decision.reasons == () and not decision.foreign
    assert decision.state == 'following'


def test_follow_states_are_the_contracts():
    assert WinchGuard(TIMEOUT).follow_states == gate_state.FOLLOW_STATES
    for state in gate_state.FOLLOW_STATES:
        assert decide(gate(state)).follow, state


def test_no_gate_state_yet_holds():
    decision = WinchGuard(TIMEOUT).decide(NOW, None, None, GOOD)
    assert not decision.follow and not decision.foreign
    assert decision.reasons == ('no gate_state yet (unknown means hold)',)
    assert decision.state == 'holding'


def test_malformed_gate_state_holds():
    bad = gate_state.gate_state_message('/safety_monitor', 'thesis', 'active', '', 1, 0, '',
                                        False, GID)
    bad.values = [kv for kv in bad.values if kv.key != 'approved_publisher_gid']
    with pytest.raises(GateStateError) as error:
        parse_gate_state(bad)
    decision = WinchGuard(TIMEOUT).decide(NOW, error.value, NOW, GOOD)
    assert not decision.follow and not decision.foreign
    assert len(decision.reasons) == 1
    assert decision.reasons[0].startswith('gate_state malformed: ')
    assert 'approved_publisher_gid' in decision.reasons[0]


@pytest.mark.parametrize('age', [TIMEOUT + 1e-9, 0.3, 10.0])
def test_stale_gate_state_holds(age):
    decision = decide(age=age)
    assert not decision.follow and not decision.foreign
    assert len(decision.reasons) == 1 and decision.reasons[0].startswith('gate_state stale')
    assert decide(age=TIMEOUT).follow      # the bound itself is not stale


def test_gate_state_without_arrival_time_is_stale():
    decision = WinchGuard(TIMEOUT).decide(NOW, gate(), None, GOOD)
    assert not decision.follow and 'stale' in decision.reason


@pytest.mark.parametrize('state', sorted(set(gate_state.STATES) - set(gate_state.FOLLOW_STATES)))
def test_state_not_in_follow_states_holds(state):
    decision = decide(gate(state, reason='why not'))
    assert not decision.follow and not decision.foreign
    assert decision.reasons == (f"gate state {state!r}: why not",)


def test_unknown_state_holds_even_if_it_got_past_the_parser():
    forged = dataclasses.replace(gate(), state='open')
    assert not decide(forged).follow


def test_second_approved_publisher_matched_holds_as_foreign():
    graph = GraphView(approved_matched=2, approved_gids=(GID,))
    decision = decide(graph=graph)
    assert not decision.follow and decision.foreign
    assert decision.reasons == ('2 publishers matched on approved_setpoints',)


def test_second_approved_publisher_on_the_graph_holds_as_foreign():
    # not matched (e.g. a QoS the driver's reader does not match): still another publisher
    graph = GraphView(approved_matched=1, approved_gids=(GID, OTHER_GID))
    decision = decide(graph=graph)
    assert not decision.follow and decision.foreign
    assert len(decision.reasons) == 1 and OTHER_GID in decision.reasons[0]


def test_gid_mismatch_holds_as_foreign():
    graph = GraphView(approved_matched=1, approved_gids=(OTHER_GID,))
    decision = decide(graph=graph)
    assert not decision.follow and decision.foreign
    assert decision.reasons == (f'approved_setpoints publisher {OTHER_GID} is not the '
                                f'announced {GID}',)
    # the same graph is fine when gate_state announces that GID
    assert decide(gate(gid=OTHER_GID), graph=graph).follow


def test_unverified_match_holds_as_foreign():
    # a short-lived publisher that came and went: count and graph look clean again
    graph = GraphView(approved_matched=1, approved_gids=(GID,), unverified_match=True)
    decision = decide(graph=graph)
    assert not decision.follow and decision.foreign and len(decision.reasons) == 1
    assert 'since the graph was last verified' in decision.reasons[0]


def test_no_approved_publisher_holds_not_foreign():
    decision = decide(graph=GraphView(approved_matched=0, approved_gids=()))
    assert not decision.follow and not decision.foreign
    assert decision.reasons == ('no approved_setpoints publisher matched',
                                'no approved_setpoints publisher on the graph')


@pytest.mark.parametrize('matched, on_graph', [(2, 1), (1, 2), (0, 1), (1, 0), (0, 0)])
def test_gate_state_publishers_not_exactly_one_hold(matched, on_graph):
    graph = dataclasses.replace(GOOD, gate_matched=matched, gate_publishers=on_graph)
    decision = decide(graph=graph)
    assert not decision.follow and not decision.foreign
    assert decision.reasons == (f'{matched} gate_state publishers matched, {on_graph} on the '
                                'graph (exactly 1 expected)',)


def test_every_failed_rule_is_listed_in_order():
    graph = GraphView(approved_matched=2, approved_gids=(GID, OTHER_GID), gate_matched=2)
    decision = decide(gate(gate_state.NOT_READY, reason='compiling'), age=1.0, graph=graph)
    assert not decision.follow and decision.foreign
    assert [r.split(' ')[0] for r in decision.reasons] == ['gate_state', 'gate', '2', '2', '2']
    assert decision.reason == '; '.join(decision.reasons)


def test_foreign_publisher_is_reported_without_any_gate_state():
    decision = WinchGuard(TIMEOUT).decide(NOW, None, None,
                                          GraphView(approved_matched=2, approved_gids=(GID,)))
    assert not decision.follow and decision.foreign


@pytest.mark.parametrize('timeout', [0.0, -1.0, float('nan'), float('inf'), '0.25'])
def test_bad_timeout_is_refused(timeout):
    with pytest.raises(ValueError, match='gate_timeout_s'):
        WinchGuard(timeout)


def test_guard_module_imports_no_rclpy():
    code = ('import sys\n'
            'import cdpm_twin.nodes.winch_guard\n'
            "print(','.join(sorted(m for m in sys.modules if m.split('.')[0] in "
            "('rclpy', 'diagnostic_msgs', 'sensor_msgs'))))\n")
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         timeout=60, check=True, cwd=REPO_ROOT)
    assert 'winch_guard' not in out.stderr and out.stdout.strip() == ''
