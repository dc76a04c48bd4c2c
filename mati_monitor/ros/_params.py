"""The node's parameters: one declarative table, declared, checked and applied from it.

Each :class:`ParamSpec` gives a parameter's name, default, description, checker and whether
it is read-only. The node declares every row with a ``ParameterDescriptor`` carrying the
description and ``read_only``, so rclpy itself refuses a change of a read-only parameter
(``ros2 param set``); the rows that may change at runtime are checked by the same checker in
the node's on-set callback (:func:`check_changes`) and applied in its post-set callback, the
pattern of ros2/demos ``set_parameters_callback``.

Everything the node sets up once (the loops and their certificates, the topics, recording and
its sizes, ``split_bytes`` included) is read-only: changing it needs a restart. Only
``status_period`` changes at runtime.
"""

import math
import os
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass

from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult

from mati_monitor.errors import ConfigError

__all__ = ['ParamSpec', 'PARAMETERS', 'RUNTIME', 'RECORD_MODES', 'descriptor', 'check_all',
           'check_changes', 'default_log_dir']

#: The values of ``record``.
RECORD_MODES = ('events', 'all', 'off')


def _number(name: str, value, positive: bool) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or \
            not math.isfinite(value):
        raise ConfigError(f'parameter {name} must be a finite number, found {value!r}')
    if value < 0 or (positive and value == 0):
        bound = '> 0' if positive else '>= 0'
        raise ConfigError(f'parameter {name} must be {bound}, found {value!r}')
    return float(value)


def _positive(name: str, value) -> float:
    return _number(name, value, positive=True)


def _non_negative(name: str, value) -> float:
    return _number(name, value, positive=False)


def _bytes(name: str, value) -> int:
    # `max_log_bytes:=1e9` arrives as a float: whole bytes, at least one.
    count = int(_number(name, value, positive=True))
    if count <= 0:
        raise ConfigError(f'parameter {name} must be >= 1 (bytes), found {value!r}')
    return count


def _string(name: str, value) -> str:
    if not isinstance(value, str):
        raise ConfigError(f'parameter {name} must be a string, found {value!r}')
    return value.strip()


def _config(name: str, value) -> str:
    path = _string(name, value)
    if not path:
        raise ConfigError(f'parameter {name} is empty ({value!r}): set it to a loop config '
                          'file, e.g. --ros-args -p config:=loops.yaml')
    return path


def _record(name: str, value) -> str:
    if value is False:  # YAML and --ros-args read a bare `off` as false
        value = 'off'
    if value not in RECORD_MODES:
        raise ConfigError(f"parameter {name} must be 'events', 'all' or 'off', found "
                          f'{value!r}')
    return value


def _port(name: str, value) -> int:
    # Statically typed (integer); the descriptor's range makes rclpy refuse others too.
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= 65535:
        raise ConfigError(f'parameter {name} must be a port number 0..65535 (0: off), found '
                          f'{value!r}')
    return value


def _host(name: str, value) -> str:
    host = _string(name, value)
    if not host:
        raise ConfigError(f'parameter {name} is empty: give an address to bind, e.g. '
                          '127.0.0.1 (this machine only)')
    return host


def _flag(name: str, value) -> bool:
    # Statically typed (bool): rclpy refuses other types before any checker runs.
    return bool(value)


def default_log_dir() -> str:
    """``$ROS_HOME/mati_monitor``, else ``~/.ros/mati_monitor`` (where ROS keeps its logs)."""
    ros_home = os.environ.get('ROS_HOME', '').strip()
    return os.path.join(ros_home or '~/.ros', 'mati_monitor')


@dataclass(frozen=True)
class ParamSpec:
    """One row of the parameter table.

    Attributes
    ----------
    name : str
        The ROS parameter name (a contract: docs/node.md, ``config/params.yaml``).
    default : object
        Declared default; its type is the parameter's type unless ``dynamic_typing``.
    description : str
        Shown by ``ros2 param describe``.
    check : callable
        ``check(name, value)`` returns the value the node uses or raises
        :class:`~mati_monitor.errors.ConfigError` naming the parameter and the value.
    read_only : bool
        Read at start only; rclpy refuses a later change.
    dynamic_typing : bool
        Numbers are dynamically typed: ``status_period:=2`` (an integer) and
        ``max_log_bytes:=1e9`` (a float) are what users type; ``record`` too, because YAML
        and ``--ros-args`` read a bare ``off`` as the boolean false. ``check`` decides.
    integer_range : (int, int) or None
        An integer's range, declared in the descriptor (rclpy refuses values outside).
    value_range : (float, float) or None
        The closed range of a dynamically typed number, checked after ``check`` (out of
        range: one line, exit 2 at start, refused at runtime).
    """

    name: str
    default: object
    description: str
    check: Callable[[str, object], object]
    read_only: bool = True
    dynamic_typing: bool = False
    integer_range: tuple[int, int] | None = None
    value_range: tuple[float, float] | None = None


#: Longest duration a seconds parameter takes (an hour): times are int64 ns inside, and a
#: hold, window or period beyond this is a typo, not a setting.
MAX_SECONDS = 3600.0
#: Largest byte count (2**62: far beyond any disk, far below the int64 limit).
MAX_BYTES = 2**62
#: Shortest status period: 100 statuses per second and loop is already more than any
#: dashboard draws; a shorter one (``1e-9``) would busy the node's executor.
MIN_STATUS_PERIOD_S = 0.01


#: The node's parameters, in declaration order (``use_sim_time`` is rclpy's own).
PARAMETERS: tuple[ParamSpec, ...] = (
    ParamSpec('config', '', 'Loop config file (YAML): loops, their models and channels.',
              _config),
    ParamSpec('status_topic', '/mati_status', 'Topic of the DiagnosticArray verdicts.',
              _string),
    ParamSpec('status_period', 1.0, 'Seconds between periodic status messages (also sent at '
              'once on every change of level), 0.01 to 3600.', _positive, read_only=False,
              dynamic_typing=True, value_range=(MIN_STATUS_PERIOD_S, MAX_SECONDS)),
    ParamSpec('error_hold_s', 1.0, 'Seconds ERROR (and WARN) stay latched after the event, '
              '0 to 3600.', _non_negative, dynamic_typing=True, value_range=(0.0, MAX_SECONDS)),
    ParamSpec('log_dir', default_log_dir(), 'Directory of the MCAP evidence files (default '
              '$ROS_HOME/mati_monitor, else ~/.ros/mati_monitor).', _string),
    ParamSpec('pre_trigger_s', 2.0, 'Seconds of messages kept before a violation, 0 to 3600.',
              _non_negative, dynamic_typing=True, value_range=(0.0, MAX_SECONDS)),
    ParamSpec('post_trigger_s', 2.0, 'Seconds of messages recorded after a violation, 0 to '
              '3600.', _non_negative, dynamic_typing=True, value_range=(0.0, MAX_SECONDS)),
    ParamSpec('record', 'events', "Recording mode: 'events' (files around violations), "
              "'all' (everything, split by size) or 'off'.", _record, dynamic_typing=True),
    ParamSpec('max_log_bytes', 1_000_000_000, 'Disk budget of log_dir; the oldest event '
              'files are deleted first.', _bytes, dynamic_typing=True,
              value_range=(1, MAX_BYTES)),
    ParamSpec('split_bytes', 256 * 2**20, "With record 'all': bytes after which a new file "
              'is started.', _bytes, dynamic_typing=True, value_range=(1, MAX_BYTES)),
    ParamSpec('use_certificate_cache', True, 'Reuse a saved certificate whose model digest '
              'matches (it is checked again on load).', _flag),
    ParamSpec('foxglove_port', 0, 'Port of the Foxglove WebSocket server serving /mati_status, '
              'the interval topics and the events (0: off; needs the foxglove extra).', _port,
              integer_range=(0, 65535)),
    ParamSpec('foxglove_host', '127.0.0.1', 'Address the Foxglove WebSocket server binds '
              '(127.0.0.1: this machine only).', _host),
)

_BY_NAME: dict[str, ParamSpec] = {spec.name: spec for spec in PARAMETERS}

#: Names of the parameters that may change while the node runs.
RUNTIME: frozenset[str] = frozenset(spec.name for spec in PARAMETERS if not spec.read_only)


def _check(spec: ParamSpec, value):
    """The row's checker, then its range (one line naming the parameter and the value)."""
    checked = spec.check(spec.name, value)
    if spec.value_range is not None:
        low, high = spec.value_range
        if not low <= checked <= high:
            raise ConfigError(f'parameter {spec.name} must be between {low:g} and {high:g}, '
                              f'found {value!r}')
    return checked


def descriptor(spec: ParamSpec) -> ParameterDescriptor:
    """The ``ParameterDescriptor`` the node declares ``spec`` with."""
    result = ParameterDescriptor(description=spec.description, read_only=spec.read_only,
                                 dynamic_typing=spec.dynamic_typing)
    if spec.integer_range is not None:
        from rcl_interfaces.msg import IntegerRange

        low, high = spec.integer_range
        result.integer_range = [IntegerRange(from_value=low, to_value=high, step=1)]
    return result


def check_all(values: Mapping[str, object]) -> dict[str, object]:
    """Check every parameter once, before the (slow) certification.

    Parameters
    ----------
    values : mapping of str to object
        The declared value of every row of :data:`PARAMETERS`.

    Returns
    -------
    dict of str to object
        The checked values (numbers as float, byte counts as int, strings stripped).

    Raises
    ------
    ConfigError
        For the first bad parameter in table order, naming it and its value.
    """
    checked = {spec.name: _check(spec, values[spec.name]) for spec in PARAMETERS}
    # The one rule across rows: evidence needs somewhere to go.
    if checked['record'] != 'off' and not checked['log_dir']:
        raise ConfigError(f"parameter log_dir is empty ({values['log_dir']!r}) with record "
                          f"{checked['record']!r}: set a directory or record:=off")
    return checked


def check_changes(changes: Iterable[tuple[str, object]]) -> SetParametersResult:
    """The on-set verdict on runtime changes ``(name, value)``: all or none succeed.

    Read-only rows never get here (rclpy refuses them from their descriptor); names outside
    the table (``use_sim_time``) are rclpy's own and pass.
    """
    for name, value in changes:
        spec = _BY_NAME.get(name)
        if spec is None:
            continue
        try:
            _check(spec, value)
        except ConfigError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
    return SetParametersResult(successful=True)
