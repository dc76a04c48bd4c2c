"""The content of a ``/mati_status`` DiagnosticStatus, built without ROS.

The node turns a :class:`StatusReport` into a ``diagnostic_msgs/msg/DiagnosticStatus``; the
keys are stable, snake_case and numeric where they can be, so that PlotJuggler can plot them
and rqt_robot_monitor / Foxglove show them as they are. :func:`status_notes` builds the notes
the node appends to a loop's message (a channel that cannot deliver, recording disabled).
"""

from collections.abc import Mapping
from dataclasses import dataclass

from mati_monitor.monitor import LoopStatus
from mati_monitor.plan import LoopPlan
from mati_monitor.units import NS_PER_S

__all__ = ['StatusReport', 'status_report', 'status_notes', 'STATUS_PREFIX']

STATUS_PREFIX = 'mati_monitor: '


@dataclass(frozen=True)
class StatusReport:
    """One loop's DiagnosticStatus content: level (0 OK, 1 WARN, 2 ERROR, 3 STALE)."""

    level: int
    name: str
    message: str
    hardware_id: str
    values: tuple[tuple[str, str], ...]


def _s(ns: int | float | None) -> str:
    return 'nan' if ns is None else repr(ns / NS_PER_S)


def status_report(status: LoopStatus, plan: LoopPlan, note: str | None = None,
                  publishers: Mapping[int, int] | None = None) -> StatusReport:
    """Build the diagnostic content of one loop.

    Parameters
    ----------
    status : LoopStatus
        From :meth:`mati_monitor.monitor.LoopMonitor.status`.
    plan : LoopPlan
        The loop's MATI and its provenance.
    note : str, optional
        Appended to the message (e.g. that recording is disabled).
    publishers : mapping of int to int, optional
        Per channel index, the publishers the monitor's subscription has matched (channels
        not subscribed yet are absent). Reported as ``<topic>/publishers``: a channel with
        none cannot deliver, whatever its publisher believes.
    """
    values = [
        ('mati_s', repr(plan.mati_s)),
        ('last_interval_s', _s(status.last_interval_ns)),
        ('max_interval_s', _s(status.max_interval_ns)),
        ('mean_interval_s', _s(status.mean_interval_ns)),
        ('p50_interval_s', _s(status.p50_interval_ns)),
        ('p99_interval_s', _s(status.p99_interval_ns)),
        ('transmissions', str(status.transmissions)),
        ('violations', str(status.violations)),
        ('warnings', str(status.warnings)),
        ('since_last_s', _s(status.since_last_ns)),
        ('worst_ratio', 'nan' if status.worst_ratio is None else repr(status.worst_ratio)),
        ('delta', 'nan' if plan.delta is None else repr(plan.delta)),
        ('method', plan.method),
        ('verified', plan.verified),
        ('protocol', plan.protocol or 'n/a'),
        ('baseline_mati_s', 'nan' if plan.baseline_mati_s is None
         else repr(plan.baseline_mati_s)),
        ('duplicates', str(status.duplicates)),
        ('late', str(status.late)),
        ('zero_stamps', str(status.zero_stamps)),
        ('resets', str(status.resets)),
        ('order_errors', str(status.order_errors)),
    ]
    for index, chan in enumerate(status.channels):
        values.append((f'{chan.name}/messages', str(chan.messages)))
        values.append((f'{chan.name}/max_interval_s', _s(chan.max_interval_ns)))
        if publishers is not None and index in publishers:
            values.append((f'{chan.name}/publishers', str(publishers[index])))
    message = status.message if note is None else f'{status.message}; {note}'
    return StatusReport(level=int(status.level), name=STATUS_PREFIX + status.name,
                        message=message, hardware_id=status.name, values=tuple(values))


def status_notes(status: LoopStatus, *, pending: Mapping[int, str] | None = None,
                 failed: Mapping[int, str] | None = None,
                 publishers: Mapping[int, int] | None = None, malformed: int = 0,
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
    publishers : mapping of int to int, optional
        Per subscribed channel, the publishers its subscription has matched.
    malformed : int, optional
        Messages skipped because their header stamp could not be read.
    recording_error : str, optional
        Why the loop's evidence recording stopped.

    Returns
    -------
    tuple of str
        Empty when there is nothing to add; the node joins them with ``'; '``.
    """
    pending = pending or {}
    failed = failed or {}
    publishers = publishers or {}
    notes = []
    if pending:
        notes.append('waiting for the type of ' + ', '.join(pending.values()))
    notes.extend(f'channel {status.channels[index].name}: {reason}'
                 for index, reason in failed.items())
    if status.transmissions:
        # A channel that stays silent while the others transmit: a wrong topic name, a QoS
        # mismatch or a dead node. Matched on the monitor's side: a publisher may see the
        # monitor before the monitor sees it, and a best-effort subscription drops what
        # comes from an unmatched writer.
        silent = [chan.name + ('' if publishers.get(index) else ' (no publisher)')
                  for index, chan in enumerate(status.channels)
                  if chan.messages == 0 and index not in pending and index not in failed]
        if silent:
            notes.append('no message yet on ' + ', '.join(silent))
    if malformed:
        notes.append(f'{malformed} malformed message(s) skipped')
    if recording_error:
        notes.append(f'recording disabled: {recording_error}')
    return tuple(notes)
