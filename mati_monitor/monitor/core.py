r"""Interval monitor of one networked control loop against its certified MATI.

The stability certificate (paper, Theorem 1 with eq. ``eq_bound``) holds while the time
between two consecutive transmissions of the network stays below :math:`\tau_{MATI}`,
whichever node transmits. :class:`LoopMonitor` therefore merges the stamps of every channel of
a loop into one sequence of transmissions and checks the intervals of that sequence.

The core is pure Python (no ROS): the node feeds it ``(stamp, channel, receive time)`` from its
subscription callbacks and calls :meth:`LoopMonitor.check_deadline` from a timer; offline
replay feeds it a whole bag at once through :meth:`LoopMonitor.observe_many` (vectorised, with
exactly the result of :meth:`~LoopMonitor.observe` per message) and calls
:meth:`LoopMonitor.flush` at the end.

Clocks
------
All times are integer nanoseconds. *Stamps* (``stamp_ns``) and the ``now_ns`` of
:meth:`~LoopMonitor.check_deadline` / :meth:`~LoopMonitor.status` are on the clock of the
transmissions (header stamps, i.e. ROS time); the error hold and the silence deadline are
measured on it. *Receive times* (``recv_ns``) are only used to hold arrivals in the reorder
buffer and should be non-decreasing (a monotonic or system clock).

Merging
-------
A transmission is a distinct stamp value. The same stamp on several channels (one
transmission carried by several topics) counts once; the same stamp twice in a row on one
channel is a *duplicate*; a stamp ``<= 0`` (an unset header) is a *zero stamp*; both are
ignored. With ``reorder_window_ns = 0`` a stamp is used at once, and one older than the last
used stamp is *late* (counted, not used). With a window ``W > 0`` arrivals wait in a bounded
buffer: an arrival received at ``r`` expires at ``r + W``; when it expires, it and every
buffered stamp not newer than it are released in stamp order (a watermark), so no arrival is
held longer than ``W`` and stamps that arrive out of order across channels by less than ``W``
are merged exactly. If the buffer reaches ``reorder_capacity``, its oldest arrival is
expired early.

Levels
------
- ``STALE``: no stamp seen yet.
- ``ERROR``: an interval ``> MATI`` or a silence ``> MATI`` (found by the clock in
  :meth:`~LoopMonitor.check_deadline`), latched until ``error_hold_ns`` after the stamp that
  ended it (a silence keeps ``ERROR`` for as long as it lasts).
- ``WARN``: an interval ``>= warn_ratio * MATI`` (rounded to the nearest ns) latched for the
  same ``error_hold_ns`` — so that a single near miss at 5 kHz is still visible on a 1 Hz
  diagnostics display — or a silence in progress that has reached that threshold; with
  ``rr_order``, also a transmission out of the round-robin order (latched alike: the RR
  certificate assumes the order).
- ``OK`` otherwise.

One gap counts as one violation: when a silence has been reported and the transmission that
ends it arrives, it produces a :class:`GapClosed` event carrying the real interval (which
enters the statistics) instead of a second :class:`Violation`.

A stamp ``reset_threshold_ns`` or more older than the newest one means the clock jumped back
(a replayed bag looping, a simulation restart): the buffer is flushed, a :class:`TimeReset`
is emitted, and the sequence restarts from that stamp while the statistics continue.
"""

import enum
import heapq
from collections import deque
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Literal, Protocol

import numpy as np

from mati_monitor.errors import ConfigError
from mati_monitor.monitor.quantiles import QuantileSketch
from mati_monitor.units import NS_PER_S, format_stamp
from mati_monitor.units import format_seconds as _secs

__all__ = [
    'NS_PER_S', 'Level', 'MonitorSettings', 'ChannelSpec', 'ChannelLike',
    'Violation', 'WarnInterval', 'GapClosed', 'TimeReset', 'OrderError', 'LevelChange', 'Event',
    'ChannelStatus', 'LoopStatus', 'LoopMonitor', 'format_stamp',
]

# Latch times before anything happened: far in the past of any stamp.
_NEVER = -(1 << 62)
# Returned when a call produced no event: shared and immutable, so nothing is allocated.
_NO_EVENTS: tuple = ()
# observe_many: first and largest vectorised block; messages fed one by one after a reset.
_FIRST_BLOCK = 4096
_MAX_BLOCK = 1 << 20
_SCALAR_RUN = 64
_MAX_SCALAR_RUN = 1 << 16


class Level(enum.IntEnum):
    """Status levels, with the byte values of ``diagnostic_msgs/DiagnosticStatus``."""

    OK = 0
    WARN = 1
    ERROR = 2
    STALE = 3


# observe_many: levels by value, without the enum lookup per event.
_LEVELS = {int(level): level for level in Level}


def _is_int(value: object) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


@dataclass(frozen=True)
class MonitorSettings:
    """Parameters of a :class:`LoopMonitor` (integer nanoseconds).

    Attributes
    ----------
    mati_ns : int
        Certified MATI, > 0. An interval strictly greater is a violation.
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

    def __post_init__(self) -> None:
        if not _is_int(self.mati_ns) or self.mati_ns <= 0:
            raise ConfigError(f'monitor mati_ns must be an integer > 0, found {self.mati_ns!r}')
        ratio = self.warn_ratio
        if isinstance(ratio, bool) or not isinstance(ratio, (int, float)) \
                or not 0.0 < ratio <= 1.0:
            raise ConfigError(f'monitor warn_ratio must be in (0, 1], found {ratio!r}')
        for field in ('error_hold_ns', 'reorder_window_ns'):
            value = getattr(self, field)
            if not _is_int(value) or value < 0:
                raise ConfigError(f'monitor {field} must be an integer >= 0, found {value!r}')
        if not _is_int(self.reorder_capacity) or self.reorder_capacity < 1:
            raise ConfigError('monitor reorder_capacity must be an integer >= 1, found '
                              f'{self.reorder_capacity!r}')
        if self.reset_threshold_ns is None:
            object.__setattr__(self, 'reset_threshold_ns', max(NS_PER_S, 10 * self.mati_ns))
        elif not _is_int(self.reset_threshold_ns) or self.reset_threshold_ns <= 0:
            raise ConfigError('monitor reset_threshold_ns must be an integer > 0, found '
                              f'{self.reset_threshold_ns!r}')
        if self.rr_order is not None:
            order = tuple(self.rr_order)
            if not order or not all(_is_int(node) and node >= 0 for node in order):
                raise ConfigError('monitor rr_order must be a non-empty sequence of node '
                                  f'indices >= 0, found {self.rr_order!r}')
            if len(set(order)) != len(order):
                raise ConfigError(f'monitor rr_order lists a node twice: {order!r}')
            object.__setattr__(self, 'rr_order', order)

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


@dataclass(frozen=True, slots=True)
class Violation:
    """The MATI was exceeded: one per gap.

    Attributes
    ----------
    kind : {'interval', 'silence'}
        ``'interval'``: found when the transmission that ended the gap was used;
        ``'silence'``: found by the clock in :meth:`LoopMonitor.check_deadline` while the gap
        was still open (its end then yields a :class:`GapClosed`, not a second violation).
    loop : str
        Name of the loop.
    stamp_ns : int
        The stamp that closed the gap, or for a silence the deadline ``prev_stamp_ns +
        mati_ns``.
    prev_stamp_ns : int
        The last transmission before the gap.
    interval_ns : int
        The interval; for a silence, how long it had lasted when found (> ``mati_ns``).
    mati_ns : int
        The MATI checked against.
    channel : str or None
        Channel of ``stamp_ns`` (None for a silence).
    prev_channel : str or None
        Channel of ``prev_stamp_ns``.
    """

    kind: Literal['interval', 'silence']
    loop: str
    stamp_ns: int
    prev_stamp_ns: int
    interval_ns: int
    mati_ns: int
    channel: str | None
    prev_channel: str | None

    @property
    def ratio(self) -> float:
        """``interval_ns / mati_ns``."""
        return self.interval_ns / self.mati_ns

    def as_dict(self) -> dict[str, object]:
        """Return the facts as a flat mapping, with ``interval_s`` and ``mati_s`` added.

        This is the ``event_info`` that :meth:`mati_monitor.bag.recorder.EventRecorder.trigger`
        stores and what ``--json`` output prints.
        """
        return {'kind': self.kind, 'loop': self.loop, 'stamp_ns': self.stamp_ns,
                'prev_stamp_ns': self.prev_stamp_ns, 'interval_ns': self.interval_ns,
                'interval_s': self.interval_ns / NS_PER_S, 'mati_ns': self.mati_ns,
                'mati_s': self.mati_ns / NS_PER_S, 'channel': self.channel,
                'prev_channel': self.prev_channel}


@dataclass(frozen=True, slots=True)
class WarnInterval:
    """An interval in the warning band ``[warn_ns, mati_ns]`` (fields as :class:`Violation`)."""

    loop: str
    stamp_ns: int
    prev_stamp_ns: int
    interval_ns: int
    mati_ns: int
    warn_ns: int
    channel: str
    prev_channel: str

    @property
    def ratio(self) -> float:
        """``interval_ns / mati_ns``."""
        return self.interval_ns / self.mati_ns


@dataclass(frozen=True, slots=True)
class GapClosed:
    """The transmission that ended a gap already reported as a silence :class:`Violation`.

    ``interval_ns`` is the real length of the gap; it is not counted as another violation.
    It may be ``<= mati_ns`` when the transmission was delivered after the deadline although
    its stamp lies before it.
    """

    loop: str
    stamp_ns: int
    prev_stamp_ns: int
    interval_ns: int
    mati_ns: int
    channel: str
    prev_channel: str | None

    @property
    def ratio(self) -> float:
        """``interval_ns / mati_ns``."""
        return self.interval_ns / self.mati_ns


@dataclass(frozen=True, slots=True)
class TimeReset:
    """The stamps jumped back by ``jump_ns >= reset_threshold_ns``: the sequence restarts."""

    loop: str
    stamp_ns: int
    prev_stamp_ns: int
    jump_ns: int
    channel: str


@dataclass(frozen=True, slots=True)
class OrderError:
    """A round-robin transmission from ``node`` when ``expected_node`` was due."""

    loop: str
    stamp_ns: int
    node: int
    expected_node: int
    channel: str


@dataclass(frozen=True, slots=True)
class LevelChange:
    """The level went from ``old`` to ``new`` at ``stamp_ns`` (stamp clock)."""

    loop: str
    old: Level
    new: Level
    stamp_ns: int


Event = Violation | WarnInterval | GapClosed | TimeReset | OrderError | LevelChange


@dataclass(frozen=True)
class ChannelStatus:
    """Statistics of one channel's own stamps (intervals between its successive stamps).

    ``messages`` counts every arrival, including duplicates and zero stamps. Interval fields
    are None until the channel has two stamps; ``mean`` is exact, ``p99`` within the
    :class:`~mati_monitor.monitor.quantiles.QuantileSketch` tolerance (1 %).
    """

    name: str
    node: int
    messages: int
    duplicates: int
    zero_stamps: int
    last_interval_ns: int | None
    max_interval_ns: int | None
    mean_interval_ns: float | None
    p99_interval_ns: float | None


@dataclass(frozen=True)
class LoopStatus:
    """Snapshot of a loop at ``now_ns``, as returned by :meth:`LoopMonitor.status`.

    Interval statistics are over the merged transmissions of all channels, None before the
    first interval. ``max_interval_ns`` and ``last_interval_ns`` are exact, ``mean`` is the
    exact mean (float ns), ``p50``/``p99`` are within 1 % relative
    (:mod:`mati_monitor.monitor.quantiles`). ``violations`` includes a silence in progress at
    ``now_ns`` that :meth:`LoopMonitor.check_deadline` has not reported yet. ``since_last_ns``
    is ``now_ns`` minus the newest stamp (negative if the clock lags the stamps).
    """

    name: str
    level: Level
    message: str
    now_ns: int
    mati_ns: int
    warn_ns: int
    transmissions: int
    last_interval_ns: int | None
    max_interval_ns: int | None
    mean_interval_ns: float | None
    p50_interval_ns: float | None
    p99_interval_ns: float | None
    violations: int
    warnings: int
    worst_ratio: float | None
    since_last_ns: int | None
    duplicates: int
    late: int
    zero_stamps: int
    resets: int
    order_errors: int
    buffered: int
    channels: tuple[ChannelStatus, ...]

    def as_dict(self) -> dict[str, object]:
        """Return the status as plain JSON-ready data (``level`` by name, channels as dicts)."""
        data = asdict(self)
        data['level'] = self.level.name
        return data


class _Channel:
    """Mutable per-channel state (internal)."""

    __slots__ = ('name', 'node', 'rr_pos', 'last_stamp', 'last_interval', 'messages',
                 'duplicates', 'zero_stamps', 'sketch')

    def __init__(self, name: str, node: int, rr_pos: int | None) -> None:
        self.name = name
        self.node = node
        self.rr_pos = rr_pos
        self.last_stamp = None
        self.last_interval = None
        self.messages = 0
        self.duplicates = 0
        self.zero_stamps = 0
        self.sketch = QuantileSketch()


class LoopMonitor:
    """Merge the channels of one loop into one transmission sequence and check its intervals.

    Memory is bounded (fixed histograms, a reorder buffer of at most ``reorder_capacity``
    arrivals) and :meth:`observe` is O(1) amortised (O(log buffer) with a reorder window).
    Not thread-safe: call it from one thread (in ROS, one mutually exclusive callback group
    for the subscriptions and the deadline timer).

    Parameters
    ----------
    name : str
        Loop name, copied into every event and status.
    channels : sequence of ChannelLike
        The loop's channels (``name`` unique, ``node`` index >= 0); ``channel_index`` in
        :meth:`observe` indexes this sequence.
    settings : MonitorSettings
        MATI, thresholds, windows and the optional round-robin order.

    Raises
    ------
    ConfigError
        For an empty or duplicated channel list, or a round-robin order that does not match
        the channels' nodes.

    Examples
    --------
    >>> mon = LoopMonitor('loop', [ChannelSpec('/x', 0)], MonitorSettings(mati_ns=100))
    >>> mon.observe(1000, 0, 1000)
    (LevelChange(loop='loop', old=<Level.STALE: 3>, new=<Level.OK: 0>, stamp_ns=1000),)
    >>> mon.observe(1050, 0, 1050)
    ()
    >>> [type(e).__name__ for e in mon.observe(1200, 0, 1200)]
    ['Violation', 'LevelChange']
    >>> mon.status(1200).violations
    1
    """

    __slots__ = (
        'name', 'settings', '_channels', '_mati', '_warn', '_hold', '_window', '_capacity',
        '_reset_threshold', '_rr', '_rr_next', '_rr_pos',
        '_last', '_last_ch', '_newest', '_newest_ch', '_clock', '_level',
        '_error_until', '_warn_until', '_last_error', '_last_warn',
        '_silence_for', '_gap_pending',
        '_heap', '_arrivals', '_watermark', '_seq',
        '_intervals', '_last_interval', '_transmissions', '_violations', '_warnings',
        '_duplicates', '_late', '_zero_stamps', '_resets', '_order_errors',
    )

    def __init__(self, name: str, channels: Sequence[ChannelLike],
                 settings: MonitorSettings) -> None:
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
            if not _is_int(chan.node) or chan.node < 0:
                raise ConfigError(f'loop {name!r}: channel {chan.name!r} node must be an '
                                  f'integer >= 0, found {chan.node!r}')
        self.name = name
        self.settings = settings
        rr = settings.rr_order
        if rr is not None:
            nodes = {chan.node for chan in channels}
            if nodes != set(rr):
                raise ConfigError(f'loop {name!r}: rr_order {list(rr)} does not match the '
                                  f'channel nodes {sorted(nodes)}')
            position = {node: pos for pos, node in enumerate(rr)}
            self._rr_next = tuple((pos + 1) % len(rr) for pos in range(len(rr)))
        else:
            position = {}
            self._rr_next = ()
        self._rr = rr
        self._channels = [_Channel(chan.name, chan.node, position.get(chan.node))
                          for chan in channels]
        self._mati = settings.mati_ns
        self._warn = settings.warn_ns
        self._hold = settings.error_hold_ns
        self._window = settings.reorder_window_ns
        self._capacity = settings.reorder_capacity
        self._reset_threshold = settings.reset_threshold_ns
        self._intervals = QuantileSketch()
        self._level = Level.STALE
        self._transmissions = 0
        self._violations = 0
        self._warnings = 0
        self._duplicates = 0
        self._late = 0
        self._zero_stamps = 0
        self._resets = 0
        self._order_errors = 0
        self._last_error = None
        self._last_warn = None
        self._last_interval = None
        self._heap = []
        self._arrivals = deque()
        self._seq = 0
        self._gap_pending = deque()
        self._error_until = _NEVER
        self._warn_until = _NEVER
        self._clock = _NEVER
        self._restart()

    def _restart(self) -> None:
        """Start a new transmission sequence (at construction and after a time reset)."""
        self._last = None
        self._last_ch = None
        self._newest = None
        self._newest_ch = None
        self._rr_pos = None
        self._silence_for = None
        self._gap_pending.clear()
        self._watermark = 0
        for chan in self._channels:
            chan.last_stamp = None

    # ------------------------------------------------------------------ properties

    @property
    def channels(self) -> tuple[ChannelSpec, ...]:
        """The channels, in ``channel_index`` order."""
        return tuple(ChannelSpec(chan.name, chan.node) for chan in self._channels)

    @property
    def level(self) -> Level:
        """The level last reported by a :class:`LevelChange`."""
        return self._level

    @property
    def mati_ns(self) -> int:
        """The MATI checked against."""
        return self._mati

    @property
    def newest_ns(self) -> int | None:
        """The newest stamp of the current sequence (None before any, and after a reset
        until the next stamp); :meth:`status` at it gives the state at the last message."""
        return self._newest

    # ------------------------------------------------------------------ hot path

    def observe(self, stamp_ns: int, channel_index: int, recv_ns: int) -> tuple[Event, ...]:
        """Feed one message.

        Parameters
        ----------
        stamp_ns : int
            Transmission stamp (header stamp, or the receive time for ``stamp: receive``);
            ``<= 0`` counts as a zero stamp.
        channel_index : int
            Index of the channel in the constructor's ``channels``.
        recv_ns : int
            Receive time, non-decreasing; only used by the reorder buffer.

        Returns
        -------
        tuple of Event
            Events caused by this message (usually the shared empty tuple): violations,
            warnings, order errors, a time reset, a level change.

        Raises
        ------
        IndexError
            If ``channel_index`` is out of range.
        """
        if channel_index < 0:
            raise IndexError(f'loop {self.name!r}: channel index {channel_index} < 0')
        chan = self._channels[channel_index]
        chan.messages += 1
        if stamp_ns <= 0:
            chan.zero_stamps += 1
            self._zero_stamps += 1
            return _NO_EVENTS
        chan_last = chan.last_stamp
        if stamp_ns == chan_last:
            chan.duplicates += 1
            self._duplicates += 1
            return _NO_EVENTS
        events = None
        newest = self._newest
        if newest is not None and newest - stamp_ns >= self._reset_threshold:
            events = self._reset(stamp_ns, channel_index)
            chan_last = newest = None
        # The channel's own intervals, in its arrival order.
        if chan_last is None:
            chan.last_stamp = stamp_ns
        elif stamp_ns > chan_last:
            interval = stamp_ns - chan_last
            chan.last_interval = interval
            chan.sketch.add(interval)
            chan.last_stamp = stamp_ns
        if self._window:
            events = self._expire(recv_ns, events)
        last = self._last
        if last is not None and stamp_ns <= last:
            # Equal: the same transmission seen on another channel. Older: too late to merge.
            if stamp_ns < last:
                self._late += 1
            return tuple(events) if events else _NO_EVENTS
        if newest is None or stamp_ns > newest:
            self._newest = newest = stamp_ns
            self._newest_ch = channel_index
        if self._window:
            heapq.heappush(self._heap, (stamp_ns, self._seq, channel_index))
            self._seq += 1
            arrivals = self._arrivals
            arrivals.append((recv_ns + self._window, stamp_ns))
            if len(arrivals) > self._capacity:
                stamp = arrivals.popleft()[1]
                if stamp > self._watermark:
                    self._watermark = stamp
                events = self._release_upto(self._watermark, events)
        else:
            events = self._release(stamp_ns, channel_index, events)
        if newest > self._clock:
            self._clock = newest
        return self._level_events(events)

    # ------------------------------------------------------------------ batch path

    def observe_many(self, stamps_ns: np.ndarray, channel_idx: np.ndarray, recv_ns: np.ndarray,
                     *, used: np.ndarray | None = None) -> tuple[Event, ...]:
        """Feed many messages at once, with the result of :meth:`observe` on each in turn.

        Without a reorder window the work is vectorised (numpy): the per-channel duplicate
        test and the merged sequence are running maxima (``np.maximum.accumulate``: a stamp
        is used when it exceeds every earlier valid one), the intervals differences of the
        used stamps, thresholds, latches and levels masks and running maxima, the quantile
        sketches a vectorised :meth:`~mati_monitor.monitor.quantiles.QuantileSketch.update`, and
        Python objects are made only for events. A jump back of the clock (a
        :class:`TimeReset`) ends a vectorised block; the messages from there on go through
        :meth:`observe` for a short run before the next block, so densely repeated resets
        cost no more than the per-message path. The state afterwards -- counts, statistics,
        quantile sketches, latches, level -- and the events are exactly those of calling
        :meth:`observe` for each message in order. With a reorder window, messages are fed
        to :meth:`observe` one by one.

        Parameters
        ----------
        stamps_ns : numpy.ndarray of int
            Transmission stamps, as for :meth:`observe`; taken as int64 (stamps plus
            ``error_hold_ns`` must stay below 2**63).
        channel_idx : numpy.ndarray of int
            Channel index of each message.
        recv_ns : numpy.ndarray of int
            Receive times, non-decreasing (only used by the reorder buffer).
        used : numpy.ndarray of bool, optional
            Output, same length: set to whether each message became a transmission of the
            merged sequence (not a zero stamp, duplicate, late or shared stamp). Only
            without a reorder window, where a stamp is used when it arrives.

        Returns
        -------
        tuple of Event
            The events of all messages, in order.

        Raises
        ------
        IndexError
            If a channel index is out of range (checked first: nothing is fed then).
        ValueError
            If the arrays are not 1-D integer arrays of one length, or ``used`` is given
            with a reorder window.
        """
        stamps = np.asarray(stamps_ns)
        chans = np.asarray(channel_idx)
        recv = np.asarray(recv_ns)
        if stamps.ndim != 1 or chans.shape != stamps.shape or recv.shape != stamps.shape:
            raise ValueError(f'loop {self.name!r}: observe_many needs three 1-D arrays of one '
                             f'length, found shapes {stamps.shape}, {chans.shape}, '
                             f'{recv.shape}')
        for label, values in (('stamps_ns', stamps), ('channel_idx', chans),
                              ('recv_ns', recv)):
            if values.size and values.dtype.kind not in 'iu':
                raise ValueError(f'loop {self.name!r}: {label} must be integers, found '
                                 f'dtype {values.dtype}')
        if used is not None:
            if self._window:
                raise ValueError(f'loop {self.name!r}: used is not available with a reorder '
                                 'window (stamps are used when released, not on arrival)')
            if used.shape != stamps.shape or used.dtype != np.bool_:
                raise ValueError(f'loop {self.name!r}: used must be a bool array of shape '
                                 f'{stamps.shape}')
            used[:] = False
        count = stamps.size
        if not count:
            return _NO_EVENTS
        low, high = int(chans.min()), int(chans.max())
        if low < 0:
            raise IndexError(f'loop {self.name!r}: channel index {low} < 0')
        if high >= len(self._channels):
            raise IndexError(f'loop {self.name!r}: channel index {high} out of range '
                             f'({len(self._channels)} channels)')
        events: list = []
        if self._window:
            self._observe_each(stamps, chans, recv, events, None)
            return tuple(events) if events else _NO_EVENTS
        stamps = stamps.astype(np.int64, copy=False)
        chans = chans.astype(np.intp, copy=False)
        start, block, run = 0, _FIRST_BLOCK, _SCALAR_RUN
        while start < count:
            stop = min(count, start + block)
            done = self._observe_block(stamps[start:stop], chans[start:stop], events,
                                       None if used is None else used[start:stop])
            start += done
            if start == stop:
                block = min(2 * block, _MAX_BLOCK)
                run = _SCALAR_RUN
                continue
            # A time reset at `start`: observe() handles it and a short run after it; when
            # resets come densely, that run grows so that blocks are not wasted on them.
            run = min(2 * run, _MAX_SCALAR_RUN) if done < _FIRST_BLOCK else _SCALAR_RUN
            stop = min(count, start + run)
            self._observe_each(stamps[start:stop], chans[start:stop], recv[start:stop], events,
                               None if used is None else used[start:stop])
            start = stop
            block = _FIRST_BLOCK
        return tuple(events) if events else _NO_EVENTS

    def _observe_each(self, stamps: np.ndarray, chans: np.ndarray, recv: np.ndarray,
                      events: list, used: np.ndarray | None) -> None:
        """Feed messages one by one to :meth:`observe` (marking ``used`` by the count)."""
        observe = self.observe
        for number, (stamp, chan, when) in enumerate(
                zip(stamps.tolist(), chans.tolist(), recv.tolist(), strict=True)):
            before = self._transmissions
            out = observe(stamp, chan, when)
            if out:
                events.extend(out)
            if used is not None and self._transmissions != before:
                used[number] = True

    def _observe_block(self, stamps: np.ndarray, chans: np.ndarray, events: list,
                       used: np.ndarray | None) -> int:
        """Vectorised :meth:`observe` of a block (no reorder window) up to its first reset.

        Returns how many messages were consumed: all, or those before the first message
        that jumps back by the reset threshold (that message is not consumed). "No earlier
        stamp" is 0 in the arrays below: every stamp that counts is > 0.
        """
        count = stamps.size
        channels = self._channels
        size = len(channels)
        nonzero = stamps > 0
        all_nonzero = bool(nonzero.all())
        # Per channel, the running maximum of the earlier non-zero stamps: what
        # chan.last_stamp holds when each message arrives (it only ever grows).
        picked = None if all_nonzero else np.flatnonzero(nonzero)
        picked_chans = chans if picked is None else chans[picked]
        if size == 1:
            order = None
            bounds = (0, picked_chans.size)
        else:
            # int16 keys: numpy's stable sort is then a radix sort.
            key = picked_chans.astype(np.int16) if size < 1 << 15 else picked_chans
            order = np.argsort(key, kind='stable')
            bounds = np.concatenate(([0], np.cumsum(np.bincount(picked_chans,
                                                                minlength=size)))).tolist()
        grouped = order if picked is None else (picked if order is None else picked[order])
        chan_prior = np.zeros(count, dtype=np.int64)
        groups = []
        for number, chan in enumerate(channels):
            first, last = bounds[number], bounds[number + 1]
            if first == last:
                continue
            where = slice(None) if grouped is None else grouped[first:last]
            values = stamps[where]
            running = np.maximum.accumulate(values)
            prior = np.empty_like(values)
            prior[0] = 0 if chan.last_stamp is None else chan.last_stamp
            if chan.last_stamp is None:
                prior[1:] = running[:-1]
            else:
                np.maximum(running[:-1], chan.last_stamp, out=prior[1:])
            chan_prior[where] = prior
            groups.append((chan, where, values, prior, running))
        duplicate = stamps == chan_prior  # 0 (no earlier stamp) equals no stamp > 0 ...
        if not all_nonzero:
            duplicate &= nonzero  # ... but a zero stamp
        any_duplicate = bool(duplicate.any())
        clean = all_nonzero and not any_duplicate  # every message is valid
        if clean:
            valid = nonzero
            merged = stamps
        else:
            valid = nonzero & ~duplicate
            merged = np.where(valid, stamps, 0)
        # The running maximum of the earlier valid stamps is the last transmission (and the
        # newest stamp: without a window they coincide).
        last = self._last
        running = np.maximum.accumulate(merged)
        prior = np.empty(count, dtype=np.int64)
        prior[0] = 0 if last is None else last
        if last is None:
            prior[1:] = running[:-1]
        else:
            np.maximum(running[:-1], last, out=prior[1:])
        # prior - stamp >= threshold > 0 needs prior > stamp > 0: no sentinel case passes.
        reset = (prior - stamps >= self._reset_threshold) & valid
        cut = int(np.argmax(reset)) if reset.any() else count
        if not cut:
            return 0
        if cut < count:
            stamps, chans, nonzero = stamps[:cut], chans[:cut], nonzero[:cut]
            duplicate, valid, prior = duplicate[:cut], valid[:cut], prior[:cut]

        # Counts and the channels' own statistics.
        arrivals = np.bincount(chans, minlength=size) if size > 1 else (cut,)
        zeros = (0,) * size if all_nonzero else np.bincount(chans[~nonzero], minlength=size)
        dups = np.bincount(chans[duplicate], minlength=size) if any_duplicate else (0,) * size
        for number, chan in enumerate(channels):
            chan.messages += int(arrivals[number])
            chan.zero_stamps += int(zeros[number])
            chan.duplicates += int(dups[number])
        self._zero_stamps += int(sum(zeros))
        self._duplicates += int(sum(dups))
        for chan, where, values, chan_before, chan_running in groups:
            if cut < count:
                taken = cut if grouped is None else int(np.searchsorted(where, cut))
                if not taken:
                    continue
                values, chan_before = values[:taken], chan_before[:taken]
            else:
                taken = values.size
            step = (chan_before > 0) & (values > chan_before)
            top = int(chan_running[taken - 1])
            chan.last_stamp = top if chan.last_stamp is None else max(chan.last_stamp, top)
            if step.all():
                intervals = values - chan_before
            elif step.any():
                intervals = values[step] - chan_before[step]
            else:
                continue
            chan.last_interval = int(intervals[-1])
            chan.sketch.update(intervals)
        fresh = stamps > prior
        late = stamps < prior
        if not clean:
            fresh &= valid
            late &= valid
        self._late += int(np.count_nonzero(late))
        if used is not None:
            used[:cut] = fresh
        if fresh.all():
            self._release_many(stamps, chans, events)
        elif fresh.any():
            taken_at = np.flatnonzero(fresh)
            self._release_many(stamps[taken_at], chans[taken_at], events)
        return cut

    def _release_many(self, sent: np.ndarray, senders: np.ndarray, events: list) -> None:
        """Vectorised :meth:`_release` and level update of increasing transmissions."""
        total = sent.size
        channels = self._channels
        last, last_ch = self._last, self._last_ch
        before = np.empty(total, dtype=np.int64)
        before[0] = sent[0] if last is None else last  # no interval yet: a 0 that counts not
        before[1:] = sent[:-1]
        intervals = sent - before
        first = 0 if last is not None else 1  # index of the first real interval

        order_error = expected = None
        if self._rr is not None:
            positions = np.array([chan.rr_pos for chan in channels], dtype=np.intp)[senders]
            before_pos = np.empty(total, dtype=np.intp)
            before_pos[0] = -1 if self._rr_pos is None else self._rr_pos
            before_pos[1:] = positions[:-1]
            expected = np.array(self._rr_next, dtype=np.intp)[np.maximum(before_pos, 0)]
            order_error = (positions != expected) & (before_pos >= 0)
            self._rr_pos = int(positions[-1])

        # Gaps already reported as silences: the transmission after each pending stamp.
        closing = None
        pending = self._gap_pending
        floor = first
        while pending:
            at = int(np.searchsorted(before, pending[0]))
            if at < floor or at >= total or before[at] != pending[0]:
                break
            if closing is None:
                closing = np.zeros(total, dtype=bool)
            closing[at] = True
            pending.popleft()
            floor = at + 1
        violation = intervals > self._mati
        warning = intervals >= self._warn
        if first:
            violation[0] = warning[0] = False
        if closing is not None:
            violation &= ~closing
            warning &= ~closing
        warning &= ~violation
        erroring = violation if closing is None else violation | closing
        any_error, any_warning = bool(erroring.any()), bool(warning.any())

        # Latches and the level after each transmission (_level_at with newest = the
        # transmission, the clock never behind it).
        hold = self._hold
        error_until = self._error_until
        if any_error:
            error_until = np.maximum(np.maximum.accumulate(
                np.where(erroring, sent + hold, _NEVER)), error_until)
        warn_until = self._warn_until
        latch_warn = warning if order_error is None else warning | order_error
        any_latch = any_warning or (order_error is not None and bool(order_error.any()))
        if any_latch:
            warn_until = np.maximum(np.maximum.accumulate(
                np.where(latch_warn, sent + hold, _NEVER)), warn_until)
        if self._clock <= sent[0]:
            clock = sent  # the usual case: no silence check ran ahead of the stamps
            is_error = clock < error_until
            is_warn = clock < warn_until
            if self._warn == 0:
                is_warn = np.ones(total, dtype=bool)
        else:
            clock = np.maximum(sent, self._clock)
            silent = clock - sent
            is_error = (silent > self._mati) | (clock < error_until)
            is_warn = (silent >= self._warn) | (clock < warn_until)
        level = np.where(is_error, int(Level.ERROR),
                         np.where(is_warn, int(Level.WARN), int(Level.OK)))
        change = np.empty(total, dtype=bool)
        change[0] = level[0] != int(self._level)
        np.not_equal(level[1:], level[:-1], out=change[1:])

        flagged = change
        if any_error or any_warning:
            flagged = flagged | erroring | warning
        if order_error is not None:
            flagged = flagged | order_error
        name, mati, warn = self.name, self._mati, self._warn
        for at in np.flatnonzero(flagged).tolist():
            stamp = int(sent[at])
            chan = channels[int(senders[at])]
            if order_error is not None and order_error[at]:
                event = OrderError(name, stamp, chan.node, self._rr[int(expected[at])],
                                   chan.name)
                self._last_warn = event
                events.append(event)
            if erroring[at] or warning[at]:
                prev_stamp, interval = int(before[at]), int(intervals[at])
                prev_name = channels[int(senders[at - 1]) if at else last_ch].name
                if closing is not None and closing[at]:
                    event = GapClosed(name, stamp, prev_stamp, interval, mati, chan.name,
                                      prev_name)
                    self._last_error = event
                elif violation[at]:
                    event = Violation('interval', name, stamp, prev_stamp, interval, mati,
                                      chan.name, prev_name)
                    self._last_error = event
                else:
                    event = WarnInterval(name, stamp, prev_stamp, interval, mati, warn,
                                         chan.name, prev_name)
                    self._last_warn = event
                events.append(event)
            if change[at]:
                events.append(LevelChange(name, _LEVELS[int(level[at - 1]) if at
                                                        else int(self._level)],
                                          _LEVELS[int(level[at])], int(clock[at])))

        self._transmissions += total
        self._last = self._newest = int(sent[-1])
        self._last_ch = self._newest_ch = int(senders[-1])
        if total > first:
            self._last_interval = int(intervals[-1])
            self._intervals.update(intervals[first:] if first else intervals)
        if any_error:
            self._violations += int(np.count_nonzero(violation))
            self._error_until = int(error_until[-1])
        if any_warning:
            self._warnings += int(np.count_nonzero(warning))
        if any_latch:
            self._warn_until = int(warn_until[-1])
        if order_error is not None:
            self._order_errors += int(np.count_nonzero(order_error))
        self._clock = int(clock[-1])
        self._level = _LEVELS[int(level[-1])]

    def _level_events(self, events: list | None) -> tuple[Event, ...]:
        """Append a LevelChange if the level at the monitor's clock moved; return the tuple."""
        level = self._level_at(self._clock)
        if level is not self._level:
            change = LevelChange(self.name, self._level, level, self._clock)
            self._level = level
            if events is None:
                return (change,)
            events.append(change)
        return tuple(events) if events else _NO_EVENTS

    def _level_at(self, now_ns: int) -> Level:
        newest = self._newest
        if newest is None:
            return Level.STALE if self._transmissions == 0 else self._latched_level(now_ns)
        gap = now_ns - newest
        if gap > self._mati or now_ns < self._error_until:
            return Level.ERROR
        if gap >= self._warn or now_ns < self._warn_until:
            return Level.WARN
        return Level.OK

    def _latched_level(self, now_ns: int) -> Level:
        if now_ns < self._error_until:
            return Level.ERROR
        if now_ns < self._warn_until:
            return Level.WARN
        return Level.OK

    def _release(self, stamp_ns: int, channel_index: int, events: list | None) -> list | None:
        """Use one transmission of the merged sequence (stamps arrive here increasing)."""
        last = self._last
        self._transmissions += 1
        self._last = stamp_ns
        prev_index = self._last_ch
        self._last_ch = channel_index
        chan = self._channels[channel_index]
        if self._rr is not None:
            events = self._check_order(stamp_ns, chan, events)
        if last is None:
            return events
        interval = stamp_ns - last
        self._last_interval = interval
        self._intervals.add(interval)
        pending = self._gap_pending
        if pending and pending[0] == last:
            # The end of a gap already reported as a silence: record it, do not count again.
            pending.popleft()
            event = GapClosed(self.name, stamp_ns, last, interval, self._mati, chan.name,
                              self._channels[prev_index].name)
            self._last_error = event
            if stamp_ns + self._hold > self._error_until:
                self._error_until = stamp_ns + self._hold
        elif interval > self._mati:
            self._violations += 1
            event = Violation('interval', self.name, stamp_ns, last, interval, self._mati,
                              chan.name, self._channels[prev_index].name)
            self._last_error = event
            if stamp_ns + self._hold > self._error_until:
                self._error_until = stamp_ns + self._hold
        elif interval >= self._warn:
            self._warnings += 1
            event = WarnInterval(self.name, stamp_ns, last, interval, self._mati, self._warn,
                                 chan.name, self._channels[prev_index].name)
            self._last_warn = event
            if stamp_ns + self._hold > self._warn_until:
                self._warn_until = stamp_ns + self._hold
        else:
            return events
        if events is None:
            return [event]
        events.append(event)
        return events

    def _check_order(self, stamp_ns: int, chan: _Channel, events: list | None) -> list | None:
        """Round robin: the node of this transmission must follow the previous one's."""
        pos = chan.rr_pos
        prev = self._rr_pos
        self._rr_pos = pos
        if prev is None:
            return events
        expected = self._rr_next[prev]
        if pos == expected:
            return events
        self._order_errors += 1
        event = OrderError(self.name, stamp_ns, chan.node, self._rr[expected], chan.name)
        # The RR certificate assumes the order: a broken one is a WARN, latched like a near
        # miss (it is no proof that the MATI was exceeded, only that it may not apply).
        self._last_warn = event
        if stamp_ns + self._hold > self._warn_until:
            self._warn_until = stamp_ns + self._hold
        if events is None:
            return [event]
        events.append(event)
        return events

    # ------------------------------------------------------------------ reorder buffer

    def _expire(self, recv_ns: int, events: list | None) -> list | None:
        """Release the arrivals whose hold ended by ``recv_ns`` (and all older stamps)."""
        arrivals = self._arrivals
        if not arrivals or arrivals[0][0] > recv_ns:
            return events
        mark = self._watermark
        while arrivals and arrivals[0][0] <= recv_ns:
            stamp = arrivals.popleft()[1]
            if stamp > mark:
                mark = stamp
        self._watermark = mark
        return self._release_upto(mark, events)

    def _release_upto(self, mark: int, events: list | None) -> list | None:
        heap = self._heap
        while heap and heap[0][0] <= mark:
            stamp, _, index = heapq.heappop(heap)
            if self._last is not None and stamp <= self._last:
                # Same stamp from another channel, buffered together: one transmission.
                continue
            events = self._release(stamp, index, events)
        return events

    def _release_all(self, events: list | None) -> list | None:
        self._arrivals.clear()
        if self._heap:
            events = self._release_upto(max(entry[0] for entry in self._heap), events)
        if self._last is not None and self._last > self._watermark:
            self._watermark = self._last
        return events

    def _reset(self, stamp_ns: int, channel_index: int) -> list:
        """The clock jumped back to ``stamp_ns``: close the old sequence, start a new one."""
        events = self._release_all(None) or []
        old_newest = self._newest
        events.append(TimeReset(self.name, stamp_ns, old_newest, old_newest - stamp_ns,
                                self._channels[channel_index].name))
        self._resets += 1
        # Keep what is left of the latches, moved onto the new time line.
        clock = max(self._clock, old_newest)
        shift = stamp_ns - clock
        # Expired latches are dropped: moved by the jump they would come alive again.
        self._error_until = self._error_until + shift if self._error_until > clock else _NEVER
        self._warn_until = self._warn_until + shift if self._warn_until > clock else _NEVER
        if clock - old_newest > self._mati:
            # A silence was in progress when the clock jumped: hold ERROR from here.
            self._error_until = max(self._error_until, stamp_ns + self._hold)
        self._clock = stamp_ns
        self._restart()
        return events

    # ------------------------------------------------------------------ clock-driven calls

    def check_deadline(self, now_ns: int, recv_ns: int | None = None) -> tuple[Event, ...]:
        """Detect a silence longer than the MATI from the clock, without waiting for a message.

        Emits at most one silence :class:`Violation` per gap (when ``now_ns > newest stamp +
        mati_ns``), and a :class:`LevelChange` when the level at ``now_ns`` differs from the
        last one reported (entering a silence, or the end of the error/warn hold).

        Parameters
        ----------
        now_ns : int
            Current time on the stamp clock.
        recv_ns : int, optional
            Current time on the receive clock; when given, the reorder buffer first releases
            the arrivals whose hold has ended.

        Returns
        -------
        tuple of Event
        """
        events = None
        if recv_ns is not None and self._window:
            events = self._expire(recv_ns, events)
        if now_ns > self._clock:
            self._clock = now_ns
        newest = self._newest
        if newest is not None and now_ns - newest > self._mati and self._silence_for != newest:
            self._silence_for = newest
            self._gap_pending.append(newest)
            self._violations += 1
            event = Violation('silence', self.name, newest + self._mati, newest, now_ns - newest,
                              self._mati, None, self._channels[self._newest_ch].name)
            self._last_error = event
            if events is None:
                events = [event]
            else:
                events.append(event)
        return self._level_events(events)

    def deadline_ns(self) -> int | None:
        """First time at which :meth:`check_deadline` would report a silence.

        Returns
        -------
        int or None
            ``newest stamp + mati_ns + 1`` (the silence must exceed the MATI), or None before
            any stamp and after the current silence has been reported.
        """
        newest = self._newest
        if newest is None or self._silence_for == newest:
            return None
        return newest + self._mati + 1

    def next_wakeup_ns(self) -> int | None:
        """Earliest future time at which the level may change without a new message.

        That is the silence deadline, the start of the warning band of the current silence,
        or the end of the error / warn hold; None if nothing is pending. A node's timer armed
        for it keeps :class:`LevelChange` events timely.
        """
        clock = self._clock
        candidates = [t for t in (self._error_until, self._warn_until) if t > clock]
        deadline = self.deadline_ns()
        if deadline is not None:
            candidates.append(deadline)
            if self._newest + self._warn > clock:
                candidates.append(self._newest + self._warn)
        return min(candidates) if candidates else None

    def flush(self, now_ns: int | None = None) -> tuple[Event, ...]:
        """Release the whole reorder buffer in stamp order (end of a replay or of a session).

        Parameters
        ----------
        now_ns : int, optional
            When given, :meth:`check_deadline` runs at this stamp-clock time afterwards.

        Returns
        -------
        tuple of Event
        """
        events = self._level_events(self._release_all(None))
        if now_ns is not None:
            events = events + self.check_deadline(now_ns)
        return events

    # ------------------------------------------------------------------ reporting

    def status(self, now_ns: int) -> LoopStatus:
        """Return a snapshot of the loop at ``now_ns`` (stamp clock); changes nothing.

        The level is the one :meth:`check_deadline` would report at ``now_ns``; a silence in
        progress that is not reported yet is already included in ``violations``.
        """
        level = self._level_at(now_ns)
        newest = self._newest
        pending = (newest is not None and now_ns - newest > self._mati
                   and self._silence_for != newest)
        sketch = self._intervals
        p50, p99 = sketch.quantiles((0.5, 0.99))
        channels = tuple(
            ChannelStatus(chan.name, chan.node, chan.messages, chan.duplicates,
                          chan.zero_stamps, chan.last_interval, chan.sketch.max,
                          chan.sketch.mean, chan.sketch.quantile(0.99))
            for chan in self._channels)
        return LoopStatus(
            name=self.name, level=level, message=self._message(level, now_ns),
            now_ns=now_ns, mati_ns=self._mati, warn_ns=self._warn,
            transmissions=self._transmissions, last_interval_ns=self._last_interval,
            max_interval_ns=sketch.max, mean_interval_ns=sketch.mean,
            p50_interval_ns=p50, p99_interval_ns=p99,
            violations=self._violations + pending, warnings=self._warnings,
            worst_ratio=None if sketch.max is None else sketch.max / self._mati,
            since_last_ns=None if newest is None else now_ns - newest,
            duplicates=self._duplicates, late=self._late, zero_stamps=self._zero_stamps,
            resets=self._resets, order_errors=self._order_errors, buffered=len(self._heap),
            channels=channels)

    def _message(self, level: Level, now_ns: int) -> str:
        mati = f'MATI {_secs(self._mati)} s'
        newest = self._newest
        gap = None if newest is None else now_ns - newest
        if level is Level.STALE:
            text = 'STALE: no transmission yet'
            if self._zero_stamps:
                text += f'; {self._zero_stamps} message(s) with a zero stamp'
            return text
        if level is Level.ERROR:
            if gap is not None and gap > self._mati:
                text = (f'ERROR: silence {_secs(gap)} s > {mati} since {format_stamp(newest)}')
            else:
                text = self._describe(self._last_error, mati)
            return f'{text}; {self._violations} violation(s) in total'
        if level is Level.WARN:
            if gap is not None and gap >= self._warn:
                return (f'WARN: silent for {_secs(gap)} s >= {self.settings.warn_ratio:g} '
                        f'x {mati} since {format_stamp(newest)}')
            event = self._last_warn
            if isinstance(event, OrderError):
                return (f'WARN: round-robin order broken at {format_stamp(event.stamp_ns)}: '
                        f'node {event.node} sent on {event.channel}, node '
                        f'{event.expected_node} was due (the RR certificate assumes the '
                        f'order); {self._order_errors} order error(s) in total')
            return (f'WARN: interval {_secs(event.interval_ns)} s >= '
                    f'{self.settings.warn_ratio:g} x {mati} at {format_stamp(event.stamp_ns)}')
        if self._intervals.max is None:
            text = f'OK: no interval yet, {mati}'
        else:
            text = f'OK: max interval {_secs(self._intervals.max)} s of {mati}'
        if self._violations:
            text += f'; {self._violations} violation(s) earlier'
        return text

    @staticmethod
    def _describe(event: Violation | GapClosed | None, mati: str) -> str:
        if isinstance(event, GapClosed):
            return (f'ERROR: silence > {mati} after {format_stamp(event.prev_stamp_ns)}, ended at '
                    f'{format_stamp(event.stamp_ns)} after {_secs(event.interval_ns)} s')
        if isinstance(event, Violation) and event.kind == 'interval':
            return (f'ERROR: interval {_secs(event.interval_ns)} s > {mati} at '
                    f'{format_stamp(event.stamp_ns)}')
        if isinstance(event, Violation):
            return f'ERROR: silence > {mati} after {format_stamp(event.prev_stamp_ns)}'
        return f'ERROR: {mati} exceeded'
