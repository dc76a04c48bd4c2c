"""The one-line status message of a loop (``LoopStatus.message``, the diagnostics text)."""

from mati_monitor.monitor._events import (
    DelayExceeded,
    GapClosed,
    Level,
    OrderError,
    PersistenceError,
    Violation,
    WarnEvent,
)
from mati_monitor.units import format_ns_down, format_ns_up, format_stamp

__all__ = ['status_message', 'warn_text']


def status_message(level: Level, now_ns: int, *, mati_ns: int, warn_ns: int,
                   warn_ratio: float, newest_ns: int | None, silence_from_ns: int | None,
                   max_interval_ns: int | None, violations: int, zero_stamps: int,
                   counts: dict[str, int], rejected: tuple[int, int],
                   waiting_for: tuple[str, ...],
                   last_error: Violation | GapClosed | None,
                   last_warn: WarnEvent | None, covered_by: tuple[str, ...] = ()) -> str:
    """Describe why the loop is at ``level`` at ``now_ns``.

    Parameters
    ----------
    level : Level
        The level at ``now_ns``.
    now_ns : int
        Time on the stamp clock.
    mati_ns, warn_ns : int
        The MATI and the warning threshold (``round(warn_ratio * mati_ns)``).
    warn_ratio : float
        Shown with the warning threshold.
    newest_ns : int or None
        Newest stamp of the current sequence.
    silence_from_ns : int or None
        ``min(newest stamp, its receive time)``: a silence is measured from it.
    max_interval_ns : int or None
        Longest interval so far.
    violations, zero_stamps : int
        Counts, as in :class:`~mati_monitor.monitor.LoopStatus`.
    counts : dict of str to int
        The WARN events by cause (``warn_intervals``, ``order_errors``,
        ``persistence_errors``, ``delay_warnings``).
    rejected : (int, int)
        Future and stale stamps.
    waiting_for : tuple of str
        Channels without a first message yet (the loop is WARN at least meanwhile).
    last_error, last_warn : event or None
        The events that last set the error and the warn latch.
    covered_by : tuple of str
        The labels of the covering certificates, best first (the first is named).

    Returns
    -------
    str
    """
    # Bounds rounded down, measured durations up (units): a comparison reads true as printed.
    mati = f'MATI {format_ns_down(mati_ns)} s'
    gap = None if silence_from_ns is None else now_ns - silence_from_ns
    if level is Level.STALE:
        text = 'STALE: no transmission yet'
        if zero_stamps:
            text += f'; {zero_stamps} message(s) with a zero stamp'
        if waiting_for:
            text += f'; waiting for a first message on {", ".join(waiting_for)}'
        return text + _rejected(rejected)
    # A channel still awaited is named at every level (the loop is measured meanwhile).
    waiting = '' if not waiting_for else \
        f'; waiting for a first message on {", ".join(waiting_for)}'
    if level is Level.ERROR:
        if gap is not None and gap > mati_ns:
            text = (f'ERROR: silence {format_ns_up(gap)} s > {mati} since '
                    f'{format_stamp(newest_ns)}')
        else:
            text = _describe_error(last_error, mati)
        return f'{text}; {violations} violation(s) in total' + waiting + _rejected(rejected)
    if level is Level.WARN:
        if gap is not None and gap >= warn_ns:
            return (f'WARN: silent for {format_ns_up(gap)} s >= {warn_ratio:g} '
                    f'x {mati} since {format_stamp(newest_ns)}' + waiting)
        if waiting_for:
            text = f'WARN: waiting for a first message on {", ".join(waiting_for)}'
            return text if last_warn is None else \
                f'{text}; {warn_text(last_warn, warn_ratio, mati, counts)}'
        return 'WARN: ' + warn_text(last_warn, warn_ratio, mati, counts)
    if max_interval_ns is None:
        text = f'OK: no interval yet, {mati}'
    else:
        text = f'OK: max interval {format_ns_up(max_interval_ns)} s of {mati}'
    if covered_by:
        text += f' ({covered_by[0]})'
    if violations:
        text += f'; {violations} violation(s) earlier'
    return text + _rejected(rejected)


def warn_text(event: WarnEvent, warn_ratio: float, mati: str, counts: dict[str, int]) -> str:
    """Describe the WARN event ``event`` (after ``'WARN: '``), with the count of its cause."""
    stamp = format_stamp(event.stamp_ns)
    if isinstance(event, OrderError):
        return (f'round-robin order broken at {stamp}: node {event.node} sent on '
                f'{event.channel}, node {event.expected_node} was due (the RR certificate '
                f'assumes the order); {counts["order_errors"]} order error(s) in total')
    if isinstance(event, PersistenceError):
        return (f'persistence {event.n} broken at {stamp}: node {event.node} skipped '
                f'{event.skipped} transmissions; the certificate assumes every node within '
                f'{event.n}; {counts["persistence_errors"]} persistence error(s) in total')
    if isinstance(event, DelayExceeded):
        limit = 'max_delay' if event.cause == 'max_delay' else 'the certified MAD'
        return (f'delay {format_ns_up(event.delay_ns)} s > {limit} '
                f'{format_ns_down(event.limit_ns)} s at {stamp} on {event.channel}; '
                f'{counts["delay_warnings"]} delay warning(s) in total')
    return (f'interval {format_ns_up(event.interval_ns)} s >= {warn_ratio:g} x {mati} at '
            f'{stamp}')


def _rejected(rejected: tuple[int, int]) -> str:
    future, stale = rejected
    if not future and not stale:
        return ''
    return f'; stamps rejected: {future} future, {stale} stale'


def _describe_error(event: Violation | GapClosed | None, mati: str) -> str:
    if isinstance(event, GapClosed):
        return (f'ERROR: silence > {mati} after {format_stamp(event.prev_stamp_ns)}, ended at '
                f'{format_stamp(event.stamp_ns)} after {format_ns_up(event.interval_ns)} s')
    if isinstance(event, Violation) and event.kind == 'interval':
        return (f'ERROR: interval {format_ns_up(event.interval_ns)} s > {mati} at '
                f'{format_stamp(event.stamp_ns)}')
    if isinstance(event, Violation) and event.kind == 'short':
        # Below a lower bound: the interval down, h_min up (the comparison reads true).
        return (f'ERROR: interval {format_ns_down(event.interval_ns)} s < h_min '
                f'{format_ns_up(event.limit_ns)} s at {format_stamp(event.stamp_ns)}, outside '
                f'every certificate that covered the loop ({mati})')
    if isinstance(event, Violation) and event.kind == 'merge':
        return (f'ERROR: transmission of several nodes at once at '
                f'{format_stamp(event.stamp_ns)}, covered by no certificate that covered the '
                f'loop ({mati})')
    if isinstance(event, Violation) and event.kind == 'delay':
        return (f'ERROR: delay {format_ns_up(event.interval_ns)} s > '
                f'{format_ns_down(event.limit_ns)} s (min of interval and MAD) at '
                f'{format_stamp(event.stamp_ns)} on {event.channel}')
    if isinstance(event, Violation):
        return f'ERROR: silence > {mati} after {format_stamp(event.prev_stamp_ns)}'
    return f'ERROR: {mati} exceeded'
