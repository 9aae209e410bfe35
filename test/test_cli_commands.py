"""Every command a user types resolves: each `cdpm-twin` sub-command answers --help in a
fresh process, and each console script of setup.py names a module and function that exist
(a module move once left `cdpm-twin bench` pointing at a module that was gone)."""
import ast
import importlib
import os
import subprocess
import sys

import pytest

from cdpm_twin import cli

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SUBCOMMANDS = ('simulate', 'check', 'workspace', 'design', 'bench', 'bag')


def _console_scripts() -> list[str]:
    """The 'name = module:function' strings of setup.py's console_scripts."""
    with open(os.path.join(REPO_ROOT, 'setup.py'), encoding='utf-8') as stream:
        tree = ast.parse(stream.read())
    for node in ast.walk(tree):
        if isinstance(node, ast.Dict):
            for key, value in zip(node.keys, node.values):
                if isinstance(key, ast.Constant) and key.value == 'console_scripts':
                    return [element.value for element in value.elts]
    raise AssertionError('setup.py has no console_scripts')


def test_every_pass_through_command_is_a_module_with_main():
    assert set(cli.PASS_THROUGH) == {'workspace', 'design', 'bench'}
    for command, module_name in cli.PASS_THROUGH.items():
        module = importlib.import_module(module_name)
        assert callable(getattr(module, 'main', None)), command


@pytest.mark.parametrize('command', SUBCOMMANDS)
def test_subcommand_help(command):
    out = subprocess.run([sys.executable, '-m', 'cdpm_twin.cli', command, '--help'],
                         cwd=REPO_ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert 'usage' in out.stdout.lower(), out.stdout[:500]


def test_every_console_script_resolves():
    scripts = _console_scripts()
    assert len(scripts) >= 9
    for script in scripts:
        name, target = (part.strip() for part in script.split('=', 1))
        module_name, function = target.split(':')
        module = importlib.import_module(module_name)
        assert callable(getattr(module, function, None)), script
