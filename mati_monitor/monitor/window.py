"""The vectorised reorder buffer of :class:`~mati_monitor.monitor.LoopMonitor`.

With a reorder window ``W > 0`` the per-message path (``observe``) holds each new stamp in a
heap until its arrival expires (receive time + ``W``); an expiry releases every buffered
stamp up to the watermark, the largest expired stamp (see the module docstring of
:mod:`mati_monitor.monitor.core`, "Merging"). :class:`WindowPath` computes the same from
arrays for a block of messages whose receive times are non-decreasing and whose buffer can
never reach ``reorder_capacity`` (the caller cuts the block before a message where either
might fail, see :meth:`WindowPath._window_limit`, and feeds that one to ``observe``):

- the watermark seen by valid message ``i`` is ``L_i = max(watermark, s_j : j expired by
  r_i)`` over the arrivals left from before and ALL earlier valid messages of the block (a
  message that was not buffered has ``s_j <= L_j <= L_i``, so it does not change the
  maximum); the arrivals are sorted by expiry, so "expired by ``r_i``" is a prefix
  (``searchsorted``);
- message ``i`` is late if ``s_i < L_i``, joins the last transmission if ``s_i == L_i``,
  else it is buffered; a buffered stamp ``s`` is released at the first valid message with
  ``L_i >= s`` (``L`` is non-decreasing), in heap order (stamp, arrival number), the first
  of equal stamps a transmission and the others joining it;
- these releases and joins, in the order ``observe`` makes them, are the *operations* of the
  block; the transmissions, node sets, round-robin and persistence checks, intervals and
  closed gaps are computed over them as the window-less path does over messages, and each
  candidate is classified by the shared checks; the level after each message comes from the
  newest buffered stamp (the loop's clock follows arrivals, not releases) and the latches
  left by the candidates up to it.

What is still buffered at the end of a block is left in the heap, the arrival queue and the
watermark exactly as ``observe`` would leave it.
"""

import heapq
from collections import deque

import numpy as np

from mati_monitor.monitor.arrays import node_sets
from mati_monitor.monitor.events import LEVELS, LevelChange
from mati_monitor.monitor.rules import (
    NEVER,
    level_code,
    out_of_order,
    persistence_broken,
    rr_turns,
    silence_base,
)

__all__ = ['WindowPath']


class WindowPath:
    """Mixin of :class:`~mati_monitor.monitor.LoopMonitor`: a block through the reorder buffer.

    It holds no state of its own; it reads and updates the monitor's slots.
    """

    __slots__ = ()

    def _window_limit(self, recv: np.ndarray, valid: np.ndarray, cut: int) -> int:
        """How many messages of the block the vectorised buffer handles exactly.

        It stops before the first valid message whose receive time is below an earlier
        expiry minus ``W`` (the arrival queue would not stay sorted) or at which the buffer
        could exceed ``reorder_capacity`` (bounded by the arrivals not yet expired, taken
        or not); 0 when the queue left from before is not sorted.
        """
        window = self._window
        at = np.flatnonzero(valid[:cut])
        expiry = recv[at] + window
        old = np.array([entry[0] for entry in self._arrivals], dtype=np.int64)
        expiries = np.concatenate((old, expiry)) if old.size else expiry
        if expiries.size < 2:
            return cut
        down = np.flatnonzero(expiries[1:] < expiries[:-1])
        if down.size:
            first = int(down[0]) + 1 - old.size
            if first <= 0:
                return 0
            cut = int(at[first])
            at, expiries = at[:first], expiries[:first + old.size]
        if at.size:
            expired = np.searchsorted(expiries, expiries[old.size:] - window, side='right')
            held = np.arange(old.size, old.size + at.size) - expired + 1
            over = np.flatnonzero(held > self._capacity)
            if over.size:
                cut = int(at[int(over[0])])
        return cut

    def _window_release(self, stamps: np.ndarray, chans: np.ndarray, recv: np.ndarray,
                        valid: np.ndarray, slow: np.ndarray | None, delay: np.ndarray,
                        events: list) -> None:
        """The reorder buffer, transmissions, checks and levels of a block's messages."""
        window = self._window
        channels = self._channels
        at = np.flatnonzero(valid)
        size = at.size
        if not size:
            return
        s, r, c = stamps[at], recv[at], chans[at]
        # The arrival queue: what is left from before, then every valid message.
        old = list(self._arrivals)
        n_old = len(old)
        old_expiry = np.array([entry[0] for entry in old], dtype=np.int64)
        old_stamp = np.array([entry[1] for entry in old], dtype=np.int64)
        expiries = np.concatenate((old_expiry, r + window))
        queued = np.concatenate((old_stamp, s))
        top = np.maximum.accumulate(queued)
        expired = np.searchsorted(expiries, r, side='right')  # < own position: W > 0
        mark0 = self._watermark
        marks = np.where(expired > 0, np.maximum(top[np.maximum(expired - 1, 0)], mark0),
                         mark0)
        push = s > marks
        late = s < marks
        merge = (s == marks) & (marks > 0)
        self._late += int(np.count_nonzero(late))

        # Buffered stamps (from before, in arrival order, then this block's) and the message
        # releasing each. The release order is that of (stamp, arrival number): a stamp is
        # released at the first message whose watermark reaches it, so later messages
        # release larger stamps, and one message releases in heap order.
        heap = sorted(self._heap, key=lambda entry: entry[1])
        pushed = np.flatnonzero(push)
        seq0 = self._seq
        buf_stamp = np.concatenate((np.array([e[0] for e in heap], dtype=np.int64),
                                    s[pushed]))
        buf_seq = np.concatenate((np.array([e[1] for e in heap], dtype=np.int64),
                                  seq0 + np.arange(pushed.size, dtype=np.int64)))
        buf_chan = np.concatenate((np.array([e[2] for e in heap], dtype=np.int64),
                                   c[pushed].astype(np.int64)))
        if buf_stamp.size > 1 and not bool((buf_stamp[1:] >= buf_stamp[:-1]).all()):
            order = np.argsort(buf_stamp, kind='stable')  # ties stay in arrival order
            buf_stamp, buf_seq, buf_chan = buf_stamp[order], buf_seq[order], buf_chan[order]
        released_at = np.searchsorted(marks, buf_stamp, side='left')
        done = int(np.searchsorted(released_at, size))  # released in this block
        rest = list(zip(buf_stamp[done:].tolist(), buf_seq[done:].tolist(),
                        buf_chan[done:].tolist(), strict=True))
        heapq.heapify(rest)

        # Operations in observe's order: per message its releases, then its own join.
        joins = np.flatnonzero(merge)
        op_stamp, op_chan = buf_stamp[:done], buf_chan[:done].astype(np.intp)
        op_msg = released_at[:done]
        release = np.ones(done, dtype=bool)
        if joins.size:
            # Each join goes after the releases of its own message and those before.
            spot = np.arange(joins.size) + np.searchsorted(op_msg, joins, side='right')
            slots = done + joins.size
            release = np.ones(slots, dtype=bool)
            release[spot] = False
            rel_spot = np.flatnonzero(release)
            merged = np.empty(slots, dtype=np.int64)
            merged[rel_spot], merged[spot] = op_stamp, s[joins]
            op_stamp = merged
            merged = np.empty(slots, dtype=np.intp)
            merged[rel_spot], merged[spot] = op_chan, c[joins]
            op_chan = merged
            merged = np.empty(slots, dtype=np.int64)
            merged[rel_spot], merged[spot] = op_msg, joins
            op_msg = merged
        rel = np.flatnonzero(release)
        prev_rel = np.empty(rel.size, dtype=np.int64)
        if rel.size:
            prev_rel[0] = 0 if self._last is None else self._last
            prev_rel[1:] = op_stamp[rel[:-1]]
        fresh = np.zeros(op_msg.size, dtype=bool)
        fresh[rel[op_stamp[rel] > prev_rel]] = True
        shared = ~fresh

        # ---- transmissions over the operations (as the window-less block over messages)
        at_fresh = np.flatnonzero(fresh)
        total = at_fresh.size
        sent, senders = op_stamp[at_fresh], op_chan[at_fresh]
        masks, open_mask, open_chans, number = node_sets(
            [chan.slot for chan in channels], self._tx_mask, self._tx_chans, op_chan, fresh,
            shared, senders)
        had_open = bool(open_mask) and total > 0
        if total:
            closed_masks = np.concatenate(([open_mask], masks[:-1])) if had_open else masks[:-1]
            closed_at = at_fresh if had_open else at_fresh[1:]
        else:
            closed_masks = closed_at = np.zeros(0, dtype=np.int64)
        closures = closed_masks.size
        open_stamp = self._last

        def stamp_and_first(closed: int) -> tuple[int, int]:
            if had_open and closed == 0:
                return open_stamp, open_chans[0]
            own = closed - had_open
            return int(sent[own]), int(senders[own])

        def channels_of(closed: int) -> list[int]:
            if had_open and closed == 0:
                return open_chans
            own = closed - had_open
            if number is None:
                return [int(senders[own])]
            return op_chan[(number == own) & (fresh | shared)].tolist()

        rr_cand, rr_prev, rr_end = None, None, self._rr_pos
        if self._rr is not None and closures:
            single = (closed_masks & (closed_masks - 1)) == 0
            pos = np.log2(closed_masks).astype(np.intp)
            reached = pos.copy()
            for closed in np.flatnonzero(~single).tolist():
                prev = self._rr_pos if not closed else int(reached[closed - 1])
                reached[closed] = rr_turns(prev, int(closed_masks[closed]), self._rr_next)[3]
            rr_prev = np.empty(closures, dtype=np.intp)
            rr_prev[0] = -1 if self._rr_pos is None else self._rr_pos
            rr_prev[1:] = reached[:-1]
            broken, _ = out_of_order(pos, np.maximum(rr_prev, 0),
                                     np.array(self._rr_next, dtype=np.intp))
            rr_cand = (broken & (rr_prev >= 0) & single) | ~single
            rr_end = int(reached[-1])
        since = self._since if self._since is not None or not total else [0] * len(self._nodes)
        broke = []
        if closures:
            for slot in range(len(since) if len(since) > 1 else 0):
                sent_at = np.flatnonzero(closed_masks & (1 << slot))
                previous = np.concatenate(([-1 - since[slot]], sent_at))
                runs = np.concatenate((sent_at, [closures])) - previous - 1
                self._max_run = max(self._max_run, int(runs.max()))
                since[slot] = int(runs[-1])
                if self._pn is not None:
                    reaches = persistence_broken(np.minimum(runs, self._pn), self._pn)
                    broke += [(start + self._pn, slot) for start in previous[reaches].tolist()
                              if start + self._pn >= 0]
            if self._sent_nodes != (1 << len(since)) - 1:
                self._sent_nodes |= int(np.bitwise_or.reduce(closed_masks))
            broke.sort()

        last, last_ch = self._last, self._last_ch
        before = np.empty(total, dtype=np.int64)
        if total:
            before[0] = sent[0] if last is None else last
            before[1:] = sent[:-1]
        intervals = sent - before
        first = 0 if last is not None else 1
        candidate = intervals >= self._warn
        if self._h_min is not None:
            candidate |= intervals < self._h_min
        if first and total:
            candidate[0] = False
        closing = None
        pending = self._gap_pending
        floor = first
        while pending:
            # A silence is reported for the newest stamp, which may still be buffered:
            # search from the first real interval on.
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

        flagged = np.zeros(op_msg.size, dtype=bool)
        flagged[at_fresh[candidate]] = True
        if rr_cand is not None:
            flagged[closed_at[rr_cand]] = True
        broke_at = {}
        for closed, slot in broke:
            broke_at.setdefault(closed, []).append(slot)
            flagged[closed_at[closed]] = True

        # ---- candidates, message by message: its delay events, then its operations
        slow_v = None if slow is None else slow[at]
        op_flag = np.flatnonzero(flagged)
        msg_flag = np.zeros(size, dtype=bool)
        msg_flag[op_msg[op_flag]] = True
        if slow_v is not None:
            msg_flag |= slow_v
        found_at = np.flatnonzero(msg_flag).tolist()
        op_flag = op_flag.tolist()
        op_msg_flag = op_msg[op_flag].tolist()
        error_start, warn_start = self._error_until, self._warn_until
        found, error_ends, warn_ends = [], [], []
        next_op = 0
        for msg in found_at:
            out = []
            if slow_v is not None and slow_v[msg]:
                where = int(at[msg])
                out = self._delay_events(int(stamps[where]), int(delay[where]),
                                         channels[int(c[msg])].name, out)
            while next_op < len(op_flag) and op_msg_flag[next_op] == msg:
                op = op_flag[next_op]
                next_op += 1
                own = int(np.searchsorted(at_fresh, op))
                stamp = int(op_stamp[op])
                chan = channels[int(op_chan[op])]
                closed = own - 1 + had_open
                if closed >= 0:
                    closed_stamp, closed_first = stamp_and_first(closed)
                    if rr_cand is not None and rr_cand[closed]:
                        self._rr_pos = None if rr_prev[closed] < 0 else int(rr_prev[closed])
                        out = self._rr_check(closed_stamp, int(closed_masks[closed]),
                                             channels_of(closed), out)
                    for slot in broke_at.get(closed, ()):
                        out.append(self._persistence_event(
                            closed_stamp, slot, channels[closed_first].name))
                if own >= first:
                    prev = channels[int(senders[own - 1]) if own else last_ch]
                    interval = int(intervals[own])
                    event = self._interval_event(
                        stamp, int(before[own]), interval, chan.name, prev.name,
                        closing is not None and bool(closing[own]))
                    if event is not None:
                        out.append(event)
                    event = self._short_event(stamp, int(before[own]), interval, chan.name)
                    if event is not None:
                        out.append(event)
            found.append(out)
            error_ends.append(self._error_until)
            warn_ends.append(self._warn_until)
        self._rr_pos = rr_end

        # ---- levels after each valid message: the newest buffered stamp and the clock
        # follow the arrivals; the latches the candidates up to it.
        newest0 = 0 if self._newest is None else self._newest
        pushed_top = np.maximum.accumulate(np.where(push, s, 0))
        prior_top = np.empty(size, dtype=np.int64)
        prior_top[0] = newest0
        np.maximum(pushed_top[:-1], newest0, out=prior_top[1:])
        newmax = push & (s > prior_top)
        base = silence_base(s, r)
        latest = np.maximum.accumulate(np.where(newmax, np.arange(size), -1))
        base0 = NEVER if self._newest_base is None else self._newest_base
        newest_base = np.where(latest >= 0, base[np.maximum(latest, 0)], base0)
        clock = np.maximum(np.maximum.accumulate(np.where(push, newest_base, NEVER)),
                           self._clock)
        if found_at:
            flags = np.zeros(size, dtype=np.intp)
            flags[found_at] = np.arange(1, len(found_at) + 1)
            upto = np.maximum.accumulate(flags)
            error_until = np.array([error_start, *error_ends], dtype=np.int64)[upto]
            warn_until = np.array([warn_start, *warn_ends], dtype=np.int64)[upto]
        else:
            error_until, warn_until = error_start, warn_start
        level = level_code(clock - newest_base, clock, error_until, warn_until, self._mati,
                           self._warn)
        change = np.empty(size, dtype=bool)
        change[0] = level[0] != int(self._level)
        np.not_equal(level[1:], level[:-1], out=change[1:])
        name = self.name
        number_found, count = 0, len(found_at)
        marked = change if not count else change | msg_flag
        for where in np.flatnonzero(marked).tolist():
            if number_found < count and found_at[number_found] == where:
                events.extend(found[number_found])
                number_found += 1
            if change[where]:
                events.append(LevelChange(name, LEVELS[int(level[where - 1]) if where
                                                       else int(self._level)],
                                          LEVELS[int(level[where])], int(clock[where])))

        # ---- the state observe() leaves
        if total:
            self._transmissions += total
            self._last = int(sent[-1])
            self._last_ch = int(senders[-1])
            self._since = since
            self._tx_mask = int(masks[-1])
            self._tx_chans = channels_of(closures) if number is not None \
                else [int(senders[-1])]
            if total > first:
                self._last_interval = int(intervals[-1])
                self._intervals.update(intervals[first:] if first else intervals)
        else:
            self._tx_mask, self._tx_chans = open_mask, open_chans
        if newmax.any():
            top_at = int(latest[-1])
            self._newest = int(s[top_at])
            self._newest_ch = int(c[top_at])
            self._newest_base = int(base[top_at])
        self._clock = int(clock[-1])
        self._level = LEVELS[int(level[-1])]
        gone = int(expired[-1])
        if gone:
            self._watermark = max(mark0, int(top[gone - 1]))
        left = np.arange(gone, n_old + size)
        left = left[(left < n_old) | push[np.maximum(left - n_old, 0)]]
        self._arrivals = deque(zip(expiries[left].tolist(), queued[left].tolist(),
                                   strict=True))
        self._heap = rest
        self._seq = seq0 + int(pushed.size)
