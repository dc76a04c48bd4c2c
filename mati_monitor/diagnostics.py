"""The content of a ``/mati_status`` DiagnosticStatus, built without ROS.

The node turns a :class:`StatusReport` into a ``diagnostic_msgs/msg/DiagnosticStatus``; the
keys are stable, snake_case and numeric where they can be, so that PlotJuggler can plot them
and rqt_robot_monitor / Foxglove show them as they are. :func:`status_notes` builds the notes
the node appends to a loop's message (a channel that cannot deliver, lost messages, a
publisher's deadline, recording disabled), :func:`interval_values` the numeric companion
``/mati_status/<loop>/interval``.

Precision (one rule for the status values and the node's log lines): durations in seconds
with 6 decimals (1 us). A certified upper bound (``mati_s``, ``mati_observed_s``,
``baseline_mati_s``, ``mad_s``) is rounded *down* to the microsecond, the certified lower
bound ``h_min_s`` and a measured duration (intervals, delays, silences) *up*, so a printed
interval is never below the one measured and a printed bound never claims more than the
certificate. Ratios and ``delta`` have 4 decimals. A value that does
not exist yet (no interval, no delay, no certificate for the observed N) reads ``n/a``; the
key is always there.
"""

import math
from collections.abc import Mapping
from dataclasses import dataclass

from mati_monitor.monitor import LoopStatus
from mati_monitor.plan import LoopPlan
from mati_monitor.units import NS_PER_S, ns_floor

__all__ = ['StatusReport', 'status_report', 'status_notes', 'interval_values',
           'INTERVAL_LAYOUT', 'STATUS_PREFIX', 'MISSING', 'seconds_up', 'seconds_down',
           'ratio_text', 'waiting_clause']

STATUS_PREFIX = 'mati_monitor: '
#: The value of a key whose value does not exist yet.
MISSING = 'n/a'
_US = 1_000

#: The entries of ``/mati_status/<loop>/interval`` (std_msgs/msg/Float64MultiArray), in
#: order; seconds, level 0 OK / 1 WARN / 2 ERROR / 3 STALE, NaN while a value does not exist.
INTERVAL_LAYOUT = ('last_interval_s', 'mati_s', 'max_interval_s', 'level', 'since_last_s',
                   'p99_interval_s', 'last_delay_s', 'violations', 'warnings')


@dataclass(frozen=True)
class StatusReport:
    """One loop's DiagnosticStatus content: level (0 OK, 1 WARN, 2 ERROR, 3 STALE)."""

    level: int
    name: str
    message: str
    hardware_id: str
    values: tuple[tuple[str, str], ...]


def _micro(us: int) -> str:
    sign = '-' if us < 0 else ''
    whole, frac = divmod(abs(us), 1_000_000)
    return f'{sign}{whole}.{frac:06d}'


def seconds_up(ns: int | float | None) -> str:
    """A measured duration in ns as seconds, 6 decimals, rounded up; ``n/a`` for None."""
    if ns is None or (isinstance(ns, float) and not math.isfinite(ns)):
        return MISSING
    return _micro(-(-math.ceil(ns) // _US))


def seconds_down(ns: int | None) -> str:
    """A MATI in ns as seconds, 6 decimals, rounded down; ``n/a`` for None."""
    if ns is None:
        return MISSING
    return _micro(ns // _US)


def _mati_text(mati_s: float | None) -> str:
    # Through integer ns, rounded down (as the monitor checks it), then down to the us.
    if mati_s is None or not math.isfinite(mati_s) or mati_s <= 0:
        return MISSING
    return seconds_down(ns_floor(mati_s))


def ratio_text(value: float | None) -> str:
    """A ratio (or delta) with 4 decimals; ``n/a`` for None."""
    if value is None or not math.isfinite(value):
        return MISSING
    return f'{value:.4f}'


def _count(value: int | None) -> str:
    return MISSING if value is None else str(value)


def status_report(status: LoopStatus, plan: LoopPlan, note: str | None = None,
                  publishers: Mapping[int, int] | None = None,
                  lost: Mapping[int, int] | None = None) -> StatusReport:
    """Build the diagnostic content of one loop.

    Parameters
    ----------
    status : LoopStatus
        From :meth:`mati_monitor.monitor.LoopMonitor.status`.
    plan : LoopPlan
        The loop's MATI and its provenance (and the MATI per persistence N).
    note : str, optional
        Appended to the message (e.g. that recording is disabled).
    publishers : mapping of int to int, optional
        Per channel index, the publishers the monitor's subscription has matched (channels
        not subscribed yet are absent). Reported as ``<topic>/publishers``: a channel with
        none cannot deliver, whatever its publisher believes. The channels without one are
        marked ``(no publisher)`` in the start-up clause ``waiting for a first message on``.
    lost : mapping of int to int, optional
        Per channel index, the messages known lost (``<topic>/lost_messages``: the larger of
        the middleware's message-lost count and the gaps in a single publisher's sequence
        numbers, so a lower bound); ``n/a`` for a channel without a count (not subscribed).
    """
    lost = lost or {}
    observed_n = status.observed_n
    values = [
        # The largest MATI of the certificates covering the current segment (NOTES 1.8).
        ('mati_s', seconds_down(status.mati_ns)),
        ('covered_by', '; '.join(status.covered_by) or MISSING),
        ('last_interval_s', seconds_up(status.last_interval_ns)),
        ('max_interval_s', seconds_up(status.max_interval_ns)),
        ('mean_interval_s', seconds_up(status.mean_interval_ns)),
        ('p50_interval_s', seconds_up(status.p50_interval_ns)),
        ('p99_interval_s', seconds_up(status.p99_interval_ns)),
        ('transmissions', str(status.transmissions)),
        ('violations', str(status.violations)),
        ('warnings', str(status.warnings)),
        ('warn_intervals', str(status.warn_intervals)),
        ('order_errors', str(status.order_errors)),
        ('persistence_errors', str(status.persistence_errors)),
        ('delay_warnings', str(status.delay_warnings)),
        ('short_intervals', str(status.short_intervals)),
        ('merge_violations', str(status.merge_violations)),
        ('delay_violations', str(status.delay_violations)),
        ('since_last_s', seconds_up(status.since_last_ns)),
        ('worst_ratio', ratio_text(status.worst_ratio)),
        ('observed_N', _count(observed_n)),
        ('mati_observed_s', seconds_down(status.mati_observed_ns)),
        ('protocol_checked', 'true' if plan.protocol_checked else 'false'),
        ('last_delay_s', seconds_up(status.last_delay_ns)),
        ('max_delay_s', seconds_up(status.max_delay_ns)),
        ('p99_delay_s', seconds_up(status.p99_delay_ns)),
        ('delta', ratio_text(plan.delta)),
        ('method', plan.method),
        ('verified', str(plan.verified)),
        ('protocol', plan.protocol_name or MISSING),
        ('baseline_mati_s', _mati_text(plan.baseline_mati_s)),
        # h_min is a lower bound of the certified intervals: shown rounded up.
        ('h_min_s', seconds_up(plan.h_min_ns)),
        ('mad_s', seconds_down(plan.mad_ns)),
        ('started', 'true' if status.started else 'false'),
        ('duplicates', str(status.duplicates)),
        ('late', str(status.late)),
        ('zero_stamps', str(status.zero_stamps)),
        ('future_stamps', str(status.future_stamps)),
        ('stale_stamps', str(status.stale_stamps)),
        ('resets', str(status.resets)),
    ]
    for index, chan in enumerate(status.channels):
        values.append((f'{chan.name}/messages', str(chan.messages)))
        values.append((f'{chan.name}/max_interval_s', seconds_up(chan.max_interval_ns)))
        values.append((f'{chan.name}/max_delay_s', seconds_up(chan.max_delay_ns)))
        values.append((f'{chan.name}/future_stamps', str(chan.future_stamps)))
        values.append((f'{chan.name}/stale_stamps', str(chan.stale_stamps)))
        values.append((f'{chan.name}/lost_messages', _count(lost.get(index))))
        if publishers is not None and index in publishers:
            values.append((f'{chan.name}/publishers', str(publishers[index])))
    message = _annotate_waiting(status, publishers)
    if note is not None:
        message = f'{message}; {note}'
    return StatusReport(level=int(status.level), name=STATUS_PREFIX + status.name,
                        message=message, hardware_id=status.name, values=tuple(values))


def waiting_clause(status: LoopStatus) -> str:
    """The core's start-up clause for ``status`` (``waiting for a first message on ...``)."""
    return 'waiting for a first message on ' + ', '.join(status.waiting_for)


def _annotate_waiting(status: LoopStatus, publishers: Mapping[int, int] | None) -> str:
    # One wording for a channel without a first message: the core's "waiting for a first
    # message on /x" (the loop stays STALE until every channel delivered), where the node
    # marks the channels whose subscription has matched no publisher "(no publisher)": a
    # wrong topic name, a QoS mismatch or a dead node, rather than a slow one.
    message = status.message
    if not status.waiting_for or publishers is None:
        return message
    index_of = {chan.name: index for index, chan in enumerate(status.channels)}
    marked = [name + (' (no publisher)' if index_of.get(name) in publishers
                      and not publishers[index_of[name]] else '')
              for name in status.waiting_for]
    annotated = 'waiting for a first message on ' + ', '.join(marked)
    clause = waiting_clause(status)
    if annotated == clause:
        return message
    if clause in message:
        return message.replace(clause, annotated, 1)
    return f'{message}; {annotated}'


def status_notes(status: LoopStatus, *, pending: Mapping[int, str] | None = None,
                 failed: Mapping[int, str] | None = None, malformed: int = 0,
                 lost: Mapping[int, int] | None = None, lost_supported: bool = True,
                 slow_deadlines: Mapping[int, int] | None = None,
                 recording_error: str | None = None) -> tuple[str, ...]:
    """The notes of a loop's status message, in the order they are shown.

    Parameters
    ----------
    status : LoopStatus
        The loop's snapshot; its channels are the configured topics, in order.
    pending : mapping of int to str, optional
        Channel index to topic whose message type is still awaited from the graph.
    failed : mapping of int to str, optional
        Channel index to why it is not monitored (e.g. a type without a header).
    malformed : int, optional
        Messages skipped because their header stamp could not be read.
    lost : mapping of int to int, optional
        Per channel index, messages the middleware reported lost: each channel with some is
        named (lost messages make intervals look longer than they were).
    lost_supported : bool, optional
        False when the RMW has no message-lost event: said in every status (the counts then
        rest on the publishers' sequence numbers alone).
    slow_deadlines : mapping of int to int, optional
        Per channel index, the longest Deadline QoS (ns) a publisher offers when it is longer
        than the loop's MATI (the publisher promises less than the certificate needs).
    recording_error : str, optional
        Why the loop's evidence recording stopped.

    Returns
    -------
    tuple of str
        Empty when there is nothing to add; the node joins them with ``'; '``.
    """
    pending = pending or {}
    failed = failed or {}
    notes = []
    if pending:
        notes.append('waiting for the type of ' + ', '.join(pending.values()))
    notes.extend(f'channel {status.channels[index].name}: {reason}'
                 for index, reason in failed.items())
    lossy = [f'{status.channels[index].name} {count}'
             for index, count in sorted((lost or {}).items()) if count]
    if lossy:
        notes.append('messages lost by the middleware (intervals may look longer): '
                     + ', '.join(lossy))
    if not lost_supported:
        notes.append("no message-lost events from this RMW: lost_messages counts only gaps in "
                     "a single publisher's sequence numbers")
    for index, deadline_ns in sorted((slow_deadlines or {}).items()):
        notes.append(f'a publisher of {status.channels[index].name} offers deadline '
                     f'{seconds_up(deadline_ns)} s > MATI {seconds_down(status.mati_ns)} s')
    if malformed:
        notes.append(f'{malformed} malformed message(s) skipped')
    if recording_error:
        notes.append(f'recording disabled: {recording_error}')
    return tuple(notes)


def interval_values(status: LoopStatus, plan: LoopPlan) -> tuple[float, ...]:
    """The numbers of ``/mati_status/<loop>/interval``, in :data:`INTERVAL_LAYOUT` order.

    Seconds as float (NaN while a value does not exist yet: plotting tools draw a gap), the
    level as 0..3, counts as floats. ``mati_s`` is the MATI the monitor checks (``mati_ns``).
    """
    def sec(ns):
        return math.nan if ns is None else ns / NS_PER_S

    return (sec(status.last_interval_ns), plan.mati_ns / NS_PER_S, sec(status.max_interval_ns),
            float(int(status.level)), sec(status.since_last_ns), sec(status.p99_interval_ns),
            sec(status.last_delay_ns), float(status.violations), float(status.warnings))
