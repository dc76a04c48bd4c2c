"""``mati replay BAG... --config LOOPS.yaml``: check recorded bags against the certified MATI.

Each loop of the config gets the verdict the live node would have given (see
:mod:`mati_monitor.replay`): a table per loop and a verdict line, or one JSON document with
``--json``; ``--plot`` draws the interval timeline and a histogram per loop.

Exit codes: 0 without violations, 1 with at least one, 2 for bad input (a missing or corrupt
bag, a topic of the config that no bag has, a bad config, or a loop with fewer than two
transmissions in the bags, so that not one interval could be checked), with one line on
stderr. A loop more than half of whose messages are malformed gets a warning line on stderr.
"""

import argparse
import json
import sys
from pathlib import Path

from mati_monitor.cli.plots import check_plot_path, plot_replay
from mati_monitor.cli.progress import Progress
from mati_monitor.errors import EXIT_OK, EXIT_VIOLATIONS
from mati_monitor.loops import STAMP_SOURCES, load_loops, resolve_topics, root_topic_name
from mati_monitor.plan import plan_loop
from mati_monitor.replay import check_coverage, format_report, json_safe, replay_bags, report_json

__all__ = ['add_arguments', 'run']

#: Below this many messages no progress bar is drawn.
_PROGRESS_MIN = 200_000


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``mati replay``."""
    parser.add_argument('bags', type=Path, nargs='+', metavar='BAG',
                        help='.mcap file or rosbag2 directory; several are read in order as '
                             'one stream')
    parser.add_argument('--config', type=Path, required=True, metavar='LOOPS.yaml',
                        help='loop config (the one the node uses)')
    parser.add_argument('--json', action='store_true',
                        help='print one JSON document on stdout instead of the table')
    parser.add_argument('--plot', type=Path, metavar='FILE.png',
                        help='draw the interval timeline and a histogram per loop')
    parser.add_argument('--stamp', choices=STAMP_SOURCES,
                        help="transmission time: the header stamp or the receive (log) time "
                             "(default: each channel's stamp in the config)")
    parser.add_argument('--no-cache', action='store_true',
                        help='neither read nor write the certificate cache')


def run(args: argparse.Namespace) -> int:
    """Run ``mati replay``; return 0 (no violation), 1 (violations) or raise MatiError."""
    if args.plot is not None:
        check_plot_path(args.plot)  # before the work, not after it
    # A bag names its topics fully; a relative name of the config is taken as the node would
    # take it in the root namespace.
    loops = [resolve_topics(loop, root_topic_name) for loop in load_loops(args.config)]
    plans = [plan_loop(loop, use_cache=not args.no_cache) for loop in loops]
    bar: Progress | None = None

    def progress(done: int, total: int, label: str) -> None:
        nonlocal bar
        if total < _PROGRESS_MIN:
            return
        if bar is None:
            bar = Progress(total, label=label)
        bar.update(done, label=label)

    try:
        results = replay_bags(args.bags, loops, stamp=args.stamp, plans=plans,
                              progress=progress)
    finally:
        if bar is not None:
            bar.close()
    for line in check_coverage(results):
        print(f'mati replay: warning: {line}', file=sys.stderr)
    if args.plot is not None:
        plot_replay(results, args.plot)
    if args.json:
        json.dump(json_safe(report_json(results, args.bags)), sys.stdout, indent=1)
        sys.stdout.write('\n')
    else:
        print(format_report(results, args.bags))
        if args.plot is not None:
            print(f'plot written to {args.plot}')
    return EXIT_VIOLATIONS if any(result.violations for result in results) else EXIT_OK
