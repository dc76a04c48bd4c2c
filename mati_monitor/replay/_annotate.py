"""``mati replay BAG --annotate OUT.mcap``: the verdict as an MCAP on the bag's own time axis.

Opened in Foxglove (with the shipped layout ``config/mati_status.foxglove.json``) or
PlotJuggler beside the recording, the file shows the verdict under the signals. It holds the
topics of :mod:`mati_monitor.annotations`, with these times (log time = publish time = header
stamp of the status):

- ``/mati_status`` and ``/mati_status/<loop>/interval``: the status of every loop at **10 Hz of
  bag time** (every 100 ms of the receive clock from the first message of the loops), and a
  last one at the end of the bag, which is the final status of ``mati replay`` (after the
  end-of-bag silence check). A status shows everything the monitor had received by its
  time, as the node's periodic status does;
- ``/mati_status/<loop>/events``: one message per violation and per warning, at the event's
  stamp (the transmission that ended the interval; for a silence its deadline ``last + MATI``).

The monitor is fed again with exactly the arrays replay checked (``observe`` of
:func:`mati_monitor.replay.replay_bags`), cut at the 10 Hz ticks: the vectorised core gives the
same events however the stream is cut, so the events and the last status are those of
``mati replay --json``. ``--annotate-with-input`` also copies the loops' own messages (with
their schemas; a ROS 1 bag's messages keep their ROS 1 encoding, ``ros1``/``ros1msg``).

The file is written as ``OUT.mcap.part`` and renamed when complete; SIGINT, SIGTERM and SIGHUP
while it is written stop the annotation where it is, finish the file (a valid MCAP of what was
written) and end the command with 130.
"""

import os
import signal
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mati_monitor.annotations import (
    EVENTS_TYPE,
    INTERVAL_TYPE,
    STATUS_TYPE,
    array_dict,
    event_report,
    events_topic,
    interval_dict,
    interval_topic,
    report_dict,
)
from mati_monitor.bag import STATUS_TOPIC
from mati_monitor.diagnostics import INTERVAL_LAYOUT, interval_values, status_report
from mati_monitor.errors import BagError, ConfigError
from mati_monitor.loops import LoopConfig
from mati_monitor.plan import LoopPlan, monitor_for

__all__ = ['TICK_NS', 'LoopInput', 'Annotation', 'check_annotate_path', 'write_annotation']

#: Bag time between two statuses: 10 Hz.
TICK_NS = 100_000_000


@dataclass(frozen=True, eq=False)
class LoopInput:
    """What replay fed the monitor for one loop (see ``observe`` of ``replay_bags``)."""

    loop: LoopConfig
    plan: LoopPlan
    stamps: np.ndarray
    channels: np.ndarray
    receive: np.ndarray
    end_ns: int | None


class Annotation:
    """Collect the loops' inputs during a replay (pass :meth:`observe` to ``replay_bags``)."""

    def __init__(self) -> None:
        self.inputs: list[LoopInput] = []

    def observe(self, loop, plan, stamps, channels, receive, end_ns) -> None:
        """Keep one loop's arrays (called by :func:`mati_monitor.replay._replay.replay_bags`)."""
        self.inputs.append(LoopInput(loop, plan, stamps, channels, receive, end_ns))


class _Interrupts:
    """SIGINT, SIGTERM and SIGHUP raise KeyboardInterrupt once; further ones are ignored.

    The writer's ``with`` block then finishes the file; a second signal cannot cut the
    finishing short.
    """

    _SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)

    def __enter__(self) -> '_Interrupts':
        self._previous = {}
        for signum in self._SIGNALS:
            try:
                self._previous[signum] = signal.signal(signum, self._caught)
            except ValueError:  # not the main thread: the caller handles signals
                pass
        return self

    def _caught(self, signum, frame) -> None:
        for other in self._previous:
            signal.signal(other, signal.SIG_IGN)
        raise KeyboardInterrupt

    def __exit__(self, *exc_info) -> None:
        for signum, handler in self._previous.items():
            signal.signal(signum, handler)


def check_annotate_path(path: Path | None, with_input: bool) -> None:
    """Refuse a bad ``--annotate`` target before the replay, in one line."""
    if path is None:
        raise ConfigError('--annotate-with-input needs --annotate OUT.mcap')
    if path.suffix != '.mcap':
        raise ConfigError(f'--annotate {path}: the file name must end in .mcap')
    if path.is_dir():
        raise ConfigError(f'--annotate {path}: is a directory')
    if not path.parent.is_dir():
        raise ConfigError(f'--annotate {path}: no directory {path.parent}')


def _encoders() -> dict:
    from mcap_ros2._dynamic import serialize_dynamic

    from mati_monitor.bag import definition_text

    encoders = {}
    for msg_type in (STATUS_TYPE, INTERVAL_TYPE, EVENTS_TYPE):
        encoders[msg_type] = serialize_dynamic(msg_type, definition_text(msg_type))[msg_type]
    return encoders


def _ticks(inputs: Sequence[LoopInput]) -> np.ndarray:
    firsts = [int(item.receive[0]) for item in inputs if item.receive.size]
    ends = [item.end_ns for item in inputs if item.end_ns is not None]
    if not firsts or not ends:
        return np.zeros(0, dtype=np.int64)
    start, end = min(firsts), max(ends)
    ticks = np.arange(start, end, TICK_NS, dtype=np.int64)
    return np.append(ticks, np.int64(end))


def write_annotation(
    path: str | os.PathLike, inputs: Sequence[LoopInput], *, end_of_bag: str = 'silence',
    status_topic: str = STATUS_TOPIC, copy_from: Sequence[str | os.PathLike] = (),
) -> Path:
    """Write the annotation MCAP of a replay; return its path.

    Parameters
    ----------
    path : path
        The ``.mcap`` file to write (as ``<path>.part`` until complete).
    inputs : sequence of LoopInput
        From :class:`Annotation` after :func:`~mati_monitor.replay._replay.replay_bags`.
    end_of_bag : {'silence', 'ignore'}
        As given to replay: whether the last status checks the silence to the end.
    status_topic : str
        The node's ``status_topic`` (the layout's ``/mati_status``).
    copy_from : sequence of path
        Bags whose messages of the loops' topics are copied too (``--annotate-with-input``).

    Raises
    ------
    BagError
        If the file cannot be written.
    """
    from mati_monitor.bag import BagWriter

    path = Path(path)
    if path.suffix != '.mcap':
        raise ConfigError(f'--annotate {path}: the file name must end in .mcap')
    encoders = _encoders()
    ticks = _ticks(inputs)
    monitors = [monitor_for(item.plan) for item in inputs]
    cuts = [np.searchsorted(item.receive, ticks, side='right') for item in inputs]
    done = [0] * len(inputs)
    topics = [(interval_topic(status_topic, item.loop.name),
               events_topic(status_topic, item.loop.name)) for item in inputs]
    try:
        writer = BagWriter(path, fsync=True)
    except OSError as exc:
        raise BagError(f'--annotate {path}: cannot write: {exc.strerror or exc}') from None
    with writer, _Interrupts():
        for number, tick in enumerate(ticks.tolist()):
            last = number == ticks.size - 1
            reports = []
            for index, (item, monitor) in enumerate(zip(inputs, monitors, strict=True)):
                stop = int(cuts[index][number]) if not last else item.stamps.size
                events = list(monitor.observe_many(item.stamps[done[index]:stop],
                                                   item.channels[done[index]:stop],
                                                   item.receive[done[index]:stop]))
                done[index] = stop
                newest = monitor.newest_ns
                now = max(tick, newest) if newest is not None else tick
                if last:
                    events += monitor.flush()
                    now = newest if newest is not None else 0
                    if end_of_bag == 'silence' and item.end_ns is not None:
                        events += monitor.check_deadline(item.end_ns)
                        now = max(now, item.end_ns)
                for event in events:
                    report = event_report(item.loop.name, event)
                    if report is not None:
                        at = max(int(event.stamp_ns), 0)
                        writer.add_message(topics[index][1], EVENTS_TYPE,
                                           encoders[EVENTS_TYPE](report_dict(report)), at, at)
                status = monitor.status(now)
                reports.append(status_report(status, item.plan))
                values = interval_dict(interval_values(status, item.plan), INTERVAL_LAYOUT)
                writer.add_message(topics[index][0], INTERVAL_TYPE,
                                   encoders[INTERVAL_TYPE](values), tick, tick)
            writer.add_message(status_topic, STATUS_TYPE,
                               encoders[STATUS_TYPE](array_dict(reports, tick)), tick, tick)
        for bag_path in copy_from:
            _copy_input(writer, Path(bag_path),
                        {chan.topic for item in inputs for chan in item.loop.channels})
    return writer.path


def _copy_input(writer, bag_path: Path, topics: set[str]) -> None:
    """Copy the messages of ``topics`` from one bag, with their schemas, as they are stored."""
    from mati_monitor.bag import definition_text, open_bag

    with open_bag(bag_path) as bag:
        present = [topic for topic in bag.topics if topic in topics]
        encoding = getattr(bag, 'encoding', 'cdr')
        channels = {}
        for topic in present:
            info = bag.topic_info(topic)
            text = info.definition
            if not text and encoding == 'cdr':
                try:
                    text = definition_text(info.msg_type)
                except ConfigError:
                    text = ''
            # ROS 1 schemas are named pkg/Type.
            name = info.msg_type.replace('/msg/', '/') if encoding == 'ros1' else info.msg_type
            schema_encoding = 'ros1msg' if encoding == 'ros1' else 'ros2msg'
            schema_id = writer.register_schema(name, schema_encoding, text.encode()) \
                if text else 0
            channels[topic] = writer.register_channel(topic, encoding, schema_id,
                                                      dict(info.metadata))
        for message in bag.messages(present):
            writer.add_raw_message(channels[message.topic], message.log_time_ns,
                                   message.publish_time_ns, message.data)
