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

import heapq
from collections import deque
from collections.abc import Sequence

from mati_monitor.monitor.batch import NO_EVENTS, BatchPath
from mati_monitor.monitor.events import (
    LEVELS,
    ChannelSnapshot,
    ChannelStatus,
    Event,
    GapClosed,
    Level,
    LevelChange,
    LoopStatus,
    MonitorSnapshot,
    OrderError,
    TimeReset,
    Violation,
    WarnInterval,
)
from mati_monitor.monitor.quantiles import QuantileSketch
from mati_monitor.monitor.rules import (
    NEVER,
    jumps_back,
    latch,
    level_code,
    out_of_order,
)
from mati_monitor.monitor.settings import (
    ChannelLike,
    ChannelSpec,
    ChannelState,
    MonitorSettings,
    make_channels,
)
from mati_monitor.monitor.text import status_message

__all__ = ['LoopMonitor']


class LoopMonitor(BatchPath):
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
        self._channels = make_channels(name, channels, settings)
        self.name = name
        self.settings = settings
        rr = settings.rr_order
        # The position due after each position of the cyclic order.
        self._rr_next = () if rr is None else tuple((pos + 1) % len(rr) for pos in range(len(rr)))
        self._rr = rr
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
        self._error_until = NEVER
        self._warn_until = NEVER
        self._clock = NEVER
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
    def transmissions(self) -> int:
        """How many transmissions of the merged sequence have been used so far."""
        return self._transmissions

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
            return NO_EVENTS
        chan_last = chan.last_stamp
        if stamp_ns == chan_last:
            chan.duplicates += 1
            self._duplicates += 1
            return NO_EVENTS
        events = None
        newest = self._newest
        if newest is not None and jumps_back(newest, stamp_ns, self._reset_threshold):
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
            return tuple(events) if events else NO_EVENTS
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

    def _level_events(self, events: list | None) -> tuple[Event, ...]:
        """Append a LevelChange if the level at the monitor's clock moved; return the tuple."""
        level = self._level_at(self._clock)
        if level is not self._level:
            change = LevelChange(self.name, self._level, level, self._clock)
            self._level = level
            if events is None:
                return (change,)
            events.append(change)
        return tuple(events) if events else NO_EVENTS

    def _level_at(self, now_ns: int) -> Level:
        newest = self._newest
        if newest is None:
            if self._transmissions == 0:
                return Level.STALE
            gap = NEVER  # after a time reset, before the next stamp: only the latches count
        else:
            gap = now_ns - newest
        return LEVELS[level_code(gap, now_ns, self._error_until, self._warn_until, self._mati,
                                 self._warn)]

    def _release(self, stamp_ns: int, channel_index: int, events: list | None) -> list | None:
        """Use one transmission of the merged sequence (stamps arrive here increasing)."""
        last = self._last
        self._transmissions += 1
        self._last = stamp_ns
        prev_index = self._last_ch
        self._last_ch = channel_index
        chan = self._channels[channel_index]
        if self._rr is not None:
            prev = self._rr_pos
            self._rr_pos = chan.rr_pos
            if prev is not None:
                broken, expected = out_of_order(chan.rr_pos, prev, self._rr_next)
                if broken:
                    events = _append(events, self._order_event(stamp_ns, chan, expected))
        if last is None:
            return events
        interval = stamp_ns - last
        self._last_interval = interval
        self._intervals.add(interval)
        pending = self._gap_pending
        closes_gap = bool(pending) and pending[0] == last
        if closes_gap:
            pending.popleft()
        event = self._interval_event(stamp_ns, last, interval, chan.name,
                                     self._channels[prev_index].name, closes_gap)
        return events if event is None else _append(events, event)

    # ------------------------------------------------------------------ events (both paths)

    def _interval_event(self, stamp_ns: int, prev_stamp_ns: int, interval_ns: int,
                        channel: str, prev_channel: str,
                        closes_gap: bool) -> Violation | WarnInterval | GapClosed | None:
        """Classify one interval; count and latch its event (None for a quiet interval).

        Called by :meth:`_release` for every interval and by the vectorised path for each
        candidate it found.
        """
        if closes_gap:
            # The end of a gap already reported as a silence: record it, do not count again.
            event = GapClosed(self.name, stamp_ns, prev_stamp_ns, interval_ns, self._mati,
                              channel, prev_channel)
        elif interval_ns > self._mati:
            self._violations += 1
            event = Violation('interval', self.name, stamp_ns, prev_stamp_ns, interval_ns,
                              self._mati, channel, prev_channel)
        elif interval_ns >= self._warn:
            self._warnings += 1
            event = WarnInterval(self.name, stamp_ns, prev_stamp_ns, interval_ns, self._mati,
                                 self._warn, channel, prev_channel)
            self._last_warn = event
            self._warn_until = latch(self._warn_until, stamp_ns, self._hold)
            return event
        else:
            return None
        self._last_error = event
        self._error_until = latch(self._error_until, stamp_ns, self._hold)
        return event

    def _order_event(self, stamp_ns: int, chan: ChannelState, expected_pos: int) -> OrderError:
        """A round-robin transmission out of order: count it and latch WARN."""
        self._order_errors += 1
        event = OrderError(self.name, stamp_ns, chan.node, self._rr[expected_pos], chan.name)
        self._last_warn = event
        self._warn_until = latch(self._warn_until, stamp_ns, self._hold)
        return event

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
        self._error_until = self._error_until + shift if self._error_until > clock else NEVER
        self._warn_until = self._warn_until + shift if self._warn_until > clock else NEVER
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
        message = status_message(
            level, now_ns, mati_ns=self._mati, warn_ns=self._warn,
            warn_ratio=self.settings.warn_ratio, newest_ns=newest, max_interval_ns=sketch.max,
            violations=self._violations, zero_stamps=self._zero_stamps,
            order_errors=self._order_errors, last_error=self._last_error,
            last_warn=self._last_warn)
        return LoopStatus(
            name=self.name, level=level, message=message,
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

    def snapshot(self) -> MonitorSnapshot:
        """Return the complete state of the monitor (counts, statistics, latches, level).

        Unlike :meth:`status` it includes the inner state (latches, the reorder buffer,
        the histograms); two monitors with equal snapshots behave alike from then on.
        """
        def when(ns: int) -> int | None:
            return None if ns == NEVER else ns

        return MonitorSnapshot(
            level=self._level, clock_ns=when(self._clock),
            transmissions=self._transmissions, violations=self._violations,
            warnings=self._warnings, duplicates=self._duplicates, late=self._late,
            zero_stamps=self._zero_stamps, resets=self._resets,
            order_errors=self._order_errors, last_ns=self._last, last_channel=self._last_ch,
            newest_ns=self._newest, newest_channel=self._newest_ch,
            last_interval_ns=self._last_interval, error_until_ns=when(self._error_until),
            warn_until_ns=when(self._warn_until), last_error=self._last_error,
            last_warn=self._last_warn, silence_reported_for_ns=self._silence_for,
            gaps_pending=tuple(self._gap_pending), rr_position=self._rr_pos,
            buffered=tuple(sorted(self._heap)), arrivals=tuple(self._arrivals),
            watermark_ns=self._watermark, arrival_count=self._seq,
            intervals=self._intervals.snapshot(),
            channels=tuple(
                ChannelSnapshot(chan.name, chan.node, chan.rr_pos, chan.last_stamp,
                                chan.last_interval, chan.messages, chan.duplicates,
                                chan.zero_stamps, chan.sketch.snapshot())
                for chan in self._channels))


def _append(events: list | None, event: Event) -> list:
    """``events`` with ``event`` appended (a new list for None: most calls have none)."""
    if events is None:
        return [event]
    events.append(event)
    return events
