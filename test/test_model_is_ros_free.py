"""The model, the kernels, the analyses on them and the gate's logic know nothing of ROS:
importing every module under cdpm_twin/{model,kernels,analyses,gate} in a fresh interpreter
must not load rclpy nor any ROS message package, and no source there imports them."""
import os
import pkgutil
import subprocess
import sys

import cdpm_twin.analyses
import cdpm_twin.gate
import cdpm_twin.kernels
import cdpm_twin.model

ROS_FREE_PACKAGES = (cdpm_twin.model, cdpm_twin.kernels, cdpm_twin.analyses, cdpm_twin.gate)
# ROS message packages (the gate formats nothing itself: the node does)
ROS_MESSAGE_PACKAGES = ('builtin_interfaces', 'diagnostic_msgs', 'sensor_msgs', 'std_msgs',
                        'geometry_msgs', 'trajectory_msgs', 'visualization_msgs')


def test_no_model_module_imports_rclpy():
    modules = [f'{package.__name__}.{m.name}' for package in ROS_FREE_PACKAGES
               for m in pkgutil.iter_modules([os.path.dirname(package.__file__)])]
    assert len(modules) >= 28
    assert {'cdpm_twin.gate.command_gate', 'cdpm_twin.gate.state_file',
            'cdpm_twin.gate.status'} <= set(modules)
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
    for package in ROS_FREE_PACKAGES:
        for root, _dirs, files in os.walk(os.path.dirname(package.__file__)):
            for name in files:
                if name.endswith('.py'):
                    with open(os.path.join(root, name), encoding='utf-8') as stream:
                        text = stream.read()
                    assert not any(f'from {p}' in text or f'import {p}' in text
                                   for p in ('rclpy',) + ROS_MESSAGE_PACKAGES), \
                        f'{package.__name__}: {name}'
