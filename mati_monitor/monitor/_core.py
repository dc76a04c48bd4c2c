r"""Interval monitor of one networked control loop against its certified MATI.

A certificate (paper, Theorem 1 with eq. ``eq_bound``; the exact discretisation) holds while
the intervals between consecutive transmissions of the network, whichever node transmits,
stay in its range: :class:`LoopMonitor` merges the channels into one transmission sequence.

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
``min(stamp, receive time)``, from which the silence deadline (``+ MATI``) is measured: a stamp
ahead of its receive time cannot postpone an ``ERROR``. A delay is receive time minus stamp.

Start-up
--------
The first valid message (non-zero, not rejected) starts the loop: a silence after it counts
whether or not every channel has spoken. Until each has (``started``, ``waiting_for`` in
:class:`LoopStatus`; ``start_when_all_channels``), the level is ``WARN`` at least.

Merging
-------
A transmission is a distinct stamp value. The same stamp on several channels is *one
transmission of the union of their nodes*: round-robin order and persistence count it so;
whether a certificate covers it is one of its hypotheses. The same stamp twice in a row on
one channel is a *duplicate*; a stamp ``<= 0`` (an unset header) is a *zero stamp*; both are
ignored. With ``reorder_window_ns = 0`` a stamp is used at once, and one older than the last
used stamp is *late* (counted, not used). With a window ``W > 0`` arrivals wait in a bounded
buffer: an arrival received at ``r`` expires at ``r + W``; when it expires, it and every
buffered stamp not newer than it are released in stamp order (a watermark), so no arrival is
held longer than ``W`` and stamps that arrive out of order across channels by less than
``W`` are merged exactly. If the buffer reaches ``reorder_capacity``, its oldest arrival is
expired early. A transmission is *closed* when the next one is used (or at a time reset, or
``flush``): only then are its nodes final, so its merges, delay, round-robin order and
persistence are judged then (its events come with the message that closed it).

Levels and the certificates
---------------------------
Every certificate of ``settings.certificates`` is its hypotheses (interval range, merges,
delay bound; NOTES 1.8). The sequence is judged in segments: every certificate covers a
segment at its start, each transmission keeps those whose hypotheses it satisfies
(:class:`~mati_monitor.monitor._parts.Cover`), and one that leaves every certificate still
covering is a :class:`Violation` (``interval``, ``short``, ``merge`` or ``delay``); a new
segment starts after it. The MATI (silence deadline, warning band) is the largest of the
covering certificates'.

- ``STALE``: no transmission yet.
- ``ERROR``: a violation, or a silence longer than the MATI (found by the clock in
  :meth:`~LoopMonitor.check_deadline`), latched until ``error_hold_ns`` after the stamp that
  ended it (a silence keeps ``ERROR`` for as long as it lasts). One gap counts once: the
  transmission that ends a reported silence is a :class:`GapClosed`.
- ``WARN``: a WARN event, latched for the same ``error_hold_ns``, or a silence in progress
  that has reached ``warn_ratio * MATI``, or a channel still awaited. The WARN events, each
  counted in ``warnings`` and in its own counter: a near miss (``warn_intervals``); with
  ``rr_order`` a transmission out of turn (``order_errors``); with ``persistent_n`` = N a node
  silent for N transmissions (``persistence_errors``); a delay above ``max_delay_ns``
  (``delay_warnings``).
- ``OK`` otherwise.

``observed_n`` (:class:`~mati_monitor.monitor._parts.PersistenceRule`) is the smallest
persistence N the schedule seen so far satisfies.
"""

import heapq
from collections.abc import Sequence as Seq

import numpy as np

from mati_monitor.monitor import _batch, _report
from mati_monitor.monitor._events import (
    LEVELS,
    Event,
    Level,
    LevelChange,
    LoopStatus,
    MonitorSnapshot,
    TimeReset,
)
from mati_monitor.monitor._parts import (
    DELAY_BUFFER,
    NO_EVENTS,
    DelayRule,
    IntervalRule,
    Latches,
    OrderRule,
    PersistenceRule,
    ReorderBuffer,
    Sequence,
    Stamps,
    append_event,
)
from mati_monitor.monitor._rules import NEVER, jumps_back, level_code, silence_base, stamp_fault
from mati_monitor.monitor._settings import (
    ChannelLike,
    ChannelSpec,
    MonitorSettings,
    make_channels,
)

__all__ = ['LoopMonitor']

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

    __slots__ = ('name', 'settings', 'chans', 'nodes', 'stamps', 'seq', 'buffer', 'latches',
                 'intervals', 'order', 'persistence', 'delays')

    def __init__(self, name: str, channels: Seq[ChannelLike],
                 settings: MonitorSettings) -> None:
        #: The channels' own states (:class:`~mati_monitor.monitor._settings.ChannelState`).
        self.chans = make_channels(name, channels, settings)
        self.name = name
        self.settings = settings
        rr = settings.rr_order
        #: The node of each slot (a channel's bit in a transmission's node set).
        self.nodes = rr if rr is not None else tuple(sorted({c.node for c in self.chans}))
        # The parts, each owning its state (mati_monitor.monitor._parts).
        self.stamps = Stamps(settings, len(self.chans))
        self.seq = Sequence()
        self.buffer = ReorderBuffer(settings)
        self.latches = Latches(settings)
        self.intervals = IntervalRule(name, settings, self.latches)
        self.order = OrderRule(name, settings, self.latches)
        self.persistence = PersistenceRule(name, settings, self.nodes, self.latches)
        self.delays = DelayRule(name, settings, self.latches)

    def _restart(self) -> None:
        """Start a new transmission sequence (after a time reset); the counts go on."""
        self.seq.restart()
        self.buffer.restart()
        self.intervals.cover.restart()
        self.order.pos = None
        self.intervals.silence_for = None
        self.intervals.gap_pending.clear()
        self.persistence.since = None
        for chan in self.chans:
            chan.last_stamp = None

    # ------------------------------------------------------------------ properties

    @property
    def channels(self) -> tuple[ChannelSpec, ...]:
        """The channels, in ``channel_index`` order."""
        return tuple(ChannelSpec(chan.name, chan.node) for chan in self.chans)

    @property
    def level(self) -> Level:
        """The level last reported by a :class:`LevelChange`."""
        return self.seq.level

    @property
    def mati_ns(self) -> int:
        """The MATI checked against."""
        return self.intervals.mati

    @property
    def transmissions(self) -> int:
        """How many transmissions of the merged sequence have been used so far."""
        return self.seq.transmissions

    @property
    def newest_ns(self) -> int | None:
        """The newest stamp of the current sequence (None before any, and after a reset
        until the next stamp); :meth:`status` at it gives the state at the last message."""
        return self.seq.newest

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
        chan = self.chans[channel_index]
        chan.messages += 1
        # The parts as locals: one attribute lookup per use, as with plain slots.
        stamps = self.stamps
        if stamp_ns <= 0:
            chan.zero_stamps += 1
            stamps.zero += 1
            return NO_EVENTS
        future, stale = stamp_fault(stamp_ns, recv_ns, stamps.tolerance)
        if future or stale:
            if future:
                chan.future_stamps += 1
                stamps.future += 1
            else:
                chan.stale_stamps += 1
                stamps.stale += 1
            return NO_EVENTS
        if not stamps.started and not chan.seen:
            # The first message starts the loop; the others are awaited (WARN meanwhile).
            chan.seen = True
            stamps.unseen -= 1
            if not stamps.unseen:
                stamps.started = True
        chan_last = chan.last_stamp
        if stamp_ns == chan_last:
            chan.duplicates += 1
            stamps.duplicates += 1
            return NO_EVENTS
        events = None
        seq, delays, buffer = self.seq, self.delays, self.buffer
        newest = seq.newest
        if newest is not None and jumps_back(newest, stamp_ns, stamps.reset_threshold):
            events = self._reset(stamp_ns, channel_index)
            chan_last = newest = None
        delay = recv_ns - stamp_ns
        delays.last = delay
        if delays.max is None or delay > delays.max:
            delays.max = delay
        if chan.max_delay is None or delay > chan.max_delay:
            chan.max_delay = delay
        # Added to the sketch in bulk (a histogram does not depend on the order).
        pending = delays.buffer
        pending.append(delay if delay > 0 else 0)
        if len(pending) >= DELAY_BUFFER:
            delays.drain()
        if delays.limits:
            events = delays.events(stamp_ns, delay, chan.name, events)
        # The channel's own intervals, in its arrival order.
        if chan_last is None:
            chan.last_stamp = stamp_ns
        elif stamp_ns > chan_last:
            interval = stamp_ns - chan_last
            chan.last_interval = interval
            chan.sketch.add(interval)
            chan.last_stamp = stamp_ns
        if buffer.window:
            events = self._expire(recv_ns, events)
        last = seq.last
        if last is not None and stamp_ns <= last:
            # Equal: the same transmission seen on another channel. Older: too late to merge.
            if stamp_ns < last:
                stamps.late += 1
            elif seq.tx_mask:
                self._join(channel_index, recv_ns)
            return self._level_events(events) if events else NO_EVENTS
        if newest is None or stamp_ns > newest:
            seq.newest = newest = stamp_ns
            seq.newest_ch = channel_index
            seq.newest_base = silence_base(stamp_ns, recv_ns)
        if buffer.window:
            heapq.heappush(buffer.heap, (stamp_ns, buffer.count, channel_index, recv_ns))
            buffer.count += 1
            arrivals = buffer.arrivals
            arrivals.append((recv_ns + buffer.window, stamp_ns))
            if len(arrivals) > buffer.capacity:
                stamp = arrivals.popleft()[1]
                if stamp > buffer.watermark:
                    buffer.watermark = stamp
                events = self._release_upto(buffer.watermark, events)
        else:
            events = self._release(stamp_ns, channel_index, recv_ns, events)
        if seq.newest_base > seq.clock:
            seq.clock = seq.newest_base
        return self._level_events(events)

    def _level_events(self, events: list | None) -> tuple[Event, ...]:
        """Append a LevelChange if the level at the monitor's clock moved; return the tuple."""
        seq = self.seq
        level = self.level_at(seq.clock)
        if level is not seq.level:
            change = LevelChange(self.name, seq.level, level, seq.clock)
            seq.level = level
            if events is None:
                return (change,)
            events.append(change)
        return tuple(events) if events else NO_EVENTS

    def level_at(self, now_ns: int) -> Level:
        """The level at ``now_ns`` (stamp clock) from the sequence and the latches."""
        seq = self.seq
        base = seq.newest_base
        if base is None:
            if seq.transmissions == 0:
                return Level.STALE
            gap = NEVER  # after a time reset, before the next stamp: only the latches count
        else:
            gap = now_ns - base
        latches, cover = self.latches, self.intervals.cover
        code = level_code(gap, now_ns, latches.error_until, latches.warn_until, cover.mati,
                          cover.warn)
        if not code and not self.stamps.started:
            return Level.WARN  # a channel has not spoken yet: its node's hypotheses unseen
        return LEVELS[code]

    def _join(self, channel_index: int, recv_ns: int) -> None:
        """A message with the open transmission's stamp: its node joins the transmission."""
        seq = self.seq
        seq.tx_mask |= 1 << self.chans[channel_index].slot
        seq.tx_chans.append(channel_index)
        if recv_ns > seq.tx_recv:
            seq.tx_recv = recv_ns

    def _release(self, stamp_ns: int, channel_index: int, recv_ns: int,
                 events: list | None) -> list | None:
        """Use one transmission of the merged sequence (stamps arrive here increasing)."""
        events = self._close(events, stamp_ns)
        seq = self.seq
        last = seq.last
        seq.transmissions += 1
        seq.last = stamp_ns
        prev_index = seq.last_ch
        seq.last_ch = channel_index
        chan = self.chans[channel_index]
        seq.tx_mask = 1 << chan.slot
        seq.tx_chans = [channel_index]
        seq.tx_recv = recv_ns
        if self.persistence.since is None:
            self.persistence.since = [0] * len(self.nodes)
        if last is None:
            return events
        interval = stamp_ns - last
        intervals = self.intervals
        intervals.last = interval
        intervals.sketch.add(interval)
        pending = intervals.gap_pending
        closes_gap = bool(pending) and pending[0] == last
        if closes_gap:
            pending.popleft()
        cover = intervals.cover
        # Else judge() returns None: inside every covering certificate, below the warn band.
        if closes_gap or interval >= cover.warn or interval < cover.lo or interval > cover.hi:
            event = intervals.judge(stamp_ns, last, interval, chan.name,
                                    self.chans[prev_index].name, closes_gap)
            if event is not None:
                events = append_event(events, event)
        return events

    # ------------------------------------------------------------------ reorder buffer

    def _expire(self, recv_ns: int, events: list | None) -> list | None:
        """Release the arrivals whose hold ended by ``recv_ns`` (and all older stamps)."""
        arrivals = self.buffer.arrivals
        if not arrivals or arrivals[0][0] > recv_ns:
            return events
        mark = self.buffer.watermark
        while arrivals and arrivals[0][0] <= recv_ns:
            stamp = arrivals.popleft()[1]
            if stamp > mark:
                mark = stamp
        self.buffer.watermark = mark
        return self._release_upto(mark, events)

    def _release_upto(self, mark: int, events: list | None) -> list | None:
        heap = self.buffer.heap
        while heap and heap[0][0] <= mark:
            stamp, _, index, recv = heapq.heappop(heap)
            if self.seq.last is not None and stamp <= self.seq.last:
                # Same stamp from another channel, buffered together: one transmission.
                if stamp == self.seq.last and self.seq.tx_mask:
                    self._join(index, recv)
                continue
            events = self._release(stamp, index, recv, events)
        return events

    def _release_all(self, events: list | None) -> list | None:
        self.buffer.arrivals.clear()
        if self.buffer.heap:
            events = self._release_upto(max(entry[0] for entry in self.buffer.heap), events)
        if self.seq.last is not None and self.seq.last > self.buffer.watermark:
            self.buffer.watermark = self.seq.last
        return events

    def _reset(self, stamp_ns: int, channel_index: int) -> list:
        """The clock jumped back to ``stamp_ns``: close the old sequence, start a new one."""
        events = self._close(self._release_all(None), None) or []
        old_newest = self.seq.newest
        events.append(TimeReset(self.name, stamp_ns, old_newest, old_newest - stamp_ns,
                                self.chans[channel_index].name))
        self.stamps.resets += 1
        # Keep what is left of the latches, moved onto the new time line.
        clock = max(self.seq.clock, self.seq.newest_base)
        shift = stamp_ns - clock
        # Expired latches are dropped: moved by the jump they would come alive again.
        latches = self.latches
        latches.error_until = latches.error_until + shift if latches.error_until > clock else NEVER
        latches.warn_until = latches.warn_until + shift if latches.warn_until > clock else NEVER
        if clock - self.seq.newest_base > self.intervals.mati:
            # A silence was in progress when the clock jumped: hold ERROR from here.
            self.latches.error_until = max(self.latches.error_until, stamp_ns + self.latches.hold)
        self.seq.clock = stamp_ns
        self._restart()
        return events

    def _close(self, events: list | None, next_ns: int | None) -> list | None:
        """Close the open transmission: merges, delays, round-robin order, persistence.

        Messages with its stamp may join a transmission until the next one is used, so its
        node set is final only now (the next transmission, stamped ``next_ns``, a time reset
        or ``flush``: None). Its delay ``d_k`` (latest receive time minus stamp) is judged
        against ``min(h_k, MAD)``, ``h_k`` the interval to ``next_ns``.
        """
        seq = self.seq
        nodes = seq.tx_mask
        if not nodes:
            return events
        stamp, chans = seq.last, seq.tx_chans
        seq.tx_mask = 0
        intervals = self.intervals
        if nodes & (nodes - 1) and not intervals.cover.merges:
            event = intervals.merged(stamp, stamp, self.chans[chans[0]].name)
            if event is not None:
                events = append_event(events, event)
        if intervals.cover.delays:
            event = intervals.delayed(stamp, stamp, seq.tx_recv - stamp,
                                      None if next_ns is None else next_ns - stamp,
                                      self.chans[chans[-1]].name)
            if event is not None:
                events = append_event(events, event)
        if self.order.rr is not None:
            events = self.order.check(stamp, nodes, chans, self.chans, events)
        return self.persistence.close(stamp, nodes, self.chans[chans[0]].name, events)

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
        if recv_ns is not None and self.buffer.window:
            events = self._expire(recv_ns, events)
        if now_ns > self.seq.clock:
            self.seq.clock = now_ns
        newest, base = self.seq.newest, self.seq.newest_base
        intervals = self.intervals
        if newest is not None and now_ns - base > intervals.mati and \
                intervals.silence_for != newest:
            events = append_event(events, intervals.silence(
                newest, base, now_ns, self.chans[self.seq.newest_ch].name))
        return self._level_events(events)

    def deadline_ns(self) -> int | None:
        """First time at which :meth:`check_deadline` would report a silence: ``min(newest
        stamp, its receive time) + mati_ns + 1`` (a silence must exceed the MATI of the
        covering certificates); None before any stamp and once the silence is reported."""
        newest = self.seq.newest
        if newest is None or self.intervals.silence_for == newest:
            return None
        return self.seq.newest_base + self.intervals.mati + 1

    def next_wakeup_ns(self) -> int | None:
        """Earliest future time at which the level may change without a new message.

        That is the silence deadline, the start of the warning band of the current silence,
        or the end of the error / warn hold; None if nothing is pending. A node's timer armed
        for it keeps :class:`LevelChange` events timely.
        """
        clock = self.seq.clock
        latches = self.latches
        candidates = [t for t in (latches.error_until, latches.warn_until) if t > clock]
        deadline = self.deadline_ns()
        if deadline is not None:
            candidates.append(deadline)
            if self.seq.newest_base + self.intervals.warn > clock:
                candidates.append(self.seq.newest_base + self.intervals.warn)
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
        events = self._level_events(self._close(self._release_all(None), None))
        if now_ns is not None:
            events = events + self.check_deadline(now_ns)
        return events

    # ------------------------------------------------------------------ the other paths

    def observe_many(self, stamps_ns: np.ndarray, channel_idx: np.ndarray, recv_ns: np.ndarray,
                     *, used: np.ndarray | None = None) -> tuple[Event, ...]:
        """Feed many messages at once, with the result of :meth:`observe` on each in turn.

        The vectorised path (:func:`mati_monitor.monitor._batch.observe_many`): the same
        parts and rule objects, found from arrays; see there for the parameters.
        """
        return _batch.observe_many(self, stamps_ns, channel_idx, recv_ns, used=used)

    def observed_n(self) -> int | None:
        """1 + the most transmissions of other nodes between two of one node's, or None."""
        return self.persistence.observed_n(self.seq.tx_mask)

    def status(self, now_ns: int) -> LoopStatus:
        """Return a snapshot of the loop at ``now_ns`` (stamp clock); changes nothing.

        The level is the one :meth:`check_deadline` would report at ``now_ns``; a silence in
        progress that is not reported yet is already included in ``violations``.
        """
        return _report.status(self, now_ns)

    def snapshot(self) -> MonitorSnapshot:
        """Return the complete state (counts, statistics, latches, level, buffers).

        Two monitors with equal snapshots behave alike from then on.
        """
        return _report.snapshot(self)
