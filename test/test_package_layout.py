"""The package's structure: no import cycle, faces, underscore modules, module sizes."""

import ast
import importlib
from pathlib import Path

import pytest

import mati_monitor

ROOT = Path(mati_monitor.__file__).resolve().parent
#: Modules of the house style stay below this many lines (one concept each).
MAX_LINES = 600
#: Sub-packages whose faces import ROS (checked by reading, not importing).
ROS_FACES = ('mati_monitor.ros', 'mati_monitor.demo')


def _modules(root: Path, package: str) -> dict[str, Path]:
    found = {}
    for path in root.rglob('*.py'):
        parts = list(path.relative_to(root).with_suffix('').parts)
        if parts[-1] == '__init__':
            parts = parts[:-1]
        found['.'.join([package, *parts])] = path
    return found


def _targets(module: str, path: Path, node: ast.AST, known: dict, package: str) -> list[str]:
    """The package's modules that an import statement imports (a module, not a name)."""
    if isinstance(node, ast.Import):
        names = [alias.name for alias in node.names]
    elif isinstance(node, ast.ImportFrom):
        if node.level:
            base = module.split('.') if path.name == '__init__.py' else module.split('.')[:-1]
            base = base[:len(base) - node.level + 1]
            source = '.'.join(base + ([node.module] if node.module else []))
        else:
            source = node.module or ''
        names = [f'{source}.{alias.name}' if f'{source}.{alias.name}' in known else source
                 for alias in node.names]
    else:
        return []
    out = []
    for name in names:
        if not (name == package or name.startswith(package + '.')):
            continue
        while name not in known and '.' in name:
            name = name.rsplit('.', 1)[0]
        if name in known and name != module:
            out.append(name)
    return out


def import_graph(root: Path, package: str) -> dict[str, set[str]]:
    """Module -> the package's modules it imports anywhere in its code, functions included."""
    known = _modules(root, package)
    graph = {}
    for module, path in known.items():
        tree = ast.parse(path.read_text(encoding='utf-8'), str(path))
        graph[module] = {target for node in ast.walk(tree)
                         for target in _targets(module, path, node, known, package)}
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on_stack, found = {}, {}, [], set(), []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for nxt in sorted(graph[node]):
            if nxt not in index:
                visit(nxt)
                low[node] = min(low[node], low[nxt])
            elif nxt in on_stack:
                low[node] = min(low[node], index[nxt])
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
    return found


def private_imports(graph: dict[str, set[str]]) -> list[str]:
    """Imports of an underscore module from outside the package that owns it."""
    offenders = []
    for module, targets in sorted(graph.items()):
        for target in sorted(targets):
            parts = target.split('.')
            for number, part in enumerate(parts):
                if part.startswith('_') and not part.startswith('__'):
                    owner = '.'.join(parts[:number])
                    if module != owner and not module.startswith(owner + '.'):
                        offenders.append(f'{module} -> {target}')
                    break
    return offenders


def _write(root: Path, files: dict[str, str]) -> Path:
    for name, text in files.items():
        path = root / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return root


def test_the_checks_find_a_cycle_inside_a_function_and_a_private_import(tmp_path):
    # The checkers themselves, on a made-up package: a cycle closed only by an import
    # inside a function, and a module importing another package's underscore module.
    root = _write(tmp_path / 'pkg', {
        '__init__.py': '', 'a.py': 'from pkg import b\n',
        'b.py': 'def f():\n    from pkg.a import x\n',
        'sub/__init__.py': 'from pkg.sub._impl import y\n', 'sub/_impl.py': 'y = 1\n',
        'c.py': 'from pkg.sub._impl import y\nfrom pkg.sub import y\n'})
    graph = import_graph(root, 'pkg')
    assert cycles(graph) == [['pkg.a', 'pkg.b']]
    assert private_imports(graph) == ['pkg.c -> pkg.sub._impl']


def test_no_import_cycle_counting_imports_inside_functions():
    assert cycles(import_graph(ROOT, 'mati_monitor')) == []


def test_code_outside_a_package_imports_only_its_face():
    assert private_imports(import_graph(ROOT, 'mati_monitor')) == []


def test_the_families_are_sub_packages_with_faces():
    for name in ('certify/discrete', 'certify/sos', 'replay'):
        assert (ROOT / name / '__init__.py').is_file(), name
    # No module of the old flat families is left.
    flat = sorted(p.name for p in (ROOT / 'certify').glob('*.py')
                  if p.stem.startswith(('discrete', 'sos', 'expm')))
    assert flat == []
    assert not (ROOT / 'replay.py').exists() and not (ROOT / 'replay_report.py').exists()


def test_no_module_over_the_size_of_one_concept():
    sizes = {str(path.relative_to(ROOT)): len(path.read_text().splitlines())
             for path in ROOT.rglob('*.py')}
    assert {name: lines for name, lines in sizes.items() if lines > MAX_LINES} == {}


@pytest.mark.parametrize('face', sorted(
    name for name, path in _modules(ROOT, 'mati_monitor').items()
    if path.name == '__init__.py' and name not in ROS_FACES))
def test_every_face_exports_what_its_all_names(face):
    module = importlib.import_module(face)
    missing = [name for name in getattr(module, '__all__', ()) if not hasattr(module, name)]
    assert missing == [], face


def test_the_package_is_typed_and_ships_the_marker():
    assert (ROOT / 'py.typed').is_file()
    setup = (ROOT.parent / 'setup.py').read_text()
    assert "package_data={package_name: ['py.typed']}" in setup


def test_the_demo_nodes_are_console_scripts():
    setup = (ROOT.parent / 'setup.py').read_text()
    nodes = importlib.import_module('mati_monitor.demo.nodes')
    for role in ('plant', 'network', 'controller'):
        entry = f"'mati_demo_{role} = mati_monitor.demo.nodes:{role}_main'"
        assert entry in setup and callable(getattr(nodes, f'{role}_main'))
