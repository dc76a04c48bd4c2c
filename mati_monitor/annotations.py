"""The verdict as messages: topic names and the content of an event message, built without ROS.

Shared by ``mati replay --annotate`` (:mod:`mati_monitor.replay._annotate`, an MCAP on the
bag's own time axis) and the node's Foxglove WebSocket server
(:mod:`mati_monitor.ros._foxglove_server`), so that a recording and the live view carry the same
topics and the same messages:

- ``/mati_status`` (``diagnostic_msgs/msg/DiagnosticArray``): one status per loop, the content
  of :func:`mati_monitor.diagnostics.status_report`;
- ``/mati_status/<loop>/interval`` (``std_msgs/msg/Float64MultiArray``): the numbers of
  :func:`mati_monitor.diagnostics.interval_values`;
- ``/mati_status/<loop>/events`` (``diagnostic_msgs/msg/DiagnosticStatus``): one message per
  violation (level ERROR) and per warning (level WARN: a near miss, an RR order or persistence
  error, a delay above its limit, an interval below h_min), whose ``message`` is the node's log
  line of the event and whose ``values`` are the event's fields (``event``, ``stamp_ns``,
  ``interval_ns``...).
"""

import dataclasses
import re

from mati_monitor.diagnostics import STATUS_PREFIX, StatusReport
from mati_monitor.monitor import (
    DelayExceeded,
    OrderError,
    PersistenceError,
    Violation,
    WarnInterval,
)

__all__ = ['STATUS_TYPE', 'INTERVAL_TYPE', 'EVENTS_TYPE', 'EVENT_KINDS', 'loop_token',
           'interval_topic', 'events_topic', 'event_report', 'report_dict', 'array_dict',
           'interval_dict']

STATUS_TYPE = 'diagnostic_msgs/msg/DiagnosticArray'
INTERVAL_TYPE = 'std_msgs/msg/Float64MultiArray'
EVENTS_TYPE = 'diagnostic_msgs/msg/DiagnosticStatus'
#: The ``event`` value of each event message, by event class.
EVENT_KINDS = {Violation: 'violation', WarnInterval: 'near_miss', OrderError: 'order',
               PersistenceError: 'persistence', DelayExceeded: 'delay'}
_ERROR, _WARN = 2, 1


def loop_token(loop_name: str) -> str:
    """A loop name as one topic token (other characters as ``_``; a leading letter)."""
    token = re.sub(r'[^A-Za-z0-9_]', '_', loop_name)
    return token if token[:1].isalpha() else 'loop_' + token


def interval_topic(status_topic: str, loop_name: str) -> str:
    """``<status_topic>/<loop>/interval``, as the node publishes it."""
    return f'{status_topic.rstrip("/")}/{loop_token(loop_name)}/interval'


def events_topic(status_topic: str, loop_name: str) -> str:
    """``<status_topic>/<loop>/events``: one message per violation and per warning."""
    return f'{status_topic.rstrip("/")}/{loop_token(loop_name)}/events'


def _event_text(loop: str, event) -> str:
    from mati_monitor.eventlog import event_line, violation_line  # pure: no rclpy

    if isinstance(event, Violation):
        return violation_line(loop, event)
    if isinstance(event, WarnInterval):
        from mati_monitor.diagnostics import seconds_down, seconds_up

        return (f'loop {loop}: near miss: interval {seconds_up(event.interval_ns)} s >= '
                f'{seconds_down(event.warn_ns)} s (MATI {seconds_down(event.mati_ns)} s) '
                f'between {event.prev_channel} and {event.channel}')
    line = event_line(loop, event)
    return line[2] if line is not None else type(event).__name__


def event_report(loop: str, event) -> StatusReport | None:
    """The message of one violation or warning, None for any other event.

    Parameters
    ----------
    loop : str
        The loop's name (``hardware_id``).
    event : object
        A monitor event (:mod:`mati_monitor.monitor._events`).
    """
    kind = EVENT_KINDS.get(type(event))
    if kind is None:
        return None
    facts = event.as_dict() if isinstance(event, Violation) else dataclasses.asdict(event)
    values = [('event', kind)]
    values.extend((key, 'n/a' if value is None else str(value))
                  for key, value in facts.items() if key != 'loop')
    return StatusReport(level=_ERROR if kind == 'violation' else _WARN,
                        name=STATUS_PREFIX + loop, message=_event_text(loop, event),
                        hardware_id=loop, values=tuple(values))


def report_dict(report: StatusReport) -> dict:
    """A ``diagnostic_msgs/msg/DiagnosticStatus`` as a mapping (for ``mcap_ros2`` encoders)."""
    return {'level': report.level, 'name': report.name, 'message': report.message,
            'hardware_id': report.hardware_id,
            'values': [{'key': key, 'value': value} for key, value in report.values]}


def _time(stamp_ns: int) -> dict:
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    return {'sec': sec, 'nanosec': nanosec}


def array_dict(reports, stamp_ns: int) -> dict:
    """A ``DiagnosticArray`` of ``reports`` stamped ``stamp_ns``, as a mapping."""
    return {'header': {'stamp': _time(stamp_ns), 'frame_id': ''},
            'status': [report_dict(report) for report in reports]}


def interval_dict(values, labels) -> dict:
    """A ``Float64MultiArray`` of ``values`` whose one dimension's label lists ``labels``."""
    return {'layout': {'dim': [{'label': ','.join(labels), 'size': len(labels),
                                'stride': len(labels)}], 'data_offset': 0},
            'data': [float(value) for value in values]}
