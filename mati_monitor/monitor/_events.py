"""What the monitor reports: levels, the events of a loop, and its status snapshots.

All are frozen dataclasses (events with slots: they are made on the hot path) of integer
nanoseconds; ``as_dict`` adds the seconds for JSON output.
"""

import enum
from dataclasses import asdict, dataclass
from typing import Literal

from mati_monitor.monitor._quantiles import SketchSnapshot
from mati_monitor.units import seconds

__all__ = ['Level', 'Violation', 'WarnInterval', 'GapClosed', 'TimeReset', 'OrderError',
           'PersistenceError', 'DelayExceeded', 'LevelChange', 'Event',
           'ChannelStatus', 'LoopStatus', 'ChannelSnapshot', 'MonitorSnapshot', 'LEVELS',
           'WarnEvent']

class Level(enum.IntEnum):
    """Status levels, with the byte values of ``diagnostic_msgs/DiagnosticStatus``."""

    OK = 0
    WARN = 1
    ERROR = 2
    STALE = 3


#: Levels by value (the vectorised path keeps levels as ints), without the enum call.
LEVELS = {int(level): level for level in Level}


class _Ratio:
    """``ratio`` of the interval events."""

    __slots__ = ()

    @property
    def ratio(self) -> float:
        """``interval_ns / mati_ns``."""
        return self.interval_ns / self.mati_ns


@dataclass(frozen=True, slots=True)
class Violation(_Ratio):
    """A transmission left every certificate that covered the segment (NOTES 1.8).

    Attributes
    ----------
    kind : {'interval', 'silence', 'short', 'merge', 'delay'}
        ``'interval'``: an interval above the MATI of every covering certificate, found when
        the transmission that ended the gap was used; ``'silence'``: the same found by the
        clock in :meth:`~mati_monitor.monitor.LoopMonitor.check_deadline` while the gap was
        still open (its end then yields a :class:`GapClosed`, not a second violation);
        ``'short'``: an interval below the ``h_min`` of every covering certificate that
        reaches it; ``'merge'``: a transmission of several nodes at once that no covering
        certificate covers; ``'delay'``: a delay above ``min(h_k, MAD)`` of every covering
        certificate (``interval_ns`` is then the delay).
    loop : str
        Name of the loop.
    stamp_ns : int
        The stamp that closed the gap, or for a silence the deadline ``prev_stamp_ns +
        mati_ns``; for ``'merge'`` and ``'delay'`` the stamp of the transmission concerned.
    prev_stamp_ns : int
        The transmission before it (for ``'merge'`` and ``'delay'``: ``stamp_ns`` again).
    interval_ns : int
        The interval (0 for ``'merge'``; the delay for ``'delay'``); for a silence, how
        long it had lasted when found (> ``mati_ns``).
    mati_ns : int
        The MATI checked against (the largest of the covering certificates).
    channel : str or None
        Channel of ``stamp_ns`` (None for a silence).
    prev_channel : str or None
        Channel of ``prev_stamp_ns``.
    limit_ns : int or None
        The bound that was broken when it is not the MATI: the smallest ``h_min`` of the
        covering certificates (``'short'``), the largest delay they allow (``'delay'``).
    """

    kind: Literal['interval', 'silence', 'short', 'merge', 'delay']
    loop: str
    stamp_ns: int
    prev_stamp_ns: int
    interval_ns: int
    mati_ns: int
    channel: str | None
    prev_channel: str | None
    limit_ns: int | None = None

    def as_dict(self) -> dict[str, object]:
        """Return the facts as a flat mapping, with ``interval_s`` and ``mati_s`` added.

        This is the ``event_info`` that :meth:`mati_monitor.bag.EventRecorder.trigger`
        stores and what ``--json`` output prints.
        """
        return {'kind': self.kind, 'loop': self.loop, 'stamp_ns': self.stamp_ns,
                'prev_stamp_ns': self.prev_stamp_ns, 'interval_ns': self.interval_ns,
                'interval_s': seconds(self.interval_ns), 'mati_ns': self.mati_ns,
                'mati_s': seconds(self.mati_ns), 'channel': self.channel,
                'prev_channel': self.prev_channel, 'limit_ns': self.limit_ns,
                'limit_s': None if self.limit_ns is None else seconds(self.limit_ns)}


@dataclass(frozen=True, slots=True)
class WarnInterval(_Ratio):
    """An interval in the warning band ``[warn_ns, mati_ns]`` (fields as :class:`Violation`)."""

    loop: str
    stamp_ns: int
    prev_stamp_ns: int
    interval_ns: int
    mati_ns: int
    warn_ns: int
    channel: str
    prev_channel: str


@dataclass(frozen=True, slots=True)
class GapClosed(_Ratio):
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
class PersistenceError:
    """Protocol persistent N broken: ``node`` sent nothing in ``skipped`` (= N) transmissions.

    ``stamp_ns`` and ``channel`` are those of the N-th transmission without the node (its
    first channel); latched as ``WARN`` like an :class:`OrderError`.
    """

    loop: str
    stamp_ns: int
    node: int
    skipped: int
    n: int
    channel: str


@dataclass(frozen=True, slots=True)
class DelayExceeded:
    """A message's delay (receive time minus stamp) above a limit; latched as ``WARN``.

    ``cause`` is ``'max_delay'`` (the loop's ``max_delay_s``) or ``'mad'`` (the certificate's
    maximum allowable delay).
    """

    loop: str
    stamp_ns: int
    delay_ns: int
    limit_ns: int
    channel: str
    cause: Literal['max_delay', 'mad']


#: The WARN events that set the warn latch (``last_warn``).
WarnEvent = WarnInterval | OrderError | PersistenceError | DelayExceeded


@dataclass(frozen=True, slots=True)
class LevelChange:
    """The level went from ``old`` to ``new`` at ``stamp_ns`` (stamp clock)."""

    loop: str
    old: Level
    new: Level
    stamp_ns: int


Event = (Violation | WarnInterval | GapClosed | TimeReset | OrderError | PersistenceError
         | DelayExceeded | LevelChange)


@dataclass(frozen=True)
class ChannelStatus:
    """Statistics of one channel's own stamps (intervals between its successive stamps).

    ``messages`` counts every arrival, including duplicates, zero stamps and rejected
    (future / stale) stamps. Interval fields are None until the channel has two stamps;
    ``mean`` is exact, ``p99`` within the
    :class:`~mati_monitor.monitor.QuantileSketch` tolerance (1 %).
    ``max_delay_ns`` is the largest receive time minus stamp of its valid messages (None
    before any).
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
    future_stamps: int = 0
    stale_stamps: int = 0
    max_delay_ns: int | None = None


@dataclass(frozen=True)
class LoopStatus:
    """Snapshot of a loop at ``now_ns``, from :meth:`~mati_monitor.monitor.LoopMonitor.status`.

    Interval statistics are over the merged transmissions of all channels, None before the
    first interval. ``max_interval_ns`` and ``last_interval_ns`` are exact, ``mean`` is the
    exact mean (float ns), ``p50``/``p99`` are within 1 % relative
    (:mod:`mati_monitor.monitor._quantiles`). ``violations`` includes a silence in progress at
    ``now_ns`` that :meth:`~mati_monitor.monitor.LoopMonitor.check_deadline` has not reported
    yet. ``since_last_ns`` is ``now_ns`` minus the newest stamp (negative if the clock lags
    the stamps).

    ``warnings`` counts every WARN event: ``warn_intervals`` (near misses) + ``order_errors``
    + ``persistence_errors`` + ``delay_warnings``. ``violations`` counts every transmission
    that left every covering certificate (NOTES 1.8) and every silence; of them
    ``short_intervals`` were below every covering h_min, ``merge_violations`` merged
    transmissions no covering certificate covers, ``delay_violations`` delays above
    ``min(h_k, MAD)`` of every covering certificate. ``covered_by`` names the certificates
    that cover the current segment, best first; ``mati_ns`` is the largest MATI among them.
    ``future_stamps`` / ``stale_stamps`` count rejected stamps (not WARN events).
    ``started`` is False until every channel has delivered a first message (those in
    ``waiting_for``; the loop is measured from the first message and is WARN at least
    meanwhile). ``observed_n`` is
    1 + the most transmissions of other nodes between two of one node's (open runs
    included), None before every node has sent. Delays (receive time minus stamp, ns) are
    over the valid messages; ``p99_delay_ns`` is within 1 % (negative delays, a stamp
    ahead of its receive time within the tolerance, count as 0 there). ``mati_observed_ns``
    is the certified MATI for that persistence (``graded_mati_ns`` of the settings), None when
    it is unknown or has no certificate.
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
    started: bool = True
    waiting_for: tuple[str, ...] = ()
    future_stamps: int = 0
    stale_stamps: int = 0
    warn_intervals: int = 0
    persistence_errors: int = 0
    delay_warnings: int = 0
    short_intervals: int = 0
    merge_violations: int = 0
    delay_violations: int = 0
    covered_by: tuple[str, ...] = ()
    observed_n: int | None = None
    last_delay_ns: int | None = None
    max_delay_ns: int | None = None
    p99_delay_ns: float | None = None
    mati_observed_ns: int | None = None

    def as_dict(self) -> dict[str, object]:
        """Return the status as plain JSON-ready data (``level`` by name, channels as dicts)."""
        data = asdict(self)
        data['level'] = self.level.name
        return data


@dataclass(frozen=True)
class ChannelSnapshot:
    """The complete state of one channel in a :class:`MonitorSnapshot`."""

    name: str
    node: int
    rr_position: int | None
    last_stamp_ns: int | None
    last_interval_ns: int | None
    messages: int
    duplicates: int
    zero_stamps: int
    intervals: SketchSnapshot
    slot: int
    future_stamps: int
    stale_stamps: int
    max_delay_ns: int | None
    seen: bool


@dataclass(frozen=True)
class MonitorSnapshot:
    """The complete state of a monitor, from :meth:`~mati_monitor.monitor.LoopMonitor.snapshot`.

    Two monitors of the same loop and settings with equal snapshots give the same events and
    statuses from then on (what the batch-equals-scalar test checks). Times are integer ns on
    the stamp clock, None for "never".

    Attributes
    ----------
    level : Level
        The level last reported by a :class:`LevelChange`.
    clock_ns : int or None
        The monitor's clock: the newest stamp or ``check_deadline`` time seen.
    transmissions, violations, warnings, duplicates, late, zero_stamps, resets, order_errors
        Counts, as in :class:`LoopStatus` (``violations`` without a silence not yet reported).
    last_ns, last_channel : int or None
        The last transmission of the merged sequence and its channel index.
    newest_ns, newest_channel : int or None
        The newest stamp seen (not yet released with a reorder window) and its channel.
    last_interval_ns : int or None
        The last interval of the merged sequence.
    error_until_ns, warn_until_ns : int or None
        Ends of the error and warn latches.
    last_error, last_warn : event or None
        The events that last set them.
    silence_reported_for_ns : int or None
        The stamp whose following silence was reported (one violation per gap).
    gaps_pending : tuple of int
        Stamps that began a reported silence whose closing transmission is still to come.
    rr_position : int or None
        Round-robin position of the last transmission.
    buffered : tuple of (int, int, int, int)
        The reorder buffer, ``(stamp, arrival number, channel, receive time)`` in stamp
        order.
    arrivals : tuple of (int, int)
        ``(expiry on the receive clock, stamp)`` of the held arrivals, oldest first.
    watermark_ns : int
        Stamps up to it have been released from the buffer.
    arrival_count : int
        Arrivals put into the buffer so far (their tie-break number).
    intervals : SketchSnapshot
        The interval statistics of the merged sequence.
    channels : tuple of ChannelSnapshot
    started : bool
        Measuring has started (``start_when_all_channels``).
    future_stamps, stale_stamps, warn_intervals, persistence_errors, delay_warnings, \
short_intervals, merge_violations, delay_violations : int
        Counts, as in :class:`LoopStatus`.
    covering : int
        Bit set of the covering certificates (``settings.certificates``).
    first_left : tuple of (int or None)
        Per certificate, the stamp of the first transmission that left it.
    newest_base_ns : int or None
        ``min(stamp, receive time)`` of the newest stamp: the silence deadline is this plus
        the MATI.
    open_nodes : int
        Bit set of the node slots of the open (last) transmission, 0 once closed.
    open_channels : tuple of int
        The channels that carried it, in arrival order.
    since : tuple of int or None
        Per node slot, the transmissions since the node last sent (None before the first
        transmission of the sequence).
    max_run : int
        The most of those counts ever reached.
    sent_nodes : int
        Bit set of the node slots that have transmitted.
    last_delay_ns, max_delay_ns : int or None
    delays : SketchSnapshot
        The delay statistics.
    """

    level: Level
    clock_ns: int | None
    transmissions: int
    violations: int
    warnings: int
    duplicates: int
    late: int
    zero_stamps: int
    resets: int
    order_errors: int
    last_ns: int | None
    last_channel: int | None
    newest_ns: int | None
    newest_channel: int | None
    last_interval_ns: int | None
    error_until_ns: int | None
    warn_until_ns: int | None
    last_error: Violation | GapClosed | None
    last_warn: WarnEvent | None
    silence_reported_for_ns: int | None
    gaps_pending: tuple[int, ...]
    rr_position: int | None
    buffered: tuple[tuple[int, int, int, int], ...]
    arrivals: tuple[tuple[int, int], ...]
    watermark_ns: int
    arrival_count: int
    intervals: SketchSnapshot
    channels: tuple[ChannelSnapshot, ...]
    started: bool
    future_stamps: int
    stale_stamps: int
    warn_intervals: int
    persistence_errors: int
    delay_warnings: int
    short_intervals: int
    merge_violations: int
    delay_violations: int
    covering: int
    first_left: tuple[int | None, ...]
    newest_base_ns: int | None
    open_nodes: int
    open_channels: tuple[int, ...]
    since: tuple[int, ...] | None
    max_run: int
    sent_nodes: int
    last_delay_ns: int | None
    max_delay_ns: int | None
    delays: SketchSnapshot
