"""Evidence of MATI violations: the raw messages around each violation, as MCAP files.

One :class:`EventRecorder` serves one monitored loop. Every message of the loop (and the
loop's own ``/mati_status`` diagnostics) is offered to :meth:`EventRecorder.add`, which keeps
the serialized bytes of the last ``pre_trigger_ns`` in a ring buffer also bounded in bytes.
When the monitor reports a violation, :meth:`EventRecorder.trigger` opens
``<log_dir>/<loop>/<UTC time>_<loop>.mcap`` (written as ``.part`` and renamed when done),
writes the buffer into it and keeps writing for ``post_trigger_ns``; further violations in
that window join the same file, each as an MCAP metadata record ``mati_violation``.
:meth:`EventRecorder.poll` (from a timer) closes files whose window has passed.

Recording never raises into the caller: a log directory that cannot be written, or a full
disk, disables recording and leaves the reason in :attr:`EventRecorder.error` for the status
message. Disk use is bounded by ``max_log_bytes``: after each finished file the oldest
finished evidence files under ``log_dir`` are deleted first (only files named as the
recorder names them, in their loop's folder: other files in ``log_dir`` are left alone;
the names and the budget live in :mod:`mati_monitor.bag._evidence`).

No ROS import: messages arrive as bytes and times as integer nanoseconds.
"""

import os
import threading
from collections import deque
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from mati_monitor.bag._evidence import (
    EVENT_METADATA,
    STATUS_TOPIC,
    STATUS_TYPE,
    VIOLATION_KEYS,
    VIOLATION_METADATA,
    event_file_name,
    evidence_pattern,
    loop_folder,
    prune_logs,
    utc_stamp,
)
from mati_monitor.bag._records import PART_SUFFIX
from mati_monitor.bag._writer import BagWriter, SplitWriter
from mati_monitor.errors import ConfigError

__all__ = ['EventRecorder', 'RECORD_MODES']

#: ``off``: nothing; ``events``: a file per violation window; ``all``: everything, split.
RECORD_MODES = ('off', 'events', 'all')

# Bytes charged per buffered message on top of its data (tuple, ints, references).
_ITEM_OVERHEAD = 120


class EventRecorder:
    """Ring buffer and evidence files of one loop.

    Parameters
    ----------
    loop : str
        Loop name (characters other than letters, digits, ``_.-`` become ``_`` in names).
    log_dir : str or Path
        Root of the evidence files; this loop writes into ``log_dir/<loop>/``.
    mode : {'events', 'all', 'off'}
        ``events``: files around violations; ``all``: every message, in files of
        ``split_bytes`` (``<UTC>_<loop>_all_<n>.mcap``), violations as metadata; ``off``.
    pre_trigger_ns, post_trigger_ns : int
        Time kept before a violation (counted back from the newest buffered message) and
        recorded after it.
    max_buffer_bytes : int
        Bound of the ring buffer (message bytes plus a small per-message charge).
    max_log_bytes : int
        Bound of the finished files under ``log_dir``; the oldest go first.
    max_event_ns : int
        Longest event file: a loop that keeps violating gets a new file after this long.
    split_bytes : int
        File size of ``all`` mode.
    status_topic : str
        Topic name under which :meth:`add_status` messages are stored.
    max_violations_per_file : int
        Metadata records per file; further violations are only counted (``mati_event``).
    flush_interval_s : float
        How often open files are flushed (bounds what a crash loses).
    qos_for : callable, optional
        ``qos_for(topic)``: the ``offered_qos_profiles`` YAML of the topic's publishers for
        the channel metadata (the node asks the ROS graph), or None for the default profile.
    """

    def __init__(
        self, loop: str, log_dir: str | os.PathLike, *, mode: str = 'events',
        pre_trigger_ns: int = 2_000_000_000, post_trigger_ns: int = 2_000_000_000,
        max_buffer_bytes: int = 64 * 2**20, max_log_bytes: int = 2**30,
        max_event_ns: int = 60_000_000_000, split_bytes: int = 256 * 2**20,
        status_topic: str = STATUS_TOPIC, max_violations_per_file: int = 1000,
        flush_interval_s: float = 0.2, qos_for: Callable[[str], str | None] | None = None,
    ) -> None:
        if not os.fspath(log_dir).strip():
            raise ConfigError('log_dir is empty: give the directory of the evidence files')
        if mode not in RECORD_MODES:
            raise ConfigError(f'record mode {mode!r} is not one of {", ".join(RECORD_MODES)}')
        for name, value in (('pre_trigger_ns', pre_trigger_ns),
                            ('post_trigger_ns', post_trigger_ns)):
            if value < 0:
                raise ConfigError(f'{name} {value} must not be negative')
        for name, value in (('max_buffer_bytes', max_buffer_bytes),
                            ('max_log_bytes', max_log_bytes), ('max_event_ns', max_event_ns),
                            ('split_bytes', split_bytes),
                            ('max_violations_per_file', max_violations_per_file)):
            if value <= 0:
                raise ConfigError(f'{name} {value} must be positive')
        safe = loop_folder(loop)
        if not safe:
            raise ConfigError(f'loop name {loop!r} gives no usable file name')
        self.loop = loop
        self.mode = mode
        self.log_dir = Path(log_dir)
        self.directory = self.log_dir / safe
        self.status_topic = status_topic
        self._name = safe
        self._pre_ns = int(pre_trigger_ns)
        self._post_ns = int(post_trigger_ns)
        self._max_buffer = int(max_buffer_bytes)
        self._max_log = int(max_log_bytes)
        self._max_event_ns = int(max_event_ns)
        self._split_bytes = int(split_bytes)
        self._max_records = int(max_violations_per_file)
        self._writer_options = {'chunk_size': 64 * 1024, 'flush_interval_s': flush_interval_s,
                                'allow_unknown_types': True, 'qos_for': qos_for}
        self._lock = threading.Lock()
        self._buffer: deque[tuple[str, str, bytes, int, int]] = deque()
        self._buffer_bytes = 0
        self._writer: BagWriter | None = None
        self._split: SplitWriter | None = None
        self._window_start = 0
        self._window_end = 0
        self._violations = 0
        self._finished: list[Path] = []
        self._closed = False
        #: Why recording stopped (unwritable or full log directory), None while it works;
        #: a reason such as ``'No space left on device (/var/log/mati/arm/...)'``.
        self.error: str | None = None
        #: Violations reported to :meth:`trigger` over the recorder's life.
        self.violations = 0
        #: Unfinished files of this loop found at start (a run killed while writing),
        #: oldest first: ``mati recover FILE`` restores each; the recorder leaves them alone.
        self.stale_parts: tuple[Path, ...] = ()
        if mode != 'off':
            try:
                self.directory.mkdir(parents=True, exist_ok=True)
                if not os.access(self.directory, os.W_OK | os.X_OK):
                    raise PermissionError(f'{self.directory} is not writable')
                own = evidence_pattern(safe)
                self.stale_parts = tuple(sorted(
                    path for path in self.directory.glob('*.mcap.part')
                    if own.fullmatch(path.name.removesuffix('.part'))))
            except OSError as exc:
                self._fail(exc)

    # ---------------------------------------------------------------------------------------
    @property
    def enabled(self) -> bool:
        """Whether messages are still being recorded."""
        return self.mode != 'off' and self.error is None and not self._closed

    @property
    def recording(self) -> bool:
        """Whether an event file is open (inside a violation window)."""
        return self._writer is not None

    @property
    def finished_files(self) -> list[Path]:
        """Files this recorder finished and that were not pruned since, oldest first."""
        return list(self._finished)

    @property
    def buffered(self) -> tuple[int, int]:
        """Messages and bytes (with the per-message charge) in the ring buffer."""
        return len(self._buffer), self._buffer_bytes

    def _open_path(self) -> Path | None:
        """The file being written (a write error such as ENOSPC names none itself)."""
        writer = self._writer
        if writer is None and self._split is not None:
            writer = getattr(self._split, '_writer', None)
        return None if writer is None else writer.temp_path

    def _fail(self, exc: BaseException) -> None:
        reason = getattr(exc, 'strerror', None) or str(exc) or type(exc).__name__
        # A failed write() carries no file name: name the file being written, else the
        # loop's folder, so that the log line says where the disk is full.
        where = getattr(exc, 'filename', None) or self._open_path() or self.directory
        self.error = f'{reason} ({where})'
        self._buffer.clear()
        self._buffer_bytes = 0
        writer, self._writer = self._writer, None
        split, self._split = self._split, None
        # Leave what was written as .part: `mati recover FILE` salvages it.
        for target in (writer, split):
            if target is not None:
                try:
                    target.abandon()
                except Exception:  # noqa: BLE001 - already failing; keep the first reason
                    pass

    # ---------------------------------------------------------------------------------------
    def add(self, topic: str, msg_type: str, data: bytes, log_ns: int, pub_ns: int) -> None:
        """Offer one serialized message of the loop (receive time, source time in ns)."""
        if self.error is not None or self._closed or self.mode == 'off':
            return
        with self._lock:
            if self.mode == 'all':
                self._add_all(topic, msg_type, data, log_ns, pub_ns)
                return
            buffer = self._buffer
            buffer.append((topic, msg_type, data, log_ns, pub_ns))
            self._buffer_bytes += len(data) + _ITEM_OVERHEAD
            while len(buffer) > 1 and (self._buffer_bytes > self._max_buffer
                                       or log_ns - buffer[0][3] > self._pre_ns):
                self._buffer_bytes -= len(buffer.popleft()[2]) + _ITEM_OVERHEAD
            if self._writer is not None:
                try:
                    self._writer.add_message(topic, msg_type, data, log_ns, pub_ns)
                except Exception as exc:  # noqa: BLE001 - never raise into the hot path
                    self._fail(exc)

    def add_status(self, data: bytes, log_ns: int) -> None:
        """Offer one serialized ``diagnostic_msgs/msg/DiagnosticArray`` of this loop."""
        self.add(self.status_topic, STATUS_TYPE, data, log_ns, log_ns)

    def _add_all(self, topic: str, msg_type: str, data: bytes, log_ns: int,
                 pub_ns: int) -> None:
        try:
            if self._split is None:
                self._split = SplitWriter(
                    self.directory, f'{utc_stamp(log_ns)}_{self._name}_all', self._split_bytes,
                    on_finish=self._on_finished, **self._writer_options)
            self._split.add_message(topic, msg_type, data, log_ns, pub_ns)
        except Exception as exc:  # noqa: BLE001 - never raise into the hot path
            self._fail(exc)

    # ---------------------------------------------------------------------------------------
    def trigger(self, event_info: Mapping[str, Any], now_ns: int) -> None:
        """Record a violation: open (or extend) the event file and add its metadata.

        Parameters
        ----------
        event_info : mapping
            Facts of the violation: ``kind``, ``interval_s``, ``mati_s``, ``stamp_ns``,
            ``prev_stamp_ns``, ``channel``, ``prev_channel`` (``loop`` defaults to this
            loop); values are stored as strings, extra keys too.
        now_ns : int
            Current time; the file stays open until ``now_ns + post_trigger_ns``.
        """
        if self.error is not None or self._closed or self.mode == 'off':
            return
        with self._lock:
            self.violations += 1
            record = {key: '' for key in VIOLATION_KEYS}
            record['loop'] = self.loop
            record.update({str(k): '' if v is None else str(v) for k, v in event_info.items()})
            try:
                if self.mode == 'all':
                    if self._split is None:
                        self._split = SplitWriter(
                            self.directory, f'{utc_stamp(now_ns)}_{self._name}_all',
                            self._split_bytes, on_finish=self._on_finished,
                            **self._writer_options)
                    self._split.add_metadata(VIOLATION_METADATA, record)
                    return
                if self._writer is not None and now_ns >= self._window_end:
                    self._finish_event()  # the window passed before poll() saw it
                if self._writer is None:
                    self._open_event(now_ns)
                self._window_end = max(self._window_end, now_ns + self._post_ns)
                self._violations += 1
                if self._violations <= self._max_records:
                    self._writer.add_metadata(VIOLATION_METADATA, record)
            except Exception as exc:  # noqa: BLE001 - never raise into the caller
                self._fail(exc)

    def _open_event(self, now_ns: int) -> None:
        name = event_file_name(self._name, now_ns)
        path = self.directory / name
        number = 1
        while path.exists() or path.with_name(path.name + PART_SUFFIX).exists():
            path = self.directory / f'{name[:-len(".mcap")]}_{number}.mcap'
            number += 1
        try:
            writer = BagWriter(path, **self._writer_options)
        except OSError:
            # Nothing to recover from a file whose header did not fit (a full disk): do not
            # leave it as a .part that the next start would warn about.
            part = path.with_name(path.name + PART_SUFFIX)
            try:
                if part.stat().st_size < 64:
                    part.unlink()
            except OSError:
                pass
            raise
        self._writer = writer
        self._window_start = now_ns
        self._window_end = now_ns
        self._violations = 0
        for item in self._buffer:
            writer.add_message(*item)
        writer.flush()

    def _finish_event(self) -> None:
        writer = self._writer
        if writer is None:
            return
        if not writer.finished:
            writer.add_metadata(EVENT_METADATA, {
                'loop': self.loop, 'violations': self._violations,
                'violations_not_recorded': max(0, self._violations - self._max_records),
                'window_start_ns': self._window_start, 'window_end_ns': self._window_end,
                'messages': writer.message_count,
            })
        # Forgotten only once renamed: a finish cut short is completed by the next call
        # (close() on shutdown) instead of leaving a complete file as .part.
        path = writer.finish()
        self._writer = None
        self._on_finished(path)

    def _on_finished(self, path: Path) -> None:
        self._finished.append(path)
        deleted = prune_logs(self.log_dir, self._max_log, keep=(path,))
        if deleted:
            gone = set(deleted)
            self._finished = [p for p in self._finished if p not in gone]

    # ---------------------------------------------------------------------------------------
    def poll(self, now_ns: int) -> list[Path]:
        """Close the event file once its window has passed; flush open files when due.

        Returns the files finished by this call.
        """
        if self.error is not None or self._closed:
            return []
        with self._lock:
            before = len(self._finished)
            try:
                writer = self._writer
                if writer is not None:
                    if (now_ns >= self._window_end
                            or now_ns - self._window_start >= self._max_event_ns
                            or writer.bytes_written >= self._max_log):
                        self._finish_event()
                    else:
                        writer.flush(if_due=True)
                if self._split is not None:
                    self._split.flush(if_due=True)
            except Exception as exc:  # noqa: BLE001 - never raise into the caller
                self._fail(exc)
            return self._finished[before:]

    def close(self) -> list[Path]:
        """Finish open files (on shutdown); return :attr:`finished_files`. Idempotent."""
        with self._lock:
            if not self._closed:
                self._closed = True
                try:
                    self._finish_event()
                    if self._split is not None:
                        split, self._split = self._split, None
                        split.finish()
                except Exception as exc:  # noqa: BLE001 - shutting down; report, go on
                    self._fail(exc)
                self._buffer.clear()
                self._buffer_bytes = 0
            return list(self._finished)
