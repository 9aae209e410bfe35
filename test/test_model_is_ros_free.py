"""The model and the gate's logic know nothing of ROS: importing every module under
cdpm_twin/model and cdpm_twin/gate in a fresh interpreter must not load rclpy (nor any ROS
message package), and no source there mentions rclpy."""
import os
import pkgutil
import subprocess
import sys

import cdpm_twin.gate
import cdpm_twin.model

MODEL_DIR = os.path.dirname(cdpm_twin.model.__file__)
GATE_DIR = os.path.dirname(cdpm_twin.gate.__file__)
ROS_FREE = {'cdpm_twin.model': MODEL_DIR, 'cdpm_twin.gate': GATE_DIR}
# ROS message packages (the gate formats nothing itself: the node does)
ROS_MESSAGE_PACKAGES = ('builtin_interfaces', 'diagnostic_msgs', 'sensor_msgs', 'std_msgs',
                        'geometry_msgs', 'trajectory_msgs', 'visualization_msgs')


def test_no_model_module_imports_rclpy():
    modules = [f'cdpm_twin.model.{m.name}' for m in pkgutil.iter_modules([MODEL_DIR])]
    assert len(modules) >= 8
    gate = [f'cdpm_twin.gate.{m.name}' for m in pkgutil.iter_modules([GATE_DIR])]
    assert {'cdpm_twin.gate.command_gate', 'cdpm_twin.gate.state_file',
            'cdpm_twin.gate.status'} <= set(gate)
    modules += gate
    roots = ('rclpy',) + ROS_MESSAGE_PACKAGES
    code = ('import importlib, sys\n'
            f'for name in {modules!r}:\n'
            '    importlib.import_module(name)\n'
            f"bad = sorted(m for m in sys.modules if m.split('.')[0] in {roots!r})\n"
            "print(','.join(bad))\n")
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         timeout=120, check=True)
    assert out.stdout.strip() == '', f'ROS imported by the model or the gate: {out.stdout}'


def test_no_model_source_mentions_rclpy():
    for package, folder in ROS_FREE.items():
        for root, _dirs, files in os.walk(folder):
            for name in files:
                if name.endswith('.py'):
                    with open(os.path.join(root, name), encoding='utf-8') as stream:
                        text = stream.read()
                    assert 'import rclpy' not in text and 'from rclpy' not in text, \
                        f'{package}: {name}'
                    if package == 'cdpm_twin.gate':
                        assert not any(f'from {p}' in text or f'import {p}' in text
                                       for p in ROS_MESSAGE_PACKAGES), f'{package}: {name}'
