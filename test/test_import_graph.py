"""The import graph of the satphase package: layers as ARCHITECTURE.md's table, no cycle, no
private name across modules, ``__all__`` in core and io.

The graph is read statically with :mod:`ast` from every module, with its module-level and
function-level imports alike (an import inside a function is still an edge: it only hides
a cycle). One subprocess then checks what importing the layers really loads (a dynamic
import the static graph cannot see): core loads neither rclpy nor mcap; io, the replay, the
simulation and the command line load no rclpy and no ROS message package.
"""

from __future__ import annotations

import ast
import json
import os
import subprocess
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = ROOT / 'satphase'

# ------------------------------------------------------------------ the layer table
#: Module (or package prefix) -> layer, as the rows of ARCHITECTURE.md's table. The root
#: package (``satphase/__init__.py``: ``__version__`` only) sits with errors, at the bottom.
LAYER_OF = {
    'satphase.nodes': 'nodes',
    'satphase.cli': 'cli',
    'satphase.html_report': 'report', 'satphase.figures': 'report', 'satphase.run_data': 'report',
    'satphase.progress': 'progress',
    'satphase.batch_dask': 'batch_dask',
    'satphase.batch': 'batch',
    'satphase.replay': 'replay', 'satphase.simulate': 'replay',
    'satphase.io': 'io',
    'satphase.core': 'core',
    'satphase.errors': 'errors', 'satphase': 'errors',
}
#: Layer -> the satphase layers it may import (the table's "may import" column); each may
#: also import its own layer, errors, and whatever the layers it may import may import
#: (each imports only the ones below it). None: everything.
MAY_IMPORT: dict[str, set[str] | None] = {
    'nodes': None,
    'cli': {'replay', 'batch', 'progress', 'io'},
    'report': {'replay', 'core', 'io'},
    'progress': {'core'},
    'batch_dask': {'batch'},
    'batch': {'replay', 'core', 'io'},
    'replay': {'core', 'io'},
    'io': {'core'},
    'core': set(),
    'errors': set(),
}
#: Layers a layer may import only inside a function (the table's "lazily").
LAZY = {'cli': {'nodes', 'report', 'batch_dask'}}
#: Layer -> its own third-party packages (top-level names; the standard library is always
#: allowed); like MAY_IMPORT, a layer may also use those of the layers it may import.
THIRD_PARTY: dict[str, set[str] | None] = {
    'nodes': None,
    'cli': set(),
    'report': {'matplotlib'},
    'progress': {'tqdm'},
    'batch_dask': {'dask', 'distributed'},
    'batch': set(),
    'replay': set(),
    # mcap and yaml; lz4 and zstandard are mcap's chunk compressions.
    'io': {'mcap', 'yaml', 'lz4', 'zstandard'},
    'core': {'numpy', 'scipy'},
    'errors': set(),
}


@dataclass(frozen=True)
class Import:
    """One import statement's target, as seen from ``source``."""

    source: str          # the importing module
    target: str          # the imported module (absolute; satphase or not)
    names: tuple[str, ...]   # the names taken from it (``from target import names``)
    lazy: bool           # inside a function (or class body), not at module level
    line: int


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix('').parts)
    if parts[-1] == '__init__':
        parts.pop()
    return '.'.join(parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for p in sorted(PACKAGE.rglob('*.py'))}


MODULES = _modules()


def _absolute(source: str, node: ast.ImportFrom, is_package: bool) -> str:
    if not node.level:
        return node.module or ''
    base = source.split('.') if is_package else source.split('.')[:-1]
    base = base[:len(base) - node.level + 1]
    return '.'.join(base + ([node.module] if node.module else []))


def _walk(tree: ast.AST, lazy: bool = False) -> Iterator[tuple[ast.AST, bool]]:
    for child in ast.iter_child_nodes(tree):
        yield child, lazy
        inner = lazy or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef,
                                           ast.Lambda, ast.ClassDef))
        yield from _walk(child, inner)


def _imports(name: str, path: Path) -> list[Import]:
    tree = ast.parse(path.read_text(encoding='utf-8'), str(path))
    out = []
    for node, lazy in _walk(tree):
        if isinstance(node, ast.Import):
            out += [Import(name, alias.name, (), lazy, node.lineno) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            target = _absolute(name, node, path.name == '__init__.py')
            names = tuple(alias.name for alias in node.names)
            out.append(Import(name, target, names, lazy, node.lineno))
            # ``from package import module``: an edge to the module too.
            out += [Import(name, f'{target}.{n}', (), lazy, node.lineno) for n in names
                    if f'{target}.{n}' in MODULES]
    return out


IMPORTS = [imp for name, path in MODULES.items() for imp in _imports(name, path)]
INTERNAL = [imp for imp in IMPORTS if imp.target.split('.')[0] == 'satphase']


def _layer(module: str) -> str:
    for prefix in sorted(LAYER_OF, key=len, reverse=True):
        if module == prefix or module.startswith(prefix + '.'):
            return LAYER_OF[prefix]
    raise AssertionError(f'{module} is in no layer: add it to ARCHITECTURE.md and LAYER_OF')


def _reachable(table: dict[str, set[str] | None], layer: str) -> set[str] | None:
    """The layers ``layer`` may import, and those they may (None: everything)."""
    seen, todo = {layer, 'errors'}, [layer]
    while todo:
        below = MAY_IMPORT[todo.pop()]
        if below is None:
            return None
        for other in below - seen:
            seen.add(other)
            todo.append(other)
    if table is MAY_IMPORT:
        return seen
    allowed: set[str] = set()
    for other in seen:
        own = table[other]
        if own is None:
            return None
        allowed |= own
    return allowed


def _where(imp: Import) -> str:
    return f'{MODULES[imp.source].relative_to(ROOT)}:{imp.line} imports {imp.target}'


def test_the_graph_is_read() -> None:
    # A parser that read nothing would pass everything below.
    assert len(MODULES) > 50 and 'satphase.core.constants' in MODULES
    edges = {(imp.source, imp.target) for imp in INTERNAL}
    assert ('satphase.core.estimator', 'satphase.core.kernel') in edges
    assert ('satphase.cli', 'satphase.replay') in edges      # a function-level one
    assert all(_layer(name) for name in MODULES)


def test_no_upward_import_between_layers() -> None:
    bad = []
    for imp in INTERNAL:
        source, target = _layer(imp.source), _layer(imp.target)
        allowed = _reachable(MAY_IMPORT, source)
        if allowed is None or target in allowed:
            continue
        if imp.lazy and target in LAZY.get(source, set()):
            continue
        bad.append(f'{_where(imp)}: {source} may not import {target}')
    assert not bad, '\n'.join(bad)


def test_third_party_imports_per_layer() -> None:
    bad = []
    for imp in IMPORTS:
        top = imp.target.split('.')[0]
        if top == 'satphase' or top in sys.stdlib_module_names or top == '__future__':
            continue
        layer = _layer(imp.source)
        allowed = _reachable(THIRD_PARTY, layer)
        if allowed is not None and top not in allowed:
            bad.append(f'{_where(imp)}: {layer} may not use {top}')
    assert not bad, '\n'.join(bad)


def _cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for other in sorted(edges.get(node, ())):
            if other not in index:
                visit(other)
                low[node] = min(low[node], low[other])
            elif other in on_stack:
                low[node] = min(low[node], index[other])
        if low[node] == index[node]:
            component = []
            while True:
                top = stack.pop()
                on_stack.discard(top)
                component.append(top)
                if top == node:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for node in sorted(edges):
        if node not in index:
            visit(node)
    return found


def test_cycle_finder_finds_a_cycle() -> None:
    assert _cycles({'a': {'b'}, 'b': {'c'}, 'c': {'a'}, 'd': {'a'}}) == [['a', 'b', 'c']]
    assert _cycles({'a': {'b'}, 'b': set()}) == []


def test_no_import_cycle() -> None:
    edges: dict[str, set[str]] = {}
    for imp in INTERNAL:
        if imp.target in MODULES and imp.target != imp.source:
            edges.setdefault(imp.source, set()).add(imp.target)
    cycles = _cycles(edges)
    assert not cycles, 'import cycles (function-level imports included):\n' + '\n'.join(
        ' <-> '.join(c) for c in cycles)


def _private(name: str) -> bool:
    return name.startswith('_') and not (name.startswith('__') and name.endswith('__'))


def _module_aliases(tree: ast.AST, source: str, is_package: bool) -> dict[str, str]:
    """Local name -> satphase module, for the names bound to a module by an import."""
    aliases = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name in MODULES and alias.name != source:
                    # ``import a.b`` binds ``a``; ``import a.b as c`` binds the module.
                    aliases[alias.asname or alias.name.split('.')[0]] = \
                        alias.name if alias.asname else alias.name.split('.')[0]
        elif isinstance(node, ast.ImportFrom):
            target = _absolute(source, node, is_package)
            for alias in node.names:
                if f'{target}.{alias.name}' in MODULES:
                    aliases[alias.asname or alias.name] = f'{target}.{alias.name}'
    return aliases


def test_no_private_name_across_modules() -> None:
    # A private module (``_mcap_writer``, the extension ``_rkmk``) belongs to its package:
    # its siblings may import it, nothing outside. A private name never leaves its module:
    # neither ``from m import _name`` nor ``m._name`` (m an imported satphase module).
    bad = []
    for imp in INTERNAL:
        parts = imp.target.split('.')
        for i, part in enumerate(parts):
            if _private(part) and not imp.source.startswith('.'.join(parts[:i]) + '.'):
                bad.append(f'{_where(imp)}: a private module of another package')
        if imp.target in MODULES and imp.target != imp.source:
            bad += [f'{_where(imp)}: private name {n}' for n in imp.names if _private(n)
                    and f'{imp.target}.{n}' not in MODULES]
    for name, path in MODULES.items():
        tree = ast.parse(path.read_text(encoding='utf-8'))
        aliases = _module_aliases(tree, name, path.name == '__init__.py')
        for node in ast.walk(tree):
            if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and \
                    node.value.id in aliases and _private(node.attr):
                bad.append(f'{path.relative_to(ROOT)}:{node.lineno} reads '
                           f'{aliases[node.value.id]}.{node.attr}')
    assert not bad, '\n'.join(bad)


def _bound_names(tree: ast.Module) -> set[str]:
    names: set[str] = set()
    for node in tree.body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            names.add(node.name)
        elif isinstance(node, ast.Assign):
            names |= {t.id for t in node.targets if isinstance(t, ast.Name)}
        elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            names.add(node.target.id)
        elif isinstance(node, (ast.Import, ast.ImportFrom)):
            names |= {(a.asname or a.name).split('.')[0] for a in node.names}
    return names


@pytest.mark.parametrize('name', [n for n in MODULES if _layer(n) in ('core', 'io')])
def test_core_and_io_modules_declare_all(name: str) -> None:
    tree = ast.parse(MODULES[name].read_text(encoding='utf-8'))
    declared = [node for node in tree.body if isinstance(node, (ast.Assign, ast.AnnAssign))
                and any(isinstance(t, ast.Name) and t.id == '__all__' for t in
                        (node.targets if isinstance(node, ast.Assign) else [node.target]))]
    assert len(declared) == 1, f'{name}: no __all__'
    value = ast.literal_eval(declared[0].value)   # type: ignore[arg-type]
    assert isinstance(value, list) and all(isinstance(v, str) for v in value)
    assert not set(value) - _bound_names(tree), f'{name}: __all__ names what it lacks'
    assert not [v for v in value if _private(v)], f'{name}: __all__ names private names'


# ------------------------------------------------------------------ what importing loads
_LOAD = '''
import importlib, json, pkgutil, sys
def load(package):
    module = importlib.import_module(package)
    for info in pkgutil.iter_modules(module.__path__):
        importlib.import_module(package + '.' + info.name)
load('satphase.core')
core = sorted(sys.modules)
load('satphase.io')
for name in ('satphase.replay', 'satphase.simulate', 'satphase.cli'):
    importlib.import_module(name)
print(json.dumps([core, sorted(sys.modules)]))
'''
ROS = ('rclpy', 'rosbags', 'rosidl_runtime_py', 'geometry_msgs', 'diagnostic_msgs', 'std_msgs',
       'rcl_interfaces', 'std_srvs', 'builtin_interfaces', 'sensor_msgs')


def test_importing_the_layers_loads_no_ros() -> None:
    run = subprocess.run([sys.executable, '-c', _LOAD], capture_output=True, text=True,
                         timeout=120, env={**os.environ, 'PYTHONPATH': str(ROOT)})
    assert run.returncode == 0, run.stderr
    core, rest = ({name.split('.')[0] for name in loaded}
                  for loaded in json.loads(run.stdout))
    assert not core & {'mcap', 'mcap_ros2', *ROS}, 'satphase.core pulled in ROS or mcap'
    assert not rest & set(ROS), 'satphase.io, replay, simulate or cli pulled in ROS'
