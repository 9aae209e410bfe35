"""The model knows nothing of ROS: importing every module under cdpm_twin/model (and the
offline tools) in a fresh interpreter must not load rclpy."""
import os
import pkgutil
import subprocess
import sys

import cdpm_twin.model

MODEL_DIR = os.path.dirname(cdpm_twin.model.__file__)


def test_no_model_module_imports_rclpy():
    modules = [f'cdpm_twin.model.{m.name}' for m in pkgutil.iter_modules([MODEL_DIR])]
    assert len(modules) >= 8
    code = ('import importlib, sys\n'
            f'for name in {modules!r}:\n'
            '    importlib.import_module(name)\n'
            "bad = sorted(m for m in sys.modules if m == 'rclpy' or m.startswith('rclpy.'))\n"
            "print(','.join(bad))\n")
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         timeout=120, check=True)
    assert out.stdout.strip() == '', f'rclpy imported by the model: {out.stdout}'


def test_no_model_source_mentions_rclpy():
    for root, _dirs, files in os.walk(MODEL_DIR):
        for name in files:
            if name.endswith('.py'):
                with open(os.path.join(root, name), encoding='utf-8') as stream:
                    text = stream.read()
                assert 'import rclpy' not in text and 'from rclpy' not in text, name
