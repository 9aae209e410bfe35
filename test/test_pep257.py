# Copyright 2026 cdpm_twin developers
# Licensed under the Apache License, Version 2.0 (see package.xml)
"""ament_pep257 over the package's Python, as `ros2 pkg create` sets it up (test_pep257.py),
with the ament convention plus the package's own docstring style (HOUSE_STYLE)."""
import os

import pytest
from ament_pep257.main import main

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
# The package's docstrings are short sentences that say what a thing is, with its units and
# frames, often running on into a second line without a blank one: no blank line after the
# summary (D205), no full stop required (D400, D415), closing quotes on the last text line
# (D209), the summary on the first line (D213), descriptive rather than imperative (D401),
# first word as written (D403: e.g. `q`, `eps`), indented usage blocks (D208), escapes kept
# in usage text (D301), no numpydoc sections (D406, D407, D413). D402 is pydocstyle's false
# positive on a summary that names a call, e.g. `pose(...)` of a result.
HOUSE_STYLE = 'D205,D208,D209,D213,D301,D400,D401,D402,D403,D406,D407,D413,D415'


@pytest.mark.linter
@pytest.mark.pep257
def test_pep257():
    cwd = os.getcwd()
    os.chdir(REPO_ROOT)
    try:
        rc = main(argv=['--add-ignore', HOUSE_STYLE, 'cdpm_twin', 'test', 'setup.py'])
    finally:
        os.chdir(cwd)
    assert rc == 0, 'Found code style errors / warnings'
