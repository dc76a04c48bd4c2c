"""Run the paper's Example 2 as a networked control loop over ROS 2, watched by the monitor.

``mati demo`` certifies the MATI of Example 2 (Hertneck & Allgoewer, IFAC 2021, Table 1,
delta = 0.1) for the chosen protocol, then starts on loopback, each in its own process, the
plant, the network and the controller of :mod:`mati_monitor.demo.nodes` and the real
``mati_monitor`` node with event recording. The network draws its transmission intervals
from a seeded distribution, mostly 0.3-0.9 x MATI with occasional excursions to
1.1-1.5 x MATI; the terminal shows the monitor's verdicts on ``/mati_status`` live, and the run
ends (after ``--duration`` or on Ctrl-C) with a summary that compares the violations the
monitor reported with the intervals the network actually produced (see
:mod:`mati_monitor.demo._analysis` for why the comparison is exact).

Files in ``--out``: ``demo.png`` (states and intervals against the MATI), ``summary.json``,
``schedule.csv`` (every transmission: stamp, node, interval, how late it was published),
``plant.csv`` (the state), ``plant_stats.json``, ``evidence/<loop>/*.mcap`` (the monitor's
evidence around violations) and ``logs/*.log`` (one per process).

Exit codes: 0 when the monitor's verdicts match the produced intervals, 1 when they do not or a
process failed, 2 for bad input, 130 after Ctrl-C (the summary is printed all the same).
"""

import argparse
import math
from pathlib import Path

from mati_monitor.demo import DEFAULT_DURATION_S, PROTOCOLS, run_demo

__all__ = ['add_arguments', 'run', 'MIN_DURATION_S']

#: The shortest ``--duration`` accepted, in seconds.
MIN_DURATION_S = 4.0


def _duration(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'expected seconds, found {text!r}') from None
    if not math.isfinite(value) or value < MIN_DURATION_S:
        raise argparse.ArgumentTypeError(f'the duration must be >= {MIN_DURATION_S:g} s, '
                                         f'found {text!r}')
    return value


def _integer(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'expected an integer, found {text!r}') from None


def _seed(text: str) -> int:
    value = _integer(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f'the seed must be >= 0, found {text!r}')
    return value


def _domain(text: str) -> int:
    value = _integer(text)
    if not 0 <= value <= 232:
        raise argparse.ArgumentTypeError(f'ROS_DOMAIN_ID must be in 0..232, found {text!r}')
    return value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``mati demo``."""
    parser.add_argument('--duration', type=_duration, default=DEFAULT_DURATION_S, metavar='S',
                        help=f'seconds of transmissions (default {DEFAULT_DURATION_S:g}, at '
                             f'least {MIN_DURATION_S:g})')
    parser.add_argument('--protocol', type=str.upper, choices=PROTOCOLS, default='TOD',
                        help='scheduling protocol: TOD (try-once-discard, default) or RR '
                             '(round robin)')
    parser.add_argument('--seed', type=_seed, default=1, metavar='N',
                        help='seed of the transmission intervals (default 1)')
    parser.add_argument('--out', type=Path, default=Path('mati_demo'), metavar='DIR',
                        help='output directory (default ./mati_demo); must be empty or hold '
                             'an earlier demo, whose files are replaced')
    parser.add_argument('--domain-id', type=_domain, metavar='ID',
                        help='ROS_DOMAIN_ID of all demo processes (default: $ROS_DOMAIN_ID, '
                             'else 0)')


def run(args: argparse.Namespace) -> int:
    """Run ``mati demo``; see the module docstring."""
    return run_demo(args)
