"""``mati fleet BAG_OR_DIR... --config LOOPS.yaml``: check many bags, each on its own, in parallel.

Every bag (a ``.mcap`` file, a rosbag2 directory, or the bags found by searching a directory
recursively, see :mod:`mati_monitor.fleet._discover`) is replayed alone, as ``mati replay BAG``
would, with the same monitor core and the same MATI: each loop is certified once here and the
plans are shipped to the workers (``--engine local``: a process pool; ``--engine ray``: Ray, a
local instance or the cluster at ``--address``). The table lists every bag and loop worst
first; ``--json``, ``--junit`` and ``--report`` write the same facts for machines, CI systems
and people. A bag that cannot be checked fails its own row only.

Exit codes: 0 no violation in any bag, 1 at least one bag ``mati replay`` would exit 1 for
(a violation, or a broken assumption: order, persistence, delay...; every bag checked),
2 when any bag could not be checked (missing topic, corrupt file, nothing checkable) or for
bad input (config, options), 130 on SIGINT and 143 on SIGTERM (no output file is left
partial: each is written under a temporary name and renamed when complete).
"""

import argparse
import datetime
import signal
import sys
import time
from pathlib import Path
from typing import TextIO

from mati_monitor.cli._types import integer_at_least
from mati_monitor.errors import EXIT_INTERRUPTED, EXIT_OK, EXIT_USAGE, EXIT_VIOLATIONS

__all__ = ['add_arguments', 'run', 'FleetProgress', 'EXIT_TERMINATED']

#: Exit code after SIGTERM (the shell convention 128 + 15).
EXIT_TERMINATED = 143

_EPILOG = """exit codes: 0 no violation; 1 a bag that mati replay exits 1 for (violations, broken
assumptions; every bag checked); 2 a bag could not be checked, or bad input; 130 SIGINT,
143 SIGTERM (the workers stop, no output file is written).
A local Ray instance (--engine ray without --address) starts with --jobs CPUs and stops at
the end; --address auto or ray://host:port joins a running cluster, whose workers need
mati_monitor installed and the bags at the same paths."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``mati fleet``."""
    from mati_monitor.fleet import Engine
    from mati_monitor.loops import STAMP_SOURCES
    from mati_monitor.replay import END_OF_BAG

    parser.epilog = _EPILOG
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.add_argument('bags', type=Path, nargs='+', metavar='BAG_OR_DIR',
                        help='.mcap, .db3 or ROS 1 .bag file, rosbag2 directory, or a '
                             'directory searched recursively for them; each bag is checked on '
                             'its own')
    parser.add_argument('--config', type=Path, required=True, metavar='LOOPS.yaml',
                        help='loop config (the one the node uses)')
    parser.add_argument('--jobs', type=integer_at_least(1), metavar='N',
                        help='parallel workers (default: the CPUs of this machine)')
    parser.add_argument('--engine', choices=[engine.value for engine in Engine],
                        default=Engine.LOCAL.value,
                        help="local: a process pool (default); ray: Ray tasks (pip install "
                             "-e '.[fleet]')")
    parser.add_argument('--address', metavar='ADDR',
                        help='with --engine ray: auto or ray://host:port of a running '
                             'cluster (default: start a local Ray instance)')
    parser.add_argument('--json', type=Path, metavar='FILE',
                        help='write {"bags": [...], "totals": {...}} to FILE')
    parser.add_argument('--junit', type=Path, metavar='FILE',
                        help='write a JUnit XML file: a testcase per bag and loop')
    parser.add_argument('--report', type=Path, metavar='DIR',
                        help='write an HTML report (index.html and PNG plots) into DIR')
    parser.add_argument('--stamp', choices=STAMP_SOURCES,
                        help='transmission time, as in mati replay (default: per channel)')
    parser.add_argument('--end-of-bag', choices=END_OF_BAG, default='silence',
                        help='as in mati replay: a silence longer than the MATI at the end of '
                             'a bag is a violation (silence, default) or not checked (ignore)')
    parser.add_argument('--no-cache', action='store_true',
                        help='neither read nor write the certificate cache')


class FleetProgress:
    """Progress of a fleet run on stderr: bags done, messages per second, failures.

    On a terminal one line is redrawn at most ten times a second; elsewhere (CI logs) a line
    is printed every ``every_s`` seconds. :meth:`close` prints the final line in both cases.
    """

    def __init__(self, total: int, stream: TextIO | None = None, every_s: float = 10.0
                 ) -> None:
        self.total = total
        self.stream = stream if stream is not None else sys.stderr
        self.tty = self.stream.isatty()
        self.every_s = 0.1 if self.tty else every_s
        self.start = time.monotonic()
        self._last = self.start
        self._drawn = False

    def line(self, done: int, messages: int, failed: int) -> str:
        """The progress text: bags, messages and their rate with a fitting prefix."""
        from mati_monitor.units import format_si

        elapsed = max(time.monotonic() - self.start, 1e-9)
        return (f'mati fleet: {done}/{self.total} bag(s), {format_si(messages)} message(s) '
                f'({format_si(messages / elapsed, "msgs/s")}), {failed} failed, '
                f'{elapsed:.1f} s')

    def update(self, done: int, messages: int, failed: int) -> None:
        """Report the counts so far."""
        now = time.monotonic()
        if now - self._last < self.every_s:
            return
        self._last = now
        if self.tty:
            self.stream.write('\r\x1b[2K' + self.line(done, messages, failed))
            self._drawn = True
        else:
            self.stream.write(self.line(done, messages, failed) + '\n')
        self.stream.flush()

    def close(self, done: int, messages: int, failed: int) -> None:
        """Print the final line."""
        if self._drawn:
            self.stream.write('\r\x1b[2K')
        self.stream.write(self.line(done, messages, failed) + '\n')
        self.stream.flush()


class _Signals:
    """While the bags run, SIGINT and SIGTERM only set a flag that the engines poll.

    An exception raised by a signal handler in the middle of the pool's own code (starting a
    worker, say) could leave a worker unjoined; so the engine stops at its next poll, shuts
    its workers down and the command returns 130 or 143 without writing any output.
    """

    def __init__(self) -> None:
        self.signum: int | None = None
        self._previous: dict[int, object] = {}

    def __enter__(self) -> '_Signals':
        for signum in (signal.SIGINT, signal.SIGTERM):
            self._previous[signum] = signal.signal(signum, self._caught)
        return self

    def __exit__(self, *exc_info) -> None:
        for signum, handler in self._previous.items():
            signal.signal(signum, handler)

    def _caught(self, signum, frame) -> None:
        self.signum = signum

    def is_set(self) -> bool:
        """Whether a signal came."""
        return self.signum is not None

    def exit_code(self) -> int:
        """130 for SIGINT, 143 for SIGTERM, with a line on stderr."""
        what = 'interrupted' if self.signum == signal.SIGINT else 'terminated'
        print(f'mati fleet: {what}; no output file written', file=sys.stderr)
        return EXIT_INTERRUPTED if self.signum == signal.SIGINT else EXIT_TERMINATED


def run(args: argparse.Namespace) -> int:
    """Run ``mati fleet``; return 0, 1 or 2 (see the module docstring) or raise MatiError."""
    return _run(args)


def _run(args: argparse.Namespace) -> int:
    from mati_monitor.fleet import (
        REPORT_WORST,
        Engine,
        FleetCollector,
        FleetContext,
        check_output_path,
        discover_bags,
        format_table,
        run_engine,
        write_json,
        write_junit,
        write_report,
    )
    from mati_monitor.loops import load_loops, resolve_topics, root_topic_name
    from mati_monitor.plan import plan_loop

    for path, flag, directory in ((args.json, '--json', False), (args.junit, '--junit', False),
                                  (args.report, '--report', True)):
        if path is not None:
            check_output_path(path, flag, directory)  # before the work, not after it
    engine = Engine(args.engine)
    if args.address and engine is not Engine.RAY:
        from mati_monitor.errors import ConfigError
        raise ConfigError('--address is for --engine ray')
    bags = discover_bags(args.bags)
    # As mati replay: relative config topics are the root namespace's; certified once, here.
    loops = tuple(resolve_topics(loop, root_topic_name) for loop in load_loops(args.config))
    plans = tuple(plan_loop(loop, use_cache=not args.no_cache) for loop in loops)
    context = FleetContext(loops=loops, plans=plans, stamp=args.stamp,
                           report=args.report is not None, end_of_bag=args.end_of_bag)
    started = datetime.datetime.now(datetime.UTC).replace(microsecond=0)
    clock = time.monotonic()
    spool = args.json is not None or args.junit is not None
    with FleetCollector(len(bags), spool=spool,
                        worst=REPORT_WORST if args.report is not None else 0) as collector, \
            _Signals() as caught:
        progress = FleetProgress(len(bags))
        outcomes = run_engine(bags, context, engine=engine, jobs=args.jobs,
                              address=args.address, stop=caught.is_set)
        try:
            for outcome in outcomes:
                collector.add(outcome)
                progress.update(collector.done, collector.messages, collector.errors)
                if caught.is_set():
                    break
        finally:
            outcomes.close()  # stops the workers
        if caught.is_set():
            return caught.exit_code()
        progress.close(collector.done, collector.messages, collector.errors)
        totals = collector.totals(clock)
        for line in collector.notes:
            print(f'mati fleet: note: {line}', file=sys.stderr)
        for line in collector.warnings:
            print(f'mati fleet: warning: {line}', file=sys.stderr)
        for line in collector.not_ok_lines:
            print(f'mati fleet: {line}', file=sys.stderr)
        print(format_table(collector.sorted_rows(), totals))
        extra = {'engine': engine.value, 'config': str(args.config),
                 'started': started.isoformat()}
        # A signal now stops before the next file; a file being written is completed.
        writers = [(args.json, 'JSON', lambda: write_json(args.json, collector, totals, extra)),
                   (args.junit, 'JUnit', lambda: write_junit(args.junit, collector, totals,
                                                             started.isoformat())),
                   (args.report, 'report', lambda: write_report(args.report, collector,
                                                                totals))]
        for target, label, write in writers:
            if target is None:
                continue
            if caught.is_set():
                return caught.exit_code()
            print(f'{label} written to {write()}')
        if caught.is_set():
            return caught.exit_code()
    if totals.errors:
        return EXIT_USAGE
    # As mati replay would exit for each bag: 1 also for a broken assumption without a violation.
    return EXIT_VIOLATIONS if totals.violations or totals.bags_not_ok else EXIT_OK
