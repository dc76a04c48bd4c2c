"""Write rosbag2-compatible MCAP files: :class:`BagWriter` (one file), :class:`SplitWriter`.

The files are bare ``.mcap`` files that Jazzy's ``ros2 bag info/play``, Foxglove,
``mcap_ros2`` and ``rosbags`` open: profile ``ros2``, schemas named ``pkg/msg/Type`` with
encoding ``ros2msg`` (text from :func:`mati_monitor.bag.definition_text`), channels
with message encoding ``cdr`` and the ``offered_qos_profiles`` metadata rosbag2 writes; log
time is the receive time, publish time the source time, as in rosbag2. A file is written under
``<name>.part`` and renamed when finished, in small chunks flushed every ``flush_interval_s``,
so a writer killed by SIGKILL leaves a ``.part`` file that
:func:`mati_monitor.bag.recover` (``mati recover FILE``) turns into a valid MCAP, losing
at most the last flush interval. The records themselves are written by mcap's ``Writer``.
"""

import os
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import IO, Any

from mati_monitor.bag._msgdefs import definition_text, normalize_type
from mati_monitor.bag._qos import offered_qos_yaml
from mati_monitor.bag._records import (
    LIBRARY,
    MESSAGE_ENCODING,
    PART_SUFFIX,
    PROFILE,
    SCHEMA_ENCODING,
    channel_record_size,
    message_record_size,
    schema_record_size,
)
from mati_monitor.errors import BagError, ConfigError

__all__ = ['BagWriter', 'SplitWriter']


class _CountingStream:
    """The stream mcap's ``Writer`` writes to: the file, counting the bytes handed to it.

    mcap writes to its stream only when it closes a chunk (and for metadata, attachments,
    the header and the summary), so a count that did not move across a call means the record
    went into the chunk it holds in memory. Counting also spares a ``tell`` system call per
    message.
    """

    __slots__ = ('_file', 'written')

    def __init__(self, file: IO[bytes]) -> None:
        self._file = file
        self.written = file.tell()

    def write(self, data: bytes) -> int:
        self.written += len(data)
        return self._file.write(data)

    def tell(self) -> int:
        return self.written

    def flush(self) -> None:
        self._file.flush()


class BagWriter:
    """Write one rosbag2-compatible ``.mcap`` file.

    The file is written as ``<path>.part`` and renamed to ``path`` by :meth:`finish`, which
    may be called more than once; leaving a ``with`` block finishes the file too.

    Parameters
    ----------
    path : str or Path
        Final file name (``.mcap``).
    chunk_size : int or None
        Bytes per chunk; None writes messages unchunked (no message indexes).
    compression : {'none', 'zstd', 'lz4'}
        Chunk compression. rosbag2 writes uncompressed chunks by default.
    flush_interval_s : float
        Close the current chunk and flush the file when this long has passed since the last
        flush (checked when a message is added, and by :meth:`flush`). This bounds what a
        SIGKILL loses.
    qos_yaml : str
        ``offered_qos_profiles`` of every channel, see :func:`offered_qos_yaml`.
    qos_for : callable, optional
        ``qos_for(topic)``: the ``offered_qos_profiles`` YAML of the topic's publishers, asked
        when a topic's channel is registered (the node asks the ROS graph); None, an empty
        string or an exception gives ``qos_yaml``.
    allow_unknown_types : bool
        Write messages of types whose ``.msg`` file is not installed on a channel without a
        schema (raw bytes kept, not decodable) instead of raising :class:`ConfigError`.
    fsync : bool
        ``os.fsync`` the file before renaming it.
    """

    def __init__(
        self, path: str | os.PathLike, *, chunk_size: int | None = 64 * 1024,
        compression: str = 'none', flush_interval_s: float = 0.2,
        qos_yaml: str | None = None, allow_unknown_types: bool = False, fsync: bool = True,
        qos_for: Callable[[str], str | None] | None = None,
    ) -> None:
        from mcap.writer import CompressionType, Writer

        kinds = {'none': CompressionType.NONE, 'zstd': CompressionType.ZSTD,
                 'lz4': CompressionType.LZ4}
        if compression not in kinds:
            raise ConfigError(f'compression {compression!r} is not one of {", ".join(kinds)}')
        if chunk_size is not None and chunk_size <= 0:
            raise ConfigError(f'chunk_size {chunk_size} must be positive or None')
        if not flush_interval_s > 0:
            raise ConfigError(f'flush_interval_s {flush_interval_s} must be positive')
        self.path = Path(path)
        self.temp_path = self.path.with_name(self.path.name + PART_SUFFIX)
        self._qos = qos_yaml if qos_yaml is not None else offered_qos_yaml()
        self._qos_for = qos_for
        self._allow_unknown = allow_unknown_types
        self._fsync = fsync
        self._flush_ns = int(flush_interval_s * 1e9)
        self._stream: IO[bytes] | None = open(self.temp_path, 'wb')  # noqa: SIM115
        self._counted = _CountingStream(self._stream)
        self._chunked = chunk_size is not None
        # Bytes of the records in the chunk mcap's Writer holds in memory (uncompressed).
        self._open_chunk = 0
        try:
            self._writer = Writer(
                self._counted, chunk_size=chunk_size or 1, compression=kinds[compression],
                use_chunking=self._chunked)
            self._writer.start(profile=PROFILE, library=LIBRARY)
            self._stream.flush()
        except BaseException:
            self._stream.close()
            raise
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, tuple[int, str, str]] = {}
        self._last_flush = time.monotonic_ns()
        self._finished = False
        self._footer = False     # summary and footer handed to the stream
        self._synced = False
        self._renamed = False
        #: Messages written so far.
        self.message_count = 0

    # The context manager finishes the file even after an exception: evidence is kept.
    def __enter__(self) -> 'BagWriter':
        return self

    def __exit__(self, *exc_info: Any) -> None:
        self.finish()

    @property
    def finished(self) -> bool:
        """Whether :meth:`finish` has run."""
        return self._finished

    @property
    def bytes_written(self) -> int:
        """Size of the file so far, counting the chunk still in memory (uncompressed)."""
        if self._stream is None:
            return (self.path if self._renamed else self.temp_path).stat().st_size
        # The open chunk is not in the file yet; its size is what a split must count.
        return self._counted.written + self._open_chunk

    def _into_chunk(self, record_size: int, before: int) -> None:
        """Account for a record of ``record_size`` bytes given to the writer when
        ``before`` bytes had been written: it went into the open chunk, or (the count moved)
        the chunk holding it was written out."""
        if self._chunked:
            if self._counted.written != before:
                self._open_chunk = 0
            else:
                self._open_chunk += record_size

    def _check_open(self) -> None:
        if self._finished:
            raise BagError(f'{self.path}: writer is already finished')

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        """Register a schema as it is (used by the recovery); return its id."""
        self._check_open()
        before = self._counted.written
        schema_id = self._writer.register_schema(name=name, encoding=encoding, data=data)
        self._into_chunk(schema_record_size(name, encoding, data), before)
        return schema_id

    def register_channel(
        self, topic: str, message_encoding: str, schema_id: int,
        metadata: Mapping[str, str] | None = None,
    ) -> int:
        """Register a channel as it is (used by the recovery); return its id."""
        self._check_open()
        metadata = dict(metadata or {})
        before = self._counted.written
        channel_id = self._writer.register_channel(
            topic=topic, message_encoding=message_encoding, schema_id=schema_id,
            metadata=metadata)
        self._into_chunk(channel_record_size(topic, message_encoding, metadata), before)
        return channel_id

    def _topic_qos(self, topic: str) -> str:
        if self._qos_for is not None:
            try:
                qos = self._qos_for(topic)
            except Exception:  # noqa: BLE001 - a lookup failure must not stop writing
                qos = None
            if qos:
                return qos
        return self._qos

    def _channel(self, topic: str, msg_type: str) -> int:
        known = self._channels.get(topic)
        if known is not None:
            if known[1] != msg_type and normalize_type(msg_type) != known[2]:
                raise ConfigError(
                    f'topic {topic} was written as {known[2]}, now given as {msg_type}')
            return known[0]
        name = normalize_type(msg_type)
        schema_id = self._schemas.get(name)
        if schema_id is None:
            try:
                text = definition_text(name)
            except ConfigError:
                if not self._allow_unknown:
                    raise
                schema_id = 0  # MCAP: a channel without schema
            else:
                schema_id = self.register_schema(name, SCHEMA_ENCODING, text.encode())
            self._schemas[name] = schema_id
        channel_id = self.register_channel(
            topic, MESSAGE_ENCODING, schema_id, {'offered_qos_profiles': self._topic_qos(topic)})
        self._channels[topic] = (channel_id, msg_type, name)
        return channel_id

    def add_message(
        self, topic: str, msg_type: str, data: bytes, log_time_ns: int, publish_time_ns: int,
        sequence: int = 0,
    ) -> None:
        """Append one serialized message.

        Parameters
        ----------
        topic, msg_type : str
            Topic name and ``pkg/msg/Type``; the first message of a topic registers its
            channel (and the type's schema).
        data : bytes
            CDR bytes as received (``raw=True`` subscription).
        log_time_ns, publish_time_ns : int
            Receive time and source time in nanoseconds, as rosbag2 stores them.
        """
        self._check_open()
        if log_time_ns < 0 or publish_time_ns < 0:
            raise ConfigError(f'{topic}: negative time ({log_time_ns}, {publish_time_ns} ns); '
                              'MCAP times are unsigned')
        channel_id = self._channel(topic, msg_type)
        before = self._counted.written
        self._writer.add_message(
            channel_id=channel_id, log_time=int(log_time_ns), data=data,
            publish_time=int(publish_time_ns), sequence=sequence & 0xFFFFFFFF)
        self._into_chunk(message_record_size(len(data)), before)
        self.message_count += 1
        if time.monotonic_ns() - self._last_flush >= self._flush_ns:
            self.flush()

    def add_raw_message(
        self, channel_id: int, log_time_ns: int, publish_time_ns: int, data: bytes,
        sequence: int = 0,
    ) -> None:
        """Append a message to a channel from :meth:`register_channel`."""
        self._check_open()
        before = self._counted.written
        self._writer.add_message(
            channel_id=channel_id, log_time=log_time_ns, data=data,
            publish_time=publish_time_ns, sequence=sequence)
        self._into_chunk(message_record_size(len(data)), before)
        self.message_count += 1

    def add_metadata(self, name: str, data: Mapping[str, Any]) -> None:
        """Write an MCAP metadata record; values are converted to ``str``."""
        self._check_open()
        self._writer.add_metadata(name, {str(k): str(v) for k, v in data.items()})

    def add_attachment(
        self, name: str, media_type: str, data: bytes, log_time_ns: int,
        create_time_ns: int = 0,
    ) -> None:
        """Write an MCAP attachment record."""
        self._check_open()
        self._writer.add_attachment(
            create_time=create_time_ns, log_time=log_time_ns, name=name,
            media_type=media_type, data=data)

    def flush(self, *, if_due: bool = False) -> None:
        """Close the current chunk and hand everything to the operating system.

        With ``if_due`` only when ``flush_interval_s`` has passed since the last flush.
        """
        if self._finished:
            return
        if if_due and time.monotonic_ns() - self._last_flush < self._flush_ns:
            return
        before = self._counted.written
        self._writer.flush()
        self._into_chunk(0, before)  # a chunk without messages stays open
        self._last_flush = time.monotonic_ns()

    def finish(self) -> Path:
        """Write the summary and footer, close the file and rename it to :attr:`path`.

        A call cut short after the footer (an exception in flush, fsync or rename) can be
        repeated and completes the file; one cut short while the summary was being written
        leaves the ``.part`` file (for :func:`~mati_monitor.bag.recover`) and raises
        :class:`BagError` again.
        """
        if self._renamed:
            return self.path
        if not self._finished:
            self._finished = True
            self._writer.finish()
            self._footer = True
        stream = self._stream
        if stream is not None:
            if not self._footer:
                self.abandon()
                raise BagError(f'{self.temp_path}: finishing was interrupted while the summary '
                               'was written; mati recover restores the file')
            try:
                stream.flush()
                if self._fsync:
                    os.fsync(stream.fileno())
                    self._synced = True
            finally:
                self._stream = None
                stream.close()
        elif not self._footer:
            raise BagError(f'{self.temp_path}: the file was abandoned; mati recover restores it')
        if self._fsync and not self._synced:   # resumed: the close flushed, sync it now
            with open(self.temp_path, 'rb') as done:
                os.fsync(done.fileno())
            self._synced = True
        os.replace(self.temp_path, self.path)
        self._renamed = True
        return self.path

    def abandon(self) -> None:
        """Close the file without finishing it and leave the ``.part`` file for recovery."""
        self._finished = True
        stream, self._stream = self._stream, None
        if stream is None:
            return
        try:
            stream.close()
        except OSError:
            pass


class SplitWriter:
    """Write messages into a series of files ``<prefix>_<n>.mcap`` of bounded size.

    A new file is started before a message when the current one holds ``max_bytes`` or
    more; each file is a complete :class:`BagWriter` file (schemas and channels repeated).

    Parameters
    ----------
    directory : str or Path
        Where the files go (created if missing).
    prefix : str
        File name prefix.
    max_bytes : int
        Size at which a file is finished and the next one started.
    on_finish : callable, optional
        Called with the :class:`Path` of each finished file.
    **options
        Passed to :class:`BagWriter` (e.g. ``qos_for``).
    """

    def __init__(
        self, directory: str | os.PathLike, prefix: str, max_bytes: int, *,
        on_finish: Any = None, **options: Any,
    ) -> None:
        if max_bytes <= 0:
            raise ConfigError(f'max_bytes {max_bytes} must be positive')
        self.directory = Path(directory)
        self.prefix = prefix
        self.max_bytes = int(max_bytes)
        self._options = options
        self._on_finish = on_finish
        self._index = 0
        self._writer: BagWriter | None = None
        self._finished = False
        #: Files finished so far, oldest first.
        self.finished_files: list[Path] = []
        self.directory.mkdir(parents=True, exist_ok=True)

    def __enter__(self) -> 'SplitWriter':
        return self

    def __exit__(self, *exc_info: Any) -> None:
        self.finish()

    def _current(self) -> BagWriter:
        if self._finished:
            raise BagError(f'{self.directory}: split writer is already finished')
        writer = self._writer
        if writer is not None and writer.message_count and writer.bytes_written >= self.max_bytes:
            self._close_current()
            writer = None
        if writer is None:
            path = self.directory / f'{self.prefix}_{self._index}.mcap'
            self._index += 1
            writer = self._writer = BagWriter(path, **self._options)
        return writer

    def _close_current(self) -> None:
        writer = self._writer
        if writer is not None:
            path = writer.finish()   # kept until renamed: a finish cut short can be repeated
            self._writer = None
            self.finished_files.append(path)
            if self._on_finish is not None:
                self._on_finish(path)

    def add_message(
        self, topic: str, msg_type: str, data: bytes, log_time_ns: int, publish_time_ns: int,
    ) -> None:
        """Append one message, see :meth:`BagWriter.add_message`."""
        self._current().add_message(topic, msg_type, data, log_time_ns, publish_time_ns)

    def add_metadata(self, name: str, data: Mapping[str, Any]) -> None:
        """Write a metadata record into the current file."""
        self._current().add_metadata(name, data)

    def flush(self, *, if_due: bool = False) -> None:
        """Flush the current file, see :meth:`BagWriter.flush`."""
        if self._writer is not None:
            self._writer.flush(if_due=if_due)

    def finish(self) -> list[Path]:
        """Finish the current file; return all finished files."""
        self._finished = True
        self._close_current()
        return list(self.finished_files)

    def abandon(self) -> None:
        """Stop without finishing the current file (it stays as ``.part``)."""
        self._finished = True
        writer, self._writer = self._writer, None
        if writer is not None:
            writer.abandon()
