r"""The monitor's rules, written once for the per-message and the vectorised path.

:meth:`~mati_monitor.monitor.LoopMonitor.observe` applies them to one transmission,
:meth:`~mati_monitor.monitor.LoopMonitor.observe_many` to whole arrays of them. The
functions marked *elementwise* use only operators that numpy arrays and Python scalars share
(``>``, ``|``, ``*``, indexing), so that both paths call the very same expression.

Stamps are checked against their receive time first (:func:`stamp_fault`), then against the
newest stamp (:func:`jumps_back`): the stamps and the receive clock jumping back together is
a time reset, one stamp far off its receive time a rejected stamp.

The events themselves -- the classification of an interval as a warning, a violation or the
end of a gap already reported as a silence, and of a transmission out of round-robin order,
with their counts and latches (:func:`latch`) -- are made by two per-event helpers of the
monitor, ``LoopMonitor._interval_event`` and ``LoopMonitor._order_event``: the per-message
path calls them for every transmission, the vectorised path for each candidate its arrays
found (an interval ``>= warn_ns``, which holds every warning and violation since
``warn_ns <= mati_ns``; a closed gap; a broken order).

The thresholds come from the certificate (paper, Theorem 1 with eq. ``eq_bound``): an
interval between two transmissions of the network must not exceed :math:`\tau_{MATI}`.
"""

__all__ = ['NEVER', 'latch', 'level_code', 'out_of_order', 'jumps_back', 'stamp_fault',
           'silence_base', 'rr_turns', 'persistence_broken']

#: Latch times before anything happened, and the gap of a sequence without a transmission:
#: far in the past of any stamp (and negative, so below every threshold).
NEVER = -(1 << 62)


def latch(until_ns: int, stamp_ns: int, hold_ns: int) -> int:
    """A latch (ERROR or WARN) held until ``until_ns``, set again by an event at ``stamp_ns``.

    The level stays until ``hold_ns`` after the latest event; an earlier event never
    shortens a hold.
    """
    end = stamp_ns + hold_ns
    return end if end > until_ns else until_ns


def level_code(gap_ns, now_ns, error_until_ns, warn_until_ns, mati_ns, warn_ns):
    """Level (int value of :class:`~mati_monitor.monitor.Level`) at ``now_ns``; elementwise.

    ``ERROR`` for a silence ``gap_ns > mati_ns`` or while the error latch holds, else ``WARN``
    for a silence ``gap_ns >= warn_ns`` or while the warn latch holds, else ``OK``
    (``STALE`` is decided by the caller: no transmission yet).

    Parameters
    ----------
    gap_ns : int or numpy.ndarray
        ``now_ns`` minus the newest stamp; :data:`NEVER` when the sequence has none (after
        a time reset: only the latches count).
    now_ns, error_until_ns, warn_until_ns : int or numpy.ndarray
        The time and the latch ends (stamp clock).
    mati_ns, warn_ns : int
        The MATI and the warning threshold.

    Returns
    -------
    int or numpy.ndarray of int
    """
    error = (gap_ns > mati_ns) | (now_ns < error_until_ns)
    warn = (gap_ns >= warn_ns) | (now_ns < warn_until_ns)
    # ERROR = 2, WARN = 1, OK = 0; `warn > error` is "warn and not error" for bools and arrays.
    return 2 * error + (warn > error)


def out_of_order(position, prev_position, rr_next):
    """Round robin: is the node at ``position`` not the one due after ``prev_position``?

    Elementwise: ``position`` and ``prev_position`` are positions in ``rr_order`` (ints, or
    integer arrays with ``rr_next`` an array). The RR certificate assumes the cyclic order,
    so a transmission out of it is reported (latched as ``WARN``: it is no proof that the
    MATI was exceeded, only that the certificate may not apply).

    Returns
    -------
    broken : bool or numpy.ndarray of bool
    expected : int or numpy.ndarray of int
        The position that was due.
    """
    expected = rr_next[prev_position]
    return position != expected, expected


def jumps_back(newest_ns, stamp_ns, threshold_ns: int):
    """Whether ``stamp_ns`` lies ``threshold_ns`` or more before the newest stamp; elementwise.

    That is a jump back of the clock (a bag looping, a simulation restart), not a late
    stamp: the sequence restarts from it.
    """
    return newest_ns - stamp_ns >= threshold_ns


def stamp_fault(stamp_ns, recv_ns, tolerance_ns: int):
    """Whether a stamp is *future* or *stale* against its receive time; elementwise.

    Stamp and receive time are on one clock (``stamp: header`` assumes it): a stamp more
    than ``tolerance_ns`` ahead of its receive time is a *future* stamp, one more than
    ``tolerance_ns`` behind it a *stale* stamp. Either is counted and not used: it never
    moves the loop's clock, never becomes a transmission and never enters a statistic, so a
    single bad stamp cannot hide a real silence (issue 13).

    Returns
    -------
    future, stale : bool or numpy.ndarray of bool
    """
    return stamp_ns - recv_ns > tolerance_ns, recv_ns - stamp_ns > tolerance_ns


def silence_base(stamp_ns, recv_ns):
    """``min(stamp_ns, recv_ns)``, the time a silence is measured from; elementwise.

    The silence deadline of the newest transmission is this plus the MATI: a stamp ahead of
    its receive time (within the tolerance) cannot postpone an ``ERROR``.
    """
    return recv_ns + (stamp_ns < recv_ns) * (stamp_ns - recv_ns)


def rr_turns(prev_pos: int | None, nodes: int,
             rr_next: tuple[int, ...]) -> tuple[bool, int, int, int]:
    """Round robin: check one transmission carrying the node positions in the bit set ``nodes``.

    Messages with one stamp are one transmission of the union of their nodes (its Lyapunov
    function drops at least as much as for each node alone), so a transmission of ``k``
    positions is in order when they are exactly the ``k`` positions due after ``prev_pos``
    in the cyclic order, in any arrival order. A single position is
    checked by :func:`out_of_order`.

    Parameters
    ----------
    prev_pos : int or None
        Position reached by the previous transmission (None: the first one, never broken).
    nodes : int
        Bit set of the positions, non-zero.
    rr_next : tuple of int
        The position due after each position (its length is that of ``rr_order``).

    Returns
    -------
    broken : bool
    expected : int
        The position that was due first.
    offending : int
        The first position met in cyclic order after ``prev_pos`` that was not due (for
        an unbroken transmission: the last position it covers).
    new_pos : int
        The position reached: the last one the transmission covers in cyclic order after
        ``prev_pos`` (the highest without a ``prev_pos``).
    """
    if nodes & (nodes - 1) == 0:
        pos = nodes.bit_length() - 1
        if prev_pos is None:
            return False, pos, pos, pos
        broken, expected = out_of_order(pos, prev_pos, rr_next)
        return bool(broken), expected, pos, pos
    if prev_pos is None:
        pos = nodes.bit_length() - 1
        return False, pos, pos, pos
    size = len(rr_next)
    walk = [(prev_pos + step) % size for step in range(1, size + 1)]
    carried = [pos for pos in walk if nodes >> pos & 1]
    due = walk[:len(carried)]
    offending = next((pos for pos in carried if pos not in due), carried[-1])
    return carried != due, walk[0], offending, carried[-1]


def persistence_broken(since, n: int):
    """Persistent N: has a node's count of transmissions since it last sent reached N?

    Elementwise. The certificate for protocol persistent N assumes every node transmits at
    least once in any N consecutive transmissions; the count equals N exactly once per run,
    so a run is reported once.
    """
    return since == n
