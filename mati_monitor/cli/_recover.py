"""``mati recover FILE``: rewrite an MCAP file that lost its footer into a valid one.

A recorder killed with SIGKILL (or a power cut) leaves ``<name>.mcap.part`` without summary
and footer; the normal reader refuses it. This reads every intact record by a stream read,
drops a truncated last record, skips a chunk that does not decompress or fails its CRC (the
chunks after it are still recovered; the count is reported), and writes a complete file
beside the input: ``<name>.mcap`` for ``<name>.mcap.part`` when that name is free, else
``<name>_recovered.mcap`` (``<name>_recovered_<n>.mcap``, the first free one, when that is
taken). An existing file is never overwritten: ``-o`` naming one, or a directory, is refused.

Once the output is complete, an input named ``*.mcap.part`` is renamed to
``*.mcap.part.recovered`` (its bytes unchanged): the node lists unfinished ``.mcap.part``
files at every start, and a recovered one should not be listed again. ``--keep-part`` leaves
the input as it is; any other input is never renamed. Delete the ``.recovered`` file when the
recovered one is all you need (it is not counted in the node's disk budget).

Exit codes: 0 when a file was written; 2, with one line on stderr and no file left behind
(no temporary file either, also on a full disk), when the input is missing or not an MCAP file
(no magic, or no intact header record), when data was lost and not one message could be
recovered from it, or when the output cannot be written (the input is then left as it is).
An intact recording that holds no message (its writer died before the first one) is valid:
it is rewritten as an empty file, with a warning line on stderr, and exits 0.
"""

import argparse
import os
import sys
from pathlib import Path

from mati_monitor.errors import EXIT_OK

#: Suffix appended to a recovered ``.mcap.part`` input.
RECOVERED_SUFFIX = '.recovered'

__all__ = ['add_arguments', 'run']


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``mati recover``."""
    parser.add_argument('file', type=Path, help='the damaged .mcap (or .mcap.part) file')
    parser.add_argument('-o', '--output', type=Path,
                        help='where to write the repaired file (default: beside the input); '
                             'must not exist')
    parser.add_argument('--keep-part', action='store_true',
                        help='leave a recovered FILE.mcap.part as it is (default: rename it to '
                             'FILE.mcap.part.recovered, so the node no longer lists it)')


def run(args: argparse.Namespace) -> int:
    """Run ``mati recover``."""
    from mati_monitor.bag import recover

    result = recover(args.file, args.output)
    notes = []
    if result.lost_bytes:
        notes.append(f'{result.lost_bytes} trailing byte(s) dropped')
    if result.damaged_chunks:
        notes.append(f'{result.damaged_chunks} damaged chunk(s) skipped')
    extra = f', {", ".join(notes)}' if notes else ''
    print(f'recovered {result.messages} message(s) into {result.path}{extra}')
    retired = None if args.keep_part else _retire(args.file)
    if retired is not None:
        print(f'{args.file} renamed to {retired.name} (recovered; the node no longer lists '
              'it; --keep-part keeps the name)')
    if not result.messages:
        print(f'mati recover: warning: {args.file} holds no message; {result.path} is an '
              'empty recording', file=sys.stderr)
    return EXIT_OK


def _retire(source: Path) -> Path | None:
    """Rename a recovered ``*.mcap.part`` to ``*.mcap.part.recovered``; None if not renamed."""
    if not source.name.endswith('.mcap.part'):
        return None
    target = source.with_name(source.name + RECOVERED_SUFFIX)
    if target.exists() or target.is_symlink():
        print(f'mati recover: warning: {target} exists; {source} left as it is', file=sys.stderr)
        return None
    try:
        os.rename(source, target)
    except OSError as exc:
        print(f'mati recover: warning: {source} left as it is: cannot rename it: '
              f'{exc.strerror or exc}', file=sys.stderr)
        return None
    return target
