"""The shared-parameter-file policy's pure parts (cdpm_twin/nodes/parameters.py): which
sections of a --params-file match a node (as rcl matches them), which are shared (a wildcard
that names no node), and which files the process arguments name."""
import pytest

from cdpm_twin.nodes.parameters import is_shared_section, params_files, section_matches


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
