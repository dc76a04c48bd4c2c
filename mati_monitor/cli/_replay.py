"""``mati replay BAG... --config LOOPS.yaml``: check recorded bags against the certified MATI.

Each loop of the config gets the verdict the live node would have given (see
:mod:`mati_monitor.replay`): a table per loop and a verdict line, or one JSON document with
``--json``; ``--plot`` draws the interval timeline and a histogram per loop.

Exit codes (the policy of :mod:`mati_monitor.replay`): 0 OK (no violation, no broken
assumption, every live record confirmed); 1 NOT OK (a violation of the MATI, including a
silence to the end of the bag; an RR order or persistence error, a delay above the limit, an
interval below h_min, a future or stale stamp; or a violation the node recorded live that
replay cannot confirm: the verdict line says which); 2 for bad input (a missing or corrupt
bag, a bad rosbag2 metadata.yaml, a topic of the config that no bag has, a bad config or
--loop, or a loop with fewer than two transmissions in the bags, so that not one interval
could be checked), with one line on stderr.

A loop none of whose topics is in the bags (the other loops of the node's config, replaying
an evidence file of one loop) is skipped with a note on stderr (and in the JSON
``skipped``), unless it is named by --loop; at least one loop must be checked. A loop more
than half of whose messages are malformed gets a warning line on stderr.
"""

import argparse
import json
import sys
from pathlib import Path

from mati_monitor.cli._progress import Progress
from mati_monitor.loops import (
    STAMP_SOURCES,
    load_loops,
    resolve_topics,
    root_topic_name,
    select_loops,
)
from mati_monitor.plan import plan_loop
from mati_monitor.plots import check_plot_path, plot_replay
from mati_monitor.replay import (
    END_OF_BAG,
    check_coverage,
    format_report,
    json_safe,
    replay_bags,
    report_json,
    verdict,
)

__all__ = ['add_arguments', 'run']

#: The exit-code table of ``mati replay --help``.
EXIT_CODES = """exit codes:
  0  OK: no violation of the MATI, no broken assumption, every violation the
     node recorded live (mati_violation) found; near misses alone are OK
  1  NOT OK: a violation of the MATI (an interval, or a silence to the end of
     the bag); or an assumption of the certificate broken: an RR order or
     persistence error, a delay above max_delay_s or the MAD, an interval
     below h_min, a future or stale stamp; or a live record replay cannot
     confirm (the verdict line says which)
  2  bad input: a missing or corrupt bag, an empty or invalid metadata.yaml,
     a topic of the config that no bag has, a bad config or --loop, nothing
     checkable"""

#: Below this many messages no progress bar is drawn.
_PROGRESS_MIN = 200_000


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``mati replay``."""
    parser.add_argument('bags', type=Path, nargs='+', metavar='BAG',
                        help='.mcap file, rosbag2 directory (mcap or sqlite3), .db3 file or '
                             'ROS 1 .bag file; several are read in order as one stream')
    parser.add_argument('--config', type=Path, required=True, metavar='LOOPS.yaml',
                        help='loop config (the one the node uses)')
    parser.add_argument('--json', action='store_true',
                        help='print one JSON document on stdout instead of the table')
    parser.add_argument('--plot', type=Path, metavar='FILE.png',
                        help='draw the interval timeline and a histogram per loop')
    parser.add_argument('--stamp', choices=STAMP_SOURCES,
                        help="transmission time: the header stamp or the receive (log) time "
                             "(default: each channel's stamp in the config)")
    parser.add_argument('--loop', action='append', metavar='NAME', dest='loops',
                        help='check only this loop of the config (repeatable; default: every '
                             'loop whose topics are in the bags)')
    parser.add_argument('--end-of-bag', choices=END_OF_BAG, default='silence',
                        help='a loop silent for more than its MATI at the end of the bag (its '
                             'largest log time) is a violation, as the node reports it '
                             '(silence, default), or is not checked (ignore)')
    parser.add_argument('--no-cache', action='store_true',
                        help='neither read nor write the certificate cache')
    parser.add_argument('--annotate', type=Path, metavar='OUT.mcap',
                        help="write the verdict on the bag's time axis: /mati_status and "
                             '/mati_status/<loop>/interval at 10 Hz of bag time, '
                             '/mati_status/<loop>/events per violation and warning (open it '
                             'with the shipped Foxglove layout)')
    parser.add_argument('--annotate-with-input', action='store_true',
                        help="with --annotate: copy the loops' own messages into it too")
    # A table, kept as written (the policy of mati_monitor.replay).
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.epilog = EXIT_CODES



def run(args: argparse.Namespace) -> int:
    """Run ``mati replay``; return 0 (OK), 1 (NOT OK, see the module docstring) or raise
    MatiError."""
    if args.plot is not None:
        check_plot_path(args.plot)  # before the work, not after it
    annotation = None
    if args.annotate is not None or args.annotate_with_input:
        from mati_monitor.replay import Annotation, check_annotate_path

        check_annotate_path(args.annotate, args.annotate_with_input)
        annotation = Annotation()
    # A bag names its topics fully; a relative name of the config is taken as the node would
    # take it in the root namespace.
    named = select_loops(load_loops(args.config), args.loops, str(args.config))
    loops = [resolve_topics(loop, root_topic_name) for loop in named]
    plans = [plan_loop(loop, use_cache=not args.no_cache) for loop in loops]
    skipped: list[str] = []
    bar: Progress | None = None

    def progress(done: int, total: int, label: str) -> None:
        nonlocal bar
        if total < _PROGRESS_MIN:
            return
        if bar is None:
            bar = Progress(total, label=label)
        bar.update(done, label=label)

    try:
        # Loops named by --loop must be in the bags; the others may be absent (skipped).
        results = replay_bags(args.bags, loops, stamp=args.stamp, plans=plans,
                              progress=progress, end_of_bag=args.end_of_bag,
                              on_skip=None if args.loops else skipped.append,
                              observe=annotation.observe if annotation else None)
    finally:
        if bar is not None:
            bar.close()
    if annotation is not None:
        from mati_monitor.replay import write_annotation

        written = write_annotation(args.annotate, annotation.inputs,
                                   end_of_bag=args.end_of_bag,
                                   copy_from=args.bags if args.annotate_with_input else ())
        print(f'mati replay: annotation written to {written}', file=sys.stderr)
    for line in skipped:
        print(f'mati replay: note: {line}', file=sys.stderr)
    for line in check_coverage(results):
        print(f'mati replay: warning: {line}', file=sys.stderr)
    plot = None
    if args.plot is not None:
        plot = plot_replay(results, args.plot, bags=args.bags).resolve()
    if args.json:
        json.dump(json_safe(report_json(results, args.bags, skipped=skipped, plot=plot)),
                  sys.stdout, indent=1)
        sys.stdout.write('\n')
    else:
        print(format_report(results, args.bags))
        if args.plot is not None:
            print(f'plot written to {args.plot}')
    return verdict(results).exit_code
