"""The package's layout rules: only ``ros/`` and ``demo/`` touch ROS."""

import ast
import json
import pkgutil
import subprocess
import sys
from pathlib import Path

import mati_monitor

#: Subpackages that may import rclpy and ROS message packages.
ROS_SUBPACKAGES = ('mati_monitor.ros', 'mati_monitor.demo')
#: Top-level names of ROS's Python packages (besides every ``*_msgs`` / ``*_interfaces``).
ROS_ROOTS = {'rclpy', 'rcl_interfaces', 'rosidl_runtime_py', 'rosidl_parser',
             'rosidl_generator_py', 'rpyutils', 'rosbag2_py', 'launch', 'launch_ros',
             'ament_index_python'}


def _is_ros(module: str) -> bool:
    root = module.split('.')[0]
    return root in ROS_ROOTS or root.endswith(('_msgs', '_interfaces'))


def _core_modules() -> list[str]:
    """Every module of the package outside ``ros/`` and ``demo/``, found on disk (pkgutil's
    walk would import the ROS subpackages to look inside them)."""
    found = ['mati_monitor']

    def walk(path, prefix):
        for info in pkgutil.iter_modules([str(path)], prefix):
            if info.name in ROS_SUBPACKAGES or info.name.endswith('.__main__'):
                continue
            found.append(info.name)
            if info.ispkg:
                walk(Path(path) / info.name.rsplit('.', 1)[1], info.name + '.')

    walk(Path(mati_monitor.__file__).parent, 'mati_monitor.')
    return sorted(found)


_IMPORT_EACH = """
import importlib, json, sys
roots = set(json.loads(sys.argv[2]))
ros = {}
for name in json.loads(sys.argv[1]):
    before = set(sys.modules)
    importlib.import_module(name)
    new = [m for m in set(sys.modules) - before
           if m.split('.')[0] in roots or m.split('.')[0].endswith(('_msgs', '_interfaces'))]
    if new:
        ros[name] = sorted(new)[:5]
print(json.dumps(ros))
"""


def test_core_module_list_is_complete():
    modules = _core_modules()
    # The walk sees the subpackages and their modules, not only the top level.
    for name in ('mati_monitor.loops', 'mati_monitor.diagnostics', 'mati_monitor.monitor._core',
                 'mati_monitor.bag._cdr', 'mati_monitor.certify._lmi', 'mati_monitor.cli.main'):
        assert name in modules, modules
    assert not any(name.startswith(ROS_SUBPACKAGES) for name in modules), modules
    assert len(modules) >= 20, modules


def test_every_core_module_imports_without_ros():
    # In a fresh interpreter, one module at a time, so that the culprit is named (the same
    # rule as _is_ros, written out for the child process).
    modules = _core_modules()
    done = subprocess.run(
        [sys.executable, '-c', _IMPORT_EACH, json.dumps(modules), json.dumps(sorted(ROS_ROOTS))],
        capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    pulled = json.loads(done.stdout.strip().splitlines()[-1])
    assert pulled == {}, f'core modules pulling in ROS: {pulled}'


def test_no_core_module_imports_ros_even_lazily():
    # An import inside a function would escape the test above until the function runs.
    offenders = []
    root = Path(mati_monitor.__file__).parent.parent
    for name in _core_modules():
        path = root / Path(*name.split('.'))
        path = path / '__init__.py' if path.is_dir() else path.with_suffix('.py')
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            else:
                continue
            offenders += [f'{name}:{node.lineno} {imported}' for imported in names
                          if _is_ros(imported)]
    assert offenders == []


def test_the_ros_check_recognises_ros():
    # The predicate the two tests above rely on: ROS modules in, the package's own out.
    assert _is_ros('rclpy.node') and _is_ros('std_msgs.msg') and _is_ros('rcl_interfaces')
    assert _is_ros('diagnostic_msgs.msg._diagnostic_array')
    assert not _is_ros('mati_monitor.bag._msgdefs') and not _is_ros('numpy')
