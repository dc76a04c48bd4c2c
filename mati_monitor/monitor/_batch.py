"""The vectorised path of :class:`~mati_monitor.monitor.LoopMonitor`: a whole bag at once.

:class:`BatchPath` is the part of the monitor that feeds numpy arrays of messages. It works
on the monitor's own state and calls the same rules (:mod:`mati_monitor.monitor._rules`) and
the same per-event checks (:mod:`mati_monitor.monitor._checks`) as the per-message path: the
arrays only find the candidates (a used stamp, an interval reaching the warning threshold or
below ``h_min``, a closed gap, a delay above a limit, a closed transmission out of
round-robin order or of several nodes, a node's count reaching the persistence N); each
candidate event is then classified, counted and latched by the code that
:meth:`~mati_monitor.monitor.LoopMonitor.observe` runs, so a rule is written once.
"""

import numpy as np

from mati_monitor.monitor._arrays import latch_ends
from mati_monitor.monitor._events import LEVELS, Event
from mati_monitor.monitor._rules import jumps_back, level_code, silence_base, stamp_fault
from mati_monitor.monitor._window import WindowPath

__all__ = ['BatchPath']

# Returned when a call produced no event: shared and immutable, so nothing is allocated.
NO_EVENTS: tuple = ()
# observe_many: first and largest vectorised block; messages fed one by one after a reset.
_FIRST_BLOCK = 4096
_MAX_BLOCK = 1 << 20
_SCALAR_RUN = 64
_MAX_SCALAR_RUN = 1 << 16
# Node sets are int64 bit sets in the arrays: more node slots go through observe().
_MAX_SLOTS = 62


class BatchPath(WindowPath):
    """Mixin of :class:`~mati_monitor.monitor.LoopMonitor`: :meth:`observe_many`.

    It holds no state of its own; it reads and updates the monitor's slots and calls its
    ``observe`` and the checks of :class:`~mati_monitor.monitor._checks.Checks`.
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
        :meth:`~mati_monitor.monitor.QuantileSketch.update`; Python objects are
        made only for events. Rejected stamps, the start-up wait, delays, the node sets of
        transmissions and the persistence counts are array operations too. A jump back of
        the clock (a
        :class:`~mati_monitor.monitor.TimeReset`) ends a vectorised block; the messages from
        there on go through :meth:`observe` for a short run before the next block, so densely
        repeated resets cost no more than the per-message path. The state afterwards --
        counts, statistics, quantile sketches, latches, level -- and the events are exactly
        those of calling :meth:`observe` for each message in order. With a reorder window
        the buffer is computed from the arrays too (:mod:`mati_monitor.monitor._window`); a
        block stops before a message where receive times go back or the buffer could reach
        ``reorder_capacity``, which goes through :meth:`observe` like a reset. Loops of more
        than 62 nodes are fed to :meth:`observe` one by one.

        Parameters
        ----------
        stamps_ns : numpy.ndarray of int
            Transmission stamps, as for :meth:`observe`; taken as int64 (stamps plus
            ``error_hold_ns`` must stay below 2**63).
        channel_idx : numpy.ndarray of int
            Channel index of each message.
        recv_ns : numpy.ndarray of int
            Receive times on the stamp clock, non-decreasing.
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
        if len(self._nodes) > _MAX_SLOTS:
            self._observe_each(stamps, chans, recv, events, used)
            return tuple(events) if events else NO_EVENTS
        stamps = stamps.astype(np.int64, copy=False)
        chans = chans.astype(np.intp, copy=False)
        recv = recv.astype(np.int64, copy=False)
        start, block, run = 0, _FIRST_BLOCK, _SCALAR_RUN
        while start < count:
            stop = min(count, start + block)
            done, reset = self._observe_block(stamps[start:stop], chans[start:stop],
                                              recv[start:stop], events,
                                              None if used is None else used[start:stop])
            start += done
            if not reset:  # the whole block, or the messages before the start
                block = min(2 * block, _MAX_BLOCK)
                run = _SCALAR_RUN
                continue
            # A time reset at `start` (or a message the reorder buffer's arrays cannot take):
            # observe() handles it and a short run after it; when they come densely (the
            # block stopped within fewer messages than that run), the run grows so that
            # blocks are not wasted on them.
            run = min(2 * run, _MAX_SCALAR_RUN) if done < run else _SCALAR_RUN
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

    def _count(self, chans: np.ndarray, masks: tuple) -> None:
        """Add the per-channel counts of a block: messages, zero / future / stale stamps,
        duplicates (``masks`` in that order after the messages; None for none)."""
        size = len(self._channels)
        totals = [np.bincount(chans, minlength=size).tolist()]
        for mask in masks:
            totals.append((0,) * size if mask is None
                          else np.bincount(chans[mask], minlength=size).tolist())
        messages, zeros, future, stale, dups = totals
        for number, chan in enumerate(self._channels):
            chan.messages += messages[number]
            chan.zero_stamps += zeros[number]
            chan.future_stamps += future[number]
            chan.stale_stamps += stale[number]
            chan.duplicates += dups[number]
        self._zero_stamps += sum(zeros)
        self._future += sum(future)
        self._stale += sum(stale)
        self._duplicates += sum(dups)

    def _wait_for_channels(self, chans: np.ndarray, good: np.ndarray) -> int:
        """Start-up: mark the channels with a first valid message; where measuring starts.

        Returns the index of the message that completes the set (it starts measuring and
        is processed as a transmission), or the block size if the set stays incomplete.
        """
        firsts = []
        for number, chan in enumerate(self._channels):
            if chan.seen:
                continue
            hits = np.flatnonzero(good & (chans == number))
            firsts.append((int(hits[0]) if hits.size else chans.size, chan))
        begin = max(at for at, _ in firsts)
        for at, chan in firsts:
            if at < begin or (at == begin < chans.size):
                chan.seen = True
                self._unseen -= 1
        if begin < chans.size:
            self._started = True
        return begin

    def _observe_block(self, stamps: np.ndarray, chans: np.ndarray, recv: np.ndarray,
                       events: list, used: np.ndarray | None) -> tuple[int, bool]:
        """Vectorised :meth:`observe` of a block up to its first reset.

        Returns how many messages were consumed and whether a time reset stopped it: all,
        those before the first message that jumps back by the reset threshold (that message
        is not consumed), those before the message that starts measuring, or (with a reorder
        window) those before a message the vectorised buffer cannot take (see
        ``_window_limit``; reported like a reset). "No earlier stamp" is 0 in the arrays
        below: every stamp that counts is > 0.
        """
        count = stamps.size
        channels = self._channels
        size = len(channels)
        nonzero = stamps > 0
        future, stale = stamp_fault(stamps, recv, self._tol)
        faults = bool(future.any() or stale.any())
        if faults:
            future &= nonzero
            stale &= nonzero
            good = nonzero & ~future & ~stale
        else:
            good = nonzero
        all_good = bool(good.all())
        if not self._started:
            begin = self._wait_for_channels(chans, good)
            if begin:
                # Before the start only the counts change.
                self._count(chans[:begin], (~nonzero[:begin], future[:begin] if faults else None,
                                            stale[:begin] if faults else None, None))
                return begin, False
        # Per channel, the running maximum of the earlier valid stamps: what
        # chan.last_stamp holds when each message arrives (it only ever grows).
        picked = None if all_good else np.flatnonzero(good)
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
        if not all_good:
            duplicate &= good  # ... but a zero or rejected stamp
        any_duplicate = bool(duplicate.any())
        clean = all_good and not any_duplicate  # every message is valid
        if clean:
            valid = good
            merged = stamps
        else:
            valid = good & ~duplicate
            merged = np.where(valid, stamps, 0)
        # The running maximum of the earlier valid stamps is the newest stamp (without a
        # window also the last transmission).
        last = self._newest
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
        if self._window and cut:
            cut = self._window_limit(recv, valid, cut)
        if not cut:
            return 0, True
        if cut < count:
            stamps, chans, recv, nonzero = stamps[:cut], chans[:cut], recv[:cut], nonzero[:cut]
            duplicate, valid, prior = duplicate[:cut], valid[:cut], prior[:cut]
            if faults:
                future, stale = future[:cut], stale[:cut]

        # Counts and the channels' own statistics.
        self._count(chans, (None if all_good else ~nonzero,
                            future if faults else None, stale if faults else None,
                            duplicate if any_duplicate else None))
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
        # Delays of the valid messages.
        delay = recv - stamps
        delays = delay if clean else delay[valid]
        if delays.size:
            self._last_delay = int(delays[-1])
            top = int(delays.max())
            if self._max_delay is None or top > self._max_delay:
                self._max_delay = top
            self._delays.update(np.maximum(delays, 0))
            senders = chans if clean else chans[valid]
            for number, chan in enumerate(channels):
                if chan.max_delay is not None and chan.max_delay >= top:
                    continue  # the block's largest delay cannot raise it
                mine = delays if size == 1 else delays[senders == number]
                if mine.size:
                    own = int(mine.max())
                    if chan.max_delay is None or own > chan.max_delay:
                        chan.max_delay = own
        slow = None  # delay candidates
        if self._delay_limits:
            slow = valid & (delay > min(limit for limit, _ in self._delay_limits))
            if not slow.any():
                slow = None
        if self._window:
            self._window_release(stamps, chans, recv, valid, slow, delay, events)
            return cut, cut < count
        fresh = stamps > prior
        late = stamps < prior
        shared = stamps == prior
        if not clean:
            fresh &= valid
            late &= valid
            shared &= valid
        self._late += int(np.count_nonzero(late))
        if used is not None:
            used[:cut] = fresh
        self._release_block(stamps, chans, recv, fresh, shared, slow, delay, events)
        return cut, cut < count

    def _release_block(self, stamps: np.ndarray, chans: np.ndarray, recv: np.ndarray,
                       fresh: np.ndarray, shared: np.ndarray, slow: np.ndarray | None,
                       delay: np.ndarray, events: list) -> None:
        """Vectorised :meth:`_release`, closing and level update of a block's messages.

        The transmissions and their candidates come from
        :meth:`~mati_monitor.monitor._arrays.ReleaseChecks._released` over the messages (each
        valid message an operation); each candidate is classified, counted and latched by
        the checks in order, exactly as :meth:`observe` does; the latch ends they leave are
        spread over the messages up to the next candidate, and
        :func:`~mati_monitor.monitor._rules.level_code` gives every level.
        """
        rel = self._released(stamps, chans, fresh, shared)
        at_fresh, total, sent = rel.at_fresh, rel.total, rel.sent

        # Every candidate message, in order, through the per-message checks.
        ops = np.flatnonzero(rel.flagged).tolist()
        flagged = rel.flagged if slow is None else rel.flagged | slow
        found_at = ops if slow is None else np.flatnonzero(flagged).tolist()
        found, error_ends, warn_ends = self._candidate_events(
            rel, found_at, ops, ops, slow, None, stamps, delay, chans)

        # The level after each message that can change it (a new transmission or a
        # candidate): the clock and the newest base as left by the transmissions up to it,
        # the latches as left by the candidates up to it.
        base = silence_base(sent, recv if total == stamps.size else recv[at_fresh])
        if total and self._clock <= base[0] and bool((base[1:] >= base[:-1]).all()):
            clocks = base  # the usual case: the clock follows the transmissions
        else:
            clocks = np.maximum.accumulate(np.maximum(base, self._clock))
        if not found_at or bool(fresh[found_at].all()):
            active, newest_base, clock = at_fresh, base, clocks  # the usual case
        else:
            active = np.flatnonzero(fresh | flagged)
            # New transmissions up to each message (0: before the first).
            newest_no = np.searchsorted(at_fresh, active, side='right')
            old_base = 0 if self._newest_base is None else self._newest_base
            newest_base = np.concatenate(([old_base], base))[newest_no]
            clock = np.concatenate(([self._clock], clocks))[newest_no]
        if not active.size:
            self._commit_transmissions(rel)
            return
        error_until, warn_until = latch_ends(stamps.size, found_at, error_ends, warn_ends,
                                             active)
        gap = 0 if clock is newest_base else clock - newest_base
        level = level_code(gap, clock, error_until, warn_until, self._mati, self._warn)
        self._level_changes(level, clock, found_at, found,
                            flagged[active] if found_at else None, active, events)

        self._commit_transmissions(rel)
        if total:
            self._newest, self._newest_ch = self._last, self._last_ch
            self._newest_base = int(base[-1])
            self._clock = int(clocks[-1])
        self._level = LEVELS[int(level[-1])]
