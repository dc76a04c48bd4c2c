"""Loop configuration: which topics make up each monitored loop, and with which MATI.

One YAML file (read with ``yaml.safe_load`` only) drives both the node and offline replay::

    loops:
      - name: example2
        model: example2_tod.yaml        # model file, relative to this config file
        delta: 0.1                      # which delta's certificate (default: the model's first)
        mati: null                      # optional fixed MATI in seconds, skips certification
        warn_ratio: 0.8                 # default 0.8
        reorder_window: 0.002           # seconds arrivals may be held to merge, default 0.002
        rr_order: [1, 0]                # round robin only: the nodes' turn (default ascending)
        max_delay_s: null               # delay (receive - stamp) above this latches WARN
        stamp_tolerance_s: null         # |stamp - receive| beyond this: bad stamp (null: MATI)
        channels:
          - {topic: /plant/x1, type: std_msgs/msg/Header, node: 0, stamp: header}
          - {topic: /plant/x2, node: 1} # type from the ROS graph; stamp defaults to header

Every error is a one-line :class:`~mati_monitor.errors.ConfigError` naming the file, the loop
and the field, e.g. ``loops.yaml: loop 'example2': channels[1].topic: ...``.
"""

import math
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from decimal import Decimal
from pathlib import Path
from typing import Any, Literal

from mati_monitor.errors import ConfigError, kind_of, mapping
from mati_monitor.units import NS_PER_S
from mati_monitor.yamlfile import read_yaml

__all__ = ['ChannelConfig', 'LoopConfig', 'load_loops', 'parse_loops', 'check_nodes',
           'select_loops', 'resolve_topics', 'root_topic_name', 'STAMP_SOURCES',
           'is_valid_topic_name', 'is_valid_msg_type', 'decimal_ns']

#: Where a channel's transmission time comes from: the message's ``std_msgs/Header`` stamp, or
#: the time the monitor received it.
STAMP_SOURCES = ('header', 'receive')

#: Longest duration a loop config accepts (seconds, about 11.6 days): times are int64 ns
#: inside, and a stamp plus any duration must stay far from their limit.
MAX_DURATION_S = 1e6
_DEFAULT_WINDOW_NS = 2_000_000

_TOP_KEYS = {'loops'}
_LOOP_KEYS = {'name', 'model', 'delta', 'mati', 'warn_ratio', 'reorder_window', 'rr_order',
              'max_delay_s', 'stamp_tolerance_s', 'channels'}
_CHANNEL_KEYS = {'topic', 'type', 'node', 'stamp'}

# rcl/rmw topic name rules without substitutions: tokens of [A-Za-z0-9_] not starting with a
# digit, separated by single slashes; absolute ('/a'), relative ('a/b') or private ('~/a').
_TOKEN = r'[A-Za-z_][A-Za-z0-9_]*'
_TOPIC_RE = re.compile(rf'(?:/|~/)?{_TOKEN}(?:/{_TOKEN})*|~')
# Maximum length of a fully qualified topic name (RMW_TOPIC_MAX_NAME_LENGTH, 255 - 8).
_TOPIC_MAX = 247
# rosidl: package names are lower-case snake case, message names upper camel case.
_TYPE_RE = re.compile(r'[a-z][a-z0-9_]*/msg/[A-Z][A-Za-z0-9]*')
# Loop names end up in diagnostic names and evidence file names.
_NAME_RE = re.compile(r'[A-Za-z0-9][A-Za-z0-9_.-]*')


@dataclass(frozen=True)
class ChannelConfig:
    """One topic of a loop.

    Attributes
    ----------
    topic : str
        ROS topic name (absolute, relative or ``~/`` private).
    msg_type : str or None
        ``pkg/msg/Type``; None means: take it from the ROS graph.
    node : int
        Index of the network node that transmits on this topic (>= 0).
    stamp : {'header', 'receive'}
        Use the header stamp, or the receive time, as the transmission time.
    stamp_given : bool
        Whether the config says ``stamp`` itself (not the default): replay then reads a header
        stamp of a type whose definition neither the bag nor an installed package has.
    """

    topic: str
    msg_type: str | None
    node: int
    stamp: Literal['header', 'receive'] = 'header'
    stamp_given: bool = field(default=False, compare=False)


@dataclass(frozen=True)
class LoopConfig:
    """One monitored loop.

    Attributes
    ----------
    name : str
        Loop name (letters, digits, ``_ . -``; unique in the file).
    model_path : Path or None
        Model file (resolved against the config file's directory), None with a fixed MATI.
    delta : float or None
        Which certified delta to use; None means the model's first.
    mati_ns : int or None
        Fixed MATI in ns (the decimal of the file, exactly: :func:`decimal_ns`); when given,
        no certification is needed.
    warn_ratio : float
        In (0, 1]; intervals ``>= warn_ratio * MATI`` are warnings.
    channels : tuple of ChannelConfig
        The loop's topics, at least one, topics unique.
    reorder_window_ns : int
        How long (ns) an arrival may be held to merge stamps across channels (>= 0).
    rr_order : tuple of int or None
        For a round-robin loop, the cyclic order in which the nodes send (each node once);
        None means ascending node index.
    max_delay_ns : int or None
        A transmission delay (receive time minus header stamp) above this latches WARN; None
        (default) only reports the delays. The certificate assumes no delay at all.
    stamp_tolerance_ns : int or None
        A header stamp further than this ahead of or behind its receive time is a bad stamp
        (counted, not used); None (default) means the loop's MATI.

    The durations are also readable in seconds (``mati_s``, ``reorder_window_s``,
    ``max_delay_s``, ``stamp_tolerance_s``), for display.
    """

    name: str
    model_path: Path | None
    delta: float | None
    mati_ns: int | None
    warn_ratio: float
    channels: tuple[ChannelConfig, ...]
    reorder_window_ns: int = 2_000_000
    rr_order: tuple[int, ...] | None = None
    max_delay_ns: int | None = None
    stamp_tolerance_ns: int | None = None

    @property
    def nodes(self) -> tuple[int, ...]:
        """The distinct node indices of the channels, sorted."""
        return tuple(sorted({chan.node for chan in self.channels}))

    @property
    def stamp(self) -> str:
        """The loop's one stamp source, ``'header'`` or ``'receive'`` (checked on parsing)."""
        return self.channels[0].stamp

    @property
    def mati_s(self) -> float | None:
        """``mati_ns`` in seconds."""
        return _seconds(self.mati_ns)

    @property
    def reorder_window_s(self) -> float:
        """``reorder_window_ns`` in seconds."""
        return self.reorder_window_ns / NS_PER_S

    @property
    def max_delay_s(self) -> float | None:
        """``max_delay_ns`` in seconds."""
        return _seconds(self.max_delay_ns)

    @property
    def stamp_tolerance_s(self) -> float | None:
        """``stamp_tolerance_ns`` in seconds."""
        return _seconds(self.stamp_tolerance_ns)


def _seconds(ns: int | None) -> float | None:
    return None if ns is None else ns / NS_PER_S


def decimal_ns(value_s: int | float) -> int:
    """A duration the user wrote in seconds, as whole ns, exactly (rounded down).

    A float from the YAML file stands for the decimal the user wrote: its shortest
    ``repr`` (``0.3``), which Python guarantees to read back as the same float. So
    ``mati: 0.3`` is 300 000 000 ns, not the 299 999 999 of ``floor(0.3 * 1e9)``.
    """
    number = Decimal(value_s) if isinstance(value_s, int) else Decimal(repr(float(value_s)))
    return math.floor(number * NS_PER_S)


def is_valid_topic_name(name: str) -> bool:
    """Whether ``name`` is a valid ROS 2 topic name (substitutions ``{...}`` not accepted)."""
    return (isinstance(name, str) and len(name) <= _TOPIC_MAX
            and _TOPIC_RE.fullmatch(name) is not None)


def is_valid_msg_type(name: str) -> bool:
    """Whether ``name`` has the form ``pkg/msg/Type``."""
    return isinstance(name, str) and _TYPE_RE.fullmatch(name) is not None


def _number(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) \
            or not math.isfinite(value):
        raise ConfigError(f'{where} must be a number, found {value!r}')
    return float(value)


def _mapping(value: Any, where: str, allowed: set[str]) -> dict:
    return mapping(value, where, allowed, ConfigError)


def _duration(data: dict, key: str, where: str, positive: bool) -> int | None:
    """A duration key of a loop in whole ns (:func:`decimal_ns`), None when absent or null."""
    value = data.get(key)
    if value is None:
        return None
    number = _number(value, f'{where}: {key}')
    if number < 0.0 or (positive and number == 0.0) or number > MAX_DURATION_S:
        bound = '> 0' if positive else '>= 0'
        raise ConfigError(f'{where}: {key} must be {bound} and at most {MAX_DURATION_S:g} '
                          f'seconds, found {value!r}')
    ns = decimal_ns(value)
    if positive and ns == 0:
        raise ConfigError(f'{where}: {key} must be at least one nanosecond, found {value!r}')
    return ns


def _channel(data: Any, where: str) -> ChannelConfig:
    data = _mapping(data, where, _CHANNEL_KEYS)
    if 'topic' not in data:
        raise ConfigError(f'{where}: topic is missing')
    topic = data['topic']
    if not is_valid_topic_name(topic):
        raise ConfigError(f'{where}.topic: {topic!r} is not a valid ROS topic name (letters, '
                          'digits, _ and single /, no token starting with a digit, no trailing /)')
    msg_type = data.get('type')
    if msg_type is not None and not is_valid_msg_type(msg_type):
        raise ConfigError(f'{where}.type: {msg_type!r} is not of the form pkg/msg/Type')
    if 'node' not in data:
        raise ConfigError(f'{where}: node is missing (index of the network node, 0, 1, ...)')
    node = data['node']
    if isinstance(node, bool) or not isinstance(node, int) or node < 0:
        raise ConfigError(f'{where}.node must be an integer >= 0, found {node!r}')
    stamp = data.get('stamp', 'header')
    if stamp not in STAMP_SOURCES:
        raise ConfigError(f'{where}.stamp must be header or receive, found {stamp!r}')
    return ChannelConfig(topic=topic, msg_type=msg_type, node=node, stamp=stamp,
                         stamp_given='stamp' in data)


def _loop(data: Any, index: int, source: str, base: Path | None) -> LoopConfig:
    where = f'{source}: loops[{index}]'
    if isinstance(data, dict) and isinstance(data.get('name'), str):
        where = f'{source}: loop {data["name"]!r}'
    data = _mapping(data, where, _LOOP_KEYS)
    if 'name' not in data:
        raise ConfigError(f'{where}: name is missing')
    name = data['name']
    if not isinstance(name, str) or _NAME_RE.fullmatch(name) is None:
        raise ConfigError(f'{where}: name must be letters, digits, _ . - (starting with a '
                          f'letter or digit), found {name!r}')

    mati_ns = _duration(data, 'mati', where, positive=True)
    model = data.get('model')
    model_path = None
    if model is not None:
        if not isinstance(model, str) or not model:
            raise ConfigError(f'{where}: model must be a file name, found {model!r}')
        model_path = Path(model).expanduser()
        if not model_path.is_absolute() and base is not None:
            model_path = base / model_path
        if not model_path.is_file():
            raise ConfigError(f'{where}: model file not found: {model_path}')
    if model_path is None and mati_ns is None:
        raise ConfigError(f'{where}: neither model nor mati is given (one of them is needed)')
    delta = data.get('delta')
    if delta is not None:
        if model_path is None:
            raise ConfigError(f'{where}: delta selects a certificate of the model, but no '
                              'model is given')
        delta = _number(delta, f'{where}: delta')
        if delta <= 0.0:
            raise ConfigError(f'{where}: delta must be > 0, found {data["delta"]!r}')

    warn_ratio = _number(data.get('warn_ratio', 0.8), f'{where}: warn_ratio')
    if not 0.0 < warn_ratio <= 1.0:
        raise ConfigError(f'{where}: warn_ratio must be in (0, 1], found {data["warn_ratio"]!r}')
    window = _duration(data, 'reorder_window', where, positive=False)
    limits = {f'{key[:-2]}_ns': _duration(data, key, where, positive=True)
              for key in ('max_delay_s', 'stamp_tolerance_s')}

    if 'channels' not in data:
        raise ConfigError(f'{where}: channels is missing')
    raw = data['channels']
    if not isinstance(raw, list) or not raw:
        raise ConfigError(f'{where}: channels must be a non-empty list, found {kind_of(raw)}')
    channels = tuple(_channel(item, f'{where}: channels[{i}]') for i, item in enumerate(raw))
    seen = set()
    for i, chan in enumerate(channels):
        if chan.topic in seen:
            raise ConfigError(f'{where}: channels[{i}].topic: {chan.topic!r} is listed twice')
        seen.add(chan.topic)
    rr_order = data.get('rr_order')
    if rr_order is not None:
        nodes = sorted({chan.node for chan in channels})
        if not isinstance(rr_order, list) or \
                any(isinstance(n, bool) or not isinstance(n, int) for n in rr_order) or \
                sorted(rr_order) != nodes:
            raise ConfigError(f'{where}: rr_order must list each node of the channels '
                              f'{nodes} once, found {rr_order!r}')
        rr_order = tuple(rr_order)
    if len({chan.stamp for chan in channels}) > 1:
        # One loop, one clock: the node and replay measure a loop on one time line.
        raise ConfigError(f'{where}: all channels of a loop must use the same stamp source '
                          '(header or receive), found both')
    return LoopConfig(name=name, model_path=model_path, delta=delta, mati_ns=mati_ns,
                      warn_ratio=warn_ratio, channels=channels,
                      reorder_window_ns=_DEFAULT_WINDOW_NS if window is None else window,
                      rr_order=rr_order, **limits)


def parse_loops(data: Any, source: str = 'loop config',
                base: Path | None = None) -> tuple[LoopConfig, ...]:
    """Validate the loaded YAML content of a loop config file.

    Parameters
    ----------
    data : Any
        The result of ``yaml.safe_load``.
    source : str, optional
        Name of the file, for messages.
    base : Path, optional
        Directory that relative model paths are resolved against (None: the working
        directory).

    Returns
    -------
    tuple of LoopConfig

    Raises
    ------
    ConfigError
        For any content error (see :func:`load_loops`).
    """
    if data is None:
        raise ConfigError(f'{source}: empty file (expected a mapping with key loops)')
    data = _mapping(data, source, _TOP_KEYS)
    if 'loops' not in data:
        raise ConfigError(f'{source}: loops is missing')
    loops = data['loops']
    if not isinstance(loops, list) or not loops:
        raise ConfigError(f'{source}: loops must be a non-empty list, found {kind_of(loops)}')
    result = tuple(_loop(item, i, source, base) for i, item in enumerate(loops))
    seen = set()
    for loop in result:
        if loop.name in seen:
            raise ConfigError(f'{source}: loop {loop.name!r}: name is used by two loops')
        seen.add(loop.name)
    return result


def load_loops(path: str | Path) -> tuple[LoopConfig, ...]:
    """Load and validate a loop config file (YAML, ``safe_load`` only).

    Parameters
    ----------
    path : str or Path
        The config file; model paths in it are relative to its directory.

    Returns
    -------
    tuple of LoopConfig
        In file order.

    Raises
    ------
    ConfigError
        For a missing or unreadable file, a YAML syntax error (with its line), an unsafe or
        unknown tag, unknown keys, an invalid topic name or message type, duplicate loop names
        or topics, a bad ``stamp``, ``warn_ratio`` outside (0, 1], ``mati <= 0``, neither
        ``model`` nor ``mati``, or a missing model file.
    """
    path = Path(path)
    data = read_yaml(path, 'loop config file', ConfigError)
    return parse_loops(data, str(path), path.absolute().parent)


def root_topic_name(topic: str, node_name: str = 'mati_monitor') -> str:
    """The fully qualified name of ``topic`` for a node ``node_name`` in the root namespace.

    What ``mati replay`` takes a relative (``x``) or private (``~/x``) name of the config for:
    the topic the node would subscribe to when started without namespace or remapping.
    """
    if topic == '~':
        return '/' + node_name
    if topic.startswith('~/'):
        return f'/{node_name}/{topic[2:]}'
    return topic if topic.startswith('/') else '/' + topic


def resolve_topics(loop_cfg: LoopConfig, resolve: Callable[[str], str]) -> LoopConfig:
    """The loop with each channel's topic replaced by ``resolve(topic)``.

    ``resolve`` gives the fully qualified name (the node's ``resolve_topic_name``, or
    :func:`root_topic_name` offline), so that the status keys, the evidence files and replay
    all name a topic as the ROS graph and the bags do.

    Raises
    ------
    ConfigError
        If two channels of the loop now name the same topic (e.g. ``x`` and ``/x``).
    """
    channels = tuple(replace(chan, topic=resolve(chan.topic)) for chan in loop_cfg.channels)
    seen: dict[str, str] = {}
    for given, chan in zip(loop_cfg.channels, channels, strict=True):
        if chan.topic in seen:
            raise ConfigError(f'loop {loop_cfg.name}: channels {seen[chan.topic]!r} and '
                              f'{given.topic!r} are both the topic {chan.topic}')
        seen[chan.topic] = given.topic
    return replace(loop_cfg, channels=channels)


def check_nodes(loop_cfg: LoopConfig, node_count: int) -> None:
    """Refuse a loop whose channels do not cover the nodes of its model exactly (issue 10 §6).

    The certificate is for a network of ``node_count`` nodes (``0 .. node_count - 1``): a
    channel naming another node cannot be one of them, and a node without a channel would
    never be seen to transmit, so its silence could not be checked. The node and ``mati
    replay`` both call this (through :func:`mati_monitor.plan.plan_loop`).

    Parameters
    ----------
    loop_cfg : LoopConfig
    node_count : int
        Number of network nodes of the loop's model (its protocol's ``l``).

    Raises
    ------
    ConfigError
        One line naming the loop and the node.
    """
    known = range(node_count)
    for chan in loop_cfg.channels:
        if chan.node not in known:
            raise ConfigError(f'loop {loop_cfg.name}: channel {chan.topic} has node '
                              f'{chan.node}, but the model has {node_count} node(s) '
                              f'(0..{node_count - 1})')
    covered = {chan.node for chan in loop_cfg.channels}
    missing = [node for node in known if node not in covered]
    if missing:
        raise ConfigError(f'loop {loop_cfg.name}: node {missing[0]} of the model has no '
                          'channel (every node of the model needs at least one topic)')


def select_loops(loops: Sequence[LoopConfig], names: Sequence[str] | None,
                 source: str = 'loop config') -> tuple[LoopConfig, ...]:
    """The loops named in ``names`` (in config order), or all of them for None or empty.

    Raises
    ------
    ConfigError
        For a name that is not a loop of the config.
    """
    if not names:
        return tuple(loops)
    known = [loop.name for loop in loops]
    unknown = [name for name in dict.fromkeys(names) if name not in known]
    if unknown:
        raise ConfigError(f'{source}: no loop {", ".join(unknown)} (the loops are '
                          f'{", ".join(known)})')
    wanted = set(names)
    return tuple(loop for loop in loops if loop.name in wanted)
