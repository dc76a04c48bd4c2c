"""Read rosbag2 sqlite3 bags and ROS 1 bags with ``rosbags``: :class:`RosbagsBag`.

MCAP bags go through the in-house reader (:mod:`mati_monitor.bag._reader`, which earns its place
by speed); the two older formats most recorded loops still come in are read here with the
``rosbags`` package (pure Python, imported only when such a bag is opened) and given the
interface of :class:`~mati_monitor.bag._reader.Bag` that replay and fleet use: ``topics``,
``topic_info``, ``arrivals``, ``metadata``, ``end_time_ns`` and ``close``.
:func:`bag_format` tells the formats apart from names alone, without importing rosbags.

Header stamps come from the raw bytes, never from a deserialised message:

- rosbag2 (sqlite3) stores CDR: the stamp is read as for MCAP
  (:func:`mati_monitor.bag._cdr.header_stamps_at`);
- ROS 1 stores its own serialisation, where a ``std_msgs/Header`` is ``uint32 seq``, then
  ``time stamp`` (``uint32 sec``, ``uint32 nsec``), with no encapsulation header
  (:func:`ros1_header_stamps_at`).

Whether a type starts with a header is decided by the one rule
(:func:`mati_monitor.bag._cdr.has_header`) from the definition the bag carries (a ROS 1
connection's ``message_definition``, a Jazzy ``.db3`` file's ``message_definitions`` table),
else from the installed ``.msg`` file. A Humble ``.db3`` file has no definitions: for a type
that is not installed either, the answer cannot be known, and the channel must say
``stamp: header`` or ``stamp: receive`` itself (``assume_header`` of :meth:`RosbagsBag.arrivals`).
"""

import gc
import os
import re
from collections.abc import Callable, Iterable, Iterator
from itertools import islice
from operator import attrgetter
from pathlib import Path
from typing import Any

import numpy as np

from mati_monitor.bag._cdr import header_stamps_at, joined_buffers
from mati_monitor.bag._reader import Arrivals, RawMessage, TopicInfo, TopicTable
from mati_monitor.errors import (
    BagError,
    BagNotFoundError,
    ConfigError,
    MalformedRecordError,
    TruncatedBagError,
    UnreadableBagError,
    UnsupportedBagError,
)

__all__ = ['MCAP', 'SQLITE3', 'ROS1', 'BAG_FORMATS', 'bag_format', 'RosbagsBag',
           'ros1_header_stamps_at', 'ROS1_STAMP_BYTES']

#: The bag formats: MCAP (the in-house reader), rosbag2 sqlite3 and ROS 1 (rosbags).
MCAP, SQLITE3, ROS1 = 'mcap', 'sqlite3', 'ros1'
BAG_FORMATS = (MCAP, SQLITE3, ROS1)
#: Bytes a ROS 1 message needs for its header stamp: seq (4), sec (4), nsec (4).
ROS1_STAMP_BYTES = 12
_PROGRESS_EVERY = 1 << 16
_CONN_ID = attrgetter('id')
_NUMBERED = re.compile(r'(\d+)')


def _natural(path: Path) -> list[Any]:
    return [int(p) if p.isdigit() else p for p in _NUMBERED.split(path.name)]


def _metadata_info(metadata: Path, files_kind: str) -> dict:
    """The ``rosbag2_bagfile_information`` mapping of a metadata file (one line otherwise)."""
    from mati_monitor.yamlfile import read_yaml

    data = read_yaml(metadata, 'rosbag2 metadata file', UnreadableBagError)
    info = data.get('rosbag2_bagfile_information') if isinstance(data, dict) else None
    if not isinstance(info, dict):
        what = 'is empty' if data is None else 'has no rosbag2_bagfile_information mapping'
        raise UnreadableBagError(f'{metadata}: not a rosbag2 metadata file (it {what}); '
                                 f'remove it to read the directory as its {files_kind} files')
    return info


def bag_format(path: str | os.PathLike) -> str:
    """Tell the format of a bag from its name and, for a directory, its ``metadata.yaml``.

    ``.bag`` is ROS 1, ``.db3`` rosbag2 sqlite3, a directory whose ``metadata.yaml`` says
    ``storage_identifier: sqlite3`` (or that holds ``.db3`` files and no ``.mcap`` file) is
    sqlite3; anything else is left to the MCAP reader (which names what is wrong with it).

    Raises
    ------
    BagError
        For an empty or malformed ``metadata.yaml`` beside ``.db3`` files.
    """
    path = Path(path)
    if path.is_file() or not path.exists():
        suffix = path.suffix.lower()
        return ROS1 if suffix == '.bag' else SQLITE3 if suffix == '.db3' else MCAP
    metadata = path / 'metadata.yaml'
    has_db3 = any(path.glob('*.db3'))
    if metadata.is_file():
        try:
            info = _metadata_info(metadata, '.db3')
        except BagError:
            if has_db3:
                raise
            return MCAP  # the MCAP reader names what is wrong with it, for .mcap files
        return SQLITE3 if info.get('storage_identifier') == SQLITE3 else MCAP
    return SQLITE3 if has_db3 and not any(path.glob('*.mcap')) else MCAP


def _sqlite_files(path: Path) -> list[Path]:
    """The ``.db3`` files of a sqlite3 bag in stream order (a split series in its order)."""
    if not path.exists():
        raise BagNotFoundError(f'{path}: no such file or directory')
    if not path.is_dir():
        return [path]
    metadata = path / 'metadata.yaml'
    if metadata.is_file():
        info = _metadata_info(metadata, '.db3')
        names = info.get('relative_file_paths') or []
        if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
            raise UnreadableBagError(f'{metadata}: relative_file_paths must be a list of file '
                                     'names')
        mode = str(info.get('compression_mode') or '').lower()
        if mode not in ('', 'none'):
            raise UnsupportedBagError(
                f'{path}: compressed sqlite3 bag (compression_mode {mode}) is not supported; '
                'ros2 bag convert it to an uncompressed bag')
        files = []
        for name in names:
            candidate = path / Path(name).name  # older bags store dir/file paths
            if not candidate.is_file():
                raise BagNotFoundError(f'{path}: metadata.yaml lists missing file {name} (an '
                                       'incomplete split series)')
            files.append(candidate)
        if files:
            return files
    files = sorted(path.glob('*.db3'), key=_natural)
    if not files:
        raise BagNotFoundError(f'{path}: directory holds no .db3 file')
    return files


def _probe_sqlite(path: Path) -> None:
    """Refuse a database another process holds locked or is writing, and a non-database.

    rosbags opens files ``immutable``, which ignores locks and the write-ahead log: a bag
    still being recorded would read as whatever part reached the main file. A probe through
    the standard library sees the lock, the journal and a damaged file first.
    """
    import sqlite3

    for suffix in ('-wal', '-journal'):
        side = path.with_name(path.name + suffix)
        if side.is_file() and side.stat().st_size > 0:
            raise UnreadableBagError(
                f'{path}: database is still being written or its writer died ({side.name} '
                'beside it); stop the recorder, or open it once with sqlite3 to recover it')
    try:
        with open(path, 'rb') as handle:
            head = handle.read(16)
    except OSError as exc:
        raise UnreadableBagError(f'{path}: cannot open: {exc.strerror or exc}') from None
    if head != b'SQLite format 3\x00':
        raise UnreadableBagError(f'{path}: not an SQLite database (no SQLite header)')
    try:
        connection = sqlite3.connect(f'{path.resolve().as_uri()}?mode=ro', uri=True, timeout=0)
        try:
            connection.execute('SELECT count(*) FROM sqlite_master').fetchone()
            connection.execute('PRAGMA quick_check(1)').fetchone()
        finally:
            connection.close()
    except sqlite3.DatabaseError as exc:
        text = str(exc)
        if 'locked' in text or 'busy' in text:
            raise UnreadableBagError(f'{path}: database is locked by another process (a '
                                     'recorder still writing it?)') from None
        raise TruncatedBagError(f'{path}: damaged or truncated database: {text}') from None


def ros1_header_stamps_at(buffer: np.ndarray, offsets: np.ndarray,
                          lengths: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return the header stamps of ROS 1 messages stored at ``offsets`` in one buffer.

    A ROS 1 ``std_msgs/Header`` is ``uint32 seq``, ``uint32 sec``, ``uint32 nsec`` (little
    endian, no encapsulation header).

    Returns
    -------
    stamps : numpy.ndarray of int64
        ``sec * 10**9 + nsec`` per message, 0 where not valid.
    valid : numpy.ndarray of bool
        False where the message is shorter than 12 bytes or runs past the buffer.
    """
    buffer = np.asarray(buffer, dtype=np.uint8).reshape(-1)
    offsets = np.asarray(offsets, dtype=np.int64).reshape(-1)
    lengths = np.asarray(lengths, dtype=np.int64).reshape(-1)
    valid = (lengths >= ROS1_STAMP_BYTES) & (offsets >= 0) & \
        (offsets + np.maximum(lengths, ROS1_STAMP_BYTES) <= buffer.size)
    safe = np.where(valid, offsets, 0)
    if buffer.size < ROS1_STAMP_BYTES:
        return np.zeros(offsets.size, dtype=np.int64), np.zeros(offsets.size, dtype=bool)
    words = buffer[safe[:, None] + np.arange(4, 12)].view('<u4').astype(np.int64)
    stamps = words[:, 0] * 1_000_000_000 + words[:, 1]
    stamps[~valid] = 0
    return stamps, valid


def _reader_errors() -> tuple[type[BaseException], ...]:
    """The exceptions rosbags (and apsw below it) raise on a damaged file."""
    import apsw
    from rosbags.rosbag1 import ReaderError as Ros1Error
    from rosbags.rosbag2 import ReaderError as Ros2Error

    return (Ros1Error, Ros2Error, apsw.Error, OSError, ValueError, KeyError, AssertionError,
            EOFError)


class RosbagsBag(TopicTable):
    """A read-only rosbag2 sqlite3 or ROS 1 bag, with the interface of :class:`Bag`.

    Use :func:`mati_monitor.bag.open_bag`, which picks this class by
    :func:`bag_format`; close with :meth:`close` or a ``with`` block.

    Parameters
    ----------
    path : path
        A ``.db3`` file, a rosbag2 directory of ``.db3`` files, or a ROS 1 ``.bag`` file.
    bag_kind : {'sqlite3', 'ros1'}
        The format.
    """

    def __init__(self, path: str | os.PathLike, bag_kind: str) -> None:
        if bag_kind not in (SQLITE3, ROS1):
            raise ConfigError(f'bag format {bag_kind!r} is not sqlite3 or ros1')
        self.path = Path(path)
        self.kind = bag_kind
        if bag_kind == ROS1:
            if not self.path.exists():
                raise BagNotFoundError(f'{self.path}: no such file or directory')
            files = [self.path]
        else:
            files = _sqlite_files(self.path)
            for file in files:
                _probe_sqlite(file)
        self.files: tuple[Path, ...] = tuple(files)
        self._readers: list = []
        try:
            errors = _reader_errors()
            try:
                self._open_readers()
            except errors as exc:
                raise UnreadableBagError(f'{self.path}: cannot read the bag: '
                                         f'{_one_line(exc)}') from None
            self._topics = self._collect_topics()
        except BaseException:
            self.close()
            raise

    def _open_readers(self) -> None:
        if self.kind == ROS1:
            from rosbags.rosbag1 import Reader
        else:
            from rosbags.rosbag2 import Reader
        for file in self.files:
            reader = Reader(file)
            reader.open()
            self._readers.append(reader)

    def __enter__(self) -> 'RosbagsBag':
        return self

    def __exit__(self, *exc_info: Any) -> None:
        self.close()

    def close(self) -> None:
        """Close the files (twice is fine)."""
        readers, self._readers = self._readers, []
        for reader in readers:
            try:
                reader.close()
            except Exception:  # a reader that failed half way may refuse; nothing to keep
                pass

    @property
    def encoding(self) -> str:
        """``cdr`` (rosbag2) or ``ros1``."""
        return 'ros1' if self.kind == ROS1 else 'cdr'

    def _collect_topics(self) -> dict[str, TopicInfo]:
        topics: dict[str, TopicInfo] = {}
        counts: dict[str, int] = {}
        for reader in self._readers:
            for conn in reader.connections:
                known = topics.get(conn.topic)
                if known is not None and known.msg_type != conn.msgtype:
                    raise UnsupportedBagError(f'{self.path}: topic {conn.topic} has two types, '
                                              f'{known.msg_type} and {conn.msgtype}')
                encoding = self.encoding
                if self.kind == SQLITE3:
                    encoding = getattr(conn.ext, 'serialization_format', 'cdr') or 'cdr'
                definition = conn.msgdef.data if conn.msgdef.format.name == 'MSG' else ''
                if known is None or (not known.definition and definition):
                    topics[conn.topic] = TopicInfo(conn.topic, conn.msgtype, encoding,
                                                   definition)
                counts[conn.topic] = counts.get(conn.topic, 0) + int(conn.msgcount)
        return {name: TopicInfo(info.name, info.msg_type, info.message_encoding,
                                info.definition, {}, counts[name])
                for name, info in topics.items()}

    def _open(self) -> list:
        if not self._readers:
            raise BagError(f'{self.path}: bag is closed')
        return self._readers

    def metadata(self, name: str | None = None) -> list[tuple[str, dict[str, str]]]:
        """Return MCAP-style metadata records: none (these formats have no such records)."""
        self._open()
        return []

    def end_time_ns(self) -> int | None:
        """The largest log (receive) time of any message of the bag, None without messages."""
        end = None
        for reader in self._open():
            if self.kind == ROS1:
                # From the index (writers differ on whether a chunk's end time is inclusive).
                tops = [entries[-1].time for entries in reader.indexes.values() if entries]
                top = max(tops) if tops else None
            else:
                # rosbags' end time of a database is one past its newest message (MAX + 1).
                top = int(reader.end_time) - 1 if reader.message_count else None
            if top is not None:
                end = int(top) if end is None else max(end, int(top))
        return end

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[RawMessage]:
        """Yield the raw messages of the chosen topics, in log-time order per file.

        ``data`` is the stored serialisation: CDR (sqlite3) or ROS 1 (:attr:`encoding`); the
        publish time is the log time (neither format stores another).
        """
        selected = self._selection(topics)
        errors = _reader_errors()
        try:
            for reader in self._open():
                wanted = [conn for conn in reader.connections if conn.topic in selected]
                if not wanted:
                    continue
                for conn, log_ns, data in reader.messages(wanted):
                    yield RawMessage(conn.topic, int(log_ns), int(log_ns), data)
        except errors as exc:
            raise MalformedRecordError(f'{self.path}: corrupt bag: {_one_line(exc)}') from None

    def arrivals(
        self, topics: Iterable[str] | None = None, stamp: str = 'header', *,
        on_malformed: str = 'raise', progress: Callable[[int], None] | None = None,
        assume_header: Iterable[str] = (),
    ) -> Arrivals:
        """Return the messages of the chosen topics merged in receive order, without payload.

        As :meth:`mati_monitor.bag._reader.Bag.arrivals`.

        Parameters
        ----------
        topics : iterable of str, optional
            Topic names; all topics when omitted.
        stamp : {'header', 'receive'}
            Which time ``stamp_ns`` holds.
        on_malformed : {'raise', 'drop'}
            What to do with messages too short for a stamp (or not plain CDR).
        progress : callable, optional
            Called with the number of messages read so far, now and then.
        assume_header : iterable of str
            Topics whose channel says ``stamp: header`` explicitly: read where a header
            stamp would be when the bag has no definition of the type and it is not installed
            (otherwise that is an error naming the two settings).

        Raises
        ------
        BagError
            If a topic is missing, has no header (``stamp='header'``), a message is malformed
            and ``on_malformed='raise'``, or the file is damaged.
        """
        if stamp not in ('header', 'receive'):
            raise ConfigError(f'stamp {stamp!r} is not header or receive')
        if on_malformed not in ('raise', 'drop'):
            raise ConfigError(f'on_malformed {on_malformed!r} is not raise or drop')
        selected = self._selection(topics)
        if stamp == 'header':
            assumed = set(assume_header)
            for name in selected:
                self._check_header(name, name in assumed)
        lookup = {name: index for index, name in enumerate(selected)}
        index_list: list[int] = []
        log_list: list[int] = []
        data_list: list[bytes] = []
        keep_data = stamp == 'header'
        errors = _reader_errors()
        # A million rows held make the cyclic collector rescan them again and again (it
        # doubled the read time); nothing here forms a cycle.
        collecting = gc.isenabled()
        gc.disable()
        try:
            for reader in self._open():
                wanted = [conn for conn in reader.connections if conn.topic in lookup]
                if not wanted:
                    continue
                of_id = {conn.id: lookup[conn.topic] for conn in wanted}.__getitem__
                rows = reader.messages(wanted)
                # In batches: the per-message work is rosbags' row iteration, the rest is
                # done by C loops (zip, map, extend).
                while batch := list(islice(rows, _PROGRESS_EVERY)):
                    conns, logs, datas = zip(*batch, strict=True)
                    index_list.extend(map(of_id, map(_CONN_ID, conns)))
                    log_list.extend(logs)
                    if keep_data:
                        data_list.extend(datas)
                    if progress is not None:
                        progress(len(index_list))
        except errors as exc:
            raise MalformedRecordError(f'{self.path}: corrupt bag: {_one_line(exc)}') from None
        finally:
            if collecting:
                gc.enable()
        index = np.array(index_list, dtype=np.intp)
        log_time = np.array(log_list, dtype=np.int64)
        if keep_data:
            values, valid = self._stamps(data_list)
        else:
            values, valid = log_time.copy(), np.ones(log_time.size, dtype=bool)
        bad = [0] * len(selected)
        if not valid.all():
            bad = np.bincount(index[~valid], minlength=len(selected)).tolist()
            if on_malformed == 'raise':
                worst = ', '.join(f'{count} on {name}'
                                  for name, count in zip(selected, bad, strict=True) if count)
                raise MalformedRecordError(
                    f'{self.path}: malformed messages without a readable header stamp: {worst}')
            index, log_time, values = index[valid], log_time[valid], values[valid]
        if log_time.size > 1 and np.any(log_time[1:] < log_time[:-1]):
            order = np.argsort(log_time, kind='stable')
            index, log_time, values = index[order], log_time[order], values[order]
        return Arrivals(tuple(selected), np.ascontiguousarray(index, dtype=np.intp),
                        np.ascontiguousarray(log_time, dtype=np.int64),
                        np.ascontiguousarray(values, dtype=np.int64), tuple(bad))

    def _stamps(self, buffers: list[bytes]) -> tuple[np.ndarray, np.ndarray]:
        joined, offsets, lengths = joined_buffers(buffers)
        if self.kind == ROS1:
            return ros1_header_stamps_at(joined, offsets, lengths)
        return header_stamps_at(joined, offsets, lengths)

    def _check_header(self, topic: str, assumed: bool) -> None:
        from mati_monitor.bag._cdr import has_header

        info = self._topics[topic]
        if self.kind == SQLITE3 and info.message_encoding != 'cdr':
            raise UnsupportedBagError(f'{self.path}: topic {topic} is encoded as '
                                      f'{info.message_encoding!r}, not cdr')
        try:
            ok = has_header(info.msg_type, info.definition or None)
        except ConfigError:
            if assumed:
                return  # the channel says stamp: header itself
            raise UnsupportedBagError(
                f'{self.path}: topic {topic} ({info.msg_type}): the bag has no definition of '
                'the type and it is not installed, so whether it starts with a '
                'std_msgs/Header cannot be known; set stamp: header (or --stamp header) on '
                'its channel if it does, stamp: receive if not') from None
        if not ok:
            raise UnsupportedBagError(
                f'{self.path}: topic {topic} ({info.msg_type}) does not start with a '
                'std_msgs/Header; use the receive stamp')


def _one_line(exc: BaseException) -> str:
    return ' '.join(str(exc).split()) or type(exc).__name__
