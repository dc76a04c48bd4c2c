"""Salvage an MCAP file that lost its footer: :func:`recover` (the ``mati recover`` verb).

A writer killed by SIGKILL (or a power cut) leaves ``<name>.mcap.part`` without summary and
footer, which the reader refuses. The records are read as a stream from the start and copied
into a new file (schemas and channels renumbered) by a :class:`~mati_monitor.bag._writer.
BagWriter`; what follows the first incomplete record is lost.
"""

import mmap
import os
import struct
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mati_monitor.bag._records import (
    MAGIC,
    PART_SUFFIX,
    Opcode,
    decompress,
    open_file,
    parse_attachment,
    parse_channel,
    parse_chunk,
    parse_message,
    parse_schema,
    parse_string,
    parse_string_map,
    walk,
)
from mati_monitor.bag._writer import BagWriter
from mati_monitor.errors import BagError, MatiError, UnreadableBagError

__all__ = ['RecoverResult', 'recover']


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
    with open_file(source) as handle:
        size = os.fstat(handle.fileno()).st_size
        if size < 8:
            raise UnreadableBagError(f'{source}: not an MCAP file ({size} bytes)')
        _check_recover_target(source, target)
        mm = mmap.mmap(handle.fileno(), 0, access=mmap.ACCESS_READ)
    try:
        return _recover(source, target, mm, size)
    finally:
        try:
            mm.close()
        except BufferError:
            # A view of the map is still referenced by the traceback of the error being
            # raised (e.g. ENOSPC while copying a chunk): the map closes when it is freed.
            pass


def _recover(source: Path, target: Path, mm: mmap.mmap, size: int) -> RecoverResult:
    mv = memoryview(mm)
    arr = np.frombuffer(mm, dtype=np.uint8)
    try:
        if bytes(mv[:8]) != MAGIC:
            raise UnreadableBagError(f'{source}: not an MCAP file (bad magic)')
        found = walk(arr, mv, 8, size, str(source), tolerant=True, stop_at_data_end=True)
        if not found.records or found.records[0][0] != Opcode.HEADER:
            raise UnreadableBagError(f'{source}: no intact MCAP header record')
        complete = found.records[-1][0] in (Opcode.DATA_END, Opcode.FOOTER)
        lost = 0 if complete else size - found.stop
        # Not BagWriter(target): for x.mcap.part -> x.mcap its temporary file would be the
        # input itself, truncated while it is read.
        staging = target.with_name(f'.{target.name}.recovering')
        writer = None
        try:
            writer = BagWriter(staging, chunk_size=64 * 1024, fsync=True)
            state = _Rewriter(writer)
            file_messages = found.message_positions()
            # Messages outside chunks and chunks interleave in file order.
            events = [(begin - 9, 'rec', opcode, begin, end)
                      for opcode, begin, end in found.records]
            events += [(int(p), 'msg', 0, 0, 0) for p in file_messages]
            events.sort(key=lambda item: item[0])
            damaged = 0
            for start, kind, opcode, begin, end in events:
                if kind == 'msg':
                    state.message(arr, mv, start)
                elif opcode == Opcode.CHUNK:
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
            # Also when BagWriter failed in its constructor (a full disk at the header): its
            # file, <staging>.part, exists already and must not be left behind (0 bytes).
            _unlink_quietly(staging.with_name(staging.name + PART_SUFFIX))
            _unlink_quietly(staging)
            if isinstance(exc, OSError) and not isinstance(exc, MatiError):
                raise BagError(f'{target}: cannot write: {exc.strerror or exc}') from None
            raise
        return RecoverResult(writer.message_count, target, lost, damaged)
    finally:
        del arr
        try:
            mv.release()
        except BufferError:
            pass  # as above: freed with the traceback that holds a slice of it


def _unlink_quietly(path: Path) -> None:
    try:
        path.unlink(missing_ok=True)
    except OSError:
        pass  # cleaning up after a failure: keep the first error


class _Rewriter:
    """Copy records into a new file, renumbering schemas and channels."""

    def __init__(self, writer: BagWriter) -> None:
        self.writer = writer
        self.schemas: dict[int, int] = {0: 0}
        self.channels: dict[int, int] = {}

    def record(self, opcode: int, mv: memoryview, begin: int) -> None:
        if opcode == Opcode.SCHEMA:
            schema_id, schema = parse_schema(mv, begin)
            if schema_id not in self.schemas:
                self.schemas[schema_id] = self.writer.register_schema(
                    schema.name, schema.encoding, schema.data)
        elif opcode == Opcode.CHANNEL:
            channel_id, channel = parse_channel(mv, begin)
            if channel_id not in self.channels:
                self.channels[channel_id] = self.writer.register_channel(
                    channel.topic, channel.message_encoding,
                    self.schemas.get(channel.schema_id, 0), channel.metadata)
        elif opcode == Opcode.METADATA:
            name, pos = parse_string(mv, begin)
            self.writer.add_metadata(name, parse_string_map(mv, pos)[0])
        elif opcode == Opcode.ATTACHMENT:
            log_time, create_time, name, media_type, data = parse_attachment(mv, begin)
            self.writer.add_attachment(name, media_type, data, log_time, create_time)

    def message(self, arr: np.ndarray, mv: memoryview, start: int) -> None:
        channel_id, sequence, log_time, publish_time, data = parse_message(mv, start)
        target = self.channels.get(channel_id)
        if target is None:
            return  # a message before its channel: not decodable, MCAP forbids it anyway
        self.writer.add_raw_message(target, log_time, publish_time, data, sequence)

    def chunk(self, source: Path, mv: memoryview, begin: int, end: int) -> bool:
        try:
            size, crc, compression, rec_start, rec_end = parse_chunk(mv, begin, end)
            chunk = decompress(compression, mv[rec_start:rec_end], size, str(source))
            if crc and zlib.crc32(chunk) != crc:
                return False
        except (BagError, ValueError, struct.error):
            return False
        chunk_mv = memoryview(chunk)
        inner = walk(chunk, chunk_mv, 0, chunk.size, str(source), tolerant=True)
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

