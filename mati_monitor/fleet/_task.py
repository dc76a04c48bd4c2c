"""The per-bag task of a fleet run: replay one bag, return a small summary.

A worker (a process of the local pool or a Ray task) gets the loops and their plans once, as
:class:`FleetContext`, made on the driver: the MATI is certified there, once, and never
re-solved per bag (:func:`mati_monitor.replay.replay_bags` is called with ``plans``, so it
never calls :func:`mati_monitor.plan.plan_loop`). Each bag then goes through the replay library
as ``mati replay BAG --json`` would take it, and what comes back is a :class:`BagOutcome`:
the replay JSON of each loop plus, for ``--report``, a fixed-size histogram and a
downsampled interval trace, never the bag's messages.
"""

import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from mati_monitor.errors import MatiError
from mati_monitor.fleet._discover import FleetBag
from mati_monitor.loops import LoopConfig
from mati_monitor.plan import LoopPlan
from mati_monitor.units import NS_PER_S

__all__ = ['FleetContext', 'LoopTrace', 'BagOutcome', 'check_bag', 'HIST_STEP', 'HIST_BINS',
           'one_line']

#: Width of a bin of the fleet histogram of interval / MATI.
HIST_STEP = 0.025
#: Bins of the fleet histogram: (0, 2] in HIST_STEP steps and a last bin for > 2 x MATI.
HIST_BINS = 81
#: Points of a loop's interval trace shipped back for the report (min and max per bin).
TRACE_POINTS = 600


@dataclass(frozen=True)
class FleetContext:
    """What every task needs, made once on the driver and shipped once per worker.

    Attributes
    ----------
    loops : tuple of LoopConfig
        The config's loops, topics resolved as ``mati replay`` resolves them.
    plans : tuple of LoopPlan
        Their MATIs (certified or fixed) with provenance, one per loop.
    stamp : {'header', 'receive'} or None
        ``--stamp`` override.
    report : bool
        Whether to compute the histogram and the trace for ``--report``.
    end_of_bag : {'silence', 'ignore'}
        As ``mati replay --end-of-bag``.
    """

    loops: tuple[LoopConfig, ...]
    plans: tuple[LoopPlan, ...]
    stamp: str | None = None
    report: bool = False
    end_of_bag: str = 'silence'


@dataclass(frozen=True)
class LoopTrace:
    """A loop's intervals over time, downsampled for the report's plots.

    Attributes
    ----------
    loop : str
    mati_s, warn_s : float
    elapsed_s : numpy.ndarray of float32
        Time since the loop's first transmission at the start of each bin.
    low, high : numpy.ndarray of float32
        Smallest and largest interval of each bin, in seconds (the largest keeps every
        violation visible).
    """

    loop: str
    mati_s: float
    warn_s: float
    elapsed_s: np.ndarray
    low: np.ndarray
    high: np.ndarray


@dataclass(frozen=True)
class BagOutcome:
    """The summary of one bag that goes back to the driver.

    Attributes
    ----------
    index : int
        The bag's position in the discovered order.
    bag : FleetBag
    error : str or None
        One line when the bag could not be checked (its loops are then empty).
    loops : tuple of dict
        Per loop, the dict of ``mati replay --json`` (JSON-safe: NaN as None).
    warnings : tuple of str
        Coverage warnings of replay (mostly malformed messages).
    skipped : tuple of str
        Notes on loops none of whose topics the bag has (skipped, as ``mati replay`` does).
    verdict : dict or None
        Replay's verdict of the bag (:func:`mati_monitor.replay.verdict`): its
        ``exit_code`` is 1 for a violation, a broken assumption (order, persistence, delay...)
        or a live record replay cannot confirm, as ``mati replay BAG`` would exit.
    messages : int
        Messages of the loops' topics read.
    seconds : float
        Time the task took.
    cpu_s : float
        CPU time of the worker process during the task (with ``seconds`` it tells a busy
        machine from a slow bag).
    histogram : tuple of int or None
        Counts of interval / MATI over all loops in :data:`HIST_BINS` bins (``--report``).
    traces : tuple of LoopTrace
        One per loop (``--report``), else empty.
    """

    index: int
    bag: FleetBag
    error: str | None
    loops: tuple[dict, ...] = ()
    warnings: tuple[str, ...] = ()
    skipped: tuple[str, ...] = ()
    verdict: dict | None = None
    messages: int = 0
    seconds: float = 0.0
    cpu_s: float = 0.0
    histogram: tuple[int, ...] | None = None
    traces: tuple = ()


def one_line(text: str) -> str:
    """Collapse whitespace so that a message is one line of the table and the JUnit file."""
    return ' '.join(str(text).split())


def _intervals_ns(result) -> np.ndarray:
    """The intervals of a loop's timeline (positive steps: a clock reset starts anew)."""
    steps = np.diff(result.timeline_ns)
    return steps[steps > 0]


def _histogram(results: Sequence) -> tuple[int, ...]:
    counts = np.zeros(HIST_BINS, dtype=np.int64)
    for result in results:
        ratio = _intervals_ns(result) / result.mati_ns
        # Bins are closed on the right, (k step, (k + 1) step]: an interval equal to the MATI
        # (allowed) falls below 1, so the bins from 1 up hold violations and nothing else.
        index = np.clip(np.ceil(ratio / HIST_STEP).astype(np.int64) - 1, 0, HIST_BINS - 1)
        counts += np.bincount(index, minlength=HIST_BINS)
    return tuple(int(count) for count in counts)


def _trace(result) -> LoopTrace:
    intervals = _intervals_ns(result)
    elapsed = np.concatenate(([0], np.cumsum(intervals)[:-1])) if intervals.size else intervals
    if intervals.size > TRACE_POINTS:
        edges = np.linspace(0, intervals.size, TRACE_POINTS + 1).astype(np.int64)
        starts = edges[:-1][np.diff(edges) > 0]
        elapsed = elapsed[starts]
        low = np.minimum.reduceat(intervals, starts)
        high = np.maximum.reduceat(intervals, starts)
    else:
        low = high = intervals
    return LoopTrace(loop=result.name, mati_s=result.mati_ns / NS_PER_S,
                     warn_s=result.status.warn_ns / NS_PER_S,
                     elapsed_s=(elapsed / NS_PER_S).astype(np.float32),
                     low=(low / NS_PER_S).astype(np.float32),
                     high=(high / NS_PER_S).astype(np.float32))


def check_bag(index: int, bag: FleetBag, context: FleetContext) -> BagOutcome:
    """Replay one bag with the shipped plans; a bad bag gives an outcome with ``error``.

    Parameters
    ----------
    index : int
        Position of the bag in the discovered order (returned as it is).
    bag : FleetBag
    context : FleetContext

    Returns
    -------
    BagOutcome
        Never raises for a bad bag: a missing topic, a corrupt file or a loop without a
        checkable interval is the bag's ``error`` (exit code 2 of ``mati fleet``), as
        ``mati replay`` would refuse it.
    """
    from mati_monitor.replay import check_coverage, json_safe, replay_bags, verdict

    start, cpu = time.perf_counter(), time.process_time()
    try:
        skipped: list[str] = []
        # As mati replay BAG without --loop: a loop absent from the bag is skipped, noted.
        results = replay_bags(bag.files, context.loops, stamp=context.stamp,
                              plans=context.plans, end_of_bag=context.end_of_bag,
                              on_skip=skipped.append)
        warnings = tuple(check_coverage(results))
        summary = json_safe(verdict(results).as_dict())
        loops = tuple(json_safe(result.as_dict()) for result in results)
        histogram = _histogram(results) if context.report else None
        traces = tuple(_trace(result) for result in results) if context.report else ()
    except MatiError as exc:
        return BagOutcome(index, bag, one_line(exc) or type(exc).__name__,
                          seconds=time.perf_counter() - start)
    except Exception as exc:  # noqa: BLE001 - one bag must not stop the fleet; shown, exit 2
        return BagOutcome(index, bag, one_line(f'{bag.name}: cannot be checked: '
                                               f'{type(exc).__name__}: {exc}'),
                          seconds=time.perf_counter() - start)
    return BagOutcome(index, bag, None, loops=loops, warnings=warnings,
                      skipped=tuple(skipped), verdict=summary,
                      messages=sum(result.messages + result.malformed for result in results),
                      seconds=time.perf_counter() - start,
                      cpu_s=time.process_time() - cpu, histogram=histogram, traces=traces)
