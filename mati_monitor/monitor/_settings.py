"""Parameters of a loop monitor: the MATI and thresholds, and the loop's channels."""

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

from mati_monitor.errors import ConfigError
from mati_monitor.monitor._quantiles import QuantileSketch
from mati_monitor.units import NS_PER_S

__all__ = ['MonitorSettings', 'Hypotheses', 'ChannelSpec', 'ChannelLike', 'ChannelState',
           'is_int', 'make_channels']


def is_int(value: object) -> bool:
    """True for an ``int`` that is not a ``bool``."""
    return isinstance(value, int) and not isinstance(value, bool)


#: Most certificates one loop is judged against (their sets are bit masks).
MAX_CERTIFICATES = 16


@dataclass(frozen=True)
class Hypotheses:
    """What one verified certificate assumes of the transmission sequence (NOTES 1.8).

    Every certificate of a loop shares the loop's protocol (its round-robin order or
    persistence N is checked by the protocol rules); they differ in these.

    Attributes
    ----------
    label : str
        How the status names it, e.g. ``'discrete h_min=0.001 s tau=0.878 s'``.
    mati_ns : int
        The largest interval covered (a longer one leaves the certificate), > 0.
    h_min_ns : int
        The smallest interval covered, >= 0 (0: none).
    merges : bool
        Whether a transmission of several nodes at once (messages with one stamp) is covered.
    mad_ns : int or None
        The largest delay covered, with ``0 <= d_k <= min(h_k, mad_ns)`` (``h_k`` the interval
        to the next transmission); None: delays are not a hypothesis of it (measured only).
    """

    label: str
    mati_ns: int
    h_min_ns: int = 0
    merges: bool = True
    mad_ns: int | None = None

    def __post_init__(self) -> None:
        if not is_int(self.mati_ns) or self.mati_ns <= 0:
            raise ConfigError(f'certificate {self.label!r}: mati_ns must be an integer > 0, '
                              f'found {self.mati_ns!r}')
        if not is_int(self.h_min_ns) or not 0 <= self.h_min_ns <= self.mati_ns:
            raise ConfigError(f'certificate {self.label!r}: h_min_ns must be an integer in '
                              f'[0, mati_ns], found {self.h_min_ns!r}')
        if self.mad_ns is not None and (not is_int(self.mad_ns) or self.mad_ns < 0):
            raise ConfigError(f'certificate {self.label!r}: mad_ns must be an integer >= 0 '
                              f'or None, found {self.mad_ns!r}')
        if not isinstance(self.merges, bool):
            raise ConfigError(f'certificate {self.label!r}: merges must be a bool')

    def covers_interval(self, interval_ns: int) -> bool:
        """``h_min_ns <= interval_ns <= mati_ns``."""
        return self.h_min_ns <= interval_ns <= self.mati_ns


@dataclass(frozen=True)
class MonitorSettings:
    """Parameters of a :class:`~mati_monitor.monitor.LoopMonitor` (integer nanoseconds).

    Attributes
    ----------
    mati_ns : int
        Certified MATI, > 0: the largest of ``certificates``' (with one certificate, an
        interval strictly greater is a violation).
    warn_ratio : float
        In (0, 1]: an interval ``>= round(warn_ratio * mati_ns)`` is a warning.
    error_hold_ns : int
        How long ``ERROR`` (and ``WARN``) stay latched after the stamp that caused them, >= 0.
    reorder_window_ns : int
        How long an arrival may be held, in receive time, to merge stamps that arrive out of
        order across channels, >= 0 (0: no buffer, every stamp is used at once).
    reset_threshold_ns : int or None
        A stamp this much (or more) older than the newest one is a jump back of the clock.
        None (default) means ``max(1 s, 10 * mati_ns)``.
    rr_order : tuple of int or None
        For round robin: the expected cyclic order of node indices (each once). Every
        channel's node must appear in it and every entry must have a channel.
    reorder_capacity : int
        Most arrivals held in the reorder buffer, >= 1 (bounds its memory).
    stamp_tolerance_ns : int or None
        How far a stamp may lie ahead of or behind its receive time, >= 0; a stamp further
        off is a *future* / *stale* stamp, counted and not used (issue 13). None (default)
        means ``mati_ns``.
    start_when_all_channels : bool
        True (default): the loop stays ``STALE`` (no transmission, no violation) until every
        channel has delivered a first valid message; measuring starts at the message that
        completes the set.
    persistent_n : int or None
        Protocol persistent N (every node transmits at least once in any N consecutive
        transmissions, N >= the number of nodes): a node silent for N transmissions latches
        ``WARN`` (:class:`~mati_monitor.monitor.PersistenceError`). None: not checked
        (``observed_n`` is reported for every loop).
    max_delay_ns : int or None
        A delay (receive time minus stamp) above it latches ``WARN``
        (:class:`~mati_monitor.monitor.DelayExceeded`, cause ``'max_delay'``), >= 0; None
        (default): delays are only reported.
    mad_ns : int or None
        Without ``certificates``: the maximum allowable delay of the one certificate
        (``d_k <= min(h_k, mad_ns)``), >= 0.
    h_min_ns : int or None
        Without ``certificates``: the minimum interval of the one certificate, > 0.
    certificates : tuple of Hypotheses
        Every verified certificate of the loop (default: one, from ``mati_ns``,
        ``h_min_ns`` and ``mad_ns``). The monitor judges the sequence in segments: a
        transmission is a violation when it leaves the hypotheses of every certificate that
        covered the segment so far (then a new segment starts); see
        :class:`~mati_monitor.monitor.LoopMonitor`. Sorted here, largest MATI first.
    graded_mati_ns : tuple of (int, int)
        ``(N, mati_ns)``, N ascending: the certified MATI of the loop under persistence N, to
        grade the persistence observed (``mati_observed_ns``; an observed n below the first
        N is graded with the first, since an n-persistent schedule is N-persistent).

    Raises
    ------
    ConfigError
        If a value is out of range.
    """

    mati_ns: int
    warn_ratio: float = 0.8
    error_hold_ns: int = NS_PER_S
    reorder_window_ns: int = 0
    reset_threshold_ns: int | None = None
    rr_order: tuple[int, ...] | None = None
    reorder_capacity: int = 10_000
    stamp_tolerance_ns: int | None = None
    start_when_all_channels: bool = True
    persistent_n: int | None = None
    max_delay_ns: int | None = None
    mad_ns: int | None = None
    h_min_ns: int | None = None
    graded_mati_ns: tuple[tuple[int, int], ...] = ()
    certificates: tuple[Hypotheses, ...] = ()

    def __post_init__(self) -> None:
        if not is_int(self.mati_ns) or self.mati_ns <= 0:
            raise ConfigError(f'monitor mati_ns must be an integer > 0, found {self.mati_ns!r}')
        ratio = self.warn_ratio
        if isinstance(ratio, bool) or not isinstance(ratio, (int, float)) \
                or not 0.0 < ratio <= 1.0:
            raise ConfigError(f'monitor warn_ratio must be in (0, 1], found {ratio!r}')
        for field in ('error_hold_ns', 'reorder_window_ns'):
            value = getattr(self, field)
            if not is_int(value) or value < 0:
                raise ConfigError(f'monitor {field} must be an integer >= 0, found {value!r}')
        if not is_int(self.reorder_capacity) or self.reorder_capacity < 1:
            raise ConfigError('monitor reorder_capacity must be an integer >= 1, found '
                              f'{self.reorder_capacity!r}')
        if self.reset_threshold_ns is None:
            object.__setattr__(self, 'reset_threshold_ns', max(NS_PER_S, 10 * self.mati_ns))
        elif not is_int(self.reset_threshold_ns) or self.reset_threshold_ns <= 0:
            raise ConfigError('monitor reset_threshold_ns must be an integer > 0, found '
                              f'{self.reset_threshold_ns!r}')
        if self.stamp_tolerance_ns is None:
            object.__setattr__(self, 'stamp_tolerance_ns', self.mati_ns)
        for field, low in (('stamp_tolerance_ns', 0), ('max_delay_ns', 0), ('mad_ns', 0),
                           ('h_min_ns', 1), ('persistent_n', 1)):
            value = getattr(self, field)
            if value is not None and (not is_int(value) or value < low):
                raise ConfigError(f'monitor {field} must be an integer >= {low} or None, '
                                  f'found {value!r}')
        if not isinstance(self.start_when_all_channels, bool):
            raise ConfigError('monitor start_when_all_channels must be a bool, found '
                              f'{self.start_when_all_channels!r}')
        if self.rr_order is not None:
            order = tuple(self.rr_order)
            if not order or not all(is_int(node) and node >= 0 for node in order):
                raise ConfigError('monitor rr_order must be a non-empty sequence of node '
                                  f'indices >= 0, found {self.rr_order!r}')
            if len(set(order)) != len(order):
                raise ConfigError(f'monitor rr_order lists a node twice: {order!r}')
            object.__setattr__(self, 'rr_order', order)
        certs = tuple(self.certificates)
        if not certs:
            certs = (Hypotheses('mati', self.mati_ns, self.h_min_ns or 0, True, self.mad_ns),)
        elif not all(isinstance(cert, Hypotheses) for cert in certs):
            raise ConfigError('monitor certificates must be Hypotheses')
        elif len(certs) > MAX_CERTIFICATES:
            raise ConfigError(f'monitor certificates: at most {MAX_CERTIFICATES}, found '
                              f'{len(certs)}')
        certs = tuple(sorted(certs, key=lambda cert: -cert.mati_ns))
        if certs[0].mati_ns != self.mati_ns:
            raise ConfigError(f'monitor mati_ns {self.mati_ns} must be the largest MATI of '
                              f'the certificates ({certs[0].mati_ns})')
        object.__setattr__(self, 'certificates', certs)

    def mati_for_n(self, n: int | None) -> int | None:
        """The certified MATI (ns) for an observed persistence ``n`` (None: unknown)."""
        graded = self.graded_mati_ns
        if n is None or not graded:
            return None
        n = max(n, graded[0][0])
        return next((mati for big_n, mati in graded if big_n == n), None)

    @property
    def warn_ns(self) -> int:
        """Warning threshold ``round(warn_ratio * mati_ns)`` in ns."""
        return round(self.warn_ratio * self.mati_ns)


@dataclass(frozen=True)
class ChannelSpec:
    """One channel (topic) of a loop: its name and the network node that transmits on it."""

    name: str
    node: int = 0


class ChannelLike(Protocol):
    """Anything with a channel ``name`` and a ``node`` index (e.g. :class:`ChannelSpec`)."""

    @property
    def name(self) -> str:
        """Channel (topic) name, unique within the loop."""

    @property
    def node(self) -> int:
        """Index of the network node that transmits on this channel."""


class ChannelState:
    """Mutable state of one channel of a running monitor (internal to the monitor)."""

    __slots__ = ('name', 'node', 'rr_pos', 'slot', 'last_stamp', 'last_interval', 'messages',
                 'duplicates', 'zero_stamps', 'future_stamps', 'stale_stamps', 'max_delay',
                 'seen', 'sketch')

    def __init__(self, name: str, node: int, rr_pos: int | None, slot: int) -> None:
        self.name = name
        self.node = node
        self.rr_pos = rr_pos
        self.slot = slot  # the node's bit in a transmission's node set (= rr_pos with RR)
        self.future_stamps = 0
        self.stale_stamps = 0
        self.max_delay = None
        self.seen = False  # a first valid message arrived (start_when_all_channels)
        self.last_stamp = None
        self.last_interval = None
        self.messages = 0
        self.duplicates = 0
        self.zero_stamps = 0
        self.sketch = QuantileSketch()


def make_channels(name: str, channels: Sequence[ChannelLike],
                  settings: MonitorSettings) -> list[ChannelState]:
    """Validate a loop's channels against its settings and make their states.

    Parameters
    ----------
    name : str
        Loop name (for the messages).
    channels : sequence of ChannelLike
        The loop's channels: ``name`` unique, ``node`` an integer >= 0.
    settings : MonitorSettings
        With ``rr_order``, every channel's node must be in it and every entry must have a
        channel.

    Returns
    -------
    list of ChannelState
        In the order of ``channels``, each with its node's position in ``rr_order`` and its
        node's *slot*: the position in ``rr_order``, else in the sorted distinct nodes.

    Raises
    ------
    ConfigError
        For a bad name or settings, an empty or duplicated channel list, a bad node, or a
        round-robin order that does not match the channels' nodes, or a ``persistent_n``
        below the number of nodes.
    """
    if not isinstance(name, str) or not name:
        raise ConfigError(f'loop name must be a non-empty string, found {name!r}')
    if not isinstance(settings, MonitorSettings):
        raise ConfigError(f'loop {name!r}: settings must be MonitorSettings, found '
                          f'{type(settings).__name__}')
    channels = list(channels)
    if not channels:
        raise ConfigError(f'loop {name!r}: no channels')
    names = [chan.name for chan in channels]
    if len(set(names)) != len(names):
        dup = sorted({n for n in names if names.count(n) > 1})
        raise ConfigError(f'loop {name!r}: channel listed twice: {", ".join(dup)}')
    for chan in channels:
        if not is_int(chan.node) or chan.node < 0:
            raise ConfigError(f'loop {name!r}: channel {chan.name!r} node must be an '
                              f'integer >= 0, found {chan.node!r}')
    rr = settings.rr_order
    position = {}
    if rr is not None:
        nodes = {chan.node for chan in channels}
        if nodes != set(rr):
            raise ConfigError(f'loop {name!r}: rr_order {list(rr)} does not match the '
                              f'channel nodes {sorted(nodes)}')
        position = {node: pos for pos, node in enumerate(rr)}
    nodes = rr if rr is not None else tuple(sorted({chan.node for chan in channels}))
    if settings.persistent_n is not None and settings.persistent_n < len(nodes):
        raise ConfigError(f'loop {name!r}: persistent_n {settings.persistent_n} is below the '
                          f'number of nodes {len(nodes)} (every node must fit in N)')
    slot = {node: number for number, node in enumerate(nodes)}
    return [ChannelState(chan.name, chan.node, position.get(chan.node), slot[chan.node])
            for chan in channels]
