"""The vectorised path of :class:`~mati_monitor.monitor.LoopMonitor`: a whole bag at once.

:func:`observe_many` feeds numpy arrays of messages to a monitor. It works on the monitor's
parts (:mod:`mati_monitor.monitor._parts`) and calls the same elementwise rules
(:mod:`mati_monitor.monitor._rules`) and the same rule objects as the per-message path: the
arrays only find the candidates (a used stamp, an interval reaching the warning threshold or
below ``h_min``, a closed gap, a delay above a limit, a closed transmission out of
round-robin order or of several nodes, a node's count reaching the persistence N); each
candidate event is then classified, counted and latched by the code that
:meth:`~mati_monitor.monitor.LoopMonitor.observe` runs, so a rule is written once.
"""

import numpy as np

from mati_monitor.monitor._arrays import (
    candidate_events,
    commit_transmissions,
    cover_cut,
    latch_ends,
    level_changes,
    released,
)
from mati_monitor.monitor._events import LEVELS, Event
from mati_monitor.monitor._parts import NO_EVENTS
from mati_monitor.monitor._rules import jumps_back, level_code, silence_base, stamp_fault
from mati_monitor.monitor._window import window_limit, window_ops, window_release

__all__ = ['observe_many']

# observe_many: first and largest vectorised block; messages fed one by one after a reset.
_FIRST_BLOCK = 4096
_MAX_BLOCK = 1 << 20
_SCALAR_RUN = 64
_MAX_SCALAR_RUN = 1 << 16
# Node sets are int64 bit sets in the arrays: more node slots go through observe().
_MAX_SLOTS = 62



def observe_many(mon, stamps_ns: np.ndarray, channel_idx: np.ndarray, recv_ns: np.ndarray,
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
        raise ValueError(f'loop {mon.name!r}: observe_many needs three 1-D arrays of one '
                         f'length, found shapes {stamps.shape}, {chans.shape}, '
                         f'{recv.shape}')
    for label, values in (('stamps_ns', stamps), ('channel_idx', chans),
                          ('recv_ns', recv)):
        if values.size and values.dtype.kind not in 'iu':
            raise ValueError(f'loop {mon.name!r}: {label} must be integers, found '
                             f'dtype {values.dtype}')
    if used is not None:
        if mon.buffer.window:
            raise ValueError(f'loop {mon.name!r}: used is not available with a reorder '
                             'window (stamps are used when released, not on arrival)')
        if used.shape != stamps.shape or used.dtype != np.bool_:
            raise ValueError(f'loop {mon.name!r}: used must be a bool array of shape '
                             f'{stamps.shape}')
        used[:] = False
    count = stamps.size
    if not count:
        return NO_EVENTS
    low, high = int(chans.min()), int(chans.max())
    if low < 0:
        raise IndexError(f'loop {mon.name!r}: channel index {low} < 0')
    if high >= len(mon.chans):
        raise IndexError(f'loop {mon.name!r}: channel index {high} out of range '
                         f'({len(mon.chans)} channels)')
    events: list = []
    if len(mon.nodes) > _MAX_SLOTS or mon.intervals.cover.delays:
        # Delays judged against the certificates need each transmission's receive times,
        # which the arrays do not carry: the per-message path (exact, slower).
        _observe_each(mon, stamps, chans, recv, events, used)
        return tuple(events) if events else NO_EVENTS
    stamps = stamps.astype(np.int64, copy=False)
    chans = chans.astype(np.intp, copy=False)
    recv = recv.astype(np.int64, copy=False)
    start, block, run = 0, _FIRST_BLOCK, _SCALAR_RUN
    while start < count:
        stop = min(count, start + block)
        done, reset = _observe_block(mon, stamps[start:stop], chans[start:stop],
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
        _observe_each(mon, stamps[start:stop], chans[start:stop], recv[start:stop], events,
                           None if used is None else used[start:stop])
        start = stop
        block = _FIRST_BLOCK
    return tuple(events) if events else NO_EVENTS

def _observe_each(mon, stamps: np.ndarray, chans: np.ndarray, recv: np.ndarray,
                  events: list, used: np.ndarray | None) -> None:
    """Feed messages one by one to :meth:`observe` (marking ``used`` by the count)."""
    observe = mon.observe
    for number, (stamp, chan, when) in enumerate(
            zip(stamps.tolist(), chans.tolist(), recv.tolist(), strict=True)):
        before = mon.seq.transmissions
        out = observe(stamp, chan, when)
        if out:
            events.extend(out)
        if used is not None and mon.seq.transmissions != before:
            used[number] = True

def _count(mon, chans: np.ndarray, masks: tuple) -> None:
    """Add the per-channel counts of a block: messages, zero / future / stale stamps,
    duplicates (``masks`` in that order after the messages; None for none)."""
    size = len(mon.chans)
    totals = [np.bincount(chans, minlength=size).tolist()]
    for mask in masks:
        totals.append((0,) * size if mask is None
                      else np.bincount(chans[mask], minlength=size).tolist())
    messages, zeros, future, stale, dups = totals
    for number, chan in enumerate(mon.chans):
        chan.messages += messages[number]
        chan.zero_stamps += zeros[number]
        chan.future_stamps += future[number]
        chan.stale_stamps += stale[number]
        chan.duplicates += dups[number]
    mon.stamps.zero += sum(zeros)
    mon.stamps.future += sum(future)
    mon.stamps.stale += sum(stale)
    mon.stamps.duplicates += sum(dups)

def _observe_block(mon, stamps: np.ndarray, chans: np.ndarray, recv: np.ndarray,
                   events: list, used: np.ndarray | None) -> tuple[int, bool]:
    """Vectorised :meth:`observe` of a block up to its first reset.

    Returns how many messages were consumed and whether a time reset stopped it: all,
    those before the first message that jumps back by the reset threshold (that message
    is not consumed), those before the message that starts measuring, or (with a reorder
    window) those before a message the vectorised buffer cannot take (see
    ``window_limit``; reported like a reset). "No earlier stamp" is 0 in the arrays
    below: every stamp that counts is > 0.
    """
    count = stamps.size
    channels = mon.chans
    size = len(channels)
    nonzero = stamps > 0
    future, stale = stamp_fault(stamps, recv, mon.stamps.tolerance)
    faults = bool(future.any() or stale.any())
    if faults:
        future &= nonzero
        stale &= nonzero
        good = nonzero & ~future & ~stale
    else:
        good = nonzero
    all_good = bool(good.all())
    if not mon.stamps.started:
        # Until every channel has spoken the level is WARN at least: observe() runs.
        return 0, True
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
    last = mon.seq.newest
    running = np.maximum.accumulate(merged)
    prior = np.empty(count, dtype=np.int64)
    prior[0] = 0 if last is None else last
    if last is None:
        prior[1:] = running[:-1]
    else:
        np.maximum(running[:-1], last, out=prior[1:])
    # prior - stamp >= threshold > 0 needs prior > stamp > 0: no sentinel case passes.
    reset = jumps_back(prior, stamps, mon.stamps.reset_threshold) & valid
    cut = int(np.argmax(reset)) if reset.any() else count
    if mon.buffer.window and cut:
        cut = window_limit(mon, recv, valid, cut)
    ops = None
    if cut:
        cut, ops = _cover_limit(mon, stamps, chans, recv, valid, prior, cut)
    if not cut:
        return 0, True
    if cut < count:
        stamps, chans, recv, nonzero = stamps[:cut], chans[:cut], recv[:cut], nonzero[:cut]
        duplicate, valid, prior = duplicate[:cut], valid[:cut], prior[:cut]
        if faults:
            future, stale = future[:cut], stale[:cut]

    # Counts and the channels' own statistics.
    _count(mon, chans, (None if all_good else ~nonzero,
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
        mon.delays.last = int(delays[-1])
        top = int(delays.max())
        if mon.delays.max is None or top > mon.delays.max:
            mon.delays.max = top
        mon.delays.sketch.update(np.maximum(delays, 0))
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
    if mon.delays.limits:
        slow = valid & (delay > min(limit for limit, _ in mon.delays.limits))
        if not slow.any():
            slow = None
    if mon.buffer.window:
        if ops is None:
            ops = window_ops(mon, stamps, chans, recv, valid)
        if ops is not None:
            window_release(mon, ops, stamps, chans, slow, delay, events)
        return cut, cut < count
    fresh = stamps > prior
    late = stamps < prior
    shared = stamps == prior
    if not clean:
        fresh &= valid
        late &= valid
        shared &= valid
    mon.stamps.late += int(np.count_nonzero(late))
    if used is not None:
        used[:cut] = fresh
    _release_block(mon, stamps, chans, recv, fresh, shared, slow, delay, events)
    return cut, cut < count

def _cover_limit(mon, stamps: np.ndarray, chans: np.ndarray, recv: np.ndarray,
                 valid: np.ndarray, prior: np.ndarray, cut: int) -> tuple[int, object]:
    """``cut``, or the first message before it that may change the covering certificates.

    With a reorder window, also the buffer's operations of the first ``cut`` messages
    (None when the block is cut shorter: they are computed again for it).
    """
    ops = None
    if mon.buffer.window:
        ops = window_ops(mon, stamps[:cut], chans[:cut], recv[:cut], valid[:cut])
        if ops is None:
            return cut, None
        sent_at = ops.at[ops.op_msg[ops.fresh]]
        sent = ops.op_stamp[ops.fresh]
        joins = np.flatnonzero(ops.shared)
        shared_at = int(ops.at[ops.op_msg[joins[0]]]) if joins.size else None
    else:
        head, base = stamps[:cut], prior[:cut]
        sent_at = np.flatnonzero((head > base) & valid[:cut])
        sent = head[sent_at]
        joins = np.flatnonzero((head == base) & valid[:cut])
        shared_at = int(joins[0]) if joins.size else None
    found = cover_cut(mon, sent_at, sent, shared_at)
    if found is None or found >= cut:
        return cut, ops
    return found, None


def _release_block(mon, stamps: np.ndarray, chans: np.ndarray, recv: np.ndarray,
                   fresh: np.ndarray, shared: np.ndarray, slow: np.ndarray | None,
                   delay: np.ndarray, events: list) -> None:
    """Vectorised :meth:`_release`, closing and level update of a block's messages.

    The transmissions and their candidates come from
    :meth:`~mati_monitor.monitor._arrays.ReleaseChecks.released` over the messages (each
    valid message an operation); each candidate is classified, counted and latched by
    the checks in order, exactly as :meth:`observe` does; the latch ends they leave are
    spread over the messages up to the next candidate, and
    :func:`~mati_monitor.monitor._rules.level_code` gives every level.
    """
    rel = released(mon, stamps, chans, fresh, shared)
    at_fresh, total, sent = rel.at_fresh, rel.total, rel.sent

    # Every candidate message, in order, through the per-message checks.
    ops = np.flatnonzero(rel.flagged).tolist()
    flagged = rel.flagged if slow is None else rel.flagged | slow
    found_at = ops if slow is None else np.flatnonzero(flagged).tolist()
    found, error_ends, warn_ends = candidate_events(mon,
        rel, found_at, ops, ops, slow, None, stamps, delay, chans)

    # The level after each message that can change it (a new transmission or a
    # candidate): the clock and the newest base as left by the transmissions up to it,
    # the latches as left by the candidates up to it.
    base = silence_base(sent, recv if total == stamps.size else recv[at_fresh])
    if total and mon.seq.clock <= base[0] and bool((base[1:] >= base[:-1]).all()):
        clocks = base  # the usual case: the clock follows the transmissions
    else:
        clocks = np.maximum.accumulate(np.maximum(base, mon.seq.clock))
    if not found_at or bool(fresh[found_at].all()):
        active, newest_base, clock = at_fresh, base, clocks  # the usual case
    else:
        active = np.flatnonzero(fresh | flagged)
        # New transmissions up to each message (0: before the first).
        newest_no = np.searchsorted(at_fresh, active, side='right')
        old_base = 0 if mon.seq.newest_base is None else mon.seq.newest_base
        newest_base = np.concatenate(([old_base], base))[newest_no]
        clock = np.concatenate(([mon.seq.clock], clocks))[newest_no]
    if not active.size:
        commit_transmissions(mon, rel)
        return
    error_until, warn_until = latch_ends(stamps.size, found_at, error_ends, warn_ends,
                                         active)
    gap = 0 if clock is newest_base else clock - newest_base
    level = level_code(gap, clock, error_until, warn_until, mon.intervals.mati, mon.intervals.warn)
    level_changes(mon, level, clock, found_at, found,
                        flagged[active] if found_at else None, active, events)

    commit_transmissions(mon, rel)
    if total:
        mon.seq.newest, mon.seq.newest_ch = mon.seq.last, mon.seq.last_ch
        mon.seq.newest_base = int(base[-1])
        mon.seq.clock = int(clocks[-1])
    mon.seq.level = LEVELS[int(level[-1])]
