"""The node's command line before rclpy sees it: start-up errors, and where paths are relative to.

Pure (no rclpy), so :mod:`mati_monitor.ros.node` can check the arguments before the heavy
imports and tests run it in-process.

- :func:`check_arguments`: the start-up errors rcl would report as an ``RCLError`` traceback
  (an empty ``-p name:=``, a params file that does not exist) become one
  :class:`~mati_monitor.errors.ConfigError` line (exit code 2).
- :func:`param_source`: which argument set a parameter last (rcl applies ``-p`` rules and
  ``--params-file`` files in the order given, a later one wins).
- :func:`resolve_path`: a relative path from a params file is relative to that file's
  directory; one from ``-p`` (or the default) to the working directory; when no such file
  exists, the package share (ament_index, the shipped defaults such as
  ``config/loops_example2.yaml``) and, in a source checkout, the repository are tried.
"""

import os
import re
from pathlib import Path

from mati_monitor.errors import ConfigError

__all__ = ['ros_arguments', 'check_arguments', 'param_source', 'resolve_path', 'package_roots',
           'one_line', 'NODE_NAME']

NODE_NAME = 'mati_monitor'
_PARAM_FLAGS = ('-p', '--param')
_FILE_FLAG = '--params-file'


def ros_arguments(argv) -> list[tuple[str, str]]:
    """The ``(flag, value)`` pairs of ``-p``/``--param`` and ``--params-file`` in ``argv``.

    Only inside ``--ros-args`` sections (each ends at ``--`` or at the next
    ``--ros-args``); in the order given. A flag without a value gives ``(flag, None)``.
    """
    out = []
    argv = list(argv or ())
    inside = False
    i = 0
    while i < len(argv):
        arg = argv[i]
        if arg == '--ros-args':
            inside = True
        elif arg == '--':
            inside = False
        elif inside and (arg in _PARAM_FLAGS or arg == _FILE_FLAG):
            value = argv[i + 1] if i + 1 < len(argv) else None
            out.append((arg, value))
            i += 1
        i += 1
    return out


def check_arguments(argv) -> None:
    """Refuse what rcl would refuse with a traceback, in one line.

    Raises
    ------
    ConfigError
        For ``-p name:=`` without a value, ``-p`` without ``name:=value``, a
        ``--params-file`` without a path or naming a file that does not exist.
    """
    for flag, value in ros_arguments(argv):
        if flag == _FILE_FLAG:
            if not value:
                raise ConfigError('--params-file needs a file, e.g. --params-file '
                                  'config/params.yaml')
            if not Path(value).expanduser().is_file():
                raise ConfigError(f'params file {value} not found (--params-file {value})')
            continue
        name, sep, rest = (value or '').partition(':=')
        if not sep or not name:
            raise ConfigError(f'{flag} {value or "(nothing)"} is not of the form name:=value, '
                              'e.g. -p config:=loops.yaml')
        if not rest.strip():
            hint = 'a loop config file, e.g. -p config:=loops.yaml' if name == 'config' \
                else f'a value, e.g. -p {name}:=...'
            raise ConfigError(f"parameter {name} has no value ('{flag} {value}'): set it to "
                              f'{hint}')


def _file_sets(path: Path, name: str, node_name: str) -> bool:
    """Whether the params file ``path`` sets ``name`` for the node ``node_name``."""
    from mati_monitor.yamlfile import read_yaml

    try:
        data = read_yaml(path, 'params file', ConfigError)
    except ConfigError:
        return False  # rcl reports a broken params file itself
    if not isinstance(data, dict):
        return False
    for key, section in data.items():
        # Node names as rcl matches them: 'mati_monitor', '/ns/mati_monitor', '/**', '**'.
        last = str(key).rstrip('/').rsplit('/', 1)[-1]
        if last not in (node_name, '**', '*'):
            continue
        params = section.get('ros__parameters') if isinstance(section, dict) else None
        if isinstance(params, dict) and name in params:
            return True
    return False


def param_source(argv, name: str, node_name: str = NODE_NAME) -> Path | None:
    """The params file that set ``name`` last, or None (a ``-p`` rule or the default).

    Parameters
    ----------
    argv : sequence of str
        The process arguments (``sys.argv``).
    name : str
        The parameter name.
    node_name : str
        The node's name as the params files address it.
    """
    source = None
    for flag, value in ros_arguments(argv):
        if flag == _FILE_FLAG and value:
            path = Path(value).expanduser()
            if path.is_file() and _file_sets(path, name, node_name):
                source = path.resolve()
        elif value and value.partition(':=')[0] == name:
            source = None
    return source


def package_roots() -> list[Path]:
    """Where the shipped files are: the package share (ament_index), else the checkout."""
    roots = []
    try:
        from ament_index_python.packages import (
            PackageNotFoundError,
            get_package_share_directory,
        )

        try:
            roots.append(Path(get_package_share_directory(NODE_NAME)))
        except (PackageNotFoundError, ValueError, LookupError, OSError):
            # OSError: AMENT_PREFIX_PATH not set (a pip-only install)
            pass
    except ImportError:
        pass
    checkout = Path(__file__).resolve().parents[2]
    if (checkout / 'package.xml').is_file():
        roots.append(checkout)
    return roots


def resolve_path(value: str, source: Path | None) -> str:
    """Resolve a path parameter: see the module docstring.

    Parameters
    ----------
    value : str
        The parameter's value (``~`` is expanded).
    source : Path or None
        The params file that set it (:func:`param_source`), None for ``-p`` or a default.

    Returns
    -------
    str
        An absolute path when ``value`` is relative and a file or directory of that name was
        found; else ``value`` relative to ``source``'s directory (or as given), so the error
        of the caller names it.
    """
    path = Path(os.path.expanduser(value))
    if path.is_absolute():
        return str(path)
    first = (source.parent if source is not None else Path.cwd()) / path
    if first.exists():
        return str(first)
    for root in package_roots():
        for candidate in (root / path, root / 'config' / path):
            if candidate.exists():
                return str(candidate)
    return str(first) if source is not None else value


def one_line(exc: BaseException) -> str:
    """The message of ``exc`` on one line, without rcl's source locations."""
    text = str(exc)
    if type(exc).__name__ == 'UnknownROSArgsError':
        text = f'unknown ROS argument(s) {text} (quote a value with spaces: -p "name:=a b")'
    # rcl appends ", at /project/src/rcl/arguments.c:352" and "Error: error not set".
    text = re.sub(r',? at /\S+:\d+', '', text).replace(' Error: error not set', '')
    return ' '.join(text.split())
