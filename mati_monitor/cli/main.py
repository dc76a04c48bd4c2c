"""The ``mati`` command: the top-level parser and its table of verbs.

Each verb lives in its own module of :mod:`mati_monitor.cli` (``certify``, ``replay``,
``recover``, ``demo``) with ``add_arguments(parser)`` and ``run(args) -> int``, in the manner
of ros2cli; the first paragraph of the module's docstring is the verb's description.
``main(argv) -> int`` returns the exit code:

======  ===============================================================
code    meaning
======  ===============================================================
0       success (``replay``: OK, see :mod:`mati_monitor.replay`)
1       ``replay``: NOT OK (a violation, a broken assumption, an unconfirmed live record)
2       bad input: missing/malformed file or option, infeasible certificate
130     interrupted (SIGINT)
======  ===============================================================
"""

import argparse
import importlib
import sys
from collections.abc import Sequence

from mati_monitor.errors import EXIT_INTERRUPTED, EXIT_OK, EXIT_USAGE, MatiError

__all__ = ['build_parser', 'main']


class _Parser(argparse.ArgumentParser):
    """Argparse that exits with EXIT_USAGE (2) and one line, as the rest of the CLI does."""

    def error(self, message: str):  # noqa: D102 - argparse API
        self.exit(EXIT_USAGE, f'{self.prog}: error: {message}\n')


# The verbs: (name, module, one-line help). Each module has add_arguments(parser) and
# run(args) -> int, and imports its heavy dependencies (solvers, rclpy, matplotlib) in run, so
# that building the parser stays fast and free of ROS.
_SUBCOMMANDS = (
    ('certify', 'mati_monitor.cli._certify', 'certify the MATI of a model file'),
    ('replay', 'mati_monitor.cli._replay', 'check recorded bags against the certified MATI'),
    ('recover', 'mati_monitor.cli._recover', 'repair an MCAP file left without a footer'),
    ('demo', 'mati_monitor.cli._demo', 'run a networked loop over ROS 2 with the monitor'),
    ('fleet', 'mati_monitor.cli._fleet', 'check many bags in parallel, each on its own'),
)


def _add_module_command(sub, name: str, module_name: str, summary: str) -> None:
    module = importlib.import_module(module_name)
    parser = sub.add_parser(name, help=summary, description=module.__doc__.split('\n\n')[0])
    module.add_arguments(parser)
    parser.set_defaults(run=module.run)


def build_parser() -> argparse.ArgumentParser:
    """Build the ``mati`` argument parser with all subcommands."""
    parser = _Parser(prog='mati', description='Certified MATI for networked control loops '
                     '(Hertneck & Allgoewer, IFAC 2021) and offline checks of recorded bags.')
    sub = parser.add_subparsers(dest='command', metavar='COMMAND', parser_class=_Parser)
    sub.required = True
    for name, module, summary in _SUBCOMMANDS:
        _add_module_command(sub, name, module, summary)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``mati`` console script; returns the exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.run(args)
    except MatiError as exc:
        print(f'mati {args.command}: error: {exc}', file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(f'mati {args.command}: interrupted', file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:
        return EXIT_OK


if __name__ == '__main__':
    sys.exit(main())
