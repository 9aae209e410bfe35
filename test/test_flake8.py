# Copyright 2026 cdpm_twin developers
# Licensed under the Apache License, Version 2.0 (see package.xml)
"""ament_flake8 over the package's Python, as `ros2 pkg create` sets it up (test_flake8.py),
with the package's exceptions in test/ament_flake8.ini."""
import os

import pytest
from ament_flake8.main import main_with_errors

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.mark.flake8
@pytest.mark.linter
def test_flake8():
    cwd = os.getcwd()
    os.chdir(REPO_ROOT)     # per-file-ignores are relative to the package root
    try:
        rc, errors = main_with_errors(argv=[
            '--config', os.path.join('test', 'ament_flake8.ini'),
            'cdpm_twin', 'test', 'setup.py'])
    finally:
        os.chdir(cwd)
    assert rc == 0, 'Found %d code style errors / warnings:\n' % len(errors) + \
        '\n'.join(errors)
