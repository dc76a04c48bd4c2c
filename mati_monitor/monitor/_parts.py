"""The parts of a loop monitor: each owns its state, and the rules are objects.

:class:`~mati_monitor.monitor.LoopMonitor` is composed of these (no mixins sharing private
attributes); the per-message path (:mod:`mati_monitor.monitor._core`) and the vectorised
paths (:mod:`mati_monitor.monitor._batch`, ``_window``, ``_arrays``) read and update the same
parts and call the same rule methods, so every rule is written once:

- :class:`Stamps`: what a message's stamp is (zero, future, stale, duplicate, late, a time
  reset) and the start-up wait, with their counts;
- :class:`Sequence`: the merged transmission sequence (last and newest stamp, the loop's
  clock and level, the open transmission and its nodes);
- :class:`ReorderBuffer`: the arrivals held to merge stamps across channels;
- :class:`Latches`: the ERROR and WARN latches and the WARN count every WARN rule feeds;
- the rules, each with its counters: :class:`IntervalRule` (violations, near misses,
  intervals below h_min, silences and the gaps they leave open, the interval statistics),
  :class:`OrderRule` (round robin), :class:`PersistenceRule` (persistent N and the observed
  persistence), :class:`DelayRule` (delays against ``max_delay_ns`` and the MAD, their
  statistics).

The elementwise conditions the rules use are in :mod:`mati_monitor.monitor._rules`.
"""

from collections import deque

import numpy as np

from mati_monitor.monitor._events import (
    DelayExceeded,
    GapClosed,
    Level,
    OrderError,
    PersistenceError,
    ShortInterval,
    Violation,
    WarnInterval,
)
from mati_monitor.monitor._quantiles import QuantileSketch
from mati_monitor.monitor._rules import NEVER, latch, persistence_broken, rr_turns
from mati_monitor.monitor._settings import ChannelState, MonitorSettings

__all__ = ['Stamps', 'Sequence', 'ReorderBuffer', 'Latches', 'IntervalRule', 'OrderRule',
           'PersistenceRule', 'DelayRule', 'append_event', 'DELAY_BUFFER', 'NO_EVENTS']

#: Delays of the per-message path wait in a list of at most this many for their sketch.
DELAY_BUFFER = 1024
#: Returned when a call produced no event: shared and immutable, so nothing is allocated.
NO_EVENTS: tuple = ()


def append_event(events: list | None, event) -> list:
    """``events`` with ``event`` appended (a new list for None: most calls have none)."""
    if events is None:
        return [event]
    events.append(event)
    return events


class Stamps:
    """The checks of a message's stamp before it can be used, and their counts."""

    __slots__ = ('tolerance', 'reset_threshold', 'zero', 'future', 'stale', 'duplicates',
                 'late', 'resets', 'started', 'unseen')

    def __init__(self, settings: MonitorSettings, channels: int) -> None:
        self.tolerance = settings.stamp_tolerance_ns
        self.reset_threshold = settings.reset_threshold_ns
        self.zero = self.future = self.stale = self.duplicates = self.late = self.resets = 0
        # start_when_all_channels: STALE until every channel has sent a valid message.
        self.started = not settings.start_when_all_channels
        self.unseen = channels


class Sequence:
    """The merged transmission sequence of the loop, its clock and its level."""

    __slots__ = ('last', 'last_ch', 'newest', 'newest_ch', 'newest_base', 'clock', 'level',
                 'tx_mask', 'tx_chans', 'transmissions')

    def __init__(self) -> None:
        self.transmissions = 0
        self.level = Level.STALE
        self.clock = NEVER
        self.restart()

    def restart(self) -> None:
        """A new sequence (at construction and after a time reset); the counts go on."""
        self.last = self.last_ch = None
        self.newest = self.newest_ch = self.newest_base = None
        self.tx_mask = 0        # node set of the open transmission (0: none or closed)
        self.tx_chans = []      # the channels that carried it


class ReorderBuffer:
    """Arrivals held (in receive time) to merge stamps that arrive out of order."""

    __slots__ = ('window', 'capacity', 'heap', 'arrivals', 'watermark', 'count')

    def __init__(self, settings: MonitorSettings) -> None:
        self.window = settings.reorder_window_ns
        self.capacity = settings.reorder_capacity
        self.heap = []          # (stamp, arrival number, channel) not yet released
        self.arrivals = deque()  # (expiry, stamp) in arrival order
        self.count = 0          # arrivals buffered so far (the heap's tie-breaker)
        self.watermark = 0

    def restart(self) -> None:
        """After a time reset: the watermark starts again."""
        self.watermark = 0


class Latches:
    """The ERROR and WARN latches, and the count of WARN events that set them."""

    __slots__ = ('hold', 'error_until', 'warn_until', 'last_error', 'last_warn', 'warnings')

    def __init__(self, settings: MonitorSettings) -> None:
        self.hold = settings.error_hold_ns
        self.error_until = self.warn_until = NEVER
        self.last_error = self.last_warn = None
        self.warnings = 0

    def warn(self, event, stamp_ns: int) -> None:
        """Count a WARN event and hold WARN for ``error_hold_ns`` after ``stamp_ns``."""
        self.warnings += 1
        self.last_warn = event
        self.warn_until = latch(self.warn_until, stamp_ns, self.hold)

    def error(self, event, stamp_ns: int) -> None:
        """Hold ERROR for ``error_hold_ns`` after ``stamp_ns`` (the event is counted by its
        rule)."""
        self.last_error = event
        self.error_until = latch(self.error_until, stamp_ns, self.hold)


class IntervalRule:
    """Intervals against the MATI, its warning band and the certificate's h_min; silences."""

    __slots__ = ('name', 'latches', 'mati', 'warn', 'h_min', 'violations', 'warn_intervals',
                 'short', 'silence_for', 'gap_pending', 'sketch', 'last')

    def __init__(self, name: str, settings: MonitorSettings, latches: Latches) -> None:
        self.name = name
        self.latches = latches
        self.mati = settings.mati_ns
        self.warn = settings.warn_ns
        self.h_min = settings.h_min_ns
        self.violations = self.warn_intervals = self.short = 0
        self.silence_for = None   # the newest stamp whose silence was reported
        self.gap_pending = deque()  # stamps of reported silences not yet closed
        self.sketch = QuantileSketch()
        self.last = None          # the last interval

    def classify(self, stamp_ns: int, prev_stamp_ns: int, interval_ns: int, channel: str,
                 prev_channel: str, closes_gap: bool
                 ) -> Violation | WarnInterval | GapClosed | None:
        """Classify one interval; count and latch its event (None for a quiet interval)."""
        if closes_gap:
            # The end of a gap already reported as a silence: record it, do not count again.
            event = GapClosed(self.name, stamp_ns, prev_stamp_ns, interval_ns, self.mati,
                              channel, prev_channel)
        elif interval_ns > self.mati:
            self.violations += 1
            event = Violation('interval', self.name, stamp_ns, prev_stamp_ns, interval_ns,
                              self.mati, channel, prev_channel)
        elif interval_ns >= self.warn:
            self.warn_intervals += 1
            event = WarnInterval(self.name, stamp_ns, prev_stamp_ns, interval_ns, self.mati,
                                 self.warn, channel, prev_channel)
            self.latches.warn(event, stamp_ns)
            return event
        else:
            return None
        self.latches.error(event, stamp_ns)
        return event

    def short_event(self, stamp_ns: int, prev_stamp_ns: int, interval_ns: int,
                    channel: str) -> ShortInterval | None:
        """An interval below ``h_min_ns``: count it and latch WARN (None otherwise)."""
        h_min = self.h_min
        if h_min is None or interval_ns >= h_min:
            return None
        self.short += 1
        event = ShortInterval(self.name, stamp_ns, prev_stamp_ns, interval_ns, h_min, channel)
        self.latches.warn(event, stamp_ns)
        return event

    def silence(self, newest_ns: int, base_ns: int, now_ns: int,
                prev_channel: str) -> Violation:
        """Report the silence after ``newest_ns`` (once per gap; counted, latched ERROR)."""
        self.silence_for = newest_ns
        self.gap_pending.append(newest_ns)
        self.violations += 1
        event = Violation('silence', self.name, base_ns + self.mati, newest_ns,
                          now_ns - base_ns, self.mati, None, prev_channel)
        self.latches.last_error = event
        return event


class OrderRule:
    """Round robin: each transmission's nodes against the cyclic order."""

    __slots__ = ('name', 'latches', 'rr', 'next', 'pos', 'errors')

    def __init__(self, name: str, settings: MonitorSettings, latches: Latches) -> None:
        self.name = name
        self.latches = latches
        self.rr = settings.rr_order
        rr = self.rr
        # The position due after each position of the cyclic order.
        self.next = () if rr is None else tuple((pos + 1) % len(rr) for pos in range(len(rr)))
        self.pos = None           # position reached by the last closed transmission
        self.errors = 0

    def event(self, stamp_ns: int, chan: ChannelState, expected_pos: int) -> OrderError:
        """A transmission out of order: count it and latch WARN."""
        self.errors += 1
        event = OrderError(self.name, stamp_ns, chan.node, self.rr[expected_pos], chan.name)
        self.latches.warn(event, stamp_ns)
        return event

    def check(self, stamp_ns: int, nodes: int, chans: list[int],
              channels: list[ChannelState], events: list | None) -> list | None:
        """Check the closed transmission ``nodes`` (bit set of positions) against the order."""
        broken, expected, offending, self.pos = rr_turns(self.pos, nodes, self.next)
        if broken:
            chan = next(channels[index] for index in chans if channels[index].slot == offending)
            events = append_event(events, self.event(stamp_ns, chan, expected))
        return events


class PersistenceRule:
    """Persistent N: per node, the transmissions since it last sent; the observed N."""

    __slots__ = ('name', 'latches', 'n', 'nodes', 'since', 'max_run', 'sent_nodes', 'errors')

    def __init__(self, name: str, settings: MonitorSettings, nodes: tuple[int, ...],
                 latches: Latches) -> None:
        self.name = name
        self.latches = latches
        self.n = settings.persistent_n
        self.nodes = nodes        # the node of each slot
        self.since = None         # per slot: transmissions since its last (None: no sequence)
        self.max_run = 0
        self.sent_nodes = 0       # bit set of the slots that have sent
        self.errors = 0

    def event(self, stamp_ns: int, slot: int, channel: str) -> PersistenceError:
        """The node of ``slot`` skipped N transmissions: count, latch WARN."""
        self.errors += 1
        event = PersistenceError(self.name, stamp_ns, self.nodes[slot], self.n, self.n,
                                 channel)
        self.latches.warn(event, stamp_ns)
        return event

    def close(self, stamp_ns: int, nodes: int, channel: str,
              events: list | None) -> list | None:
        """Count one closed transmission of the slots ``nodes`` (bit set)."""
        self.sent_nodes |= nodes
        since, n, run = self.since, self.n, self.max_run
        slot = 0
        for count in since:
            if nodes >> slot & 1:
                since[slot] = 0
            else:
                count += 1
                since[slot] = count
                if count > run:
                    run = count
                if n is not None and persistence_broken(count, n):
                    events = append_event(events, self.event(stamp_ns, slot, channel))
            slot += 1
        self.max_run = run
        return events

    def observed_n(self, open_mask: int) -> int | None:
        """1 + the most transmissions of other nodes between two of one node's, or None.

        Open runs (since each node's last transmission) are included; None until every
        node has sent once (the open transmission ``open_mask`` counts).
        """
        if (self.sent_nodes | open_mask) != (1 << len(self.nodes)) - 1:
            return None
        return 1 + self.max_run


class DelayRule:
    """Delays (receive time minus stamp) against ``max_delay_ns`` and the MAD; statistics."""

    __slots__ = ('name', 'latches', 'limits', 'warnings', 'sketch', 'buffer', 'last', 'max')

    def __init__(self, name: str, settings: MonitorSettings, latches: Latches) -> None:
        self.name = name
        self.latches = latches
        self.limits = tuple(
            (limit, cause) for limit, cause in ((settings.max_delay_ns, 'max_delay'),
                                                (settings.mad_ns, 'mad'))
            if limit is not None)
        self.warnings = 0
        self.sketch = QuantileSketch()
        self.buffer = []          # the per-message path's delays, added to the sketch in bulk
        self.last = self.max = None

    def events(self, stamp_ns: int, delay_ns: int, channel: str,
               events: list | None) -> list | None:
        """Check one message's delay against each limit (each may latch WARN)."""
        for limit, cause in self.limits:
            if delay_ns > limit:
                self.warnings += 1
                event = DelayExceeded(self.name, stamp_ns, delay_ns, limit, channel, cause)
                self.latches.warn(event, stamp_ns)
                events = append_event(events, event)
        return events

    def drain(self) -> QuantileSketch:
        """Add the buffered delays to their sketch; return it."""
        if self.buffer:
            self.sketch.update(np.array(self.buffer, dtype=np.int64))
            self.buffer.clear()
        return self.sketch
