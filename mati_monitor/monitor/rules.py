r"""The monitor's rules, written once for the per-message and the vectorised path.

:meth:`~mati_monitor.monitor.LoopMonitor.observe` applies them to one transmission,
:meth:`~mati_monitor.monitor.LoopMonitor.observe_many` to whole arrays of them. The
functions marked *elementwise* use only operators that numpy arrays and Python scalars share
(``>``, ``|``, ``*``, indexing), so that both paths call the very same expression.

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

__all__ = ['NEVER', 'latch', 'level_code', 'out_of_order', 'jumps_back']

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
