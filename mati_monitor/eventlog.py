"""The node's log lines for monitor events (pure: no rclpy), at the status values' precision.

Durations as :mod:`mati_monitor.diagnostics` prints them (6 decimals, a MATI rounded down, a
measured duration up), so a log line and ``/mati_status`` show the same number.
"""

from mati_monitor.diagnostics import seconds_down, seconds_up
from mati_monitor.monitor import (
    DelayExceeded,
    GapClosed,
    OrderError,
    PersistenceError,
    TimeReset,
    Violation,
)
from mati_monitor.units import format_stamp

__all__ = ['event_line', 'violation_line', 'THROTTLED']

#: Kinds logged at most once per second each (a broken schedule repeats every transmission).
THROTTLED = frozenset({'order', 'persistence', 'delay', 'short'})


def violation_line(loop: str, event: Violation, suppressed: int = 0) -> str:
    """The warning line of a MATI violation (``suppressed``: not logged since the last)."""
    more = f' ({suppressed} more since the last report)' if suppressed else ''
    if event.kind == 'short':
        return (f'MATI certificates left on loop {loop}: interval '
                f'{seconds_down(event.interval_ns)} s < h_min {seconds_up(event.limit_ns)} s '
                f'of every covering certificate on {event.channel} at '
                f'{format_stamp(event.stamp_ns)}{more}')
    if event.kind == 'merge':
        return (f'MATI certificates left on loop {loop}: nodes sent together at '
                f'{format_stamp(event.stamp_ns)} (no covering certificate covers merged '
                f'transmissions){more}')
    if event.kind == 'delay':
        return (f'MATI certificates left on loop {loop}: delay {seconds_up(event.interval_ns)} '
                f's > min(interval, MAD) {seconds_down(event.limit_ns)} s on {event.channel} '
                f'at {format_stamp(event.stamp_ns)}{more}')
    what = 'silence' if event.kind == 'silence' else 'interval'
    between = (f'after {event.prev_channel}' if event.channel is None
               else f'between {event.prev_channel} and {event.channel}')
    return (f'MATI violated on loop {loop}: {what} {seconds_up(event.interval_ns)} s > MATI '
            f'{seconds_down(event.mati_ns)} s {between} (last transmission '
            f'{format_stamp(event.prev_stamp_ns)}){more}')


def event_line(loop: str, event) -> tuple[str, str, str] | None:
    """``(level, kind, text)`` of the log line of a non-violation event, None for none.

    ``level`` is ``'info'`` or ``'warning'``; ``kind`` names the event for throttling.
    """
    if isinstance(event, GapClosed):
        return ('info', 'gap', f'loop {loop}: silence ended after '
                f'{seconds_up(event.interval_ns)} s (MATI {seconds_down(event.mati_ns)} s) on '
                f'{event.channel}')
    if isinstance(event, TimeReset):
        return ('warning', 'reset', f'loop {loop}: time jumped back by '
                f'{seconds_up(event.jump_ns)} s on {event.channel}: statistics continue, the '
                'sequence restarts')
    if isinstance(event, OrderError):
        return ('warning', 'order', f'loop {loop}: round-robin order broken: node '
                f'{event.node} sent on {event.channel}, node {event.expected_node} was due')
    if isinstance(event, PersistenceError):
        return ('warning', 'persistence', f'loop {loop}: persistence {event.n} broken at '
                f'{format_stamp(event.stamp_ns)}: node {event.node} skipped {event.skipped} '
                f'transmissions; the certificate assumes every node within {event.n}')
    if isinstance(event, DelayExceeded):
        limit = 'max_delay_s' if event.cause == 'max_delay' else 'the certified MAD'
        return ('warning', 'delay', f'loop {loop}: delay {seconds_up(event.delay_ns)} s > '
                f'{limit} {seconds_down(event.limit_ns)} s on {event.channel}')
    return None
