"""Evidence files: their names, their metadata records and the disk budget under ``log_dir``.

An :class:`~mati_monitor.bag.EventRecorder` writes, per loop, the files
``<log_dir>/<loop>/<UTC>_<loop>.mcap`` (one per violation window), ``<UTC>_<loop>_<n>.mcap``
(when that name was taken) and ``<UTC>_<loop>_all_<n>.mcap`` (``record: all``). Each violation
is an MCAP metadata record :data:`VIOLATION_METADATA` with the keys :data:`VIOLATION_KEYS`;
``mati replay`` and the demo read them back. :func:`prune_logs` keeps the files of all loops
under ``max_log_bytes``, touching nothing else.
"""

import os
import re
import time
from pathlib import Path
from stat import S_ISREG

__all__ = [
    'STATUS_TOPIC', 'STATUS_TYPE', 'VIOLATION_METADATA', 'EVENT_METADATA', 'VIOLATION_KEYS',
    'utc_stamp', 'loop_folder', 'event_file_name', 'evidence_pattern', 'is_evidence_file',
    'prune_logs',
]

#: Default topic of the loop's own status, stored in event files beside the loop's topics.
STATUS_TOPIC = '/mati_status'
STATUS_TYPE = 'diagnostic_msgs/msg/DiagnosticArray'
#: Metadata record written for each violation.
VIOLATION_METADATA = 'mati_violation'
#: Metadata record written when an event file is finished (counts and window).
EVENT_METADATA = 'mati_event'
#: Keys every ``mati_violation`` record has (empty string when the caller gave none).
VIOLATION_KEYS = ('loop', 'kind', 'interval_s', 'mati_s', 'stamp_ns', 'prev_stamp_ns',
                  'channel', 'prev_channel')

_UNSAFE = re.compile(r'[^A-Za-z0-9_.-]+')


def utc_stamp(now_ns: int) -> str:
    """Return the UTC time of ``now_ns`` as file names start: ``20261213T213300.123Z``."""
    seconds, rest = divmod(int(now_ns), 1_000_000_000)
    return time.strftime('%Y%m%dT%H%M%S', time.gmtime(seconds)) + f'.{rest // 1_000_000:03d}Z'


def loop_folder(loop: str) -> str:
    """Return the folder (and file name part) of a loop: unsafe characters become ``_``."""
    return _UNSAFE.sub('_', loop).strip('.')


def event_file_name(loop: str, now_ns: int) -> str:
    """Return ``<UTC time>_<loop>.mcap``, e.g. ``20261213T213300.123Z_arm.mcap``."""
    return f'{utc_stamp(now_ns)}_{loop}.mcap'


def evidence_pattern(folder: str) -> re.Pattern[str]:
    """Return the pattern of the names the recorder of the folder ``folder`` writes.

    See :func:`is_evidence_file`.
    """
    return re.compile(r'\d{8}T\d{6}\.\d{3}Z_' + re.escape(folder)
                      + r'(?:_all)?(?:_\d+)?\.mcap')


def is_evidence_file(path: Path) -> bool:
    """Whether ``path`` is a finished file an evidence recorder wrote.

    Its names are ``<UTC>_<loop>.mcap`` (event file), ``<UTC>_<loop>_<n>.mcap`` (an event
    file whose name was taken) and ``<UTC>_<loop>_all_<n>.mcap`` (``record: all``), always in
    the folder ``<loop>``: the loop name in the file must be the folder's.
    """
    folder = path.parent.name
    if not folder or _UNSAFE.search(folder) or folder.strip('.') != folder:
        return False  # not a folder name the recorder makes
    return evidence_pattern(folder).fullmatch(path.name) is not None


def prune_logs(
    log_dir: str | os.PathLike, max_bytes: int, keep: tuple[Path, ...] = (),
) -> list[Path]:
    """Delete the oldest finished evidence files under ``log_dir/<loop>/`` beyond ``max_bytes``.

    Only files the recorder writes count and go: in a folder ``<loop>``, names
    ``<UTC>_<loop>.mcap``, ``<UTC>_<loop>_<n>.mcap`` and ``<UTC>_<loop>_all_<n>.mcap``
    (the loops of all recorders sharing ``log_dir`` share the budget). Anything else, such
    as a user's own bag (``log_dir/run1/run1_0.mcap``), is neither counted nor touched, nor
    are files being written (``.part``) or the files in ``keep`` (the one just finished).
    Returns the deleted files.
    """
    root = Path(log_dir)
    entries = []
    for path in root.glob('*/*.mcap'):
        if not is_evidence_file(path):
            continue
        try:
            info = path.stat()
        except OSError:
            continue  # deleted meanwhile (another loop's recorder pruned it)
        if S_ISREG(info.st_mode):
            entries.append((info.st_mtime_ns, path.name, path, info.st_size))
    total = sum(entry[3] for entry in entries)
    kept = {Path(p) for p in keep}
    deleted = []
    for _, _, path, size in sorted(entries):
        if total <= max_bytes:
            break
        if path in kept:
            continue
        try:
            path.unlink()
        except FileNotFoundError:
            pass
        except OSError:
            continue
        total -= size
        deleted.append(path)
    return deleted
