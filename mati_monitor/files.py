"""Writing files so that a reader never sees half of one: a temporary name, then a rename.

Every file the package writes whole (certificates and their cache, fleet reports, plots) goes
through :func:`write_atomic`: the content is written to ``.<name>.part`` beside the target and
renamed over it only when complete, so an interrupted write (SIGINT, SIGTERM, a full disk)
leaves the old file or none, never a truncated one. Streams that grow while the node runs
(MCAP evidence) have their own ``.part`` protocol in :mod:`mati_monitor.bag`.
"""

import json
import os
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

__all__ = ['write_atomic', 'write_json_atomic', 'part_path']


def part_path(path: str | os.PathLike) -> Path:
    """The temporary name ``.<name>.part`` beside ``path``."""
    target = Path(path)
    return target.with_name(f'.{target.name}.part')


def write_atomic(path: str | os.PathLike, write: Callable[[IO], None],
                 binary: bool = False) -> Path:
    """Call ``write(stream)`` on :func:`part_path` of ``path``, then rename it to ``path``.

    The directory is made when missing. On any exception (KeyboardInterrupt and the
    SystemExit of SIGTERM included) the temporary file is removed and the exception goes on
    unchanged; callers turn an :class:`OSError` into their own one-line error.
    """
    target = Path(path)
    temp = part_path(target)
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        with open(temp, 'wb' if binary else 'w',
                  **({} if binary else {'encoding': 'utf-8'})) as stream:
            write(stream)
        os.replace(temp, target)
    except BaseException:
        try:
            temp.unlink(missing_ok=True)
        except OSError:
            pass  # e.g. the directory could not be made: there is no temporary file either
        raise
    return target


def write_json_atomic(path: str | os.PathLike, document: Any, indent: int | None = None) -> Path:
    """Write ``document`` as JSON (one trailing newline) with :func:`write_atomic`."""
    def dump(stream: IO) -> None:
        json.dump(document, stream, indent=indent)
        stream.write('\n')

    return write_atomic(path, dump)
