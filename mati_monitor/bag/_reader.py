"""Read rosbag2 MCAP bags fast, without ROS: :func:`open_bag` and :class:`Bag`.

A bag is one ``.mcap`` file or a rosbag2 directory. The records are parsed by a small
streaming parser (:mod:`mati_monitor.bag._mapped`) instead of the ``mcap`` reader: the record
walk verifies runs of equally sized messages with numpy at once, and header stamps come from
the raw bytes by :func:`mati_monitor.bag.header_stamps_at`, so :meth:`Bag.stamps` reads
millions of messages per second where decoding each message manages tens of thousands.
"""

import os
import re
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from mati_monitor.bag._cdr import has_header, header_stamps_at
from mati_monitor.bag._mapped import MappedFile, Region, message_fields
from mati_monitor.bag._records import MESSAGE_ENCODING
from mati_monitor.errors import (
    BagError,
    BagNotFoundError,
    ConfigError,
    MalformedRecordError,
    TopicNotFoundError,
    UnreadableBagError,
    UnsupportedBagError,
)

__all__ = ['RawMessage', 'TopicInfo', 'Arrivals', 'TopicTable', 'Bag']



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
        raise BagNotFoundError(f'{path}: no such file or directory')
    if not path.is_dir():
        return [path]
    metadata = path / 'metadata.yaml'
    if metadata.is_file():
        from mati_monitor.yamlfile import read_yaml

        # read_yaml: one line for a syntax error (with its line), never PyYAML's 8.
        data = read_yaml(metadata, 'rosbag2 metadata file', UnreadableBagError)
        info = data.get('rosbag2_bagfile_information') if isinstance(data, dict) else None
        if not isinstance(info, dict):
            what = 'is empty' if data is None else 'has no rosbag2_bagfile_information mapping'
            raise UnreadableBagError(f'{metadata}: not a rosbag2 metadata file (it {what}); '
                                     'remove it to read the directory as its .mcap files')
        storage = info.get('storage_identifier', 'mcap')
        names = info.get('relative_file_paths') or []
        if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
            raise UnreadableBagError(f'{metadata}: relative_file_paths must be a list of file '
                                     'names')
        if storage != 'mcap':
            raise UnsupportedBagError(f'{path}: storage {storage!r} is not supported (mcap and '
                                      'sqlite3 are)')
        files = []
        for name in names:
            candidate = path / name
            if not candidate.exists() and (path / Path(name).name).exists():
                candidate = path / Path(name).name  # older bags store dir/file paths
            if not candidate.exists():
                raise BagNotFoundError(f'{path}: metadata.yaml lists missing file {name}')
            files.append(candidate)
        if files:
            return files
    files = sorted(path.glob('*.mcap'), key=_natural)
    if not files:
        raise BagNotFoundError(f'{path}: directory holds no .mcap file')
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


class TopicTable:
    """The topics of an open bag (``path`` and ``_topics``: topic name -> :class:`TopicInfo`),
    as every reader presents them (:class:`Bag`, and the rosbags reader of the other
    formats)."""

    path: Path
    _topics: dict[str, TopicInfo]

    @property
    def topics(self) -> dict[str, str]:
        """Topic name to ``pkg/msg/Type``."""
        return {name: info.msg_type for name, info in self._topics.items()}

    def topic_info(self, topic: str) -> TopicInfo:
        """Return what the bag knows about one topic."""
        try:
            return self._topics[topic]
        except KeyError:
            raise TopicNotFoundError(f'{self.path}: no topic {topic}') from None

    def _selection(self, topics: Iterable[str] | None) -> list[str]:
        if topics is None:
            return list(self._topics)
        if isinstance(topics, str):
            topics = [topics]
        selected = list(dict.fromkeys(topics))
        missing = [name for name in selected if name not in self._topics]
        if missing:
            raise TopicNotFoundError(f'{self.path}: no topic {", ".join(missing)} '
                                     f'(has {", ".join(sorted(self._topics)) or "none"})')
        return selected


class Bag(TopicTable):
    """A read-only MCAP bag: one file or the files of a rosbag2 directory.

    Use :func:`open_bag`; close with :meth:`close` or a ``with`` block.
    """

    def __init__(self, path: str | os.PathLike, *, validate_crc: bool = True) -> None:
        self.path = Path(path)
        self.files: tuple[Path, ...] = tuple(_bag_files(self.path))
        self._files: list[MappedFile] = []
        try:
            for file_path in self.files:
                self._files.append(MappedFile(file_path, validate_crc))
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
                    raise UnsupportedBagError(
                        f'{self.path}: topic {channel.topic} has two types, '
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

    def _open(self) -> list[MappedFile]:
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
    def _fields(mcap_file: MappedFile, region: Region,
                publish: bool = True) -> tuple[np.ndarray | None, ...]:
        try:
            return message_fields(region, publish)
        except ValueError as exc:
            raise MalformedRecordError(f'{mcap_file.path}: corrupt file: {exc}') from None

    def end_time_ns(self) -> int | None:
        """The largest log (receive) time of any message of the bag, None without messages.

        This is where the recording ends: ``mati replay`` reports a loop whose last
        transmission is more than its MATI before it as a final silence. Taken from each
        file's statistics record, or, for a file without one, from its messages.
        """
        end = None
        for mcap_file in self._open():
            if mcap_file.counts is not None:
                file_end = mcap_file.message_end_ns
            else:
                file_end = None
                for region in mcap_file.regions():
                    log_time = self._fields(mcap_file, region, publish=False)[1]
                    if log_time.size:
                        top = int(log_time.max())
                        file_end = top if file_end is None else max(file_end, top)
            if file_end is not None:
                end = file_end if end is None else max(end, file_end)
        return end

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
        assume_header: Iterable[str] = (),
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
        assume_header : iterable of str
            Topics whose channel says ``stamp: header`` itself: their stamps are read even
            when the bag has no schema of the type and it is not installed.

        Raises
        ------
        BagError
            As :meth:`stamps`.
        """
        selected = self._selection(topics)
        index, log_time, values, bad = self._gather(selected, stamp, on_malformed, progress,
                                                    frozenset(assume_header))
        if log_time.size > 1 and np.any(log_time[1:] < log_time[:-1]):
            order = np.argsort(log_time, kind='stable')
            index, log_time, values = index[order], log_time[order], values[order]
        return Arrivals(tuple(selected), np.ascontiguousarray(index, dtype=np.intp),
                        np.ascontiguousarray(log_time, dtype=np.int64),
                        np.ascontiguousarray(values, dtype=np.int64), tuple(bad))

    def _gather(
        self, selected: list[str], stamp: str, on_malformed: str,
        progress: Callable[[int], None] | None = None, assumed: frozenset[str] = frozenset(),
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
                self._check_header(name, name in assumed)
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
                raise MalformedRecordError(
                    f'{self.path}: malformed messages without a readable header stamp: {worst}')
            index, log_time, values = index[valid], log_time[valid], values[valid]
        return index, log_time, values, bad

    def _check_header(self, topic: str, assumed: bool = False) -> None:
        info = self._topics[topic]
        if info.message_encoding != MESSAGE_ENCODING:
            raise UnsupportedBagError(f'{self.path}: topic {topic} is encoded as '
                                      f'{info.message_encoding!r}, not cdr')
        if not info.msg_type:
            raise UnsupportedBagError(
                f'{self.path}: topic {topic} was recorded without a schema, so its type is '
                'unknown and no header stamp can be read; use the receive stamp')
        try:
            ok = has_header(info.msg_type, info.definition or None)
        except ConfigError:
            if assumed:
                return  # the channel says stamp: header itself
            raise UnsupportedBagError(
                f'{self.path}: topic {topic} ({info.msg_type}) has no schema and its type is not '
                'installed') from None
        if not ok:
            raise UnsupportedBagError(
                f'{self.path}: topic {topic} ({info.msg_type}) does not start with a '
                'std_msgs/Header; use the receive stamp')
