"""The model knows nothing of ROS: importing every module under cdpm_twin/model, the kernels
and the analyses on them (cdpm_twin/kernels, cdpm_twin/analyses) in a fresh interpreter must
not load rclpy."""
import os
import pkgutil
import subprocess
import sys

import cdpm_twin.analyses
import cdpm_twin.kernels
import cdpm_twin.model

ROS_FREE_PACKAGES = (cdpm_twin.model, cdpm_twin.kernels, cdpm_twin.analyses)


def test_no_model_module_imports_rclpy():
    modules = [f'{package.__name__}.{m.name}' for package in ROS_FREE_PACKAGES
               for m in pkgutil.iter_modules([os.path.dirname(package.__file__)])]
    assert len(modules) >= 24
    code = ('import importlib, sys\n'
            f'for name in {modules!r}:\n'
            '    importlib.import_module(name)\n'
            "bad = sorted(m for m in sys.modules if m == 'rclpy' or m.startswith('rclpy.'))\n"
            "print(','.join(bad))\n")
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         timeout=120, check=True)
    assert out.stdout.strip() == '', f'rclpy imported by the model: {out.stdout}'


def test_no_model_source_mentions_rclpy():
    for root, _dirs, files in (walked for package in ROS_FREE_PACKAGES
                               for walked in os.walk(os.path.dirname(package.__file__))):
        for name in files:
            if name.endswith('.py'):
                with open(os.path.join(root, name), encoding='utf-8') as stream:
                    text = stream.read()
                assert 'import rclpy' not in text and 'from rclpy' not in text, name
