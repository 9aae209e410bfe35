"""No import circle among the cdpm_twin modules.

The graph is read from the sources with `ast`: every `from . / from .. / from cdpm_twin`
import and every `import cdpm_twin.x`, at module level and inside functions alike (a
function-level import that closes a circle is a circle all the same, only deferred).
"""
import ast
import os

import cdpm_twin

PACKAGE_DIR = os.path.dirname(os.path.abspath(cdpm_twin.__file__))
PACKAGE = 'cdpm_twin'


def _module_files(root: str) -> dict:
    """Dotted module name -> file, for every .py under the package (packages as __init__)."""
    modules = {}
    for folder, dirs, files in os.walk(root):
        dirs[:] = sorted(d for d in dirs if not d.startswith(('.', '__pycache__')))
        rel = os.path.relpath(folder, os.path.dirname(root))
        parts = rel.split(os.sep)
        for name in files:
            if not name.endswith('.py'):
                continue
            stem = name[:-3]
            dotted = '.'.join(parts if stem == '__init__' else parts + [stem])
            modules[dotted] = os.path.join(folder, name)
    return modules


def _targets(node, module: str, is_package: bool, modules: dict) -> list:
    """The package modules that one import statement of `module` loads."""
    if isinstance(node, ast.Import):
        return [alias.name for alias in node.names
                if alias.name == PACKAGE or alias.name.startswith(PACKAGE + '.')]
    if node.level:
        base = module.split('.') if is_package else module.split('.')[:-1]
        base = base[:len(base) - (node.level - 1)]
        if node.module:
            base = base + node.module.split('.')
        base = '.'.join(base)
    elif node.module and (node.module == PACKAGE or node.module.startswith(PACKAGE + '.')):
        base = node.module
    else:
        return []
    found = []
    for alias in node.names:
        sub = f'{base}.{alias.name}'
        found.append(sub if sub in modules else base)
    return found


def import_graph(root: str = PACKAGE_DIR) -> dict:
    """Module -> set of package modules it imports (module level and function level)."""
    modules = _module_files(root)
    graph = {}
    for module, path in modules.items():
        with open(path, encoding='utf-8') as handle:
            tree = ast.parse(handle.read(), filename=path)
        is_package = path.endswith('__init__.py')
        edges = set()
        for node in ast.walk(tree):
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                edges.update(t for t in _targets(node, module, is_package, modules)
                             if t in modules and t != module)
        graph[module] = edges
    return graph


def find_cycles(graph: dict) -> list:
    """The strongly connected components with more than one module (Tarjan), sorted."""
    index, low, stack, on_stack, found = {}, {}, [], set(), []
    counter = [0]

    def visit(node):
        index[node] = low[node] = counter[0]
        counter[0] += 1
        stack.append(node)
        on_stack.add(node)
        for succ in sorted(graph.get(node, ())):
            if succ not in index:
                visit(succ)
                low[node] = min(low[node], low[succ])
            elif succ in on_stack:
                low[node] = min(low[node], index[succ])
        if low[node] == index[node]:
            component = []
            while True:
                member = stack.pop()
                on_stack.discard(member)
                component.append(member)
                if member == node:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return sorted(found)


def test_graph_sees_the_package():
    graph = import_graph()
    assert len(graph) >= 60
    # one known edge of each kind: module level, relative with two dots, function level
    assert 'cdpm_twin.model.collision' in graph['cdpm_twin.gate.command_gate']
    assert any('.model.' in t for t in graph['cdpm_twin.tools.warm_up'])


def test_a_circle_is_found(tmp_path):
    """The test can fail: a function-level circle in a small package is reported."""
    pkg = tmp_path / PACKAGE
    (pkg / 'sub').mkdir(parents=True)
    (pkg / '__init__.py').write_text('')
    (pkg / 'sub' / '__init__.py').write_text('')
    (pkg / 'sub' / 'a.py').write_text('from .b import X\n')
    (pkg / 'sub' / 'b.py').write_text('def f():\n    from ..sub import c\n')
    (pkg / 'sub' / 'c.py').write_text('import cdpm_twin.sub.a\n')
    (pkg / 'sub' / 'd.py').write_text('from . import a\n')
    assert find_cycles(import_graph(str(pkg))) == [
        ['cdpm_twin.sub.a', 'cdpm_twin.sub.b', 'cdpm_twin.sub.c']]


def test_no_import_circle():
    cycles = find_cycles(import_graph())
    assert cycles == [], f'import circles among cdpm_twin modules: {cycles}'
