"""Find the bags of a fleet run: ``.mcap`` files, rosbag2 directories, directories of them.

A fleet run checks every bag on its own (:mod:`mati_monitor.fleet`), so what counts as one
bag matters: the interval between the last message of one bag and the first of the next is
never checked, which is right for separate runs and wrong for the pieces of one recording.
The rules:

- a ``.mcap`` file is a bag (any file named on the command line is taken as one), and so are
  a rosbag2 sqlite3 ``.db3`` file and a ROS 1 ``.bag`` file (read with ``rosbags``);
- a directory holding ``metadata.yaml`` is one rosbag2 bag (its files are one stream) and is
  not searched further;
- the node's ``record: all`` split series ``<prefix>_all_<n>.mcap`` in one directory is one
  bag, its files in the order of ``n`` (it is one recording cut by size);
- any other directory is searched recursively; unfinished ``.part`` files and hidden entries
  (names starting with ``.``) are skipped.
"""

import os
import re
from dataclasses import dataclass
from pathlib import Path

from mati_monitor.errors import BagError

__all__ = ['FleetBag', 'discover_bags']

_SPLIT = re.compile(r'^(?P<prefix>.+_all)_(?P<index>\d+)\.mcap$')
#: Files of the other formats, each one bag: rosbag2 sqlite3 and ROS 1.
_OTHER_FORMATS = ('.db3', '.bag')


@dataclass(frozen=True)
class FleetBag:
    """One unit of work: the files replayed as one stream, and the name it is shown by.

    Attributes
    ----------
    name : str
        The path as shown in the table, JSON and JUnit (``<prefix>_*.mcap`` for a split
        series).
    files : tuple of str
        ``.mcap`` files or one rosbag2 directory, read in this order as one stream.
    """

    name: str
    files: tuple[str, ...]


def _visible(entry: os.DirEntry) -> bool:
    return not entry.name.startswith('.')


def _scan(directory: Path, found: list[FleetBag]) -> None:
    try:
        entries = sorted((entry for entry in os.scandir(directory) if _visible(entry)),
                         key=lambda entry: entry.name)
    except OSError as exc:
        raise BagError(f'{directory}: cannot list the directory: '
                       f'{exc.strerror or exc}') from None
    series: dict[str, list[tuple[int, str]]] = {}
    subdirs = []
    for entry in entries:
        path = directory / entry.name
        if entry.is_dir():
            subdirs.append(path)
        elif entry.name.endswith('.mcap'):
            match = _SPLIT.match(entry.name)
            if match:
                series.setdefault(match['prefix'], []).append((int(match['index']), str(path)))
            else:
                found.append(FleetBag(str(path), (str(path),)))
        elif entry.name.endswith(_OTHER_FORMATS):
            found.append(FleetBag(str(path), (str(path),)))
    for prefix, parts in series.items():
        parts.sort()
        name = str(directory / f'{prefix}_*.mcap') if len(parts) > 1 else parts[0][1]
        found.append(FleetBag(name, tuple(path for _, path in parts)))
    for path in subdirs:
        if (path / 'metadata.yaml').is_file():
            found.append(FleetBag(str(path), (str(path),)))
        else:
            _scan(path, found)


def discover_bags(paths: list[str | os.PathLike]) -> tuple[FleetBag, ...]:
    """Return the bags named by ``paths``, each once, in a stable order.

    Parameters
    ----------
    paths : list of path
        ``.mcap`` files, rosbag2 directories, or directories to search recursively.

    Returns
    -------
    tuple of FleetBag
        Per argument in the order given; inside a directory sorted by name. A bag reached
        twice (e.g. a file and its directory both given) is listed once.

    Raises
    ------
    BagError
        For a path that does not exist, or a search that finds no bag at all.
    """
    found: list[FleetBag] = []
    for raw in paths:
        path = Path(raw)
        if not path.exists():
            raise BagError(f'{path}: no such file or directory')
        if not path.is_dir() or (path / 'metadata.yaml').is_file():
            found.append(FleetBag(str(path), (str(path),)))
            continue
        before = len(found)
        _scan(path, found)
        if len(found) == before:
            raise BagError(f'{path}: no .mcap, .db3 or .bag file or rosbag2 directory found '
                           'in it')
    unique: dict[tuple[str, ...], FleetBag] = {}
    for bag in found:
        key = tuple(os.path.realpath(file) for file in bag.files)
        unique.setdefault(key, bag)
    return tuple(unique.values())
