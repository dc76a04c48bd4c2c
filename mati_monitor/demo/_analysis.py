"""The demo's verdict: the monitor's last status compared with the intervals the network made.

The network's schedule (``schedule.csv``: every transmission with its stamp and how late it was
published) is the ground truth; :func:`analyse` compares it with the monitor's last
``/mati_status`` (a :class:`LoopView`) and its evidence files, draws ``demo.png`` and writes
``summary.json``; :func:`print_summary` prints the result. No ROS is needed.

Why the comparison is exact
---------------------------
- The monitor checks header stamps, and the network stamps each transmission with its
  scheduled instant, so both see the same integer-nanosecond intervals; no interval is drawn
  within ``BAND_NS`` of the MATI.
- The network waits until the monitor and the controller have subscribed, and the first
  ``WARMUP_S`` and the last ``QUIET_S`` of the run have no excursions. The monitor is stopped
  first, while the network still transmits, so the end of the run is no silence; every
  violation was published at once and is in the monitor's last status.
- Only gaps whose deadline (previous stamp + MATI) had passed at the monitor's last status are
  compared (this matters only for a run cut short by Ctrl-C).
- The monitor starts measuring at the transmission that completes the set of its channels
  (every node has sent once; before, the loop is STALE): the transmissions before it are
  not compared either.
- Real time can still intervene on a very busy machine. A transmission the network published
  after its gap's deadline is a silence longer than the MATI in real time (the monitor must
  flag it, and the controller held the old value that long): it is counted as produced and
  listed as a late delivery. A violation for a gap that was short and published in time means
  the monitor itself was stalled past the deadline: the summary says so, and it is a mismatch.
"""

import csv
import json
import math
import sys
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from mati_monitor.bag import VIOLATION_METADATA, open_bag
from mati_monitor.demo._schedule import BAND_NS
from mati_monitor.plots import plot_demo
from mati_monitor.units import NS_PER_S, format_down, format_fixed

__all__ = ['LoopView', 'DemoResult', 'analyse', 'print_summary']


@dataclass(frozen=True)
class LoopView:
    """One loop's DiagnosticStatus as the demo received it."""

    level: str
    message: str
    values: dict
    stamp_ns: int
    arrival_s: float

    def number(self, key: str) -> float:
        try:
            return float(self.values.get(key, 'nan'))
        except ValueError:
            return math.nan

    def count(self, key: str) -> int:
        try:
            return int(self.values.get(key, '0'))
        except ValueError:
            return 0


@dataclass(frozen=True)
class DemoResult:
    """What the demo found (written to ``summary.json``); times in seconds."""

    protocol: str
    seed: int
    duration_s: float
    delta: float | None
    method: str
    mati_s: float
    mati_ns: int
    baseline_mati_s: float | None
    k: float | None
    verified: str
    monitor_mati_s: float | None
    produced_transmissions: int
    produced_intervals: int
    compared_intervals: int
    interval_max_s: float | None
    interval_p99_s: float | None
    interval_mean_s: float | None
    produced_violations: int
    produced_violation_intervals_s: tuple[float, ...]
    produced_violation_starts_ns: tuple[int, ...]
    late_deliveries: int
    late_delivery_starts_ns: tuple[int, ...]
    expected_violations: int
    near_mati_intervals: int
    compared_transmissions: int
    monitor_transmissions: int | None
    monitor_violations: int | None
    monitor_warnings: int | None
    monitor_max_interval_s: float | None
    monitor_p99_interval_s: float | None
    monitor_order_errors: int | None
    monitor_level: str | None
    match: bool
    evidence_files: tuple[str, ...]
    evidence_violations: int | None
    evidence_match: bool
    evidence_unexplained: int | None
    evidence_error: str | None
    max_abs_x: float | None
    final_abs_x: float | None
    initial_abs_x: float | None
    max_publish_late_s: float | None
    max_input_delay_s: float | None
    exit_codes: dict
    interrupted: bool
    failure: str | None
    plot: str | None


def _read_schedule(path: Path) -> dict[str, np.ndarray]:
    stamps, nodes, late, values, phases = [], [], [], [], []
    try:
        with open(path, newline='', encoding='utf-8') as handle:
            for row in csv.DictReader(handle):
                stamps.append(int(row['stamp_ns']))
                nodes.append(int(row['node']))
                late.append(int(row['late_ns']))
                values.append(float(row['value'].split()[0]))
                phases.append(row['phase'])
    except (OSError, KeyError, ValueError):
        pass  # a network that never started wrote nothing useful
    return {'stamp_ns': np.array(stamps, dtype=np.int64), 'node': np.array(nodes, dtype=int),
            'late_ns': np.array(late, dtype=np.int64), 'value': np.array(values),
            'phase': np.array(phases, dtype=object)}


def _same_mati(status_mati_s: float | None, mati_s: float) -> bool:
    """Whether the status's ``mati_s`` is the plan's MATI as the status prints it: rounded
    down to the microsecond (diagnostics' precision rule), never above it."""
    return status_mati_s is not None and 0.0 <= mati_s - status_mati_s < 1e-6


def _read_plant(path: Path) -> dict[str, np.ndarray]:
    try:
        with open(path, newline='', encoding='utf-8') as handle:
            reader = csv.reader(handle)
            header = next(reader)
            rows = [row for row in reader if len(row) == len(header)]
    except (OSError, StopIteration):
        return {'stamp_ns': np.zeros(0, dtype=np.int64), 'x': np.zeros((0, 2)),
                'kick': np.zeros(0, dtype=bool)}
    xs = [i for i, name in enumerate(header) if name.startswith('x')]
    return {'stamp_ns': np.array([int(r[0]) for r in rows], dtype=np.int64),
            'x': np.array([[float(r[i]) for i in xs] for r in rows]).reshape(len(rows),
                                                                                len(xs)),
            'kick': np.array([r[-1] == '1' for r in rows], dtype=bool)}


def _evidence(out: Path) -> tuple[list[Path], list[int] | None, str | None]:
    """The evidence files and the ``prev_stamp_ns`` of each violation record in them."""
    files = sorted((out / 'evidence').rglob('*.mcap'))
    starts = []
    try:
        for path in files:
            with open_bag(path) as bag:
                starts += [int(record['prev_stamp_ns'])
                           for _, record in bag.metadata(VIOLATION_METADATA)]
    except Exception as exc:  # noqa: BLE001 - reported in the summary, not fatal
        return files, None, f'{type(exc).__name__}: {exc}'
    leftovers = sorted((out / 'evidence').rglob('*.part'))
    return files, starts, (f'{len(leftovers)} unfinished .part file(s)' if leftovers else None)


def _plant_stats(path: Path) -> dict:
    try:
        return json.loads(path.read_text(encoding='utf-8'))
    except (OSError, ValueError):
        return {}


def _opt(value) -> float | None:
    return None if value is None or not math.isfinite(value) else float(value)


def analyse(out: Path, plan, final: LoopView | None, codes: dict, failure: str | None,
            interrupted: bool, args) -> DemoResult:
    """Compare the monitor's last status with the schedule; plot; write ``summary.json``."""
    full = _read_schedule(out / 'schedule.csv')
    # The monitor measures from the first transmission (issue 18), whichever node sent it.
    sched = full
    stamps = sched['stamp_ns']
    intervals = np.diff(stamps)
    mati_ns = plan.mati_ns
    cut = final.stamp_ns if final is not None else (int(stamps[-1]) if stamps.size else 0)
    # Gaps the monitor could judge by its last status: closed by then, or a silence whose
    # deadline had passed (the status counts a silence in progress).
    judged = stamps[:-1] + mati_ns < cut
    closed = stamps[1:] <= cut
    if final is not None:
        # The monitor's own count says which transmissions it had released: with a reorder
        # window, one stamped before the status may still be held, its interval not counted.
        closed &= np.arange(closed.size) < max(final.count('transmissions') - 1, 0)
    compared = intervals[closed]
    over = intervals > mati_ns
    produced = int(np.count_nonzero(over & judged))
    over_s = tuple(float(v) / NS_PER_S for v in intervals[over & judged])
    over_starts = tuple(int(v) for v in stamps[:-1][over & judged])
    # A transmission that left the network node after the deadline of its gap is a silence
    # longer than the MATI in real time, whatever its stamp says: the monitor's clock must
    # flag it, and the controller held the old value that long (a delay the certificate does
    # not allow). With a safe interval <= 0.9 MATI it takes a very busy machine.
    published = stamps + sched['late_ns']
    late = ~over & judged & (published[1:] - stamps[:-1] > mati_ns)
    late_starts = tuple(int(v) for v in stamps[:-1][late])
    expected = produced + len(late_starts)
    near = int(np.count_nonzero(np.abs(intervals - mati_ns) <= BAND_NS))
    plant = _read_plant(out / 'plant.csv')
    norms = np.linalg.norm(plant['x'], axis=1) if plant['x'].size else np.zeros(0)
    files, evidence_starts, evidence_error = _evidence(out)
    reported = final.count('violations') if final is not None else None
    plot = None
    if stamps.size or norms.size:
        try:
            plot_demo(out / 'demo.png', sched, plant, plan, cut, reported)
            plot = str(out / 'demo.png')
        except Exception as exc:  # noqa: BLE001 - a plot failure must not hide the verdicts
            print(f'mati demo: warning: no plot: {exc}', file=sys.stderr)
    result = DemoResult(
        protocol=args.protocol, seed=args.seed, duration_s=args.duration, delta=plan.delta,
        method=plan.method, mati_s=plan.mati_s,
        mati_ns=mati_ns, baseline_mati_s=plan.baseline_mati_s, k=plan.k,
        verified=plan.verified,
        monitor_mati_s=None if final is None else _opt(final.number('mati_s')),
        produced_transmissions=int(full['stamp_ns'].size),
        produced_intervals=max(int(full['stamp_ns'].size) - 1, 0),
        compared_intervals=int(compared.size),
        interval_max_s=float(compared.max()) / NS_PER_S if compared.size else None,
        interval_p99_s=float(np.percentile(compared, 99)) / NS_PER_S if compared.size else None,
        interval_mean_s=float(compared.mean()) / NS_PER_S if compared.size else None,
        produced_violations=produced, produced_violation_intervals_s=over_s,
        produced_violation_starts_ns=over_starts, late_deliveries=len(late_starts),
        late_delivery_starts_ns=late_starts, expected_violations=expected,
        near_mati_intervals=near,
        compared_transmissions=int(np.count_nonzero(stamps <= cut)),
        monitor_transmissions=None if final is None else final.count('transmissions'),
        monitor_violations=reported,
        monitor_warnings=None if final is None else final.count('warnings'),
        monitor_max_interval_s=None if final is None else _opt(final.number('max_interval_s')),
        monitor_p99_interval_s=None if final is None else _opt(final.number('p99_interval_s')),
        monitor_order_errors=None if final is None else final.count('order_errors'),
        monitor_level=None if final is None else final.level,
        match=reported is not None and reported == expected and stamps.size > 0
        and _same_mati(final.number('mati_s'), plan.mati_s),
        evidence_files=tuple(str(p) for p in files),
        evidence_violations=None if evidence_starts is None else len(evidence_starts),
        evidence_match=evidence_starts is not None
        and sorted(evidence_starts) == sorted(over_starts + late_starts),
        evidence_unexplained=None if evidence_starts is None else
        len(set(evidence_starts) - set(over_starts) - set(late_starts)),
        evidence_error=evidence_error,
        max_abs_x=float(norms.max()) if norms.size else None,
        final_abs_x=float(norms[-1]) if norms.size else None,
        initial_abs_x=float(norms[0]) if norms.size else None,
        max_publish_late_s=float(sched['late_ns'].max()) / NS_PER_S if stamps.size else None,
        max_input_delay_s=_plant_stats(out / 'plant_stats.json').get('max_input_delay_s'),
        exit_codes=dict(codes), interrupted=interrupted, failure=failure, plot=plot)
    (out / 'summary.json').write_text(json.dumps(asdict(result), indent=1) + '\n',
                                      encoding='utf-8')
    return result


def print_summary(r: DemoResult, out: Path) -> None:
    """Print the summary of a run (the lines end with the files it wrote)."""
    fmt = format_fixed
    if r.delta is None:
        # The discrete certificate (issue 11) gave the larger MATI: no delta, baseline or k.
        certified = (f'certified MATI ({r.protocol}): {format_down(r.mati_s)} s ({r.method}, '
                     f'verified {r.verified}); ')
    else:
        certified = (f'certified MATI ({r.protocol}, delta {r.delta:g}): baseline '
                     f'{fmt(r.baseline_mati_s)} s (k = 0), improved {format_down(r.mati_s)} s '
                     f'(k = {fmt(r.k, 3)}, verified {r.verified}); ')
    lines = ['', '=== mati demo summary ===',
             f'{certified}the monitor checked against {fmt(r.monitor_mati_s, 6)} s',
             f'network produced: {r.produced_transmissions} transmissions; of the '
             f"{r.compared_intervals} intervals up to the monitor's last status: max "
             f'{fmt(r.interval_max_s)} s, p99 {fmt(r.interval_p99_s)} s, mean '
             f'{fmt(r.interval_mean_s)} s; {r.produced_violations} > MATI'
             + (f' ({", ".join(f"{v:.4f}" for v in r.produced_violation_intervals_s)} s)'
                if r.produced_violation_intervals_s else ''),
             f'monitor reported: {r.monitor_transmissions} transmissions (of '
             f'{r.compared_transmissions} stamped up to its last status), max interval '
             f'{fmt(r.monitor_max_interval_s)} s, p99 {fmt(r.monitor_p99_interval_s)} s, '
             f'{r.monitor_warnings} warnings, {r.monitor_violations} violations'
             + (f', {r.monitor_order_errors} round-robin order errors'
                if r.protocol == 'RR' else '') + f' (last level {r.monitor_level})',
             f'verdicts: {r.produced_violations} violation(s) produced'
             + (f' + {r.late_deliveries} transmission(s) published after the deadline'
                if r.late_deliveries else '')
             + f', {r.monitor_violations} reported: ' + ('MATCH' if r.match else 'MISMATCH')]
    if r.late_deliveries:
        lines.append('  note: a transmission published after prev stamp + MATI is a silence '
                     '> MATI in real time (the machine was busy); the monitor must flag it')
    if r.evidence_unexplained:
        lines.append(f'  note: {r.evidence_unexplained} reported violation(s) for gaps the '
                     'network kept within the MATI and published in time: the monitor handled '
                     'its deadline before the message that had arrived (it was busy)')
    if r.near_mati_intervals:
        lines.append(f'  note: {r.near_mati_intervals} interval(s) within {BAND_NS / 1e6:g} ms '
                     'of the MATI')
    if r.max_publish_late_s is not None:
        delay = ('' if r.max_input_delay_s is None else
                 f', the plant had the control value at most {r.max_input_delay_s * 1e3:.1f} ms '
                 'after it (the certificate assumes no delay)')
        lines.append(f'  timing: the network published at most {r.max_publish_late_s * 1e3:.1f} '
                     f"ms after a transmission's stamp{delay}")
    evidence = f'evidence: {len(r.evidence_files)} MCAP file(s)'
    if r.evidence_violations is not None:
        evidence += (f' with {r.evidence_violations} violation record(s), '
                     + ('each naming a gap the network produced' if r.evidence_match else
                        'NOT the gaps the network produced'))
    if r.evidence_error:
        evidence += f' ({r.evidence_error})'
    lines.append(evidence + (':' if r.evidence_files else ''))
    lines += [f'  {path}' for path in r.evidence_files]
    lines.append(f'closed loop: max |x| = {fmt(r.max_abs_x, 3)} (|x(0)| = '
                 f'{fmt(r.initial_abs_x, 3)}), |x| at the end = {fmt(r.final_abs_x, 3)}')
    lines.append(f'plot: {r.plot or "none"}; schedule: {out / "schedule.csv"}; summary: '
                 f'{out / "summary.json"}; logs: {out / "logs"}/')
    bad = {name: code for name, code in r.exit_codes.items() if code != 0}
    if bad:
        lines.append('processes that did not exit 0: ' +
                     ', '.join(f'{name} ({code})' for name, code in bad.items()))
    if r.interrupted:
        lines.append("interrupted by Ctrl-C: the comparison covers the run up to the monitor's "
                     'last status')
    print('\n'.join(lines), flush=True)
