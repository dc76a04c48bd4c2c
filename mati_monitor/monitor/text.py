"""The one-line status message of a loop (``LoopStatus.message``, the diagnostics text)."""

from mati_monitor.monitor.events import GapClosed, Level, OrderError, Violation, WarnInterval
from mati_monitor.units import format_seconds, format_stamp

__all__ = ['status_message']


def status_message(level: Level, now_ns: int, *, mati_ns: int, warn_ns: int,
                   warn_ratio: float, newest_ns: int | None, max_interval_ns: int | None,
                   violations: int, zero_stamps: int, order_errors: int,
                   last_error: Violation | GapClosed | None,
                   last_warn: WarnInterval | OrderError | None) -> str:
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
        Newest stamp of the current sequence (a silence is measured from it).
    max_interval_ns : int or None
        Longest interval so far.
    violations, zero_stamps, order_errors : int
        Counts, as in :class:`~mati_monitor.monitor.LoopStatus`.
    last_error, last_warn : event or None
        The events that last set the error and the warn latch.

    Returns
    -------
    str
    """
    mati = f'MATI {format_seconds(mati_ns)} s'
    gap = None if newest_ns is None else now_ns - newest_ns
    if level is Level.STALE:
        text = 'STALE: no transmission yet'
        if zero_stamps:
            text += f'; {zero_stamps} message(s) with a zero stamp'
        return text
    if level is Level.ERROR:
        if gap is not None and gap > mati_ns:
            text = (f'ERROR: silence {format_seconds(gap)} s > {mati} since '
                    f'{format_stamp(newest_ns)}')
        else:
            text = _describe_error(last_error, mati)
        return f'{text}; {violations} violation(s) in total'
    if level is Level.WARN:
        if gap is not None and gap >= warn_ns:
            return (f'WARN: silent for {format_seconds(gap)} s >= {warn_ratio:g} '
                    f'x {mati} since {format_stamp(newest_ns)}')
        event = last_warn
        if isinstance(event, OrderError):
            return (f'WARN: round-robin order broken at {format_stamp(event.stamp_ns)}: '
                    f'node {event.node} sent on {event.channel}, node '
                    f'{event.expected_node} was due (the RR certificate assumes the '
                    f'order); {order_errors} order error(s) in total')
        return (f'WARN: interval {format_seconds(event.interval_ns)} s >= '
                f'{warn_ratio:g} x {mati} at {format_stamp(event.stamp_ns)}')
    if max_interval_ns is None:
        text = f'OK: no interval yet, {mati}'
    else:
        text = f'OK: max interval {format_seconds(max_interval_ns)} s of {mati}'
    if violations:
        text += f'; {violations} violation(s) earlier'
    return text


def _describe_error(event: Violation | GapClosed | None, mati: str) -> str:
    if isinstance(event, GapClosed):
        return (f'ERROR: silence > {mati} after {format_stamp(event.prev_stamp_ns)}, ended at '
                f'{format_stamp(event.stamp_ns)} after {format_seconds(event.interval_ns)} s')
    if isinstance(event, Violation) and event.kind == 'interval':
        return (f'ERROR: interval {format_seconds(event.interval_ns)} s > {mati} at '
                f'{format_stamp(event.stamp_ns)}')
    if isinstance(event, Violation):
        return f'ERROR: silence > {mati} after {format_stamp(event.prev_stamp_ns)}'
    return f'ERROR: {mati} exceeded'
