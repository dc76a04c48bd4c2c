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
- :class:`Cover`: the certificates that covered the current segment (NOTES 1.8);
- the rules, each with its counters: :class:`IntervalRule` (intervals, merges and delays
  against the covering certificates, near misses, silences and the gaps they leave open,
  the interval statistics),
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
    Violation,
    WarnInterval,
)
from mati_monitor.monitor._quantiles import QuantileSketch
from mati_monitor.monitor._rules import NEVER, latch, persistence_broken, rr_turns
from mati_monitor.monitor._settings import ChannelState, MonitorSettings

__all__ = ['Stamps', 'Sequence', 'ReorderBuffer', 'Latches', 'Cover', 'IntervalRule',
           'OrderRule',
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
                 'tx_mask', 'tx_chans', 'tx_recv', 'transmissions')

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
        self.tx_recv = 0        # its latest receive time (kept when delays are judged)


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


class Cover:
    """The certificates whose hypotheses held over the current segment (NOTES 1.8).

    ``cur`` is a bit set over ``settings.certificates`` (best first). Each transmission
    keeps the certificates whose interval range, merges and delay bound it satisfies; when
    none is left it is a violation and a new segment starts with all of them. Per set the
    thresholds are precomputed: an interval in ``[lo, hi]`` (and a single-node
    transmission when ``merges``) leaves the set unchanged, which is the hot path's test.
    """

    __slots__ = ('certs', 'all', 'cur', 'lo', 'hi', 'floor', 'merges', 'some_merge',
                 'delays', 'mati', 'warn', 'ratio', 'first_left', '_info')

    def __init__(self, settings: MonitorSettings) -> None:
        self.certs = settings.certificates
        self.ratio = settings.warn_ratio
        self.all = (1 << len(self.certs)) - 1
        self.delays = any(cert.mad_ns is not None for cert in self.certs)
        #: Per certificate, the stamp of the first transmission that left it (None: none).
        self.first_left: list[int | None] = [None] * len(self.certs)
        self._info: dict = {}
        self.set(self.all)

    def narrow(self, keep: int, stamp_ns: int) -> None:
        """The transmission at ``stamp_ns`` keeps ``keep`` of the covering set (0: none, a
        violation: a new segment starts with every certificate)."""
        gone = self.cur & ~keep
        bit = 0
        while gone >> bit:
            if gone >> bit & 1 and self.first_left[bit] is None:
                self.first_left[bit] = stamp_ns
            bit += 1
        self.set(keep if keep else self.all)

    def set(self, mask: int) -> None:
        """Make ``mask`` (non-zero) the covering set."""
        info = self._info.get(mask)
        if info is None:
            chosen = [cert for bit, cert in enumerate(self.certs) if mask >> bit & 1]
            mati = chosen[0].mati_ns  # sorted best first
            info = (max(c.h_min_ns for c in chosen), min(c.mati_ns for c in chosen),
                    min(c.h_min_ns for c in chosen), all(c.merges for c in chosen),
                    any(c.merges for c in chosen), mati, round(self.ratio * mati))
            self._info[mask] = info
        self.cur = mask
        (self.lo, self.hi, self.floor, self.merges, self.some_merge, self.mati,
         self.warn) = info

    def restart(self) -> None:
        """A new segment: every certificate again."""
        if self.cur != self.all:
            self.set(self.all)

    def for_interval(self, interval_ns: int) -> int:
        """The covering certificates that hold for ``interval_ns``."""
        keep, bit = 0, 0
        for cert in self.certs:
            if self.cur >> bit & 1 and cert.covers_interval(interval_ns):
                keep |= 1 << bit
            bit += 1
        return keep

    def for_merge(self) -> int:
        """The covering certificates that cover a merged transmission."""
        return sum(1 << bit for bit, cert in enumerate(self.certs)
                   if self.cur >> bit & 1 and cert.merges)

    def for_delay(self, delay_ns: int, next_ns: int | None) -> int:
        """The covering certificates whose delay bound ``min(h_k, MAD)`` holds.

        ``next_ns`` is the interval to the next transmission (None: none yet); a
        certificate without a MAD does not constrain delays.
        """
        keep = 0
        for bit, cert in enumerate(self.certs):
            if not self.cur >> bit & 1:
                continue
            if cert.mad_ns is None or (delay_ns <= cert.mad_ns
                                       and (next_ns is None or delay_ns <= next_ns)):
                keep |= 1 << bit
        return keep

    def labels(self) -> tuple[str, ...]:
        """The covering certificates' labels, best first."""
        return tuple(cert.label for bit, cert in enumerate(self.certs) if self.cur >> bit & 1)

    def smallest_h_min(self) -> int:
        """The smallest ``h_min`` of the covering certificates (the bound a short interval
        broke)."""
        return min(cert.h_min_ns for bit, cert in enumerate(self.certs) if self.cur >> bit & 1)

    def largest_mad(self) -> int:
        """The largest delay bound of the covering certificates (0 when none has one)."""
        return max((cert.mad_ns for bit, cert in enumerate(self.certs)
                    if self.cur >> bit & 1 and cert.mad_ns is not None), default=0)


class IntervalRule:
    """Intervals, merges and delays against the covering certificates; near misses; silences.

    ``mati`` and ``warn`` are those of the best covering certificate (:class:`Cover`).
    """

    __slots__ = ('name', 'latches', 'cover', 'violations', 'warn_intervals', 'short',
                 'merges', 'delays', 'silence_for', 'gap_pending', 'sketch', 'last')

    def __init__(self, name: str, settings: MonitorSettings, latches: Latches) -> None:
        self.name = name
        self.latches = latches
        self.cover = Cover(settings)
        self.violations = self.warn_intervals = self.short = self.merges = self.delays = 0
        self.silence_for = None   # the newest stamp whose silence was reported
        self.gap_pending = deque()  # stamps of reported silences not yet closed
        self.sketch = QuantileSketch()
        self.last = None          # the last interval

    @property
    def mati(self) -> int:
        """The MATI of the best covering certificate."""
        return self.cover.mati

    @property
    def warn(self) -> int:
        """Its warning threshold ``round(warn_ratio * mati)``."""
        return self.cover.warn

    def _violation(self, event: Violation, stamp_ns: int) -> Violation:
        self.violations += 1
        self.latches.error(event, stamp_ns)
        self.cover.narrow(0, stamp_ns)
        return event

    def judge(self, stamp_ns: int, prev_stamp_ns: int, interval_ns: int, channel: str,
              prev_channel: str, closes_gap: bool
              ) -> Violation | WarnInterval | GapClosed | None:
        """Judge one interval against the covering certificates; count and latch its event.

        A violation (above every covering MATI, or below the h_min of every covering
        certificate that reaches it) starts a new segment; so does the end of a gap already
        reported as a silence (recorded as :class:`GapClosed`, not counted again). Inside,
        the certificates it leaves are dropped and an interval ``>= warn`` of the best one
        left is a near miss. None for a quiet interval.
        """
        cover = self.cover
        if closes_gap:
            event = GapClosed(self.name, stamp_ns, prev_stamp_ns, interval_ns, cover.mati,
                              channel, prev_channel)
            self.latches.error(event, stamp_ns)
            cover.restart()
            return event
        if not cover.lo <= interval_ns <= cover.hi:
            keep = cover.for_interval(interval_ns)
            if not keep:
                if interval_ns > cover.mati:
                    return self._violation(Violation(
                        'interval', self.name, stamp_ns, prev_stamp_ns, interval_ns,
                        cover.mati, channel, prev_channel), stamp_ns)
                self.short += 1
                return self._violation(Violation(
                    'short', self.name, stamp_ns, prev_stamp_ns, interval_ns, cover.mati,
                    channel, prev_channel, cover.smallest_h_min()), stamp_ns)
            cover.narrow(keep, stamp_ns)
        if interval_ns < cover.warn:
            return None
        self.warn_intervals += 1
        event = WarnInterval(self.name, stamp_ns, prev_stamp_ns, interval_ns, cover.mati,
                             cover.warn, channel, prev_channel)
        self.latches.warn(event, stamp_ns)
        return event

    def merged(self, stamp_ns: int, prev_stamp_ns: int, channel: str) -> Violation | None:
        """A closed transmission of several nodes (only called when ``not cover.merges``)."""
        cover = self.cover
        keep = cover.for_merge()
        if keep:
            cover.narrow(keep, stamp_ns)
            return None
        self.merges += 1
        return self._violation(Violation('merge', self.name, stamp_ns, prev_stamp_ns, 0,
                                         cover.mati, channel, None), stamp_ns)

    def delayed(self, stamp_ns: int, prev_stamp_ns: int, delay_ns: int, next_ns: int | None,
                channel: str) -> Violation | None:
        """A closed transmission's delay (its latest message's) against the certificates."""
        cover = self.cover
        keep = cover.for_delay(delay_ns, next_ns)
        if keep == cover.cur:
            return None
        if keep:
            cover.narrow(keep, stamp_ns)
            return None
        self.delays += 1
        limit = cover.largest_mad() if next_ns is None else min(cover.largest_mad(), next_ns)
        return self._violation(Violation('delay', self.name, stamp_ns, prev_stamp_ns,
                                         delay_ns, cover.mati, channel, None, limit), stamp_ns)

    def silence(self, newest_ns: int, base_ns: int, now_ns: int,
                prev_channel: str) -> Violation:
        """Report the silence after ``newest_ns`` (once per gap; counted, latched ERROR).

        The segment ends with the transmission that closes the gap (:meth:`judge`).
        """
        self.silence_for = newest_ns
        self.gap_pending.append(newest_ns)
        self.violations += 1
        mati = self.cover.mati
        event = Violation('silence', self.name, base_ns + mati, newest_ns,
                          now_ns - base_ns, mati, None, prev_channel)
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
    """Delays (receive time minus stamp) against ``max_delay_ns``; their statistics."""

    __slots__ = ('name', 'latches', 'limits', 'warnings', 'sketch', 'buffer', 'last', 'max')

    def __init__(self, name: str, settings: MonitorSettings, latches: Latches) -> None:
        self.name = name
        self.latches = latches
        # The certificates' delay bounds are hypotheses (IntervalRule.delayed), not limits.
        self.limits = () if settings.max_delay_ns is None else (
            (settings.max_delay_ns, 'max_delay'),)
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
