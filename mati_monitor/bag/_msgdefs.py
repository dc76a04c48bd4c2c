"""Message definitions in the ``ros2msg`` form that rosbag2 stores in MCAP schemas.

rosbag2 (``rosbag2_storage_mcap``) writes, for a topic of type ``pkg/msg/Type``, the text of
``<share>/pkg/msg/Type.msg`` followed by every type it depends on, each once, depth first with
the dependencies of one file in sorted order, each introduced by a line of 80 ``=`` and a line
``MSG: pkg/Type``. :func:`definition_text` produces the same text from the ``.msg`` files
found in the install prefixes, without importing rclpy, so that evidence files written by
:mod:`mati_monitor.bag._writer` open in ``ros2 bag``, Foxglove and ``mcap_ros2``.
"""

import os
import re
import sys
from functools import lru_cache
from pathlib import Path

from mati_monitor.errors import ConfigError

__all__ = [
    'ROS2MSG', 'PRIMITIVE_TYPES', 'definition_text', 'root_definition', 'dependencies',
    'normalize_type', 'search_prefixes',
]

#: MCAP schema encoding of ``.msg`` definitions (MCAP well-known schema encodings).
ROS2MSG = 'ros2msg'

#: Built-in field types of the ``.msg`` language (they need no definition).
PRIMITIVE_TYPES = frozenset({
    'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16', 'uint16',
    'int32', 'uint32', 'int64', 'uint64', 'string', 'wstring',
})

_SEPARATOR = '=' * 80
_NAME = re.compile(r'^([A-Za-z][A-Za-z0-9_]*)/(?:msg/)?([A-Za-z][A-Za-z0-9_]*)$')
# A field type: a name, an optional upper bound for strings and an optional array suffix.
_FIELD_TYPE = re.compile(r'^([A-Za-z0-9_/]+)(?:<=\d+)?(?:\[[^\]]*\])?$')


def normalize_type(msg_type: str) -> str:
    """Return ``pkg/msg/Type`` for ``pkg/msg/Type`` or ``pkg/Type``.

    Raises
    ------
    ConfigError
        If the name has another form.
    """
    match = _NAME.match(msg_type.strip())
    if match is None:
        raise ConfigError(f'message type {msg_type!r} is not of the form pkg/msg/Type')
    return f'{match.group(1)}/msg/{match.group(2)}'


def _short(msg_type: str) -> str:
    pkg, _, name = normalize_type(msg_type).split('/')
    return f'{pkg}/{name}'


def search_prefixes() -> tuple[Path, ...]:
    """Return the install prefixes searched for ``share/<pkg>/msg/<Type>.msg``, in order.

    The entries of ``AMENT_PREFIX_PATH`` (a sourced ROS install or colcon workspace) come
    first, then ``sys.prefix`` (the venv, where the ``ros-jazzy-*`` wheels put their message
    files) and the prefix this package is installed under.
    """
    candidates = [p for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    candidates.append(sys.prefix)
    # <prefix>/lib/pythonX.Y/site-packages/mati_monitor/bag/msgdefs.py -> <prefix>
    here = Path(__file__).resolve()
    if len(here.parents) > 5:
        candidates.append(str(here.parents[5]))
    seen: dict[Path, None] = {}
    for entry in candidates:
        seen.setdefault(Path(entry), None)
    return tuple(seen)


def _msg_file(short_name: str, prefixes: tuple[Path, ...]) -> Path:
    pkg, name = short_name.split('/')
    for prefix in prefixes:
        path = prefix / 'share' / pkg / 'msg' / f'{name}.msg'
        if path.is_file():
            return path
    raise ConfigError(
        f'unknown message type {pkg}/msg/{name}: no share/{pkg}/msg/{name}.msg under '
        f'{", ".join(str(p) for p in prefixes) or "any prefix"}')


@lru_cache(maxsize=512)
def _read_msg(short_name: str, prefixes: tuple[Path, ...]) -> str:
    path = _msg_file(short_name, prefixes)
    try:
        return path.read_text(encoding='utf-8')
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f'cannot read {path}: {exc}') from None


def dependencies(text: str, package: str) -> list[str]:
    """Return the sorted ``pkg/Type`` names the fields of one ``.msg`` text refer to.

    Parameters
    ----------
    text : str
        One ``.msg`` file (no ``MSG:`` sections).
    package : str
        Package of that file, for field types given without a package.

    Notes
    -----
    Primitive types, strings with a bound (``string<=N``) and arrays of primitives
    (``T[]``, ``T[N]``, ``T[<=N]``) have no dependency. ``Header`` is ``std_msgs/Header``,
    a bare name is a type of the same package. Constants (``TYPE NAME=VALUE``) are skipped
    with their primitive type.
    """
    found: set[str] = set()
    for raw in text.splitlines():
        line = raw.strip()
        if not line or line.startswith('#'):
            continue
        match = _FIELD_TYPE.match(line.split()[0])
        if match is None:
            continue
        base = match.group(1)
        if base in PRIMITIVE_TYPES:
            continue
        if base == 'Header':
            found.add('std_msgs/Header')
        elif '/' not in base:
            found.add(f'{package}/{base}')
        else:
            found.add(_short(base))
    return sorted(found)


def definition_text(msg_type: str) -> str:
    """Return the full ``ros2msg`` definition of a message type, as rosbag2 writes it.

    Parameters
    ----------
    msg_type : str
        ``pkg/msg/Type`` (``pkg/Type`` is accepted too).

    Returns
    -------
    str
        The ``.msg`` text of the type, then for each dependency (recursively, each once) a
        newline, a line of 80 ``=``, a line ``MSG: pkg/Type`` and that type's text.

    Raises
    ------
    ConfigError
        If the type name is malformed or a ``.msg`` file cannot be found.
    """
    return _definition_text(normalize_type(msg_type), search_prefixes())


@lru_cache(maxsize=256)
def _definition_text(msg_type: str, prefixes: tuple[Path, ...]) -> str:
    seen: set[str] = set()

    def append(short_name: str, depth: int) -> str:
        if depth > 50:
            raise ConfigError(f'message type {msg_type} nests more than 50 levels deep')
        text = _read_msg(short_name, prefixes)
        parts = [text]
        for dep in dependencies(text, short_name.split('/')[0]):
            if dep not in seen:
                seen.add(dep)
                parts.append(f'\n{_SEPARATOR}\nMSG: {dep}\n')
                parts.append(append(dep, depth + 1))
        return ''.join(parts)

    return append(_short(msg_type), 0)


def root_definition(definition: str) -> str:
    """Return the part of a full definition before the first ``MSG:`` section."""
    lines = definition.splitlines(keepends=True)
    for index, line in enumerate(lines):
        if line.rstrip('\r\n') == _SEPARATOR:
            return ''.join(lines[:index])
    return definition
