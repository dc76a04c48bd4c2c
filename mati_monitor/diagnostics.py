"""The content of a ``/mati_status`` DiagnosticStatus, built without ROS.

The node turns a :class:`StatusReport` into a ``diagnostic_msgs/msg/DiagnosticStatus``; the
keys are stable, snake_case and numeric where they can be, so that PlotJuggler can plot them
and rqt_robot_monitor / Foxglove show them as they are.
"""

from collections.abc import Mapping
from dataclasses import dataclass

from mati_monitor.monitor.core import LoopStatus
from mati_monitor.plan import LoopPlan
from mati_monitor.units import NS_PER_S

__all__ = ['StatusReport', 'status_report', 'STATUS_PREFIX']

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
        From :meth:`mati_monitor.monitor.core.LoopMonitor.status`.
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
