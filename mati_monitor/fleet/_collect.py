"""Merge the outcomes of a fleet run on the driver, in memory that does not grow with bags.

:class:`FleetCollector` keeps per bag and loop one small :class:`LoopRow` (for the table
sorted worst first), the totals, the fleet histogram (fixed size) and the traces of the
``worst`` bags only. The full per-bag documents (each loop as in ``mati replay --json``, with
every violation) go to an unnamed spool file as they arrive, so ``--json`` and ``--junit`` are
written from it afterwards in the discovered order, never held whole in memory.
"""

import heapq
import json
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from mati_monitor.fleet._task import HIST_BINS, BagOutcome

__all__ = ['LoopRow', 'FleetTotals', 'FleetCollector', 'row_key']


@dataclass(frozen=True)
class LoopRow:
    """One row of the fleet table: a loop of a bag, or a bag that could not be checked.

    Attributes
    ----------
    bag : str
    loop : str or None
        None for a bag that could not be checked.
    transmissions : int
    max_interval_s, mati_s : float or None
    ratio : float or None
        ``max_interval_s / mati_s``.
    violations : int
    persistence_errors : int or None
        From the replay JSON key of that name when replay reports it, else None.
    order_errors : int or None
    max_delay_s : float or None
        From the replay JSON key ``max_delay_s`` when replay reports it, else None.
    error : str or None
    """

    bag: str
    loop: str | None
    transmissions: int = 0
    max_interval_s: float | None = None
    mati_s: float | None = None
    ratio: float | None = None
    violations: int = 0
    persistence_errors: int | None = None
    order_errors: int | None = None
    max_delay_s: float | None = None
    error: str | None = None


def row_key(row: LoopRow) -> tuple:
    """Sort key, worst first: unreadable bags, then the largest interval / MATI, then the
    most violations (a violation always has a ratio above 1)."""
    return (row.error is None, -(row.ratio or 0.0), -row.violations, row.bag, row.loop or '')


@dataclass(frozen=True)
class FleetTotals:
    """Totals of a fleet run (the ``totals`` of ``--json``).

    ``bags_not_ok`` counts the bags ``mati replay`` would exit 1 for: a violation, a broken
    assumption (order, persistence, delay, ...) or an unconfirmed live record.
    ``seconds`` is the wall time from the start of the engine to the last result;
    ``first_result_s`` the part of it until the first result came back (the engine's start-up,
    e.g. a local Ray instance, plus one bag); ``worker_cpu_s`` the CPU time the bags took in
    the workers.
    """

    bags: int
    checked: int
    errors: int
    loops: int
    violations: int
    bags_with_violations: int
    bags_not_ok: int
    messages: int
    worst_ratio: float | None
    seconds: float
    first_result_s: float | None = None
    worker_cpu_s: float = 0.0

    def as_dict(self) -> dict[str, object]:
        """JSON-ready totals."""
        return {'bags': self.bags, 'checked': self.checked, 'errors': self.errors,
                'loops': self.loops, 'violations': self.violations,
                'bags_with_violations': self.bags_with_violations,
                'bags_not_ok': self.bags_not_ok, 'messages': self.messages,
                'worst_ratio': self.worst_ratio,
                'seconds': self.seconds, 'first_result_s': self.first_result_s,
                'worker_cpu_s': self.worker_cpu_s}


def _rows(outcome: BagOutcome) -> list[LoopRow]:
    name = outcome.bag.name
    if outcome.error is not None:
        return [LoopRow(bag=name, loop=None, error=outcome.error)]
    rows = []
    for loop in outcome.loops:
        max_s, mati_s = loop.get('max_interval_s'), loop.get('mati_s')
        ratio = max_s / mati_s if max_s is not None and mati_s else None
        rows.append(LoopRow(
            bag=name, loop=loop['name'], transmissions=int(loop['transmissions']),
            max_interval_s=max_s, mati_s=mati_s, ratio=ratio,
            violations=len(loop['violations']),
            persistence_errors=loop.get('persistence_errors'),
            order_errors=loop.get('order_errors'), max_delay_s=loop.get('max_delay_s')))
    return rows


class FleetCollector:
    """Accumulate outcomes; see the module docstring for what is kept.

    Parameters
    ----------
    bags : int
        Bags of the run (the spool index is sized by it).
    spool : bool
        Keep the per-bag documents for ``--json`` / ``--junit``.
    worst : int
        Traces kept for the report: those of the ``worst`` bags (largest interval / MATI).
    """

    def __init__(self, bags: int, spool: bool = False, worst: int = 0) -> None:
        self.bags = bags
        self.rows: list[LoopRow] = []
        self.done = 0
        self.errors = 0
        self.messages = 0
        self.worker_cpu_s = 0.0
        self.violations = 0
        self.bags_with_violations = 0
        self.bags_not_ok = 0
        #: Replay's verdict lines of the bags that are not OK without a violation.
        self.not_ok_lines: list[str] = []
        self.histogram = np.zeros(HIST_BINS, dtype=np.int64)
        self.warnings: list[str] = []
        self.notes: list[str] = []
        #: time.monotonic() when the first outcome came.
        self.first_result: float | None = None
        self._worst = worst
        self._heap: list[tuple[float, int, str, tuple]] = []
        self._spool = tempfile.TemporaryFile(mode='w+b') if spool else None  # noqa: SIM115
        self._where = np.full((bags, 2), -1, dtype=np.int64) if spool else None

    def close(self) -> None:
        """Drop the spool file."""
        if self._spool is not None:
            self._spool.close()
            self._spool = None

    def __enter__(self) -> 'FleetCollector':
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()

    def add(self, outcome: BagOutcome) -> None:
        """Merge one bag's outcome."""
        if self.done == 0:
            self.first_result = time.monotonic()
        self.done += 1
        self.messages += outcome.messages
        self.worker_cpu_s += outcome.cpu_s
        rows = _rows(outcome)
        self.rows.extend(rows)
        if outcome.error is not None:
            self.errors += 1
        bag_violations = sum(row.violations for row in rows)
        self.violations += bag_violations
        self.bags_with_violations += bag_violations > 0
        if outcome.verdict is not None and outcome.verdict.get('exit_code'):
            self.bags_not_ok += 1
            if not bag_violations:
                self.not_ok_lines.append(f'{outcome.bag.name}: {outcome.verdict["line"]}')
        self.warnings.extend(f'{outcome.bag.name}: {line}' for line in outcome.warnings)
        self.notes.extend(f'{outcome.bag.name}: {line}' for line in outcome.skipped)
        if outcome.histogram is not None:
            self.histogram += np.asarray(outcome.histogram, dtype=np.int64)
        if self._worst and outcome.traces:
            ratio = max((row.ratio or 0.0) for row in rows)
            item = (ratio, -outcome.index, outcome.bag.name, outcome.traces)
            if len(self._heap) < self._worst:
                heapq.heappush(self._heap, item)
            elif item[:2] > self._heap[0][:2]:
                heapq.heapreplace(self._heap, item)
        if self._spool is not None:
            doc = {'bag': outcome.bag.name, 'error': outcome.error,
                   'loops': list(outcome.loops), 'verdict': outcome.verdict,
                   'skipped': list(outcome.skipped), 'files': list(outcome.bag.files),
                   'warnings': list(outcome.warnings), 'seconds': outcome.seconds}
            data = (json.dumps(doc, allow_nan=False) + '\n').encode()
            self._spool.seek(0, 2)
            self._where[outcome.index] = (self._spool.tell(), len(data))
            self._spool.write(data)

    def documents(self) -> Iterator[dict]:
        """Yield the per-bag documents in the discovered order (needs ``spool``)."""
        if self._spool is None:
            raise RuntimeError('the collector keeps no documents (spool=False)')
        self._spool.flush()
        for offset, size in self._where.tolist():
            if offset < 0:
                continue  # not done (an interrupted run writes no file anyway)
            self._spool.seek(offset)
            yield json.loads(self._spool.read(size))

    def worst_traces(self) -> list[tuple[str, float, tuple]]:
        """``(bag name, ratio, traces)`` of the kept worst bags, worst first."""
        ordered = sorted(self._heap, key=lambda item: (-item[0], -item[1]))
        return [(name, ratio, traces) for ratio, _, name, traces in ordered]

    def sorted_rows(self) -> list[LoopRow]:
        """The table's rows, worst first."""
        return sorted(self.rows, key=row_key)

    def totals(self, started: float) -> FleetTotals:
        """The totals of a run whose engine started at ``started`` (time.monotonic())."""
        seconds = time.monotonic() - started
        first = None if self.first_result is None else self.first_result - started
        ratios = [row.ratio for row in self.rows if row.ratio is not None]
        return FleetTotals(bags=self.bags, checked=self.done - self.errors, errors=self.errors,
                           loops=sum(1 for row in self.rows if row.loop is not None),
                           violations=self.violations,
                           bags_with_violations=self.bags_with_violations,
                           bags_not_ok=self.bags_not_ok,
                           messages=self.messages,
                           worst_ratio=max(ratios) if ratios else None, seconds=seconds,
                           first_result_s=first, worker_cpu_s=self.worker_cpu_s)
