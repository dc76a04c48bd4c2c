"""``mati recover FILE``: rewrite an MCAP file that lost its footer into a valid one.

A recorder killed with SIGKILL (or a power cut) leaves ``<name>.mcap.part`` without summary
and footer; the normal reader refuses it. This reads every intact record by a stream read,
drops a truncated last record, and writes a complete file beside it (``<name>.mcap`` for a
``.part`` file, else ``<name>.recovered.mcap``), leaving the input untouched.
"""

import argparse
from pathlib import Path

from mati_monitor.errors import EXIT_OK

__all__ = ['add_arguments', 'run']


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``mati recover``."""
    parser.add_argument('file', type=Path, help='the damaged .mcap (or .mcap.part) file')
    parser.add_argument('-o', '--output', type=Path,
                        help='where to write the repaired file (default: beside the input)')


def run(args: argparse.Namespace) -> int:
    """Run ``mati recover``."""
    from mati_monitor.mcap_io import recover

    result = recover(args.file, args.output)
    lost = f', {result.lost_bytes} trailing byte(s) dropped' if result.lost_bytes else ''
    print(f'recovered {result.messages} message(s) into {result.path}{lost}')
    return EXIT_OK
