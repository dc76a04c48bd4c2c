"""One memory-mapped MCAP file: its summary, its data section region by region, metadata.

This is the low level under :class:`mati_monitor.bag.Bag`: no per-message Python work,
message records are located by :func:`mati_monitor.bag._records.walk` and their fields
gathered with numpy (:func:`message_fields`).
"""

import mmap
import os
import struct
import zlib
from collections.abc import Iterator
from pathlib import Path
from typing import NamedTuple

import numpy as np

from mati_monitor.bag._cdr import gather_u64_le
from mati_monitor.bag._records import (
    FOOTER_SIZE,
    MAGIC,
    MESSAGE_HEAD,
    RECORD_HEAD,
    ChannelRecord,
    Opcode,
    SchemaRecord,
    decompress,
    open_file,
    parse_channel,
    parse_chunk,
    parse_schema,
    parse_string,
    parse_string_map,
    walk,
)
from mati_monitor.errors import (
    MalformedRecordError,
    TruncatedBagError,
    UnreadableBagError,
)

__all__ = ['Region', 'MappedFile', 'message_fields']

_U32 = struct.Struct('<I')
_U64 = struct.Struct('<Q')


class Region(NamedTuple):
    """Message records found in one buffer: the whole file or one decompressed chunk."""

    arr: np.ndarray
    positions: np.ndarray


class MappedFile:
    """One memory-mapped MCAP file."""

    def __init__(self, path: Path, validate_crc: bool = True) -> None:
        self.path = path
        self.validate_crc = validate_crc
        with open_file(path) as handle:
            size = os.fstat(handle.fileno()).st_size
            if size < len(MAGIC) * 2 + FOOTER_SIZE:
                head = handle.read(8)
                if head[:len(MAGIC)] != MAGIC[:len(head)] or not head:
                    raise UnreadableBagError(f'{path}: not an MCAP file')
                raise TruncatedBagError(f'{path}: MCAP file is truncated ({size} bytes)')
            self._mm = mmap.mmap(handle.fileno(), 0, access=mmap.ACCESS_READ)
        self.mv = memoryview(self._mm)
        self.arr = np.frombuffer(self._mm, dtype=np.uint8)
        if bytes(self.mv[:8]) != MAGIC:
            self.close()
            raise UnreadableBagError(f'{path}: not an MCAP file (bad magic)')
        footer = size - 8 - FOOTER_SIZE
        if bytes(self.mv[size - 8:]) != MAGIC or self.mv[footer] != Opcode.FOOTER:
            self.close()
            raise TruncatedBagError(f'{path}: MCAP file has no footer (writer killed?); '
                                    f'mati recover {path} can salvage it')
        self.summary_start, _ = struct.unpack_from('<QQ', self.mv, footer + 9)
        self.data_end = footer
        self.schemas: dict[int, SchemaRecord] = {}
        self.channels: dict[int, ChannelRecord] = {}
        self.counts: dict[int, int] | None = None
        self.metadata_count: int | None = None
        #: Largest message log time from the statistics record (None: no statistics, or no
        #: message).
        self.message_end_ns: int | None = None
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
            raise MalformedRecordError(f'{self.path}: corrupt footer (summary offset {start})')
        found = walk(self.arr, self.mv, start, self.data_end, str(self.path))
        metadata_offsets = []
        try:
            for opcode, begin, _ in found.records:
                if opcode == Opcode.SCHEMA:
                    schema_id, schema = parse_schema(self.mv, begin)
                    self.schemas[schema_id] = schema
                elif opcode == Opcode.CHANNEL:
                    channel_id, channel = parse_channel(self.mv, begin)
                    self.channels[channel_id] = channel
                elif opcode == Opcode.STATISTICS:
                    self.counts = self._parse_statistics(begin)
                elif opcode == Opcode.METADATA_INDEX:
                    metadata_offsets.append(_U64.unpack_from(self.mv, begin)[0])
        except (struct.error, ValueError) as exc:
            raise MalformedRecordError(f'{self.path}: corrupt summary: {exc}') from None
        self.metadata_offsets = metadata_offsets
        if self.counts is not None and set(self.counts) - set(self.channels):
            self._scan_structure()

    def _parse_statistics(self, pos: int) -> dict[int, int]:
        counts = {}
        (self.metadata_count,) = _U32.unpack_from(self.mv, pos + 18)
        if _U64.unpack_from(self.mv, pos)[0]:  # message_count, then message_end_time at 34
            (self.message_end_ns,) = _U64.unpack_from(self.mv, pos + 34)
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

    def regions(self) -> Iterator[Region]:
        """Yield the message records of the data section, file region and chunk by chunk."""
        where = str(self.path)
        found = walk(self.arr, self.mv, 8, self.data_end, where, stop_at_data_end=True)
        try:
            for opcode, begin, end in found.records:
                if opcode == Opcode.SCHEMA:
                    schema_id, schema = parse_schema(self.mv, begin)
                    self.schemas.setdefault(schema_id, schema)
                elif opcode == Opcode.CHANNEL:
                    channel_id, channel = parse_channel(self.mv, begin)
                    self.channels.setdefault(channel_id, channel)
                elif opcode == Opcode.CHUNK:
                    size, crc, compression, rec_start, rec_end = parse_chunk(
                        self.mv, begin, end)
                    chunk = decompress(compression, self.mv[rec_start:rec_end], size,
                                        self._where(begin))
                    if crc and self.validate_crc and zlib.crc32(chunk) != crc:
                        raise MalformedRecordError(
                            f'{self.path}: chunk at byte {begin - 9} fails its CRC '
                            '(corrupt file)')
                    chunk_mv = memoryview(chunk)
                    inner = walk(chunk, chunk_mv, 0, chunk.size,
                                  f'{self.path} (chunk at byte {begin - 9})')
                    for inner_op, inner_begin, _ in inner.records:
                        if inner_op == Opcode.SCHEMA:
                            schema_id, schema = parse_schema(chunk_mv, inner_begin)
                            self.schemas.setdefault(schema_id, schema)
                        elif inner_op == Opcode.CHANNEL:
                            channel_id, channel = parse_channel(chunk_mv, inner_begin)
                            self.channels.setdefault(channel_id, channel)
                    positions = inner.message_positions()
                    if positions.size:
                        yield Region(chunk, positions)
        except (struct.error, ValueError) as exc:
            raise MalformedRecordError(f'{self.path}: corrupt record: {exc}') from None
        positions = found.message_positions()
        self._scanned = True
        if positions.size:
            yield Region(self.arr, positions)

    def metadata(self) -> list[tuple[str, dict[str, str]]]:
        """Return the metadata records (name, key-values) in file order."""
        out = []
        try:
            if (self.metadata_offsets is not None
                    and len(self.metadata_offsets) == self.metadata_count):
                for offset in self.metadata_offsets:
                    opcode, _ = RECORD_HEAD.unpack_from(self.mv, offset)
                    if opcode != Opcode.METADATA:
                        raise ValueError(f'metadata index points at opcode {opcode}')
                    name, pos = parse_string(self.mv, offset + 9)
                    out.append((name, parse_string_map(self.mv, pos)[0]))
                return out
            found = walk(self.arr, self.mv, 8, self.data_end, str(self.path),
                         stop_at_data_end=True)
            for opcode, begin, _ in found.records:
                if opcode == Opcode.METADATA:
                    name, pos = parse_string(self.mv, begin)
                    out.append((name, parse_string_map(self.mv, pos)[0]))
        except (struct.error, ValueError) as exc:
            raise MalformedRecordError(f'{self.path}: corrupt metadata: {exc}') from None
        return out


def message_fields(region: Region, publish: bool = True) -> tuple[np.ndarray | None, ...]:
    """Return channel ids, log times, publish times (None unless ``publish``), data offsets
    and data lengths."""
    arr, pos = region
    length = gather_u64_le(arr, pos + 1).astype(np.int64)
    if length.size and int(length.min()) < MESSAGE_HEAD - 9:
        raise ValueError(f'message record of {int(length.min())} bytes, fewer than its fields')
    channel = arr[pos[:, None] + np.arange(9, 11)].view('<u2').reshape(-1)
    log_time = gather_u64_le(arr, pos + 15).view(np.int64)
    publish_time = gather_u64_le(arr, pos + 23).view(np.int64) if publish else None
    return channel, log_time, publish_time, pos + MESSAGE_HEAD, length - 22


