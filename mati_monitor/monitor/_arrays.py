"""Array bookkeeping of the vectorised paths: transmissions over released operations.

Messages of one loop with the same stamp are one transmission of the union of their nodes
(see :mod:`mati_monitor.monitor._core`). Node sets are bit sets of node *slots* (a channel's
node position, ``ChannelState.slot``), int64 in the arrays.

:func:`released` and the functions after it are written once for both vectorised paths
(:mod:`mati_monitor.monitor._batch` without a reorder window, over the valid messages, and
:mod:`mati_monitor.monitor._window` with one, over the releases and joins of the buffer):
node sets, round-robin turns, persistence runs, intervals and closed gaps of the released
transmissions, each candidate then classified by the rule objects the per-message path calls
(:mod:`mati_monitor.monitor._parts`), the latches it leaves and the level changes.
"""

import numpy as np

from mati_monitor.monitor._events import LEVELS, LevelChange
from mati_monitor.monitor._rules import out_of_order, persistence_broken, rr_turns

__all__ = ['Released', 'released', 'op_events', 'candidate_events', 'level_changes',
           'commit_transmissions', 'latch_ends', 'node_sets', 'cover_cut']


def node_sets(slot_of: list[int], open_mask: int, open_chans: list[int], chans: np.ndarray,
              fresh: np.ndarray, shared: np.ndarray,
              senders: np.ndarray) -> tuple[np.ndarray, int, list[int], np.ndarray | None]:
    """The node bit set of each new transmission of a block (its stamp's messages joined).

    Parameters
    ----------
    slot_of : list of int
        Node slot of each channel.
    open_mask, open_chans : int, list of int
        The open transmission before the block: its node set (0: none, or closed) and the
        channels that carried it.
    chans : numpy.ndarray of int
        Channel of each message of the block.
    fresh, shared : numpy.ndarray of bool
        Per message: a new transmission; a valid message with the stamp of the last one.
    senders : numpy.ndarray of int
        Channel of each new transmission (``chans[fresh]``).

    Returns
    -------
    masks : numpy.ndarray of int64
        The node set of each new transmission.
    open_mask, open_chans : int, list of int
        The open transmission from before, with the messages of the block that join it.
    number : numpy.ndarray of int or None
        Each message's transmission number in the block (-1: the open one from before);
        None when no message is shared (every set is its sender's node).
    """
    slots = np.array(slot_of, dtype=np.int64)
    masks = np.left_shift(1, slots[senders])
    if not shared.any():
        return masks, open_mask, open_chans, None
    number = np.cumsum(fresh) - 1
    if not open_mask:
        shared = shared & (number >= 0)  # the last transmission is closed: not joined
    joined = np.flatnonzero(fresh | shared)
    tx = number[joined]
    starts = np.flatnonzero(np.diff(tx)) + 1
    starts = np.concatenate(([0], starts)) if tx.size else starts
    sets = np.bitwise_or.reduceat(np.left_shift(1, slots[chans[joined]]), starts)
    owners = tx[starts]
    if owners.size and owners[0] < 0:
        open_mask |= int(sets[0])
        open_chans = open_chans + chans[joined[tx < 0]].tolist()
        sets, owners = sets[1:], owners[1:]
    masks[owners] = sets
    return masks, open_mask, open_chans, number


def cover_cut(mon, sent_at: np.ndarray, sent: np.ndarray, shared_at: int | None) -> int | None:
    """The first message of a block that may change the covering certificates, or None.

    A vectorised block holds one covering set (:class:`~mati_monitor.monitor._parts.Cover`)
    with its MATI and warning band; the caller ends the block before this message and
    feeds it to ``observe``, which judges it. ``sent_at`` and ``sent`` are the message and
    the stamp of each new transmission, ``shared_at`` the first message that joins a
    transmission (None: none). A change needs an interval outside ``[lo, hi]``, a merge
    when not every covering certificate covers merges, or the end of a reported gap
    (a new segment); the test may stop a block early, never late.
    """
    cover = mon.intervals.cover
    found = []
    partial = cover.cur != cover.all  # a violation (a new segment) changes the set
    if not cover.merges:   # a merge narrows the set or is a violation: observe() judges it
        if shared_at is not None:
            found.append(shared_at)
        open_mask = mon.seq.tx_mask
        if open_mask & (open_mask - 1) and sent.size:
            found.append(int(sent_at[0]))  # it closes a merged transmission
    if sent.size:
        last = mon.seq.last
        if mon.intervals.gap_pending and partial:
            found.append(int(sent_at[0]))
        before = np.empty(sent.size, dtype=np.int64)
        before[0] = sent[0] if last is None else last
        before[1:] = sent[:-1]
        step = sent - before
        if partial:
            out = (step < cover.lo) | (step > cover.hi)
        else:
            # Outside every certificate (above the largest MATI, below the smallest h_min)
            # is a violation that leaves the full set as it is.
            out = ((step < cover.lo) & (step >= cover.floor)) | \
                ((step > cover.hi) & (step <= cover.mati))
        if last is None:
            out[0] = False
        if out.any():
            found.append(int(sent_at[int(np.argmax(out))]))
    return min(found) if found else None


class Released:
    """The transmissions of a block's released operations, and their candidate events.

    An *operation* is a valid message without a reorder window, a release or a join of the
    buffer with one: ``fresh`` starts a new transmission, ``shared`` joins the last one.
    Built by :func:`released`; plain arrays, read by the checks.
    """

    __slots__ = ('op_stamp', 'op_chan', 'fresh', 'shared', 'at_fresh', 'total', 'sent',
                 'senders', 'masks', 'open_mask', 'open_chans', 'open_stamp', 'number',
                 'had_open', 'closed_masks', 'closed_at', 'closures', 'rr_cand', 'rr_prev',
                 'rr_end', 'since', 'broke_at', 'last_ch', 'before', 'intervals', 'first',
                 'closing', 'flagged')

    def stamp_and_first(self, closed: int) -> tuple[int, int]:
        """The stamp and the first channel of a closed transmission."""
        if self.had_open and closed == 0:
            return self.open_stamp, self.open_chans[0]
        own = closed - self.had_open
        return int(self.sent[own]), int(self.senders[own])

    def channels_of(self, closed: int) -> list[int]:
        """The channels that carried a closed transmission, in arrival order."""
        if self.had_open and closed == 0:
            return self.open_chans
        own = closed - self.had_open
        if self.number is None:
            return [int(self.senders[own])]
        return self.op_chan[(self.number == own) & (self.fresh | self.shared)].tolist()



def released(mon, op_stamp: np.ndarray, op_chan: np.ndarray, fresh: np.ndarray,
              shared: np.ndarray) -> Released:
    """The transmissions of the operations and the candidate operations (``flagged``).

    Updates the state the candidates do not depend on: the longest run without a node,
    the nodes sent, the gaps to close (``_gap_pending``).
    """
    rel = Released()
    rel.op_stamp, rel.op_chan, rel.fresh, rel.shared = op_stamp, op_chan, fresh, shared
    rel.at_fresh = at_fresh = np.flatnonzero(fresh)
    rel.total = total = at_fresh.size
    if total == op_stamp.size:  # the usual case: no gathers
        sent, senders = op_stamp, op_chan
    else:
        sent, senders = op_stamp[at_fresh], op_chan[at_fresh]
    rel.sent, rel.senders = sent, senders
    masks, open_mask, open_chans, number = node_sets(
        [chan.slot for chan in mon.chans], mon.seq.tx_mask, mon.seq.tx_chans, op_chan,
        fresh, shared, senders)
    rel.masks, rel.open_mask, rel.open_chans, rel.number = masks, open_mask, open_chans, number
    # Closed transmissions: the open one (if any) and each new one but the last, each
    # closed by the next new transmission.
    rel.had_open = had_open = bool(open_mask) and total > 0
    if total:
        closed_masks = np.concatenate(([open_mask], masks[:-1])) if had_open else masks[:-1]
        closed_at = at_fresh if had_open else at_fresh[1:]
    else:
        closed_masks = closed_at = np.zeros(0, dtype=np.int64)
    rel.closed_masks, rel.closed_at = closed_masks, closed_at
    rel.closures = closures = closed_masks.size
    rel.open_stamp = mon.seq.last

    # Round robin over the closed transmissions; the candidates are the broken ones and
    # those of several nodes (checked by rr_turns in order).
    rr_cand, rr_prev, rr_end = None, None, mon.order.pos
    if mon.order.rr is not None and closures:
        single = (closed_masks & (closed_masks - 1)) == 0
        pos = np.log2(closed_masks).astype(np.intp)  # exact for the single nodes
        reached = pos.copy()
        for closed in np.flatnonzero(~single).tolist():
            prev = mon.order.pos if not closed else int(reached[closed - 1])
            reached[closed] = rr_turns(prev, int(closed_masks[closed]), mon.order.next)[3]
        rr_prev = np.empty(closures, dtype=np.intp)
        rr_prev[0] = -1 if mon.order.pos is None else mon.order.pos
        rr_prev[1:] = reached[:-1]
        broken, _ = out_of_order(pos, np.maximum(rr_prev, 0),
                                 np.array(mon.order.next, dtype=np.intp))
        rr_cand = (broken & (rr_prev >= 0) & single) | ~single
        rr_end = int(reached[-1])
    rel.rr_cand, rel.rr_prev, rel.rr_end = rr_cand, rr_prev, rr_end

    # Persistence counts over the closed transmissions: per node slot, the runs of
    # transmissions without it between its own (the first from its count so far, the
    # last one still open); a run of N or more breaks persistence N at its N-th.
    rule = mon.persistence
    since = rule.since if rule.since is not None or not total else [0] * len(mon.nodes)
    broke = []
    if closures:
        for slot in range(len(since) if len(since) > 1 else 0):  # one node: runs of 0
            sent_at = np.flatnonzero(closed_masks & (1 << slot))
            previous = np.concatenate(([-1 - since[slot]], sent_at))
            runs = np.concatenate((sent_at, [closures])) - previous - 1
            mon.persistence.max_run = max(mon.persistence.max_run, int(runs.max()))
            since[slot] = int(runs[-1])
            if mon.persistence.n is not None:
                # A run of N or more reaches N once, N transmissions after its start
                # (before this block: reported already).
                reaches = persistence_broken(np.minimum(runs, rule.n), rule.n)
                broke += [(start + rule.n, slot) for start in previous[reaches].tolist()
                          if start + rule.n >= 0]
        if mon.persistence.sent_nodes != (1 << len(since)) - 1:
            mon.persistence.sent_nodes |= int(np.bitwise_or.reduce(closed_masks))
        broke.sort()
    rel.since = since

    # Intervals of the new transmissions.
    last = mon.seq.last
    rel.last_ch = mon.seq.last_ch
    before = np.empty(total, dtype=np.int64)
    if total:
        before[0] = sent[0] if last is None else last  # no interval yet: a 0 that counts not
        before[1:] = sent[:-1]
    intervals = sent - before
    rel.first = first = 0 if last is not None else 1  # index of the first real interval
    # The block holds no change of the covering certificates (cover_cut): the candidates
    # are near misses, violations (above the MATI, below every h_min) and closed gaps.
    cover = mon.intervals.cover
    candidate = intervals >= cover.warn
    if cover.lo:
        candidate |= intervals < cover.lo
    if first and total:
        candidate[0] = False
    rel.before, rel.intervals = before, intervals
    # Gaps already reported as silences: the transmission after each pending stamp. A
    # silence is reported for the newest stamp, which with a window may still be
    # buffered: search from the first real interval on.
    closing = None
    pending = mon.intervals.gap_pending
    floor = first
    while pending:
        where = floor + int(np.searchsorted(before[floor:], pending[0]))
        if where >= total or before[where] != pending[0]:
            break
        if closing is None:
            closing = np.zeros(total, dtype=bool)
        closing[where] = True
        pending.popleft()
        floor = where + 1
    if closing is not None:
        candidate |= closing
    rel.closing = closing

    # The candidate operations.
    flagged = np.zeros(op_stamp.size, dtype=bool)
    flagged[at_fresh[candidate]] = True
    if rr_cand is not None:
        flagged[closed_at[rr_cand]] = True
    broke_at = {}
    for closed, slot in broke:
        broke_at.setdefault(closed, []).append(slot)
        flagged[closed_at[closed]] = True
    rel.broke_at, rel.flagged = broke_at, flagged
    return rel

def op_events(mon, rel: Released, op: int, out: list) -> list:
    """The events of candidate operation ``op`` (a new transmission), as ``_release``:
    the round-robin and persistence checks of the transmission it closes, its interval."""
    channels = mon.chans
    own = int(np.searchsorted(rel.at_fresh, op))  # its number among the new
    stamp = int(rel.op_stamp[op])
    chan = channels[int(rel.op_chan[op])]
    closed = own - 1 + rel.had_open
    if closed >= 0:
        closed_stamp, closed_first = rel.stamp_and_first(closed)
        if rel.rr_cand is not None and rel.rr_cand[closed]:
            mon.order.pos = None if rel.rr_prev[closed] < 0 else int(rel.rr_prev[closed])
            out = mon.order.check(closed_stamp, int(rel.closed_masks[closed]),
                                  rel.channels_of(closed), mon.chans, out)
        for slot in rel.broke_at.get(closed, ()):
            out.append(mon.persistence.event(closed_stamp, slot,
                                               channels[closed_first].name))
    if own >= rel.first:
        prev = channels[int(rel.senders[own - 1]) if own else rel.last_ch]
        interval = int(rel.intervals[own])
        before = int(rel.before[own])
        event = mon.intervals.judge(stamp, before, interval, chan.name, prev.name,
                                    rel.closing is not None and bool(rel.closing[own]))
        if event is not None:
            out.append(event)
    return out

def candidate_events(mon, rel: Released, found_at: list[int], ops: list[int],
                      op_msg: list[int], slow: np.ndarray | None,
                      where: np.ndarray | None, stamps: np.ndarray, delay: np.ndarray,
                      chans: np.ndarray) -> tuple[list, list[int], list[int]]:
    """Every candidate message, in order, through the per-message checks.

    ``found_at`` are the candidate messages (indices into ``slow``), ``ops`` the
    candidate operations and ``op_msg`` the message of each (sorted); ``where`` maps a
    message to its index in the block arrays (None: the same). Returns the events of
    each candidate message and the error and warn latch ends before the first and after
    each one.
    """
    channels = mon.chans
    found, error_ends, warn_ends = [], [mon.latches.error_until], [mon.latches.warn_until]
    next_op, op_count = 0, len(ops)
    for msg in found_at:
        out = []
        if slow is not None and slow[msg]:
            at = msg if where is None else int(where[msg])
            out = mon.delays.events(int(stamps[at]), int(delay[at]),
                                     channels[int(chans[at])].name, out)
        while next_op < op_count and op_msg[next_op] == msg:
            out = op_events(mon, rel, ops[next_op], out)
            next_op += 1
        found.append(out)
        error_ends.append(mon.latches.error_until)
        warn_ends.append(mon.latches.warn_until)
    mon.order.pos = rel.rr_end
    return found, error_ends, warn_ends

def level_changes(mon, level: np.ndarray, clock: np.ndarray, found_at: list[int],
                   found: list, marked: np.ndarray | None, active: np.ndarray | None,
                   events: list) -> None:
    """Add, in the order of observe(), each message's own events, then its level change.

    ``level`` and ``clock`` are those after each message of ``active`` (indices into the
    messages of ``found_at``; None: all); ``marked`` whether each is a candidate (None
    when none is).
    """
    change = np.empty(level.size, dtype=bool)
    change[0] = level[0] != int(mon.seq.level)
    np.not_equal(level[1:], level[:-1], out=change[1:])
    name = mon.name
    number_found, count = 0, len(found_at)
    for where in np.flatnonzero(change if marked is None else change | marked).tolist():
        at = where if active is None else int(active[where])
        if number_found < count and found_at[number_found] == at:
            events.extend(found[number_found])
            number_found += 1
        if change[where]:
            events.append(LevelChange(name, LEVELS[int(level[where - 1]) if where
                                                   else int(mon.seq.level)],
                                      LEVELS[int(level[where])], int(clock[where])))

def commit_transmissions(mon, rel: Released) -> None:
    """The transmission state observe() leaves after the operations."""
    total = rel.total
    if not total:
        mon.seq.tx_mask, mon.seq.tx_chans = rel.open_mask, rel.open_chans
        return
    mon.seq.transmissions += total
    mon.seq.last = int(rel.sent[-1])
    mon.seq.last_ch = int(rel.senders[-1])
    mon.persistence.since = rel.since
    mon.seq.tx_mask = int(rel.masks[-1])
    mon.seq.tx_chans = rel.channels_of(rel.closures) if rel.number is not None \
        else [int(rel.senders[-1])]
    if total > rel.first:
        intervals = rel.intervals
        mon.intervals.last = int(intervals[-1])
        mon.intervals.sketch.update(intervals[rel.first:] if rel.first else intervals)


def latch_ends(size: int, found_at: list[int], error_ends: list[int], warn_ends: list[int],
               active: np.ndarray | None) -> tuple:
    """The error and warn latch ends after each message of ``active`` (None: all ``size``).

    ``error_ends`` and ``warn_ends`` are those before the first candidate of ``found_at``
    and after each one (from :func:`candidate_events`).
    """
    if not found_at:
        return error_ends[0], warn_ends[0]
    marks = np.zeros(size, dtype=np.intp)
    marks[found_at] = np.arange(1, len(found_at) + 1)
    latest = np.maximum.accumulate(marks)
    if active is not None:
        latest = latest[active]
    return (np.array(error_ends, dtype=np.int64)[latest],
            np.array(warn_ends, dtype=np.int64)[latest])
