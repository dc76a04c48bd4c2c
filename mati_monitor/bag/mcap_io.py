"""Write rosbag2-compatible MCAP files and read them back fast, without ROS.

Writing (:class:`BagWriter`, :class:`SplitWriter`) produces bare ``.mcap`` files that Jazzy's
``ros2 bag info/play``, Foxglove, ``mcap_ros2`` and ``rosbags`` open: profile ``ros2``,
schemas named ``pkg/msg/Type`` with encoding ``ros2msg`` (text from
:func:`mati_monitor.bag.msgdefs.definition_text`), channels with message encoding ``cdr`` and the
``offered_qos_profiles`` metadata rosbag2 writes; log time is the receive time, publish time
the source time, as in rosbag2. A file is written under ``<name>.part`` and renamed when
finished, in small chunks flushed every ``flush_interval_s``, so a writer killed by SIGKILL
leaves a ``.part`` file that :func:`recover` (``mati recover FILE``) turns into a valid MCAP,
losing at most the last flush interval.

Reading (:func:`open_bag`) accepts one ``.mcap`` file or a rosbag2 directory. The records are
parsed by a small streaming parser instead of the ``mcap`` reader: the record walk verifies
runs of equally sized messages with numpy at once, and header stamps come from the raw bytes
by :func:`mati_monitor.bag.cdr.header_stamps_at`, so :meth:`Bag.stamps` reads millions of
messages per second where decoding each message manages tens of thousands.
"""

import mmap
import os
import re
import struct
import time
import zlib
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, NamedTuple

import numpy as np

from mati_monitor import __version__
from mati_monitor.bag.cdr import gather_u64_le, has_header, header_stamps_at
from mati_monitor.bag.msgdefs import ROS2MSG, definition_text, normalize_type
from mati_monitor.errors import BagError, ConfigError, MatiError

try:  # the mcap package depends on these; guard anyway, they only matter for chunks
    import zstandard
except ImportError:  # pragma: no cover - zstandard is an mcap dependency
    zstandard = None
try:
    import lz4.frame as lz4_frame
except ImportError:  # pragma: no cover - lz4 is an mcap dependency
    lz4_frame = None

__all__ = [
    'PROFILE', 'MESSAGE_ENCODING', 'SCHEMA_ENCODING', 'LIBRARY', 'offered_qos_yaml',
    'BagWriter', 'SplitWriter', 'RawMessage', 'TopicInfo', 'Arrivals', 'Bag', 'open_bag',
    'RecoverResult', 'recover', 'PART_SUFFIX',
]

#: MCAP profile of rosbag2 files.
PROFILE = 'ros2'
#: Message encoding of ROS 2 serialized messages.
MESSAGE_ENCODING = 'cdr'
#: Schema encoding of ``.msg`` definitions.
SCHEMA_ENCODING = ROS2MSG
#: Library string written into the MCAP header.
LIBRARY = f'mati_monitor/{__version__}'
#: Suffix of files being written (renamed away by :meth:`BagWriter.finish`).
PART_SUFFIX = '.part'

_MAGIC = b'\x89MCAP0\r\n'
# Record opcodes (MCAP specification).
_HEADER, _FOOTER, _SCHEMA, _CHANNEL, _MESSAGE, _CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
_ATTACHMENT, _STATISTICS, _METADATA, _METADATA_INDEX, _DATA_END = 0x09, 0x0B, 0x0C, 0x0D, 0x0F
_FOOTER_SIZE = 1 + 8 + 20
# Message record: opcode(1) length(8) channel_id(2) sequence(4) log_time(8) publish_time(8).
_MESSAGE_HEAD = 31
_U16 = struct.Struct('<H')
_U32 = struct.Struct('<I')
_U64 = struct.Struct('<Q')
_RECORD_HEAD = struct.Struct('<BQ')
_MESSAGE_FIELDS = struct.Struct('<HIQQ')
_INFINITE = {'sec': 9223372036, 'nsec': 854775807}  # RMW_DURATION_INFINITE


def offered_qos_yaml(
    *, reliability: str = 'reliable', durability: str = 'volatile', depth: int = 10,
) -> str:
    """Return the ``offered_qos_profiles`` channel metadata rosbag2 (Jazzy) writes.

    One publisher offering ``keep_last(depth)``, the given reliability and durability,
    infinite deadline, lifespan and lease, automatic liveliness: the YAML of rosbag2's
    ``serialize_rclcpp_qos_vector`` with policies as strings (bag format version 9).
    ``ros2 bag play`` offers this profile when replaying the topic.
    """
    if reliability not in ('reliable', 'best_effort'):
        raise ConfigError(f'reliability {reliability!r} is not reliable or best_effort')
    if durability not in ('volatile', 'transient_local'):
        raise ConfigError(f'durability {durability!r} is not volatile or transient_local')
    infinite = f'\n    sec: {_INFINITE["sec"]}\n    nsec: {_INFINITE["nsec"]}'
    return (f'- history: keep_last\n  depth: {int(depth)}\n  reliability: {reliability}\n'
            f'  durability: {durability}\n  deadline:{infinite}\n  lifespan:{infinite}\n'
            f'  liveliness: automatic\n  liveliness_lease_duration:{infinite}\n'
            f'  avoid_ros_namespace_conventions: false')


# --------------------------------------------------------------------------------------------
# Writing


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
        try:
            self._writer = Writer(
                self._stream, chunk_size=chunk_size or 1, compression=kinds[compression],
                use_chunking=chunk_size is not None)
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
        # mcap's Writer keeps the open chunk private; its size is what a split must count.
        builder = getattr(self._writer, '_Writer__chunk_builder', None)
        return self._stream.tell() + int(getattr(builder, 'count', 0) or 0)

    def _check_open(self) -> None:
        if self._finished:
            raise BagError(f'{self.path}: writer is already finished')

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        """Register a schema as it is (used by :func:`recover`); return its id."""
        self._check_open()
        return self._writer.register_schema(name=name, encoding=encoding, data=data)

    def register_channel(
        self, topic: str, message_encoding: str, schema_id: int,
        metadata: Mapping[str, str] | None = None,
    ) -> int:
        """Register a channel as it is (used by :func:`recover`); return its id."""
        self._check_open()
        return self._writer.register_channel(
            topic=topic, message_encoding=message_encoding, schema_id=schema_id,
            metadata=dict(metadata or {}))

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
        self._writer.add_message(
            channel_id=channel_id, log_time=int(log_time_ns), data=data,
            publish_time=int(publish_time_ns), sequence=sequence & 0xFFFFFFFF)
        self.message_count += 1
        if time.monotonic_ns() - self._last_flush >= self._flush_ns:
            self.flush()

    def add_raw_message(
        self, channel_id: int, log_time_ns: int, publish_time_ns: int, data: bytes,
        sequence: int = 0,
    ) -> None:
        """Append a message to a channel from :meth:`register_channel`."""
        self._check_open()
        self._writer.add_message(
            channel_id=channel_id, log_time=log_time_ns, data=data,
            publish_time=publish_time_ns, sequence=sequence)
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
        self._writer.flush()
        self._last_flush = time.monotonic_ns()

    def finish(self) -> Path:
        """Write the summary and footer, close the file and rename it to :attr:`path`.

        A call cut short after the footer (an exception in flush, fsync or rename) can be
        repeated and completes the file; one cut short while the summary was being written
        leaves the ``.part`` file (for :func:`recover`) and raises :class:`BagError` again.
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

    @property
    def current_path(self) -> Path | None:
        """Final name of the file being written, if any."""
        return self._writer.path if self._writer is not None else None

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


# --------------------------------------------------------------------------------------------
# Low-level reading


def _decompress(compression: str, data: memoryview, size: int, where: str) -> np.ndarray:
    try:
        if compression == '':
            return np.frombuffer(data, dtype=np.uint8)
        if compression == 'zstd':
            if zstandard is None:  # pragma: no cover
                raise BagError(f'{where}: zstd chunk but the zstandard module is missing')
            out = zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
        elif compression == 'lz4':
            if lz4_frame is None:  # pragma: no cover
                raise BagError(f'{where}: lz4 chunk but the lz4 module is missing')
            out = lz4_frame.decompress(data)
        else:
            raise BagError(f'{where}: unsupported chunk compression {compression!r}')
    except MatiError:
        raise
    except Exception as exc:  # zstd / lz4 raise their own error types
        raise BagError(f'{where}: cannot decompress {compression} chunk: {exc}') from None
    if len(out) != size:
        raise BagError(f'{where}: chunk decompressed to {len(out)} bytes, expected {size}')
    return np.frombuffer(out, dtype=np.uint8)


def _gather_u64(arr: np.ndarray, positions: np.ndarray) -> np.ndarray:
    return gather_u64_le(arr, positions)


class _Walk:
    """Records of one contiguous region: structural records and blocks of messages."""

    __slots__ = ('records', 'messages', 'stop', 'truncated')

    def __init__(self) -> None:
        self.records: list[tuple[int, int, int]] = []  # (opcode, content start, content end)
        self.messages: list[np.ndarray] = []  # record start positions of Message records
        self.stop = 0
        self.truncated = False

    def message_positions(self) -> np.ndarray:
        if not self.messages:
            return np.zeros(0, dtype=np.int64)
        return np.concatenate(self.messages)


def _speculate(
    arr: np.ndarray, pos: int, end: int, sizes: list[int],
) -> tuple[np.ndarray | None, int]:
    """Verify many records that repeat the size pattern ``sizes`` from ``pos`` at once.

    Record ``i`` is known to start at its predicted position when records ``0..i-1`` were
    verified to be messages of the predicted sizes, so the verified prefix is exact.
    """
    period = sum(sizes)
    width = len(sizes)
    rel = np.cumsum([0] + sizes[:-1]).astype(np.int64)
    expected = np.array(sizes, dtype=np.uint64) - np.uint64(9)
    accepted = []
    periods = 64
    while True:
        fit = min(periods, (end - pos) // period)
        if fit <= 0:
            break
        starts = (pos + np.arange(fit, dtype=np.int64)[:, None] * period + rel).reshape(-1)
        lengths = _gather_u64(arr, starts + 1).reshape(fit, width)
        ok = ((arr[starts] == _MESSAGE).reshape(fit, width) & (lengths == expected)).reshape(-1)
        if ok.all():
            accepted.append(starts)
            pos += fit * period
            periods = min(periods * 8, 1 << 15)
            continue
        first = int(np.argmin(ok))
        if first:
            accepted.append(starts[:first])
        pos = int(starts[first])
        break
    if not accepted:
        return None, pos
    return np.concatenate(accepted), pos


def _walk(
    arr: np.ndarray, mv: memoryview, start: int, end: int, where: str, *,
    tolerant: bool = False, stop_at_data_end: bool = False,
) -> _Walk:
    """Walk the records in ``[start, end)``.

    Messages are stepped over one by one until a few repeat a size pattern (period 1 to 4);
    then :func:`_speculate` checks whole runs with numpy. Speculation that fails early
    backs off, so irregular streams cost little more than the plain loop.
    """
    walk = _Walk()
    pos = start
    pending: list[int] = []
    sizes: list[int] = []
    cooldown = 0
    backoff = 8
    unpack = _RECORD_HEAD.unpack_from
    while pos < end:
        if end - pos < 9:
            walk.truncated = True
            break
        opcode, length = unpack(mv, pos)
        size = 9 + length
        if size > end - pos:
            walk.truncated = True
            break
        if opcode != _MESSAGE:
            if pending:
                walk.messages.append(np.array(pending, dtype=np.int64))
                pending = []
            sizes = []
            if stop_at_data_end and opcode in (_DATA_END, _FOOTER):
                walk.records.append((opcode, pos + 9, pos + size))
                pos += size
                break
            walk.records.append((opcode, pos + 9, pos + size))
            pos += size
            continue
        pending.append(pos)
        pos += size
        sizes.append(size)
        if len(sizes) > 16:
            del sizes[:-8]
        if cooldown:
            cooldown -= 1
            continue
        count = len(sizes)
        for period in (1, 2, 3, 4):
            if count >= 2 * period + 1 and sizes[-period:] == sizes[-2 * period:-period]:
                pattern = sizes[-period:]
                block, pos = _speculate(arr, pos, end, pattern)
                if block is not None and block.size >= 32:
                    backoff = 8
                else:
                    cooldown = backoff
                    backoff = min(backoff * 2, 4096)
                if block is not None:
                    walk.messages.append(np.array(pending, dtype=np.int64))
                    walk.messages.append(block)
                    pending = []
                sizes = []
                break
    if pending:
        walk.messages.append(np.array(pending, dtype=np.int64))
    walk.stop = pos
    if walk.truncated and not tolerant:
        raise BagError(f'{where}: corrupt or truncated record at byte {pos}')
    return walk


def _string(mv: memoryview, pos: int) -> tuple[str, int]:
    (length,) = _U32.unpack_from(mv, pos)
    pos += 4
    return bytes(mv[pos:pos + length]).decode('utf-8', errors='replace'), pos + length


def _string_map(mv: memoryview, pos: int) -> tuple[dict[str, str], int]:
    (length,) = _U32.unpack_from(mv, pos)
    pos += 4
    end = pos + length
    out = {}
    while pos < end:
        key, pos = _string(mv, pos)
        value, pos = _string(mv, pos)
        out[key] = value
    return out, end


@dataclass(frozen=True)
class _Schema:
    name: str
    encoding: str
    data: bytes


@dataclass(frozen=True)
class _Channel:
    topic: str
    message_encoding: str
    schema_id: int
    metadata: dict[str, str]


def _parse_schema(mv: memoryview, pos: int) -> tuple[int, _Schema]:
    (schema_id,) = _U16.unpack_from(mv, pos)
    name, pos = _string(mv, pos + 2)
    encoding, pos = _string(mv, pos)
    (length,) = _U32.unpack_from(mv, pos)
    return schema_id, _Schema(name, encoding, bytes(mv[pos + 4:pos + 4 + length]))


def _parse_channel(mv: memoryview, pos: int) -> tuple[int, _Channel]:
    channel_id, schema_id = struct.unpack_from('<HH', mv, pos)
    topic, pos = _string(mv, pos + 4)
    encoding, pos = _string(mv, pos)
    metadata, _ = _string_map(mv, pos)
    return channel_id, _Channel(topic, encoding, schema_id, metadata)


def _parse_chunk(mv: memoryview, pos: int, end: int) -> tuple[int, int, str, int, int]:
    """Return (uncompressed size, crc, compression, records start, records end)."""
    _, _, size, crc = struct.unpack_from('<QQQI', mv, pos)
    compression, pos = _string(mv, pos + 28)
    (length,) = _U64.unpack_from(mv, pos)
    pos += 8
    if pos + length > end:
        raise ValueError('chunk records run past the chunk')
    return size, crc, compression, pos, pos + length


class _Region(NamedTuple):
    """Message records found in one buffer: the whole file or one decompressed chunk."""

    arr: np.ndarray
    positions: np.ndarray


class _McapFile:
    """One memory-mapped MCAP file."""

    def __init__(self, path: Path, validate_crc: bool = True) -> None:
        self.path = path
        self.validate_crc = validate_crc
        try:
            handle = open(path, 'rb')  # noqa: SIM115
        except FileNotFoundError:
            raise BagError(f'{path}: no such file') from None
        except OSError as exc:
            raise BagError(f'{path}: cannot open: {exc.strerror or exc}') from None
        with handle:
            size = os.fstat(handle.fileno()).st_size
            if size < len(_MAGIC) * 2 + _FOOTER_SIZE:
                head = handle.read(8)
                if head[:len(_MAGIC)] != _MAGIC[:len(head)] or not head:
                    raise BagError(f'{path}: not an MCAP file')
                raise BagError(f'{path}: MCAP file is truncated ({size} bytes)')
            self._mm = mmap.mmap(handle.fileno(), 0, access=mmap.ACCESS_READ)
        self.mv = memoryview(self._mm)
        self.arr = np.frombuffer(self._mm, dtype=np.uint8)
        if bytes(self.mv[:8]) != _MAGIC:
            self.close()
            raise BagError(f'{path}: not an MCAP file (bad magic)')
        footer = size - 8 - _FOOTER_SIZE
        if bytes(self.mv[size - 8:]) != _MAGIC or self.mv[footer] != _FOOTER:
            self.close()
            raise BagError(f'{path}: MCAP file has no footer (writer killed?); '
                           f'mati recover {path} can salvage it')
        self.summary_start, _ = struct.unpack_from('<QQ', self.mv, footer + 9)
        self.data_end = footer
        self.schemas: dict[int, _Schema] = {}
        self.channels: dict[int, _Channel] = {}
        self.counts: dict[int, int] | None = None
        self.metadata_count: int | None = None
        self.metadata_offsets: list[int] | None = None
        self._scanned = False
        self._read_summary()

    def close(self) -> None:
        self.arr = None
        if self.mv is not None:
            self.mv.release()
            self.mv = None
        try:
            self._mm.close()
        except BufferError:  # pragma: no cover - a view escaped; the GC closes it later
            pass

    def _where(self, pos: int | None = None) -> str:
        return f'{self.path}' if pos is None else f'{self.path} (byte {pos})'

    def _read_summary(self) -> None:
        start = self.summary_start
        if not start:
            return
        if not 8 <= start <= self.data_end:
            raise BagError(f'{self.path}: corrupt footer (summary offset {start})')
        walk = _walk(self.arr, self.mv, start, self.data_end, str(self.path))
        metadata_offsets = []
        try:
            for opcode, begin, _ in walk.records:
                if opcode == _SCHEMA:
                    schema_id, schema = _parse_schema(self.mv, begin)
                    self.schemas[schema_id] = schema
                elif opcode == _CHANNEL:
                    channel_id, channel = _parse_channel(self.mv, begin)
                    self.channels[channel_id] = channel
                elif opcode == _STATISTICS:
                    self.counts = self._parse_statistics(begin)
                elif opcode == _METADATA_INDEX:
                    metadata_offsets.append(_U64.unpack_from(self.mv, begin)[0])
        except (struct.error, ValueError) as exc:
            raise BagError(f'{self.path}: corrupt summary: {exc}') from None
        self.metadata_offsets = metadata_offsets
        if self.counts is not None and set(self.counts) - set(self.channels):
            self._scan_structure()

    def _parse_statistics(self, pos: int) -> dict[int, int]:
        counts = {}
        (self.metadata_count,) = _U32.unpack_from(self.mv, pos + 18)
        (length,) = _U32.unpack_from(self.mv, pos + 42)
        cursor, end = pos + 46, pos + 46 + length
        while cursor < end:
            channel_id, count = struct.unpack_from('<HQ', self.mv, cursor)
            counts[channel_id] = count
            cursor += 10
        return counts

    def ensure_structure(self) -> None:
        """Make sure every schema and channel is known (scan when the summary lacks them)."""
        if self.channels and self.summary_start:
            return
        self._scan_structure()

    def _scan_structure(self) -> None:
        if self._scanned:
            return
        for _ in self.regions():
            pass

    def regions(self) -> Iterator[_Region]:
        """Yield the message records of the data section, file region and chunk by chunk."""
        where = str(self.path)
        walk = _walk(self.arr, self.mv, 8, self.data_end, where, stop_at_data_end=True)
        try:
            for opcode, begin, end in walk.records:
                if opcode == _SCHEMA:
                    schema_id, schema = _parse_schema(self.mv, begin)
                    self.schemas.setdefault(schema_id, schema)
                elif opcode == _CHANNEL:
                    channel_id, channel = _parse_channel(self.mv, begin)
                    self.channels.setdefault(channel_id, channel)
                elif opcode == _CHUNK:
                    size, crc, compression, rec_start, rec_end = _parse_chunk(
                        self.mv, begin, end)
                    chunk = _decompress(compression, self.mv[rec_start:rec_end], size,
                                        self._where(begin))
                    if crc and self.validate_crc and zlib.crc32(chunk) != crc:
                        raise BagError(f'{self.path}: chunk at byte {begin - 9} fails its CRC '
                                       '(corrupt file)')
                    chunk_mv = memoryview(chunk)
                    inner = _walk(chunk, chunk_mv, 0, chunk.size,
                                  f'{self.path} (chunk at byte {begin - 9})')
                    for inner_op, inner_begin, _ in inner.records:
                        if inner_op == _SCHEMA:
                            schema_id, schema = _parse_schema(chunk_mv, inner_begin)
                            self.schemas.setdefault(schema_id, schema)
                        elif inner_op == _CHANNEL:
                            channel_id, channel = _parse_channel(chunk_mv, inner_begin)
                            self.channels.setdefault(channel_id, channel)
                    positions = inner.message_positions()
                    if positions.size:
                        yield _Region(chunk, positions)
        except (struct.error, ValueError) as exc:
            raise BagError(f'{self.path}: corrupt record: {exc}') from None
        positions = walk.message_positions()
        self._scanned = True
        if positions.size:
            yield _Region(self.arr, positions)

    def metadata(self) -> list[tuple[str, dict[str, str]]]:
        """Return the metadata records (name, key-values) in file order."""
        out = []
        try:
            if (self.metadata_offsets is not None
                    and len(self.metadata_offsets) == self.metadata_count):
                for offset in self.metadata_offsets:
                    opcode, _ = _RECORD_HEAD.unpack_from(self.mv, offset)
                    if opcode != _METADATA:
                        raise ValueError(f'metadata index points at opcode {opcode}')
                    name, pos = _string(self.mv, offset + 9)
                    out.append((name, _string_map(self.mv, pos)[0]))
                return out
            walk = _walk(self.arr, self.mv, 8, self.data_end, str(self.path),
                         stop_at_data_end=True)
            for opcode, begin, _ in walk.records:
                if opcode == _METADATA:
                    name, pos = _string(self.mv, begin)
                    out.append((name, _string_map(self.mv, pos)[0]))
        except (struct.error, ValueError) as exc:
            raise BagError(f'{self.path}: corrupt metadata: {exc}') from None
        return out


def _fields(region: _Region, publish: bool = True) -> tuple[np.ndarray | None, ...]:
    """Return channel ids, log times, publish times (None unless ``publish``), data offsets
    and data lengths."""
    arr, pos = region
    length = _gather_u64(arr, pos + 1).astype(np.int64)
    if length.size and int(length.min()) < _MESSAGE_HEAD - 9:
        raise ValueError(f'message record of {int(length.min())} bytes, fewer than its fields')
    channel = arr[pos[:, None] + np.arange(9, 11)].view('<u2').reshape(-1)
    log_time = _gather_u64(arr, pos + 15).view(np.int64)
    publish_time = _gather_u64(arr, pos + 23).view(np.int64) if publish else None
    return channel, log_time, publish_time, pos + _MESSAGE_HEAD, length - 22


# --------------------------------------------------------------------------------------------
# Bags


class RawMessage(NamedTuple):
    """One message as stored: topic, receive time, source time and CDR bytes."""

    topic: str
    log_time_ns: int
    publish_time_ns: int
    data: bytes


@dataclass(frozen=True)
class TopicInfo:
    """A topic of a bag.

    Attributes
    ----------
    name, msg_type : str
        Topic and ``pkg/msg/Type`` (the schema name).
    message_encoding : str
        ``cdr`` for ROS 2 bags.
    definition : str
        The schema text (``ros2msg``), empty if the bag has none.
    metadata : dict
        Channel metadata, e.g. ``offered_qos_profiles``.
    message_count : int or None
        From the files' statistics, None when a file lacks them.
    """

    name: str
    msg_type: str
    message_encoding: str
    definition: str
    metadata: dict[str, str] = field(default_factory=dict)
    message_count: int | None = None


_NUMBERED = re.compile(r'(\d+)')


def _natural(path: Path) -> list[Any]:
    return [int(p) if p.isdigit() else p for p in _NUMBERED.split(path.name)]


def _bag_files(path: Path) -> list[Path]:
    if not path.exists():
        raise BagError(f'{path}: no such file or directory')
    if not path.is_dir():
        return [path]
    metadata = path / 'metadata.yaml'
    if metadata.is_file():
        import yaml

        try:
            info = yaml.safe_load(metadata.read_text(encoding='utf-8'))
            info = info['rosbag2_bagfile_information']
            storage = info.get('storage_identifier', 'mcap')
            names = info.get('relative_file_paths') or []
        except (OSError, yaml.YAMLError, KeyError, TypeError, AttributeError) as exc:
            raise BagError(f'{metadata}: not a rosbag2 metadata file ({exc})') from None
        if storage != 'mcap':
            raise BagError(f'{path}: storage {storage!r} is not supported, only mcap')
        files = []
        for name in names:
            candidate = path / name
            if not candidate.exists() and (path / Path(name).name).exists():
                candidate = path / Path(name).name  # older bags store dir/file paths
            if not candidate.exists():
                raise BagError(f'{path}: metadata.yaml lists missing file {name}')
            files.append(candidate)
        if files:
            return files
    files = sorted(path.glob('*.mcap'), key=_natural)
    if not files:
        raise BagError(f'{path}: directory holds no .mcap file')
    return files


@dataclass(frozen=True, eq=False)
class Arrivals:
    """Messages of some topics in receive order, as :meth:`Bag.arrivals` returns them.

    Attributes
    ----------
    topics : tuple of str
        The topics, in the order asked for; ``topic_index`` indexes it.
    topic_index : numpy.ndarray of intp
        Topic of each message.
    log_time_ns : numpy.ndarray of int64
        Receive time of each message (MCAP log time), non-decreasing.
    stamp_ns : numpy.ndarray of int64
        Header stamp, or the receive time for ``stamp='receive'``.
    malformed : tuple of int
        Per topic, messages dropped because no header stamp could be read.
    """

    topics: tuple[str, ...]
    topic_index: np.ndarray
    log_time_ns: np.ndarray
    stamp_ns: np.ndarray
    malformed: tuple[int, ...]

    def __len__(self) -> int:
        return int(self.topic_index.size)


class Bag:
    """A read-only MCAP bag: one file or the files of a rosbag2 directory.

    Use :func:`open_bag`; close with :meth:`close` or a ``with`` block.
    """

    def __init__(self, path: str | os.PathLike, *, validate_crc: bool = True) -> None:
        self.path = Path(path)
        self.files: tuple[Path, ...] = tuple(_bag_files(self.path))
        self._files: list[_McapFile] = []
        try:
            for file_path in self.files:
                self._files.append(_McapFile(file_path, validate_crc))
            self._topics = self._collect_topics()
        except BaseException:
            self.close()
            raise

    def __enter__(self) -> 'Bag':
        return self

    def __exit__(self, *exc_info: Any) -> None:
        self.close()

    def close(self) -> None:
        """Release the memory maps."""
        files, self._files = self._files, []
        for mcap_file in files:
            mcap_file.close()

    def _collect_topics(self) -> dict[str, TopicInfo]:
        topics: dict[str, TopicInfo] = {}
        counts: dict[str, int | None] = {}
        for mcap_file in self._files:
            mcap_file.ensure_structure()
            for channel_id, channel in mcap_file.channels.items():
                schema = mcap_file.schemas.get(channel.schema_id)
                msg_type = schema.name if schema else ''
                known = topics.get(channel.topic)
                if known is not None and known.msg_type != msg_type:
                    unknown = 'an unknown type (no schema)'
                    raise BagError(f'{self.path}: topic {channel.topic} has two types, '
                                   f'{known.msg_type or unknown} and {msg_type or unknown}')
                if known is None:
                    topics[channel.topic] = TopicInfo(
                        channel.topic, msg_type, channel.message_encoding,
                        schema.data.decode('utf-8', errors='replace') if schema else '',
                        dict(channel.metadata))
                    counts[channel.topic] = 0
                file_counts = mcap_file.counts
                if file_counts is None or counts[channel.topic] is None:
                    counts[channel.topic] = None
                else:
                    counts[channel.topic] += file_counts.get(channel_id, 0)
        return {name: TopicInfo(info.name, info.msg_type, info.message_encoding,
                                info.definition, info.metadata, counts[name])
                for name, info in topics.items()}

    @property
    def topics(self) -> dict[str, str]:
        """Topic name to ``pkg/msg/Type``."""
        return {name: info.msg_type for name, info in self._topics.items()}

    def topic_info(self, topic: str) -> TopicInfo:
        """Return what the bag knows about one topic."""
        try:
            return self._topics[topic]
        except KeyError:
            raise BagError(f'{self.path}: no topic {topic}') from None

    def _selection(self, topics: Iterable[str] | None) -> list[str]:
        if topics is None:
            return list(self._topics)
        if isinstance(topics, str):
            topics = [topics]
        selected = list(dict.fromkeys(topics))
        missing = [name for name in selected if name not in self._topics]
        if missing:
            raise BagError(f'{self.path}: no topic {", ".join(missing)} '
                           f'(has {", ".join(sorted(self._topics)) or "none"})')
        return selected

    def _open(self) -> list[_McapFile]:
        if not self._files:
            raise BagError(f'{self.path}: bag is closed')
        return self._files

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[RawMessage]:
        """Yield the raw messages of the chosen topics in file order.

        Parameters
        ----------
        topics : iterable of str, optional
            Topic names; all topics when omitted.
        """
        wanted = set(self._selection(topics))
        for mcap_file in self._open():
            for region in mcap_file.regions():
                channel, log_time, publish_time, offsets, lengths = self._fields(
                    mcap_file, region)
                names = {cid: ch.topic for cid, ch in mcap_file.channels.items()
                         if ch.topic in wanted}
                mv = memoryview(region.arr)
                for cid, log_ns, pub_ns, offset, length in zip(
                        channel.tolist(), log_time.tolist(), publish_time.tolist(),
                        offsets.tolist(), lengths.tolist(), strict=True):
                    name = names.get(cid)
                    if name is not None:
                        yield RawMessage(name, log_ns, pub_ns, bytes(mv[offset:offset + length]))

    @staticmethod
    def _fields(mcap_file: _McapFile, region: _Region,
                publish: bool = True) -> tuple[np.ndarray | None, ...]:
        try:
            return _fields(region, publish)
        except ValueError as exc:
            raise BagError(f'{mcap_file.path}: corrupt file: {exc}') from None

    def metadata(self, name: str | None = None) -> list[tuple[str, dict[str, str]]]:
        """Return the metadata records (name, key-values), optionally only those of ``name``."""
        out = []
        for mcap_file in self._open():
            out.extend(item for item in mcap_file.metadata() if name is None or item[0] == name)
        return out

    def stamps(
        self, topics: Iterable[str] | None = None, stamp: str = 'header', *,
        on_malformed: str = 'raise',
    ) -> dict[str, np.ndarray]:
        """Return, per topic, the stamps of its messages in receive order (int64 ns).

        Messages are not deserialised: the stamp is read from the raw CDR bytes
        (``stamp='header'``) or is the stored receive time (``stamp='receive'``, the MCAP log
        time). Messages are ordered by receive time, ties in file order: the order in which
        the monitor saw them.

        Parameters
        ----------
        topics : iterable of str, optional
            Topic names; all topics when omitted.
        stamp : {'header', 'receive'}
            Which time to return.
        on_malformed : {'raise', 'drop'}
            What to do with messages too short for a stamp or not plain CDR.

        Raises
        ------
        BagError
            If a topic is missing, its type has no header (with ``stamp='header'``), or a
            message is malformed and ``on_malformed='raise'``.
        """
        if stamp not in ('header', 'receive'):
            raise ConfigError(f'stamp {stamp!r} is not header or receive')
        if on_malformed not in ('raise', 'drop'):
            raise ConfigError(f'on_malformed {on_malformed!r} is not raise or drop')
        selected = self._selection(topics)
        index, log_time, values, _ = self._gather(selected, stamp, on_malformed)
        if len(selected) > 1:
            order = np.argsort(index, kind='stable')  # radix sort on int16
            index, log_time, values = index[order], log_time[order], values[order]
        bounds = np.searchsorted(index, np.arange(len(selected) + 1), side='left')
        result = {}
        for number, name in enumerate(selected):
            part = slice(bounds[number], bounds[number + 1])
            key, topic_values = log_time[part], values[part]
            if key.size > 1 and np.any(key[1:] < key[:-1]):
                topic_values = topic_values[np.argsort(key, kind='stable')]
            result[name] = np.ascontiguousarray(topic_values, dtype=np.int64)
        return result

    def arrivals(
        self, topics: Iterable[str] | None = None, stamp: str = 'header', *,
        on_malformed: str = 'raise', progress: Callable[[int], None] | None = None,
    ) -> 'Arrivals':
        """Return the messages of the chosen topics merged in receive order, without payload.

        This is what a monitor sees: one row per message with its topic, receive time (the
        MCAP log time) and stamp, ordered by receive time, ties in file order. Like
        :meth:`stamps`, messages are not deserialised, and everything is read in one pass.

        Parameters
        ----------
        topics : iterable of str, optional
            Topic names; all topics when omitted.
        stamp : {'header', 'receive'}
            Which time ``stamp_ns`` holds.
        on_malformed : {'raise', 'drop'}
            What to do with messages too short for a stamp or not plain CDR; dropped ones
            are counted in :attr:`Arrivals.malformed`.
        progress : callable, optional
            Called with the number of messages of the chosen topics read so far, after each
            chunk.

        Raises
        ------
        BagError
            As :meth:`stamps`.
        """
        selected = self._selection(topics)
        index, log_time, values, bad = self._gather(selected, stamp, on_malformed, progress)
        if log_time.size > 1 and np.any(log_time[1:] < log_time[:-1]):
            order = np.argsort(log_time, kind='stable')
            index, log_time, values = index[order], log_time[order], values[order]
        return Arrivals(tuple(selected), np.ascontiguousarray(index, dtype=np.intp),
                        np.ascontiguousarray(log_time, dtype=np.int64),
                        np.ascontiguousarray(values, dtype=np.int64), tuple(bad))

    def _gather(
        self, selected: list[str], stamp: str, on_malformed: str,
        progress: Callable[[int], None] | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[int]]:
        """Topic index, log time and stamp of every message of ``selected``, in file order.

        Returns the malformed messages dropped per topic as the fourth item.
        """
        if stamp not in ('header', 'receive'):
            raise ConfigError(f'stamp {stamp!r} is not header or receive')
        if on_malformed not in ('raise', 'drop'):
            raise ConfigError(f'on_malformed {on_malformed!r} is not raise or drop')
        if stamp == 'header':
            for name in selected:
                self._check_header(name)
        lookup = {name: index for index, name in enumerate(selected)}
        pieces: list[tuple[np.ndarray, ...]] = []
        done = 0
        for mcap_file in self._open():
            for region in mcap_file.regions():
                channel, log_time, _, offsets, lengths = self._fields(mcap_file, region,
                                                                      publish=False)
                table = np.full(1 << 16, -1, dtype=np.int16)
                for cid, ch in mcap_file.channels.items():
                    table[cid] = lookup.get(ch.topic, -1)
                index = table[channel]
                keep = index >= 0
                if not keep.all():
                    index, log_time = index[keep], log_time[keep]
                    offsets, lengths = offsets[keep], lengths[keep]
                if stamp == 'receive':
                    values, valid = log_time, np.ones(log_time.size, dtype=bool)
                else:
                    values, valid = header_stamps_at(region.arr, offsets, lengths)
                pieces.append((index, log_time, values, valid))
                if progress is not None:
                    done += int(index.size)
                    progress(done)
        bad = [0] * len(selected)
        if not pieces:
            empty = np.zeros(0, dtype=np.int64)
            return np.zeros(0, dtype=np.int16), empty, empty, bad
        index, log_time, values, valid = (np.concatenate(p) for p in zip(*pieces, strict=True))
        if not valid.all():
            bad = np.bincount(index[~valid], minlength=len(selected)).tolist()
            if on_malformed == 'raise':
                worst = ', '.join(f'{count} on {name}'
                                  for name, count in zip(selected, bad, strict=True) if count)
                raise BagError(f'{self.path}: malformed messages without a readable header '
                               f'stamp: {worst}')
            index, log_time, values = index[valid], log_time[valid], values[valid]
        return index, log_time, values, bad

    def _check_header(self, topic: str) -> None:
        info = self._topics[topic]
        if info.message_encoding != MESSAGE_ENCODING:
            raise BagError(f'{self.path}: topic {topic} is encoded as '
                           f'{info.message_encoding!r}, not cdr')
        if not info.msg_type:
            raise BagError(f'{self.path}: topic {topic} was recorded without a schema, so its '
                           'type is unknown and no header stamp can be read; use the receive '
                           'stamp')
        try:
            ok = has_header(info.msg_type, info.definition or None)
        except ConfigError:
            raise BagError(f'{self.path}: topic {topic} ({info.msg_type}) has no schema and '
                           'its type is not installed') from None
        if not ok:
            raise BagError(f'{self.path}: topic {topic} ({info.msg_type}) does not start with '
                           'a std_msgs/Header; use the receive stamp')


def open_bag(path: str | os.PathLike, *, validate_crc: bool = True) -> Bag:
    """Open a ``.mcap`` file or a rosbag2 directory (``metadata.yaml`` plus ``.mcap`` files).

    A directory without ``metadata.yaml`` is read as its ``.mcap`` files in natural order.
    With ``validate_crc`` chunks that carry a CRC are checked when read (about 20 % of the
    read time; rosbag2 writes chunks without CRC by default).

    Raises
    ------
    BagError
        If the path is missing, not MCAP, truncated (use :func:`recover`) or corrupt.
    """
    return Bag(path, validate_crc=validate_crc)


# --------------------------------------------------------------------------------------------
# Recovery


@dataclass(frozen=True)
class RecoverResult:
    """Outcome of :func:`recover`.

    Attributes
    ----------
    messages : int
        Messages written to the recovered file.
    path : Path
        The recovered file.
    lost_bytes : int
        Bytes at the end of the input that did not form a complete record (0 when the data
        section was complete).
    damaged_chunks : int
        Chunks skipped because they did not decompress or failed their CRC, or cut short at
        a corrupt record inside (their records before it are kept).
    """

    messages: int
    path: Path
    lost_bytes: int = 0
    damaged_chunks: int = 0


def _free_name(directory: Path, stem: str) -> Path:
    """``<stem>_recovered.mcap``, or ``<stem>_recovered_<n>.mcap`` when that is taken."""
    candidate = directory / f'{stem}_recovered.mcap'
    number = 1
    while candidate.exists() or candidate.is_symlink():
        candidate = directory / f'{stem}_recovered_{number}.mcap'
        number += 1
    return candidate


def _default_recover_path(path: Path) -> Path:
    if path.name.endswith(PART_SUFFIX):
        final = path.with_name(path.name[:-len(PART_SUFFIX)])
        if not final.exists() and not final.is_symlink():
            return final
        stem = final.name
    else:
        stem = path.name
    stem = stem[:-len('.mcap')] if stem.endswith('.mcap') else stem
    return _free_name(path.parent, stem)


def _check_recover_target(source: Path, target: Path) -> None:
    """Refuse an output that exists (never overwritten) or whose directory is unusable."""
    if target.is_dir():
        raise BagError(f'{target}: is a directory; give the name of the file to write')
    if target.exists() or target.is_symlink():
        same = source.exists() and target.exists() and os.path.samefile(source, target)
        what = 'is the input' if same else 'exists; it is not overwritten, choose another name'
        raise BagError(f'{target}: {what}')
    parent = target.parent
    if not parent.is_dir():
        raise BagError(f'{target}: directory {parent} does not exist')
    if not os.access(parent, os.W_OK | os.X_OK):
        raise BagError(f'{target}: directory {parent} is not writable')


def recover(path: str | os.PathLike, out: str | os.PathLike | None = None) -> RecoverResult:
    """Rewrite an MCAP file that has no footer (its writer died) into a valid file.

    The records are read as a stream from the start; everything up to the first incomplete
    record (a truncated last record) is kept: schemas, channels, messages, metadata and
    attachments. A chunk that does not decompress or fails its CRC, inside intact record
    framing, is skipped and the chunks after it are still recovered
    (:attr:`RecoverResult.damaged_chunks`). An existing file is never overwritten.

    Parameters
    ----------
    path : str or Path
        The damaged file, e.g. ``x.mcap.part`` left by a killed :class:`BagWriter`.
    out : str or Path, optional
        Where to write; by default ``x.mcap`` for ``x.mcap.part`` (if free), otherwise
        ``x_recovered.mcap`` (or ``x_recovered_<n>.mcap``, the first free one) beside the
        input. The input is left as it is.

    Returns
    -------
    RecoverResult
        With ``messages == 0`` for an intact recording that holds no message (a writer
        killed before its first message): the output is then a valid empty file.

    Raises
    ------
    BagError
        If the input is missing, not MCAP, or holds no intact record at all; if data was lost
        and not one message could be recovered; if ``out`` exists, is a directory or cannot
        be written. No output (nor temporary file) is left behind then.
    """
    source = Path(path)
    target = Path(out) if out is not None else _default_recover_path(source)
    try:
        handle = open(source, 'rb')  # noqa: SIM115
    except FileNotFoundError:
        raise BagError(f'{source}: no such file') from None
    except OSError as exc:
        raise BagError(f'{source}: cannot open: {exc.strerror or exc}') from None
    with handle:
        size = os.fstat(handle.fileno()).st_size
        if size < 8:
            raise BagError(f'{source}: not an MCAP file ({size} bytes)')
        _check_recover_target(source, target)
        mm = mmap.mmap(handle.fileno(), 0, access=mmap.ACCESS_READ)
    try:
        return _recover(source, target, mm, size)
    finally:
        mm.close()


def _recover(source: Path, target: Path, mm: mmap.mmap, size: int) -> RecoverResult:
    mv = memoryview(mm)
    arr = np.frombuffer(mm, dtype=np.uint8)
    try:
        if bytes(mv[:8]) != _MAGIC:
            raise BagError(f'{source}: not an MCAP file (bad magic)')
        walk = _walk(arr, mv, 8, size, str(source), tolerant=True, stop_at_data_end=True)
        if not walk.records or walk.records[0][0] != _HEADER:
            raise BagError(f'{source}: no intact MCAP header record')
        complete = walk.records[-1][0] in (_DATA_END, _FOOTER)
        lost = 0 if complete else size - walk.stop
        # Not BagWriter(target): for x.mcap.part -> x.mcap its temporary file would be the
        # input itself, truncated while it is read.
        staging = target.with_name(f'.{target.name}.recovering')
        writer = None
        try:
            writer = BagWriter(staging, chunk_size=64 * 1024, fsync=True)
            state = _Rewriter(writer)
            file_messages = walk.message_positions()
            # Messages outside chunks and chunks interleave in file order.
            events = [(begin - 9, 'rec', opcode, begin, end)
                      for opcode, begin, end in walk.records]
            events += [(int(p), 'msg', 0, 0, 0) for p in file_messages]
            events.sort(key=lambda item: item[0])
            damaged = 0
            for start, kind, opcode, begin, end in events:
                if kind == 'msg':
                    state.message(arr, mv, start)
                elif opcode == _CHUNK:
                    # The record framing around the chunk is intact (the walk found the
                    # records after it), so a damaged chunk costs only its own messages.
                    damaged += not state.chunk(source, mv, begin, end)
                else:
                    state.record(opcode, mv, begin)
            if writer.message_count == 0 and (lost or damaged):
                raise BagError(f'no message could be recovered from {source}')
            writer.finish()
            os.replace(staging, target)
        except BaseException as exc:
            if writer is not None:
                writer.abandon()
                writer.temp_path.unlink(missing_ok=True)
            staging.unlink(missing_ok=True)
            if isinstance(exc, OSError) and not isinstance(exc, MatiError):
                raise BagError(f'{target}: cannot write: {exc.strerror or exc}') from None
            raise
        return RecoverResult(writer.message_count, target, lost, damaged)
    finally:
        del arr
        mv.release()


class _Rewriter:
    """Copy records into a new file, renumbering schemas and channels."""

    def __init__(self, writer: BagWriter) -> None:
        self.writer = writer
        self.schemas: dict[int, int] = {0: 0}
        self.channels: dict[int, int] = {}

    def record(self, opcode: int, mv: memoryview, begin: int) -> None:
        if opcode == _SCHEMA:
            schema_id, schema = _parse_schema(mv, begin)
            if schema_id not in self.schemas:
                self.schemas[schema_id] = self.writer.register_schema(
                    schema.name, schema.encoding, schema.data)
        elif opcode == _CHANNEL:
            channel_id, channel = _parse_channel(mv, begin)
            if channel_id not in self.channels:
                self.channels[channel_id] = self.writer.register_channel(
                    channel.topic, channel.message_encoding,
                    self.schemas.get(channel.schema_id, 0), channel.metadata)
        elif opcode == _METADATA:
            name, pos = _string(mv, begin)
            self.writer.add_metadata(name, _string_map(mv, pos)[0])
        elif opcode == _ATTACHMENT:
            log_time, create_time = struct.unpack_from('<QQ', mv, begin)
            name, pos = _string(mv, begin + 16)
            media_type, pos = _string(mv, pos)
            (length,) = _U64.unpack_from(mv, pos)
            data = bytes(mv[pos + 8:pos + 8 + length])
            self.writer.add_attachment(name, media_type, data, log_time, create_time)

    def message(self, arr: np.ndarray, mv: memoryview, start: int) -> None:
        (length,) = _U64.unpack_from(mv, start + 1)
        channel_id, sequence, log_time, publish_time = _MESSAGE_FIELDS.unpack_from(mv, start + 9)
        target = self.channels.get(channel_id)
        if target is None:
            return  # a message before its channel: not decodable, MCAP forbids it anyway
        data = bytes(mv[start + _MESSAGE_HEAD:start + 9 + length])
        self.writer.add_raw_message(target, log_time, publish_time, data, sequence)

    def chunk(self, source: Path, mv: memoryview, begin: int, end: int) -> bool:
        try:
            size, crc, compression, rec_start, rec_end = _parse_chunk(mv, begin, end)
            chunk = _decompress(compression, mv[rec_start:rec_end], size, str(source))
            if crc and zlib.crc32(chunk) != crc:
                return False
        except (BagError, ValueError, struct.error):
            return False
        chunk_mv = memoryview(chunk)
        inner = _walk(chunk, chunk_mv, 0, chunk.size, str(source), tolerant=True)
        events = [(b - 9, 'rec', op, b) for op, b, _ in inner.records]
        events += [(int(p), 'msg', 0, 0) for p in inner.message_positions()]
        events.sort(key=lambda item: item[0])
        try:
            for start, kind, opcode, inner_begin in events:
                if kind == 'msg':
                    self.message(chunk, chunk_mv, start)
                else:
                    self.record(opcode, chunk_mv, inner_begin)
        except (struct.error, ValueError):
            return False  # a record that does not parse: keep what came before it
        return not inner.truncated
