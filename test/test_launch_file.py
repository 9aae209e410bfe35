"""launch/cdpm_twin.launch.xml starts what bringup starts: the `launch` package is not
installable here, so the XML is parsed (xml.etree) and its substitutions and conditions
evaluated by the small interpreter below ($(var), $(find-pkg-share), $(eval), if/unless on
nodes, groups and lets), for every combination of its arguments, and compared with
bringup.plan_suite and setup.py's executables. It cannot show that `ros2 launch` runs it."""
import ast
import itertools
import os
import re
import xml.etree.ElementTree as ET

import pytest

from cdpm_twin.model.manipulator import package_share_path
from cdpm_twin.nodes import bringup

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
LAUNCH_FILE = os.path.join(REPO_ROOT, 'launch', 'cdpm_twin.launch.xml')
SHARE = os.path.dirname(package_share_path('params'))
ARGUMENTS = ('namespace', 'manipulator_file', 'params_dir', 'composed', 'record',
             'initial_pose')
POSE = '[5.0,5.0,4.0,0.0,0.0,0.0,3.0]'


def console_scripts() -> dict:
    """setup.py's console_scripts: executable -> module:function."""
    tree = ast.parse(open(os.path.join(REPO_ROOT, 'setup.py'), encoding='utf-8').read())
    for node in ast.walk(tree):
        if isinstance(node, ast.Dict):
            for key, value in zip(node.keys, node.values):
                if isinstance(key, ast.Constant) and key.value == 'console_scripts':
                    return dict(tuple(p.strip() for p in item.value.split('='))
                                for item in value.elts)
    raise AssertionError('no console_scripts in setup.py')


def substitute(text: str, config: dict) -> str:
    """Evaluate the launch substitutions in `text`: $(var) and $(find-pkg-share) first, then
    $(eval '...') (whose argument they are part of)."""
    simple = re.compile(r'\$\((var|find-pkg-share) ([^()$]*)\)')
    evaluate = re.compile(r"\$\(eval '((?:[^'\\]|\\.)*)'\)")
    while simple.search(text):
        match = simple.search(text)
        kind, arg = match.groups()
        if kind == 'var':
            value = config[arg]
        else:
            assert arg == 'cdpm_twin', arg
            value = SHARE
        text = text[:match.start()] + value + text[match.end():]
    while evaluate.search(text):
        match = evaluate.search(text)
        value = str(eval(match.group(1).replace("\\'", "'"), {}))  # noqa: S307 - our file
        text = text[:match.start()] + value + text[match.end():]
    assert '$(' not in text, f'unknown substitution in {text!r}'
    return text


def condition(element, config) -> bool:
    def truth(attr):
        value = substitute(element.get(attr), config).lower()
        assert value in ('true', 'false', '1', '0'), (attr, value)
        return value in ('true', '1')
    return ((element.get('if') is None or truth('if'))
            and (element.get('unless') is None or not truth('unless')))


def launched(arguments: dict) -> list[dict]:
    """The nodes the launch file starts with these arguments (defaults for the others)."""
    root = ET.parse(LAUNCH_FILE).getroot()
    config = {}
    for arg in root.iter('arg'):
        config[arg.get('name')] = arguments.get(arg.get('name'),
                                                substitute(arg.get('default'), config))
    nodes = []

    def walk(element):
        for child in element:
            if not condition(child, config):
                continue
            if child.tag == 'let':
                config[child.get('name')] = substitute(child.get('value'), config)
            elif child.tag == 'group':
                walk(child)
            elif child.tag == 'node':
                nodes.append({
                    'exec': child.get('exec'), 'pkg': child.get('pkg'), 'name': child.get('name'),
                    'namespace': substitute(child.get('namespace', ''), config),
                    'args': substitute(child.get('args', ''), config).split(),
                    'files': [substitute(p.get('from'), config)
                              for p in child.iter('param') if p.get('from')],
                    'params': {p.get('name'): substitute(p.get('value'), config)
                               for p in child.iter('param') if p.get('name')}})
            else:
                assert child.tag == 'arg', f'unexpected <{child.tag}>'
    walk(root)
    return nodes


def test_the_launch_file_declares_its_arguments():
    names = [a.get('name') for a in ET.parse(LAUNCH_FILE).getroot().iter('arg')]
    assert sorted(names) == sorted(ARGUMENTS)


COMBINATIONS = list(itertools.product(('false', 'true'), ('true', 'false'), ('', POSE),
                                      ('', '/twin_a')))


@pytest.mark.parametrize('composed,record,initial_pose,namespace', COMBINATIONS)
def test_it_starts_what_bringup_starts(composed, record, initial_pose, namespace):
    nodes = launched({'composed': composed, 'record': record, 'initial_pose': initial_pose,
                      'namespace': namespace})
    plan = bringup.plan_suite(None, record == 'true', composed == 'true')
    scripts = console_scripts()
    # the same processes, in bringup's start order, with the same parameter files
    assert [n['exec'] for n in nodes] == [name for name, _files in plan]
    for node, (name, files) in zip(nodes, plan):
        assert node['pkg'] == 'cdpm_twin'
        assert scripts[node['exec']] == f'cdpm_twin.nodes.{name}:main'
        assert node['files'] == files, name
        assert node['namespace'] == namespace, name
        # a launch `name` remaps __node: right for a single node, wrong for the container
        assert node['name'] == (None if name == 'twin_container' else name)
        monitor_params = node['params'] if name == 'safety_monitor' else {}
        if name in bringup.GATE_PROCESSES:
            assert node['params']['manipulator_file'] == os.path.join(
                SHARE, 'params', 'thesis_manipulator.yaml')
        # commissioning reaches the monitor only, and only when given
        if name == 'twin_container':
            assert node['args'] == ['--node-param', f'safety_monitor:initial_pose:={initial_pose}']
            assert 'initial_pose' not in node['params']
        elif name == 'safety_monitor':
            assert monitor_params.get('initial_pose') == (initial_pose or None)
        else:
            assert 'initial_pose' not in node['params'] and not node['args']


def test_arguments_are_applied():
    nodes = launched({'params_dir': '/p', 'manipulator_file': '/m.yaml'})
    assert [f for n in nodes for f in n['files']] == [
        '/p/recorder.yaml', '/p/safety_monitor.yaml', '/p/kinematics_node.yaml']
    assert [n['params'].get('manipulator_file') for n in nodes] == [None, '/m.yaml', '/m.yaml']


def test_the_container_takes_the_commissioning_pose_it_is_given():
    """The container's args as launch would pass them reach the monitor only."""
    from cdpm_twin.nodes.twin_container import node_overrides
    node, = launched({'composed': 'true', 'initial_pose': POSE, 'record': 'false'})
    overrides = node_overrides(node['args'][1::2])
    assert [p.name for p in overrides['safety_monitor']] == ['initial_pose']
    assert overrides['safety_monitor'][0].value == [5.0, 5.0, 4.0, 0.0, 0.0, 0.0, 3.0]
    assert overrides['kinematics_node'] == []
    node, = launched({'composed': 'true', 'initial_pose': '', 'record': 'false'})
    assert node_overrides(node['args'][1::2]) == {'safety_monitor': [],
                                                  'kinematics_node': []}


def test_setup_installs_the_launch_file():
    text = open(os.path.join(REPO_ROOT, 'setup.py'), encoding='utf-8').read()
    assert "('share/' + PACKAGE + '/launch', glob('launch/*.launch.xml'))" in text
