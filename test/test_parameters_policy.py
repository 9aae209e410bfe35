"""The parameter policy (cdpm_twin/nodes/parameters.py). Its pure parts: which sections of a
--params-file match a node (as rcl matches them), which are shared (a wildcard that names no
node), which files the process arguments name, and what a file gives one node. Live: every
node process refuses an unknown key of its own section naming it, and ignores one of a shared
section."""
import pytest

from cdpm_twin.nodes.parameters import (file_parameters, is_shared_section, params_files,
                                        section_matches)


@pytest.mark.parametrize('section, name, matches', [
    ('/**', '/safety_monitor', True), ('/**', '/ns1/safety_monitor', True),
    ('/**/safety_monitor', '/ns1/safety_monitor', True),
    ('/**/safety_monitor', '/safety_monitor', True),
    ('/**/safety_monitor', '/ns1/kinematics_node', False),
    ('safety_monitor', '/safety_monitor', True), ('safety_monitor', '/ns1/safety_monitor', False),
    ('/ns1/*', '/ns1/recorder', True), ('/ns1/*', '/ns2/recorder', False),
    ('/ns1/safety_*', '/ns1/safety_monitor', True),
])
def test_section_matches_as_rcl_does(section, name, matches):
    assert section_matches(section, name) is matches


def test_shared_sections_name_no_node():
    assert is_shared_section('/**') and is_shared_section('/ns1/*')
    assert not is_shared_section('/**/safety_monitor')
    assert not is_shared_section('safety_monitor')


def test_params_files_are_those_inside_ros_args():
    argv = ['prog', '--params-file', 'not_ros.yaml', '--ros-args', '--params-file', 'a.yaml',
            '-p', 'x:=1', '--', 'y', '--ros-args', '--params-file', 'b.yaml']
    assert params_files(argv) == ['a.yaml', 'b.yaml']


def test_file_parameters_merge_the_matching_sections_in_file_order(tmp_path):
    path = tmp_path / 'suite.yaml'
    path.write_text('/**:\n  ros__parameters:\n    a: 1\n    b: {c: 2}\n'
                    '/**/recorder:\n  ros__parameters:\n    a: 3\n'
                    '/**/safety_monitor:\n  ros__parameters:\n    a: 4\n')
    assert file_parameters(path, '/ns1/recorder') == {'a': 3, 'b.c': 2}
    assert file_parameters(path, '/kinematics_node') == {'a': 1, 'b.c': 2}
    path.write_text('- not a parameter file\n')
    with pytest.raises(ValueError, match='ros__parameters'):
        file_parameters(path, '/recorder')


# -- the policy in every node process, live (nodes/parameters.py, nodes/processes.py) ------------
# every node process of the package
EVERY_NODE = ['kinematics_node', 'safety_monitor', 'sim_robot', 'winch_driver', 'recorder',
              'replay', 'twin_container']
# the section that is the node's own in a parameter file (twin_container: one of its nodes')
OWN_SECTION = {'twin_container': 'kinematics_node'}


def _start_every_node(tmp_path, domain_id, section_of):
    """Each of EVERY_NODE with one parameter file that sets `no_such_key` in the section
    `section_of(node)`; name -> process (its log beside the file)."""
    import sys

    from cdpm_twin.bag_io.writer import BagWriter
    from cdpm_twin.nodes.processes import node_command, node_environment, start
    bag = tmp_path / 'empty_bag'
    BagWriter(str(bag)).open().close()
    env = node_environment(domain_id=domain_id, extra={'XDG_STATE_HOME': str(tmp_path)})
    procs = {}
    for node in EVERY_NODE:
        path = tmp_path / f'{node}.yaml'
        path.write_text(f'{section_of(node)}:\n  ros__parameters:\n    no_such_key: 1\n')
        args = [str(bag), '--wait-subscribers', '0'] if node == 'replay' else []
        command = node_command(node, str(path), args=args)
        assert command[0] == sys.executable
        procs[node] = start(command, str(tmp_path / f'{node}.log'), env=env, cwd=tmp_path,
                            log_mode='w')
    return procs


@pytest.mark.ros
@pytest.mark.timing_free     # starts nodes; no figure depends on CPU headroom
def test_every_node_refuses_an_unknown_key_of_its_own_section_naming_it(tmp_path, request):
    """A key meant for the node (its own section) that it does not know: exit 2, one line
    naming the key, no traceback; the same in every node process."""
    from domains import per_test_domain
    from live_helpers import read_log
    procs = _start_every_node(tmp_path, per_test_domain(request.node.name),
                              lambda node: '/**/' + OWN_SECTION.get(node, node))
    try:
        for node, proc in procs.items():
            proc.wait(90)
            log = read_log(proc)
            assert proc.returncode == 2, f'{node}: {log}'
            assert "parameter 'no_such_key': unknown" in log, f'{node}: {log}'
            assert 'Traceback' not in log, f'{node}: {log}'
    finally:
        from cdpm_twin.nodes.processes import stop
        for proc in procs.values():
            stop(proc)


@pytest.mark.ros
@pytest.mark.timing_free     # starts nodes; no figure depends on CPU headroom
def test_every_node_ignores_an_unknown_key_of_a_shared_section(tmp_path, request):
    """The same key in a shared `/**` section (keys for other nodes of a suite): every node
    starts, says it ignored it, and stops normally (exit 0) on SIGINT (replay: after its
    empty bag)."""
    from domains import per_test_domain
    from live_helpers import NODE_START_TIMEOUT_S, read_log, wait_until
    from cdpm_twin.nodes.processes import stop
    procs = _start_every_node(tmp_path, per_test_domain(request.node.name), lambda _: '/**')
    ignored = 'ignored 1 key(s) of a shared (wildcard) parameter section'
    # the line once per node (twin_container: its two nodes)
    expected = {node: 2 if node == 'twin_container' else 1 for node in procs}
    try:
        for node, proc in procs.items():
            wait_until(lambda: read_log(proc).count(ignored) >= expected[node]
                       or proc.poll() is not None,
                       NODE_START_TIMEOUT_S, 0.1, f'{node} to read its parameters')
            assert proc.poll() in (None, 0), f'{node}: {read_log(proc)}'
        for node, proc in procs.items():
            code = stop(proc, 30.0)
            log = read_log(proc)
            assert code == 0, f'{node}: {log}'
            assert log.count(ignored) == expected[node], f'{node}: {log}'
            assert 'no_such_key' in log and 'Traceback' not in log, f'{node}: {log}'
    finally:
        for proc in procs.values():
            stop(proc)


@pytest.mark.ros
@pytest.mark.timing_free     # starts nodes; no figure depends on CPU headroom
def test_kinematics_node_refuses_a_safety_file_without_the_monitors_section(tmp_path):
    """The kinematics node reads the monitor's thresholds from the monitor's file as the
    monitor would (file_parameters); a file that gives the monitor nothing stops it, naming
    the parameter, instead of leaving the default thresholds."""
    from cdpm_twin.nodes.processes import node_command, start
    from live_helpers import read_log
    other = tmp_path / 'not_the_monitors.yaml'
    other.write_text('/**/recorder:\n  ros__parameters:\n    clearance_min_m: 0.5\n')
    proc = start(node_command('kinematics_node', extra_parameters={
        'safety_params_file': str(other)}), str(tmp_path / 'kinematics.log'), cwd=tmp_path,
        log_mode='w')
    proc.wait(90)
    log = read_log(proc)
    assert proc.returncode == 2, log
    assert "parameter 'safety_params_file'" in log and 'no parameters for /safety_monitor' \
        in log, log
