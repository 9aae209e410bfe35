"""One place per tolerance: cdpm_twin.model.tolerances.

Every compiled copy of the reference (fast_check, batch_check, _batch_generated, fk_kernel,
motion's kernels) and the reference itself must use the tolerances module's own objects, and
no model or kernel module may define a tolerance of its own: by name (a module-level
`*_TOLERANCE`, `*_TOL`, `*_EPS`, `*_NOISE` ...) or as a bare literal (a float equal to one of
the tolerances, or a power of ten at most 1e-5)."""
import ast
import importlib
import math
import os
import pkgutil
import re

import pytest

import cdpm_twin
from cdpm_twin.model import tolerances

PACKAGE_DIR = os.path.dirname(os.path.abspath(cdpm_twin.__file__))
# the packages of the reference, the kernels and the analyses on them (those that exist)
CHECKED_PACKAGES = tuple(p for p in ('model', 'kernels', 'analyses')
                         if os.path.isdir(os.path.join(PACKAGE_DIR, p)))
TOLERANCE_NAME = re.compile(r'^_?[A-Z0-9_]*(TOLERANCE2?|_TOL|_EPS|_NOISE|_SLACK|_REDO|_BOUND'
                            r'|_GAP|_ROUNDING|_THRESHOLD|_ZERO|_RESIDUAL|_RCOND)$')
NAMES = sorted(n for n in vars(tolerances) if n.isupper())
# The copies the reference's tolerances have in the compiled code, which must exist (a
# module that stopped importing one of them would otherwise pass the identity test unseen).
COPIES = {
    'statics': ('ZERO_ROW_TOLERANCE', 'PARALLEL_TOLERANCE', 'DEGENERATE_AREA_TOLERANCE',
                'CONSTRAINT_TOLERANCE', 'MARGIN_NOISE', 'RANK_TOLERANCE'),
    'fast_check': ('MARGIN_NOISE', 'RANK_TOLERANCE', 'BOUND_SLACK', 'GRAM_SHIFT_SLACK'),
    'tensions': ('PARALLEL_TOLERANCE', 'DEGENERATE_AREA_TOLERANCE', 'CONSTRAINT_TOLERANCE'),
    'small_linalg': ('JACOBI_TOLERANCE2', 'JACOBI_MAX_SWEEPS'),
    'force_closure_margin': ('ZERO_ROW_TOLERANCE',),
    'batch_check': ('ZERO_ROW_TOLERANCE', 'CONSTRAINT_TOLERANCE', 'MARGIN_NOISE', 'RANK_TOLERANCE',
                    'JACOBI_TOLERANCE2', 'BOUND_SLACK', 'PARALLEL_REDO', 'DEGENERATE_REDO'),
    '_batch_generated': ('JACOBI_TOLERANCE2', 'JACOBI_BOUND', 'JACOBI_EPS_GAP'),
    'motion': ('REFINE_FRACTION', 'REFINE_MIN_STEP'),
    'motion_bounds': ('RANK_TOLERANCE',),
    'motion_reference': ('REFINE_FRACTION', 'REFINE_MIN_STEP', 'BRACKET_ROUNDING'),
    'motion_figures': ('MARGIN_NOISE', 'RANK_TOLERANCE'),
    'motion_kernel': ('REFINE_FRACTION', 'BRACKET_ROUNDING'),
    'forward_kinematics': ('STEP_TOLERANCE', 'GRADIENT_TOLERANCE', 'STEP_RCOND',
                           'RESIDUAL_TOLERANCE_M', 'SINGULAR_SIGMA_MIN'),
    'fk_kernel': ('FLOAT64_EPS', 'FLOAT64_TINY', 'FK_JACOBI_MAX_SWEEPS'),
}


def _modules():
    for package in CHECKED_PACKAGES:
        folder = os.path.join(PACKAGE_DIR, package)
        for info in pkgutil.iter_modules([folder]):
            yield importlib.import_module(f'cdpm_twin.{package}.{info.name}')


def _files(root=PACKAGE_DIR, packages=CHECKED_PACKAGES):
    for package in packages:
        for folder, _dirs, files in os.walk(os.path.join(root, package)):
            for name in sorted(files):
                if name.endswith('.py') and name != 'tolerances.py':
                    yield os.path.join(folder, name)


def _is_number(node):
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub):
        node = node.operand
    return isinstance(node, ast.Constant) and type(node.value) in (int, float)


def own_tolerance_names(path):
    """Module-level names of `path` that look like a tolerance and are given a number there
    (an index such as `_F_TOL, ... = range(10)` is not a tolerance)."""
    with open(path, encoding='utf-8') as handle:
        tree = ast.parse(handle.read())
    found = []
    for node in tree.body:
        pairs = []
        if isinstance(node, ast.Assign):
            for target in node.targets:
                if isinstance(target, ast.Tuple) and isinstance(node.value, ast.Tuple):
                    pairs.extend(zip(target.elts, node.value.elts))
                else:
                    pairs.append((target, node.value))
        elif isinstance(node, ast.AnnAssign) and node.value is not None:
            pairs.append((node.target, node.value))
        found.extend(target.id for target, value in pairs
                     if isinstance(target, ast.Name) and TOLERANCE_NAME.match(target.id)
                     and _is_number(value))
    return found


def tolerance_literals(path, values):
    """(line, value) of every float literal in `path` that is one of `values` or a power of
    ten of at most 1e-5."""
    with open(path, encoding='utf-8') as handle:
        tree = ast.parse(handle.read())
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and type(node.value) is float and node.value:
            value = abs(node.value)
            exponent = math.log10(value)
            if value in values or (value <= 1e-5 and abs(exponent - round(exponent)) < 1e-9):
                found.append((node.lineno, node.value))
    return found


def test_every_copy_is_the_tolerances_modules_value():
    checked = 0
    for module in _modules():
        for name in NAMES:
            if hasattr(module, name):
                assert getattr(module, name) is getattr(tolerances, name), \
                    f'{module.__name__}.{name} is not tolerances.{name}'
                checked += 1
    assert checked >= sum(len(v) for v in COPIES.values())


def test_the_known_copies_exist():
    by_name = {m.__name__.rsplit('.', 1)[1]: m for m in _modules()}
    for module, names in COPIES.items():
        for name in names:
            assert getattr(by_name[module], name) is getattr(tolerances, name), (module, name)
    assert by_name['motion'].DEFAULT_TOLERANCE is tolerances.MOTION_TOLERANCE


def test_no_module_defines_its_own_tolerance():
    own = {os.path.relpath(p, PACKAGE_DIR): own_tolerance_names(p) for p in _files()}
    assert {k: v for k, v in own.items() if v} == {}


def test_no_tolerance_literal_outside_the_tolerances_module():
    values = {abs(getattr(tolerances, n)) for n in NAMES
              if isinstance(getattr(tolerances, n), float) and 0 < getattr(tolerances, n) < 1e-5}
    found = {os.path.relpath(p, PACKAGE_DIR): tolerance_literals(p, values) for p in _files()}
    assert {k: v for k, v in found.items() if v} == {}


@pytest.mark.parametrize('text, names, literals', [
    ('_PARALLEL_TOLERANCE = 1e-12\nX = 2\n', ['_PARALLEL_TOLERANCE'], [(1, 1e-12)]),
    ('A_EPS, B = 0.5, 1\n', ['A_EPS'], []),
    ('_F_TOL, _F_TCUT = range(2)\nMIN_SWEEPS = 5\n', [], []),
    ('Y_NOISE: float = -1e-12\n', ['Y_NOISE'], [(1, 1e-12)]),
    ('def f(x):\n    return x <= 4e-16 * x\n', [], [(2, 4e-16)]),
    ('"""1e-12 in a docstring"""\nC = 3.5e-10\n', [], []),
])
def test_the_scans_find_what_they_look_for(tmp_path, text, names, literals):
    path = tmp_path / 'module.py'
    path.write_text(text)
    assert own_tolerance_names(str(path)) == names
    assert tolerance_literals(str(path), {4e-16}) == literals
