"""The vectorised reorder buffer of :class:`~mati_monitor.monitor.LoopMonitor`.

With a reorder window ``W > 0`` the per-message path (``observe``) holds each new stamp in a
heap until its arrival expires (receive time + ``W``); an expiry releases every buffered
stamp up to the watermark, the largest expired stamp (see the module docstring of
:mod:`mati_monitor.monitor._core`, "Merging"). :func:`window_release` computes the same from
arrays for a block of messages whose receive times are non-decreasing and whose buffer can
never reach ``reorder_capacity`` (the caller cuts the block before a message where either
might fail, see :func:`window_limit`, and feeds that one to ``observe``):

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
  closed gaps are computed over them by the same code as the window-less path's over
  messages (:mod:`mati_monitor.monitor._arrays`), and each candidate is
  classified by the shared checks; the level after each message comes from the
  newest buffered stamp (the loop's clock follows arrivals, not releases) and the latches
  left by the candidates up to it.

What is still buffered at the end of a block is left in the heap, the arrival queue and the
watermark exactly as ``observe`` would leave it.
"""

import heapq
from collections import deque

import numpy as np

from mati_monitor.monitor._arrays import (
    candidate_events,
    commit_transmissions,
    latch_ends,
    level_changes,
    released,
)
from mati_monitor.monitor._events import LEVELS
from mati_monitor.monitor._rules import NEVER, level_code, silence_base

__all__ = ['window_limit', 'window_ops', 'window_release', 'WindowOps']



def window_limit(mon, recv: np.ndarray, valid: np.ndarray, cut: int) -> int:
    """How many messages of the block the vectorised buffer handles exactly.

    It stops before the first valid message whose receive time is below an earlier
    expiry minus ``W`` (the arrival queue would not stay sorted) or at which the buffer
    could exceed ``reorder_capacity`` (bounded by the arrivals not yet expired, taken
    or not); 0 when the queue left from before is not sorted.
    """
    window = mon.buffer.window
    at = np.flatnonzero(valid[:cut])
    expiry = recv[at] + window
    old = np.array([entry[0] for entry in mon.buffer.arrivals], dtype=np.int64)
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
        over = np.flatnonzero(held > mon.buffer.capacity)
        if over.size:
            cut = int(at[int(over[0])])
    return cut

class WindowOps:
    """The buffer's operations for a block (:func:`window_ops`); plain arrays."""

    __slots__ = ('at', 's', 'r', 'c', 'n_old', 'expiries', 'queued', 'top', 'expired',
                 'mark0', 'push', 'late', 'merge', 'pushed', 'seq0', 'rest', 'op_stamp',
                 'op_chan', 'op_msg', 'fresh', 'shared')


def window_ops(mon, stamps: np.ndarray, chans: np.ndarray, recv: np.ndarray,
               valid: np.ndarray) -> WindowOps | None:
    """The releases and joins of a block's valid messages, in observe's order.

    Changes nothing (:func:`window_release` commits them); None when no message is valid.
    """
    window = mon.buffer.window
    ops = WindowOps()
    ops.at = at = np.flatnonzero(valid)
    size = at.size
    if not size:
        return None
    ops.s, ops.r, ops.c = s, r, c = stamps[at], recv[at], chans[at]
    # The arrival queue: what is left from before, then every valid message.
    old = list(mon.buffer.arrivals)
    n_old = len(old)
    old_expiry = np.array([entry[0] for entry in old], dtype=np.int64)
    old_stamp = np.array([entry[1] for entry in old], dtype=np.int64)
    expiries = np.concatenate((old_expiry, r + window))
    queued = np.concatenate((old_stamp, s))
    top = np.maximum.accumulate(queued)
    expired = np.searchsorted(expiries, r, side='right')  # < own position: W > 0
    mark0 = mon.buffer.watermark
    marks = np.where(expired > 0, np.maximum(top[np.maximum(expired - 1, 0)], mark0),
                     mark0)
    push = s > marks
    late = s < marks
    merge = (s == marks) & (marks > 0)

    # Buffered stamps (from before, in arrival order, then this block's) and the message
    # releasing each. The release order is that of (stamp, arrival number): a stamp is
    # released at the first message whose watermark reaches it, so later messages
    # release larger stamps, and one message releases in heap order.
    heap = sorted(mon.buffer.heap, key=lambda entry: entry[1])
    pushed = np.flatnonzero(push)
    seq0 = mon.buffer.count
    buf_stamp = np.concatenate((np.array([e[0] for e in heap], dtype=np.int64),
                                s[pushed]))
    buf_seq = np.concatenate((np.array([e[1] for e in heap], dtype=np.int64),
                              seq0 + np.arange(pushed.size, dtype=np.int64)))
    buf_chan = np.concatenate((np.array([e[2] for e in heap], dtype=np.int64),
                               c[pushed].astype(np.int64)))
    buf_recv = np.concatenate((np.array([e[3] for e in heap], dtype=np.int64), r[pushed]))
    if buf_stamp.size > 1 and not bool((buf_stamp[1:] >= buf_stamp[:-1]).all()):
        order = np.argsort(buf_stamp, kind='stable')  # ties stay in arrival order
        buf_stamp, buf_seq, buf_chan = buf_stamp[order], buf_seq[order], buf_chan[order]
        buf_recv = buf_recv[order]
    released_at = np.searchsorted(marks, buf_stamp, side='left')
    done = int(np.searchsorted(released_at, size))  # released in this block
    rest = list(zip(buf_stamp[done:].tolist(), buf_seq[done:].tolist(),
                    buf_chan[done:].tolist(), buf_recv[done:].tolist(), strict=True))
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
        prev_rel[0] = 0 if mon.seq.last is None else mon.seq.last
        prev_rel[1:] = op_stamp[rel[:-1]]
    fresh = np.zeros(op_msg.size, dtype=bool)
    fresh[rel[op_stamp[rel] > prev_rel]] = True
    ops.n_old, ops.expiries, ops.queued, ops.top = n_old, expiries, queued, top
    ops.expired, ops.mark0, ops.push, ops.late, ops.merge = expired, mark0, push, late, merge
    ops.pushed, ops.seq0, ops.rest = pushed, seq0, rest
    ops.op_stamp, ops.op_chan, ops.op_msg, ops.fresh, ops.shared = (op_stamp, op_chan, op_msg,
                                                                    fresh, ~fresh)
    return ops


def window_release(mon, ops: WindowOps, stamps: np.ndarray, chans: np.ndarray,
                   slow: np.ndarray | None, delay: np.ndarray, events: list) -> None:
    """The reorder buffer, transmissions, checks and levels of a block's messages."""
    at, s, r, c = ops.at, ops.s, ops.r, ops.c
    size = at.size
    n_old, expiries, queued, top = ops.n_old, ops.expiries, ops.queued, ops.top
    expired, mark0, push = ops.expired, ops.mark0, ops.push
    pushed, seq0, rest = ops.pushed, ops.seq0, ops.rest
    op_stamp, op_chan, op_msg, fresh, shared = (ops.op_stamp, ops.op_chan, ops.op_msg,
                                                ops.fresh, ops.shared)
    mon.stamps.late += int(np.count_nonzero(ops.late))

    # ---- transmissions over the operations (as the window-less block over messages),
    # then the candidates message by message: its delay events, then its operations
    txs = released(mon, op_stamp, op_chan, fresh, shared)
    slow_v = None if slow is None else slow[at]
    op_flag = np.flatnonzero(txs.flagged)
    msg_flag = np.zeros(size, dtype=bool)
    msg_flag[op_msg[op_flag]] = True
    if slow_v is not None:
        msg_flag |= slow_v
    found_at = np.flatnonzero(msg_flag).tolist()
    found, error_ends, warn_ends = candidate_events(mon,
        txs, found_at, op_flag.tolist(), op_msg[op_flag].tolist(), slow_v, at, stamps,
        delay, chans)

    # ---- levels after each valid message: the newest buffered stamp and the clock
    # follow the arrivals; the latches the candidates up to it.
    newest0 = 0 if mon.seq.newest is None else mon.seq.newest
    pushed_top = np.maximum.accumulate(np.where(push, s, 0))
    prior_top = np.empty(size, dtype=np.int64)
    prior_top[0] = newest0
    np.maximum(pushed_top[:-1], newest0, out=prior_top[1:])
    newmax = push & (s > prior_top)
    base = silence_base(s, r)
    latest = np.maximum.accumulate(np.where(newmax, np.arange(size), -1))
    base0 = NEVER if mon.seq.newest_base is None else mon.seq.newest_base
    newest_base = np.where(latest >= 0, base[np.maximum(latest, 0)], base0)
    clock = np.maximum(np.maximum.accumulate(np.where(push, newest_base, NEVER)),
                       mon.seq.clock)
    error_until, warn_until = latch_ends(size, found_at, error_ends, warn_ends, None)
    level = level_code(clock - newest_base, clock, error_until, warn_until, mon.intervals.mati,
                       mon.intervals.warn)
    level_changes(mon, level, clock, found_at, found, msg_flag if found_at else None,
                        None, events)

    # ---- the state observe() leaves
    commit_transmissions(mon, txs)
    if newmax.any():
        top_at = int(latest[-1])
        mon.seq.newest = int(s[top_at])
        mon.seq.newest_ch = int(c[top_at])
        mon.seq.newest_base = int(base[top_at])
    mon.seq.clock = int(clock[-1])
    mon.seq.level = LEVELS[int(level[-1])]
    gone = int(expired[-1])
    if gone:
        mon.buffer.watermark = max(mark0, int(top[gone - 1]))
    left = np.arange(gone, n_old + size)
    left = left[(left < n_old) | push[np.maximum(left - n_old, 0)]]
    mon.buffer.arrivals = deque(zip(expiries[left].tolist(), queued[left].tolist(),
                               strict=True))
    mon.buffer.heap = rest
    mon.buffer.count = seq0 + int(pushed.size)
