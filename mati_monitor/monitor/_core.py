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

Clocks and stamps
-----------------
All times are integer nanoseconds on one clock: *stamps* (``stamp_ns``, header stamps, i.e.
ROS time), *receive times* (``recv_ns``: the ROS time at reception live, the log time in a
bag; for ``stamp: receive`` the stamp itself) and the ``now_ns`` of
:meth:`~LoopMonitor.check_deadline` / :meth:`~LoopMonitor.status`. Receive times should be
non-decreasing (the reorder buffer holds arrivals on them).

Each stamp is first compared with its receive time (issue 13). One more than
``stamp_tolerance_ns`` (default: the MATI) ahead is a *future stamp*, more than that behind a
*stale stamp*: counted (``future_stamps``, ``stale_stamps``, per loop and channel), never a
transmission, never moving the loop's clock, never in a statistic. A stamp
``reset_threshold_ns`` or more older than the newest one while its receive time agrees with
it (the stamps and the receive clock jumped back together: a bag played in a loop, a
simulation restart) is a *time reset*: the buffer is flushed, a :class:`TimeReset` is
emitted and the sequence restarts from that stamp while the statistics continue. So a single
stamp far off the receive clock is rejected, and only a jump of both clocks restarts.

The loop's clock is the latest of ``check_deadline``'s ``now_ns`` and, per used stamp,
``min(stamp, receive time)``; the silence deadline of the newest transmission is
``min(stamp, receive time) + MATI``, so a stamp ahead of its receive time cannot postpone an
``ERROR``. The delay of a message is its receive time minus its stamp (issue 10 §4).

Start-up
--------
With ``start_when_all_channels`` (default) the loop stays ``STALE`` -- messages are counted,
nothing else -- until every channel has delivered a first valid message (non-zero, not
rejected); measuring starts at the message that completes the set (``started``,
``waiting_for`` in :class:`LoopStatus`). A time reset later does not wait again.

Merging
-------
A transmission is a distinct stamp value. The same stamp on several channels is *one
transmission of the union of their nodes* (its Lyapunov function drops at least as much as
for each node alone; issue 10 §3): round-robin order and persistence count it so, e.g. nodes
{0, 1} at one stamp cover both turns whatever their arrival order. The same stamp twice in a
row on one channel is a *duplicate*; a stamp ``<= 0`` (an unset header) is a *zero stamp*;
both are ignored. With ``reorder_window_ns = 0`` a stamp is used at once, and one older than
the last used stamp is *late* (counted, not used). With a window ``W > 0`` arrivals wait in
a bounded buffer: an arrival received at ``r`` expires at ``r + W``; when it expires, it and
every buffered stamp not newer than it are released in stamp order (a watermark), so no
arrival is held longer than ``W`` and stamps that arrive out of order across channels by
less than ``W`` are merged exactly. If the buffer reaches ``reorder_capacity``, its oldest
arrival is expired early.

A transmission is *closed* when the next one is used (or at a time reset, or ``flush``):
only then are its nodes final, so its round-robin order and the persistence counts are
checked then, and an :class:`OrderError` / :class:`PersistenceError` comes with the message
that closed it (its ``stamp_ns`` is that of the transmission concerned).

Levels
------
- ``STALE``: no transmission yet (or still waiting for the channels).
- ``ERROR``: an interval ``> MATI`` or a silence ``> MATI`` (found by the clock in
  :meth:`~LoopMonitor.check_deadline`), latched until ``error_hold_ns`` after the stamp that
  ended it (a silence keeps ``ERROR`` for as long as it lasts).
- ``WARN``: a WARN event, latched for the same ``error_hold_ns`` (so that a single one at
  5 kHz is still visible on a 1 Hz diagnostics display), or a silence in progress that has
  reached ``warn_ratio * MATI`` (rounded to the nearest ns). The WARN events, each counted in
  ``warnings`` and in its own counter: an interval ``>= warn_ratio * MATI``
  (``warn_intervals``); with ``rr_order``, a transmission out of the round-robin order
  (``order_errors``: the RR certificate assumes the order); with ``persistent_n`` = N, a
  node silent for N consecutive transmissions (``persistence_errors``); a delay above
  ``max_delay_ns`` or ``mad_ns`` (``delay_warnings``); an interval below ``h_min_ns``
  (``short_intervals``; merged simultaneous messages are one transmission, no interval).
- ``OK`` otherwise.

One gap counts as one violation: when a silence has been reported and the transmission that
ends it arrives, it produces a :class:`GapClosed` event carrying the real interval (which
enters the statistics) instead of a second :class:`Violation`.

Persistence
-----------
Per node the monitor counts the transmissions since the node last sent (from the first
transmission of a sequence). ``observed_n`` is 1 + the most such count ever reached (the
most transmissions of other nodes between two of one node's, open runs included): the
smallest persistence N the schedule seen so far satisfies; None until every node has sent.
"""

import heapq
from collections import deque
from collections.abc import Sequence

import numpy as np

from mati_monitor.monitor._batch import NO_EVENTS, BatchPath
from mati_monitor.monitor._checks import Checks, append_event
from mati_monitor.monitor._events import LEVELS, Event, Level, LevelChange, TimeReset, Violation
from mati_monitor.monitor._quantiles import QuantileSketch
from mati_monitor.monitor._report import Report
from mati_monitor.monitor._rules import NEVER, jumps_back, level_code, silence_base, stamp_fault
from mati_monitor.monitor._settings import (
    ChannelLike,
    ChannelSpec,
    MonitorSettings,
    make_channels,
)

__all__ = ['LoopMonitor']

#: Delays of the per-message path wait in a list of at most this many for their sketch.
_DELAY_BUFFER = 1024


class LoopMonitor(Checks, Report, BatchPath):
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
        MATI, thresholds, windows, tolerances and the protocol checks.

    Raises
    ------
    ConfigError
        For an empty or duplicated channel list, a round-robin order that does not match
        the channels' nodes, or a ``persistent_n`` below the number of nodes.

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
        'name', 'settings', '_channels', '_nodes', '_mati', '_warn', '_hold', '_window',
        '_capacity', '_reset_threshold', '_tol', '_rr', '_rr_next', '_rr_pos', '_pn',
        '_h_min', '_delay_limits',
        '_started', '_unseen',
        '_last', '_last_ch', '_newest', '_newest_ch', '_newest_base', '_clock', '_level',
        '_error_until', '_warn_until', '_last_error', '_last_warn',
        '_silence_for', '_gap_pending',
        '_heap', '_arrivals', '_watermark', '_seq',
        '_tx_mask', '_tx_chans', '_since', '_max_run', '_sent_nodes',
        '_intervals', '_last_interval', '_transmissions', '_violations', '_warnings',
        '_warn_intervals', '_persistence_errors', '_delay_warnings', '_short_intervals',
        '_duplicates', '_late', '_zero_stamps', '_future', '_stale', '_resets',
        '_order_errors', '_delays', '_delay_buffer', '_last_delay', '_max_delay',
    )

    def __init__(self, name: str, channels: Sequence[ChannelLike],
                 settings: MonitorSettings) -> None:
        self._channels = make_channels(name, channels, settings)
        self.name = name
        self.settings = settings
        rr = settings.rr_order
        # The node of each slot (a channel's bit in a transmission's node set).
        self._nodes = rr if rr is not None else tuple(sorted({c.node for c in self._channels}))
        # The position due after each position of the cyclic order.
        self._rr_next = () if rr is None else tuple((pos + 1) % len(rr) for pos in range(len(rr)))
        self._rr = rr
        self._pn = settings.persistent_n
        self._h_min = settings.h_min_ns
        self._delay_limits = tuple(
            (limit, cause) for limit, cause in ((settings.max_delay_ns, 'max_delay'),
                                                (settings.mad_ns, 'mad'))
            if limit is not None)
        self._mati = settings.mati_ns
        self._warn = settings.warn_ns
        self._hold = settings.error_hold_ns
        self._window = settings.reorder_window_ns
        self._capacity = settings.reorder_capacity
        self._reset_threshold = settings.reset_threshold_ns
        self._tol = settings.stamp_tolerance_ns
        self._started = not settings.start_when_all_channels
        self._unseen = len(self._channels)
        self._intervals = QuantileSketch()
        self._delays = QuantileSketch()
        self._delay_buffer = []
        self._last_delay = self._max_delay = None
        self._level = Level.STALE
        self._transmissions = self._violations = self._warnings = 0
        self._warn_intervals = self._persistence_errors = 0
        self._delay_warnings = self._short_intervals = 0
        self._duplicates = self._late = self._zero_stamps = 0
        self._future = self._stale = self._resets = self._order_errors = 0
        self._max_run = self._sent_nodes = 0
        self._last_error = self._last_warn = self._last_interval = None
        self._heap = []
        self._arrivals = deque()
        self._seq = 0
        self._gap_pending = deque()
        self._error_until = self._warn_until = self._clock = NEVER
        self._restart()

    def _restart(self) -> None:
        """Start a new transmission sequence (at construction and after a time reset)."""
        self._last = self._last_ch = None
        self._newest = self._newest_ch = self._newest_base = None
        self._rr_pos = None
        self._silence_for = None
        self._gap_pending.clear()
        self._watermark = 0
        self._tx_mask = 0
        self._tx_chans = []
        self._since = None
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
            Receive time on the stamp clock, non-decreasing.

        Returns
        -------
        tuple of Event
            Events caused by this message (usually the shared empty tuple): violations,
            warnings, order / persistence errors, delays, a time reset, a level change.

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
        future, stale = stamp_fault(stamp_ns, recv_ns, self._tol)
        if future or stale:
            if future:
                chan.future_stamps += 1
                self._future += 1
            else:
                chan.stale_stamps += 1
                self._stale += 1
            return NO_EVENTS
        if not self._started:
            if not chan.seen:
                chan.seen = True
                self._unseen -= 1
            if self._unseen:
                return NO_EVENTS
            self._started = True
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
        delay = recv_ns - stamp_ns
        self._last_delay = delay
        if self._max_delay is None or delay > self._max_delay:
            self._max_delay = delay
        if chan.max_delay is None or delay > chan.max_delay:
            chan.max_delay = delay
        # Added to the sketch in bulk (a histogram does not depend on the order).
        buffer = self._delay_buffer
        buffer.append(delay if delay > 0 else 0)
        if len(buffer) >= _DELAY_BUFFER:
            self._drain_delays()
        if self._delay_limits:
            events = self._delay_events(stamp_ns, delay, chan.name, events)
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
            elif self._tx_mask:
                self._join(channel_index)
            return self._level_events(events) if events else NO_EVENTS
        if newest is None or stamp_ns > newest:
            self._newest = newest = stamp_ns
            self._newest_ch = channel_index
            self._newest_base = silence_base(stamp_ns, recv_ns)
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
        if self._newest_base > self._clock:
            self._clock = self._newest_base
        return self._level_events(events)

    def _drain_delays(self) -> QuantileSketch:
        """Add the buffered delays to their sketch; return it."""
        if self._delay_buffer:
            self._delays.update(np.array(self._delay_buffer, dtype=np.int64))
            self._delay_buffer.clear()
        return self._delays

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
        base = self._newest_base
        if base is None:
            if self._transmissions == 0:
                return Level.STALE
            gap = NEVER  # after a time reset, before the next stamp: only the latches count
        else:
            gap = now_ns - base
        return LEVELS[level_code(gap, now_ns, self._error_until, self._warn_until, self._mati,
                                 self._warn)]

    def _join(self, channel_index: int) -> None:
        """A message with the open transmission's stamp: its node joins the transmission."""
        self._tx_mask |= 1 << self._channels[channel_index].slot
        self._tx_chans.append(channel_index)

    def _release(self, stamp_ns: int, channel_index: int, events: list | None) -> list | None:
        """Use one transmission of the merged sequence (stamps arrive here increasing)."""
        events = self._close(events)
        last = self._last
        self._transmissions += 1
        self._last = stamp_ns
        prev_index = self._last_ch
        self._last_ch = channel_index
        chan = self._channels[channel_index]
        self._tx_mask = 1 << chan.slot
        self._tx_chans = [channel_index]
        if self._since is None:
            self._since = [0] * len(self._nodes)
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
        if event is not None:
            events = append_event(events, event)
        if self._h_min is not None and interval < self._h_min:
            events = append_event(events, self._short_event(stamp_ns, last, interval,
                                                            chan.name))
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
                if stamp == self._last and self._tx_mask:
                    self._join(index)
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
        events = self._close(self._release_all(None)) or []
        old_newest = self._newest
        events.append(TimeReset(self.name, stamp_ns, old_newest, old_newest - stamp_ns,
                                self._channels[channel_index].name))
        self._resets += 1
        # Keep what is left of the latches, moved onto the new time line.
        clock = max(self._clock, self._newest_base)
        shift = stamp_ns - clock
        # Expired latches are dropped: moved by the jump they would come alive again.
        self._error_until = self._error_until + shift if self._error_until > clock else NEVER
        self._warn_until = self._warn_until + shift if self._warn_until > clock else NEVER
        if clock - self._newest_base > self._mati:
            # A silence was in progress when the clock jumped: hold ERROR from here.
            self._error_until = max(self._error_until, stamp_ns + self._hold)
        self._clock = stamp_ns
        self._restart()
        return events

    # ------------------------------------------------------------------ clock-driven calls

    def check_deadline(self, now_ns: int, recv_ns: int | None = None) -> tuple[Event, ...]:
        """Detect a silence longer than the MATI from the clock, without waiting for a message.

        Emits at most one silence :class:`Violation` per gap (when ``now_ns >
        min(newest stamp, its receive time) + mati_ns``), and a :class:`LevelChange` when the
        level at ``now_ns`` differs from the last one reported (entering a silence, or the
        end of the error/warn hold).

        Parameters
        ----------
        now_ns : int
            Current time on the stamp clock (= the receive clock).
        recv_ns : int, optional
            When given, the reorder buffer first releases the arrivals whose hold has ended
            by it.

        Returns
        -------
        tuple of Event
        """
        events = None
        if recv_ns is not None and self._window:
            events = self._expire(recv_ns, events)
        if now_ns > self._clock:
            self._clock = now_ns
        newest, base = self._newest, self._newest_base
        if newest is not None and now_ns - base > self._mati and self._silence_for != newest:
            self._silence_for = newest
            self._gap_pending.append(newest)
            self._violations += 1
            event = Violation('silence', self.name, base + self._mati, newest, now_ns - base,
                              self._mati, None, self._channels[self._newest_ch].name)
            self._last_error = event
            events = append_event(events, event)
        return self._level_events(events)

    def deadline_ns(self) -> int | None:
        """First time at which :meth:`check_deadline` would report a silence.

        Returns
        -------
        int or None
            ``min(newest stamp, its receive time) + mati_ns + 1`` (the silence must exceed
            the MATI), or None before any stamp and after the current silence has been
            reported.
        """
        newest = self._newest
        if newest is None or self._silence_for == newest:
            return None
        return self._newest_base + self._mati + 1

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
            if self._newest_base + self._warn > clock:
                candidates.append(self._newest_base + self._warn)
        return min(candidates) if candidates else None

    def flush(self, now_ns: int | None = None) -> tuple[Event, ...]:
        """Release the whole reorder buffer and close the last transmission (end of a run).

        Parameters
        ----------
        now_ns : int, optional
            When given, :meth:`check_deadline` runs at this stamp-clock time afterwards.

        Returns
        -------
        tuple of Event
        """
        events = self._level_events(self._close(self._release_all(None)))
        if now_ns is not None:
            events = events + self.check_deadline(now_ns)
        return events
