"""MCAP record layouts: constants of rosbag2 files, record parsing and the record walk.

Opcodes are mcap's own :class:`mcap.opcode.Opcode` (an ``IntEnum``, so a raw opcode byte
compares equal to its member). The walk (:func:`walk`) steps over the records of a byte
region and verifies runs of equally sized Message records with numpy at once; the reader
(:mod:`mati_monitor.bag._reader`) and the recovery (:mod:`mati_monitor.bag._salvage`) share it.
Byte layouts follow the MCAP specification (https://mcap.dev/spec).
"""

import os
import struct
from dataclasses import dataclass
from typing import BinaryIO

import numpy as np
from mcap.opcode import Opcode

from mati_monitor import __version__
from mati_monitor.bag._cdr import gather_u64_le
from mati_monitor.bag._msgdefs import ROS2MSG
from mati_monitor.errors import (
    BagNotFoundError,
    MalformedRecordError,
    MatiError,
    UnreadableBagError,
    UnsupportedBagError,
)

try:  # the mcap package depends on these; guard anyway, they only matter for chunks
    import zstandard
except ImportError:  # pragma: no cover - zstandard is an mcap dependency
    zstandard = None
try:
    import lz4.frame as lz4_frame
except ImportError:  # pragma: no cover - lz4 is an mcap dependency
    lz4_frame = None

__all__ = [
    'Opcode', 'PROFILE', 'MESSAGE_ENCODING', 'SCHEMA_ENCODING', 'LIBRARY', 'PART_SUFFIX',
    'MAGIC', 'FOOTER_SIZE', 'MESSAGE_HEAD', 'RECORD_HEAD', 'open_file', 'SchemaRecord',
    'ChannelRecord',
    'message_record_size', 'schema_record_size', 'channel_record_size', 'parse_string',
    'parse_string_map', 'parse_schema', 'parse_channel', 'parse_chunk', 'parse_message',
    'parse_attachment', 'decompress', 'Walk', 'walk',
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

#: Magic bytes at the start and the end of an MCAP file.
MAGIC = b'\x89MCAP0\r\n'
#: Footer record: opcode(1) length(8) summary_start(8) summary_offset_start(8) crc(4).
FOOTER_SIZE = 1 + 8 + 20
#: Message record head: opcode(1) length(8) channel_id(2) sequence(4) log_time(8)
#: publish_time(8); the data follows.
MESSAGE_HEAD = 31
#: Opcode and content length that start every record.
RECORD_HEAD = struct.Struct('<BQ')
_U16 = struct.Struct('<H')
_U32 = struct.Struct('<I')
_U64 = struct.Struct('<Q')
_MESSAGE_FIELDS = struct.Struct('<HIQQ')


def open_file(path: str | os.PathLike) -> BinaryIO:
    """Open a bag file for reading; a failure is one line.

    Raises
    ------
    BagNotFoundError
        If there is no such file.
    UnreadableBagError
        If it cannot be opened (permissions, a directory...).
    """
    try:
        return open(path, 'rb')  # noqa: SIM115 - the caller closes it
    except FileNotFoundError:
        raise BagNotFoundError(f'{path}: no such file') from None
    except OSError as exc:
        raise UnreadableBagError(f'{path}: cannot open: {exc.strerror or exc}') from None


def message_record_size(data_size: int) -> int:
    """Bytes of a Message record holding ``data_size`` bytes of data."""
    return MESSAGE_HEAD + data_size


def schema_record_size(name: str, encoding: str, data: bytes) -> int:
    """Bytes of a Schema record: head(9) id(2), name, encoding, data (each length-prefixed)."""
    return 9 + 2 + 4 + len(name.encode()) + 4 + len(encoding.encode()) + 4 + len(data)


def channel_record_size(topic: str, message_encoding: str, metadata: dict[str, str]) -> int:
    """Bytes of a Channel record: head(9) id(2) schema_id(2), topic, encoding, metadata map."""
    pairs = sum(8 + len(k.encode()) + len(v.encode()) for k, v in metadata.items())
    return 9 + 4 + 4 + len(topic.encode()) + 4 + len(message_encoding.encode()) + 4 + pairs


def parse_string(mv: memoryview, pos: int) -> tuple[str, int]:
    """Return a length-prefixed UTF-8 string at ``pos`` and the position after it."""
    (length,) = _U32.unpack_from(mv, pos)
    pos += 4
    return bytes(mv[pos:pos + length]).decode('utf-8', errors='replace'), pos + length


def parse_string_map(mv: memoryview, pos: int) -> tuple[dict[str, str], int]:
    """Return a length-prefixed string-to-string map at ``pos`` and the position after it."""
    (length,) = _U32.unpack_from(mv, pos)
    pos += 4
    end = pos + length
    out = {}
    while pos < end:
        key, pos = parse_string(mv, pos)
        value, pos = parse_string(mv, pos)
        out[key] = value
    return out, end


@dataclass(frozen=True)
class SchemaRecord:
    """The content of a Schema record (its id aside)."""

    name: str
    encoding: str
    data: bytes


@dataclass(frozen=True)
class ChannelRecord:
    """The content of a Channel record (its id aside)."""

    topic: str
    message_encoding: str
    schema_id: int
    metadata: dict[str, str]


def parse_schema(mv: memoryview, pos: int) -> tuple[int, SchemaRecord]:
    """Return the id and content of the Schema record whose content starts at ``pos``."""
    (schema_id,) = _U16.unpack_from(mv, pos)
    name, pos = parse_string(mv, pos + 2)
    encoding, pos = parse_string(mv, pos)
    (length,) = _U32.unpack_from(mv, pos)
    return schema_id, SchemaRecord(name, encoding, bytes(mv[pos + 4:pos + 4 + length]))


def parse_channel(mv: memoryview, pos: int) -> tuple[int, ChannelRecord]:
    """Return the id and content of the Channel record whose content starts at ``pos``."""
    channel_id, schema_id = struct.unpack_from('<HH', mv, pos)
    topic, pos = parse_string(mv, pos + 4)
    encoding, pos = parse_string(mv, pos)
    metadata, _ = parse_string_map(mv, pos)
    return channel_id, ChannelRecord(topic, encoding, schema_id, metadata)


def parse_chunk(mv: memoryview, pos: int, end: int) -> tuple[int, int, str, int, int]:
    """Return (uncompressed size, crc, compression, records start, records end)."""
    _, _, size, crc = struct.unpack_from('<QQQI', mv, pos)
    compression, pos = parse_string(mv, pos + 28)
    (length,) = _U64.unpack_from(mv, pos)
    pos += 8
    if pos + length > end:
        raise ValueError('chunk records run past the chunk')
    return size, crc, compression, pos, pos + length


def parse_message(mv: memoryview, start: int) -> tuple[int, int, int, int, bytes]:
    """Return (channel id, sequence, log time, publish time, data) of the Message record
    that starts (opcode byte) at ``start``."""
    (length,) = _U64.unpack_from(mv, start + 1)
    channel_id, sequence, log_time, publish_time = _MESSAGE_FIELDS.unpack_from(mv, start + 9)
    return (channel_id, sequence, log_time, publish_time,
            bytes(mv[start + MESSAGE_HEAD:start + 9 + length]))


def parse_attachment(mv: memoryview, pos: int) -> tuple[int, int, str, str, bytes]:
    """Return (log time, create time, name, media type, data) of an Attachment record."""
    log_time, create_time = struct.unpack_from('<QQ', mv, pos)
    name, pos = parse_string(mv, pos + 16)
    media_type, pos = parse_string(mv, pos)
    (length,) = _U64.unpack_from(mv, pos)
    return log_time, create_time, name, media_type, bytes(mv[pos + 8:pos + 8 + length])


def decompress(compression: str, data: memoryview, size: int, where: str) -> np.ndarray:
    """Return the records of a chunk as bytes (uncompressed ``size`` bytes).

    Raises
    ------
    UnsupportedBagError
        For a compression other than none, zstd and lz4 (or a missing module).
    MalformedRecordError
        If the data does not decompress to ``size`` bytes.
    """
    try:
        if compression == '':
            return np.frombuffer(data, dtype=np.uint8)
        if compression == 'zstd':
            if zstandard is None:  # pragma: no cover
                raise UnsupportedBagError(
                    f'{where}: zstd chunk but the zstandard module is missing')
            out = zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
        elif compression == 'lz4':
            if lz4_frame is None:  # pragma: no cover
                raise UnsupportedBagError(f'{where}: lz4 chunk but the lz4 module is missing')
            out = lz4_frame.decompress(data)
        else:
            raise UnsupportedBagError(f'{where}: unsupported chunk compression {compression!r}')
    except MatiError:
        raise
    except Exception as exc:  # zstd / lz4 raise their own error types
        raise MalformedRecordError(
            f'{where}: cannot decompress {compression} chunk: {exc}') from None
    if len(out) != size:
        raise MalformedRecordError(
            f'{where}: chunk decompressed to {len(out)} bytes, expected {size}')
    return np.frombuffer(out, dtype=np.uint8)


class Walk:
    """Records of one contiguous region: structural records and blocks of messages."""

    __slots__ = ('records', 'messages', 'stop', 'truncated')

    def __init__(self) -> None:
        self.records: list[tuple[int, int, int]] = []  # (opcode, content start, content end)
        self.messages: list[np.ndarray] = []  # record start positions of Message records
        self.stop = 0
        self.truncated = False

    def message_positions(self) -> np.ndarray:
        """Start positions of all Message records, in file order."""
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
    message = int(Opcode.MESSAGE)
    accepted = []
    periods = 64
    while True:
        fit = min(periods, (end - pos) // period)
        if fit <= 0:
            break
        starts = (pos + np.arange(fit, dtype=np.int64)[:, None] * period + rel).reshape(-1)
        lengths = gather_u64_le(arr, starts + 1).reshape(fit, width)
        ok = ((arr[starts] == message).reshape(fit, width) & (lengths == expected)).reshape(-1)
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


def walk(
    arr: np.ndarray, mv: memoryview, start: int, end: int, where: str, *,
    tolerant: bool = False, stop_at_data_end: bool = False,
) -> Walk:
    """Walk the records in ``[start, end)``.

    Messages are stepped over one by one until a few repeat a size pattern (period 1 to 4);
    then :func:`_speculate` checks whole runs with numpy. Speculation that fails early
    backs off, so irregular streams cost little more than the plain loop.

    Raises
    ------
    MalformedRecordError
        If the last record runs past ``end`` (unless ``tolerant``: then
        :attr:`Walk.truncated` is set and the walk stops before it).
    """
    found = Walk()
    pos = start
    pending: list[int] = []
    sizes: list[int] = []
    cooldown = 0
    backoff = 8
    unpack = RECORD_HEAD.unpack_from
    # Plain ints in the loop: it runs once per record.
    message, data_end, footer = int(Opcode.MESSAGE), int(Opcode.DATA_END), int(Opcode.FOOTER)
    while pos < end:
        if end - pos < 9:
            found.truncated = True
            break
        opcode, length = unpack(mv, pos)
        size = 9 + length
        if size > end - pos:
            found.truncated = True
            break
        if opcode != message:
            if pending:
                found.messages.append(np.array(pending, dtype=np.int64))
                pending = []
            sizes = []
            if stop_at_data_end and opcode in (data_end, footer):
                found.records.append((opcode, pos + 9, pos + size))
                pos += size
                break
            found.records.append((opcode, pos + 9, pos + size))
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
                    found.messages.append(np.array(pending, dtype=np.int64))
                    found.messages.append(block)
                    pending = []
                sizes = []
                break
    if pending:
        found.messages.append(np.array(pending, dtype=np.int64))
    found.stop = pos
    if found.truncated and not tolerant:
        raise MalformedRecordError(f'{where}: corrupt or truncated record at byte {pos}')
    return found

