"""The vectorised path of :class:`~mati_monitor.monitor.LoopMonitor`: a whole bag at once.

:class:`BatchPath` is the part of the monitor that feeds numpy arrays of messages. It works
on the monitor's own state and calls the same rules (:mod:`mati_monitor.monitor.rules`) and
the same per-event helpers as the per-message path: the arrays only find the candidates (a
used stamp, an interval reaching the warning threshold, a closed gap, a broken round-robin
order); each candidate event is then classified, counted and latched by the code that
:meth:`~mati_monitor.monitor.LoopMonitor.observe` runs, so a rule is written once.
"""

import numpy as np

from mati_monitor.monitor.events import LEVELS, Event, LevelChange
from mati_monitor.monitor.rules import jumps_back, level_code, out_of_order

__all__ = ['BatchPath']

# Returned when a call produced no event: shared and immutable, so nothing is allocated.
NO_EVENTS: tuple = ()
# observe_many: first and largest vectorised block; messages fed one by one after a reset.
_FIRST_BLOCK = 4096
_MAX_BLOCK = 1 << 20
_SCALAR_RUN = 64
_MAX_SCALAR_RUN = 1 << 16


class BatchPath:
    """Mixin of :class:`~mati_monitor.monitor.LoopMonitor`: :meth:`observe_many`.

    It holds no state of its own; it reads and updates the monitor's slots and calls its
    ``observe``, ``_interval_event`` and ``_order_event``.
    """

    __slots__ = ()

    def observe_many(self, stamps_ns: np.ndarray, channel_idx: np.ndarray, recv_ns: np.ndarray,
                     *, used: np.ndarray | None = None) -> tuple[Event, ...]:
        """Feed many messages at once, with the result of :meth:`observe` on each in turn.

        Without a reorder window the work is vectorised (numpy): the per-channel duplicate
        test and the merged sequence are running maxima (``np.maximum.accumulate``: a stamp
        is used when it exceeds every earlier valid one), the intervals differences of the
        used stamps, the candidate events masks (each candidate is then classified and
        latched by the per-message helpers), the levels one elementwise rule over the
        latches, the quantile sketches a vectorised
        :meth:`~mati_monitor.monitor.quantiles.QuantileSketch.update`; Python objects are
        made only for events. A jump back of the clock (a
        :class:`~mati_monitor.monitor.TimeReset`) ends a vectorised block; the messages from
        there on go through :meth:`observe` for a short run before the next block, so densely
        repeated resets cost no more than the per-message path. The state afterwards --
        counts, statistics, quantile sketches, latches, level -- and the events are exactly
        those of calling :meth:`observe` for each message in order. With a reorder window,
        messages are fed to :meth:`observe` one by one.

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
            return NO_EVENTS
        low, high = int(chans.min()), int(chans.max())
        if low < 0:
            raise IndexError(f'loop {self.name!r}: channel index {low} < 0')
        if high >= len(self._channels):
            raise IndexError(f'loop {self.name!r}: channel index {high} out of range '
                             f'({len(self._channels)} channels)')
        events: list = []
        if self._window:
            self._observe_each(stamps, chans, recv, events, None)
            return tuple(events) if events else NO_EVENTS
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
        return tuple(events) if events else NO_EVENTS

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
        reset = jumps_back(prior, stamps, self._reset_threshold) & valid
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
        """Vectorised :meth:`_release` and level update of increasing transmissions.

        The arrays select the candidate events; each is classified, counted and latched by
        ``_order_event`` / ``_interval_event`` in order, exactly as one :meth:`_release`
        does; the latch ends they leave are spread over the transmissions up to the next
        candidate, and :func:`~mati_monitor.monitor.rules.level_code` gives every level.
        """
        total = sent.size
        channels = self._channels
        last, last_ch = self._last, self._last_ch
        before = np.empty(total, dtype=np.int64)
        before[0] = sent[0] if last is None else last  # no interval yet: a 0 that counts not
        before[1:] = sent[:-1]
        intervals = sent - before
        first = 0 if last is not None else 1  # index of the first real interval

        # Candidates: an interval reaching the warning threshold (warn_ns <= mati_ns, so
        # this holds every warning and violation), a closed gap, a broken order.
        candidate = intervals >= self._warn
        if first:
            candidate[0] = False
        order_error = expected = None
        if self._rr is not None:
            positions = np.array([chan.rr_pos for chan in channels], dtype=np.intp)[senders]
            before_pos = np.empty(total, dtype=np.intp)
            before_pos[0] = -1 if self._rr_pos is None else self._rr_pos
            before_pos[1:] = positions[:-1]
            order_error, expected = out_of_order(positions, np.maximum(before_pos, 0),
                                                 np.array(self._rr_next, dtype=np.intp))
            order_error &= before_pos >= 0
            self._rr_pos = int(positions[-1])
            candidate |= order_error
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
        if closing is not None:
            candidate |= closing

        # The candidate events, in order, through the per-message helpers.
        error_start, warn_start = self._error_until, self._warn_until
        found_at = np.flatnonzero(candidate).tolist()
        found, error_ends, warn_ends = [], [], []
        for at in found_at:
            stamp = int(sent[at])
            chan = channels[int(senders[at])]
            out = []
            if order_error is not None and order_error[at]:
                out.append(self._order_event(stamp, chan, int(expected[at])))
            if at >= first:
                prev = channels[int(senders[at - 1]) if at else last_ch]
                event = self._interval_event(stamp, int(before[at]), int(intervals[at]),
                                             chan.name, prev.name,
                                             closing is not None and bool(closing[at]))
                if event is not None:
                    out.append(event)
            found.append(out)
            error_ends.append(self._error_until)
            warn_ends.append(self._warn_until)

        # The latches after each transmission: as left by the last candidate up to it.
        if found_at:
            marks = np.zeros(total, dtype=np.intp)
            marks[found_at] = np.arange(1, len(found_at) + 1)
            latest = np.maximum.accumulate(marks)
            error_until = np.array([error_start, *error_ends], dtype=np.int64)[latest]
            warn_until = np.array([warn_start, *warn_ends], dtype=np.int64)[latest]
        else:
            error_until, warn_until = error_start, warn_start
        # The level after each transmission (newest = the transmission, the clock never
        # behind it).
        if self._clock <= sent[0]:
            clock, gap = sent, 0  # the usual case: no silence check ran ahead of the stamps
        else:
            clock = np.maximum(sent, self._clock)
            gap = clock - sent
        level = level_code(gap, clock, error_until, warn_until, self._mati, self._warn)
        change = np.empty(total, dtype=bool)
        change[0] = level[0] != int(self._level)
        np.not_equal(level[1:], level[:-1], out=change[1:])

        # Events in the order of observe(): a transmission's own events, then the level.
        name = self.name
        number, count = 0, len(found_at)
        flagged = change if not count else change | candidate
        for at in np.flatnonzero(flagged).tolist():
            if number < count and found_at[number] == at:
                events.extend(found[number])
                number += 1
            if change[at]:
                events.append(LevelChange(name, LEVELS[int(level[at - 1]) if at
                                                       else int(self._level)],
                                          LEVELS[int(level[at])], int(clock[at])))

        self._transmissions += total
        self._last = self._newest = int(sent[-1])
        self._last_ch = self._newest_ch = int(senders[-1])
        if total > first:
            self._last_interval = int(intervals[-1])
            self._intervals.update(intervals[first:] if first else intervals)
        self._clock = int(clock[-1])
        self._level = LEVELS[int(level[-1])]
