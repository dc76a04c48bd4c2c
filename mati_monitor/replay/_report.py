"""The text and JSON reports of ``mati replay`` and its verdict, with the exit-code policy.

:func:`verdict` sums the loops of a replay (:class:`~mati_monitor.replay.LoopReplay`) into one
:class:`Verdict`: its line ends the text report (:func:`format_report`), its mapping is the
``verdict`` key of the JSON document (:func:`report_json`), and its ``exit_code`` is the one
of ``mati replay``:

====  ===========================================================================================
code  meaning
====  ===========================================================================================
0     OK: no violation of the MATI, no assumption of the certificate broken, and every
      violation the node recorded live (``mati_violation``) found by replay
1     NOT OK: a violation (an interval, or a silence to the end of the bag, > MATI); or an
      assumption broken (RR order or persistence error, a delay above ``max_delay_s`` or the
      MAD, an interval below h_min, a future or stale stamp); or a live record replay cannot
      confirm. Near misses (intervals >= warn_ratio x MATI) alone do not count.
2     error: bad input (see :mod:`mati_monitor.cli._replay`)
====  ===========================================================================================
"""

import os
from collections.abc import Sequence
from dataclasses import dataclass

from mati_monitor.errors import EXIT_OK, EXIT_VIOLATIONS
from mati_monitor.replay._results import LoopReplay
from mati_monitor.units import (
    format_down,
    format_interval_exact,
    format_ns_down,
    format_ns_up,
    format_seconds,
    format_stamp_exact,
)

__all__ = ['Verdict', 'verdict', 'format_report', 'report_json', 'TABLE_VIOLATIONS']

#: Violations listed per loop in the table (all of them are in ``--json``).
TABLE_VIOLATIONS = 20


def _provenance(plan) -> str:
    if plan.method == 'fixed':
        return 'fixed in the config, not certified here'
    delta = f'delta {plan.delta:g}, ' if plan.delta is not None else ''
    return f'{delta}{plan.method}, verified {plan.verified}, certificate {plan.origin}'


_ASSUMPTION_LABELS = (
    ('order_errors', 'RR order error(s)'),
    ('persistence_errors', 'persistence error(s)'),
    ('delay_warnings', 'delay(s) above max_delay_s'),
    ('future_stamps', 'future stamp(s)'),
    ('stale_stamps', 'stale stamp(s)'),
)


@dataclass(frozen=True)
class Verdict:
    """The verdict over all loops, and the exit code of ``mati replay``.

    Attributes
    ----------
    violations : int
        Violations of the MATI (intervals and silences) over all loops.
    violated_loops : int
        Loops with at least one.
    loops : int
        Loops checked.
    assumptions : tuple of (str, int)
        Per kind of assumption error (see
        :attr:`~mati_monitor.replay.LoopReplay.assumption_errors`), the total over all loops,
        only those > 0.
    live_notes : tuple of str
        Per loop whose live records differ from the replay, the explanation.
    exit_code : int
        0 (OK): no violation, no assumption error, every live record confirmed; 1 otherwise
        (:data:`~mati_monitor.errors.EXIT_VIOLATIONS`): the certificate's guarantee is not
        shown for the bags.
    covered : tuple of str
        Per loop, ``'<loop> by <certificate>'``: the best certificate that covered the end of
        its bags.
    """

    violations: int
    violated_loops: int
    loops: int
    assumptions: tuple[tuple[str, int], ...]
    live_notes: tuple[str, ...]
    exit_code: int
    covered: tuple[str, ...] = ()

    @property
    def ok(self) -> bool:
        """Whether the bags show the guarantee: no violation, no broken assumption."""
        return self.exit_code == EXIT_OK

    def line(self) -> str:
        """The verdict line of the text report."""
        if self.violations:
            head = (f'verdict: VIOLATED: {self.violations} violation(s) of the MATI in '
                    f'{self.violated_loops} of {self.loops} loop(s)')
        elif self.assumptions or self.live_notes:
            head = f'verdict: NOT OK: no violation of the MATI found in {self.loops} loop(s)'
        else:
            head = f'verdict: OK: no violation of the MATI in {self.loops} loop(s)'
        extra = []
        if self.covered and not (self.violations or self.assumptions or self.live_notes):
            extra.append('covered: ' + ', '.join(self.covered))
        if self.assumptions:
            labels = dict(_ASSUMPTION_LABELS)
            extra.append('assumptions broken: ' + ', '.join(
                f'{count} {labels[key]}' for key, count in self.assumptions))
        extra.extend(self.live_notes)
        return head + ''.join(f'; {text}' for text in extra)

    def as_dict(self) -> dict[str, object]:
        """JSON-ready: the counts, the line and the exit code."""
        return {'ok': self.ok, 'exit_code': self.exit_code, 'violations': self.violations,
                'violated_loops': self.violated_loops, 'loops': self.loops,
                'assumptions': dict(self.assumptions), 'live': list(self.live_notes),
                'covered': list(self.covered), 'line': self.line()}


def verdict(results: Sequence[LoopReplay]) -> Verdict:
    """The verdict of a replay (see :class:`Verdict` for the exit-code policy)."""
    totals = dict.fromkeys((key for key, _ in _ASSUMPTION_LABELS), 0)
    for result in results:
        for key, count in result.assumption_errors.items():
            totals[key] += count
    assumptions = tuple((key, count) for key, count in totals.items() if count)
    live_notes = tuple(f'loop {result.name}: {result.live.explain()}' for result in results
                       if result.live.recorded and not result.live.agrees)
    violations = sum(len(result.violations) for result in results)
    unconfirmed = any(result.live.confirmed < result.live.recorded for result in results)
    bad = violations or assumptions or unconfirmed
    return Verdict(violations=violations,
                   violated_loops=sum(1 for result in results if result.violations),
                   loops=len(results), assumptions=assumptions, live_notes=live_notes,
                   exit_code=EXIT_VIOLATIONS if bad else EXIT_OK,
                   covered=tuple(f'{result.name} by {result.status.covered_by[0]}'
                                 for result in results
                                 if result.status.covered_by and result.plan.certificates))


def _delay_line(result: LoopReplay) -> str:
    status = result.status
    if not result.delays_measured:
        return '  delay n/a (stamp: receive: the receive time is the stamp)'
    limit = result.plan.config.max_delay_s
    limit_text = f', limit {limit:g} s' if limit is not None else ', no limit (report only)'
    return (f'  delay (log time - header stamp) max {format_seconds(status.max_delay_ns, 6)} s, '
            f'p99 {format_seconds(status.p99_delay_ns, 6)} s{limit_text}')


def _certificate_lines(result: LoopReplay) -> list[str]:
    """Every certificate with its hypotheses and whether it covered the bag."""
    certs = result.certificates()
    if len(certs) < 2 and result.plan.method == 'fixed':
        return []
    lines = ['  certificates (every h_min shown; a violation is a transmission outside all '
             'that covered it):']
    for cert in certs:
        state = 'covered the whole bag' if cert['covered'] else \
            f"left at {format_stamp_exact(cert['left_at_stamp_ns'])}"
        lines.append(f"    {cert['label']}: {state}")
    covered = result.status.covered_by
    lines.append('  covered by ' + (', '.join(covered) if covered else 'none') + ' at the end')
    return lines


def _protocol_line(result: LoopReplay) -> str:
    status, plan = result.status, result.plan
    observed = 'n/a' if status.observed_n is None else str(status.observed_n)
    text = f'  schedule: observed_N {observed}'
    if result.mati_observed_s is not None:
        text += f' (certified MATI for it {format_down(result.mati_observed_s, 6)} s)'
    if plan.persistent_n is not None:
        text += f'; the certificate assumes persistence {plan.persistent_n}'
    if not plan.protocol_checked:
        why = ('TOD: a passive monitor cannot see which node has the largest error'
               if plan.protocol_name == 'TOD' else 'not checkable from the topics')
        text += f'; protocol {plan.protocol_name or "unknown"} not checked ({why})'
    return text


def format_report(results: Sequence[LoopReplay], bag_paths: Sequence[str | os.PathLike],
                  limit: int = TABLE_VIOLATIONS) -> str:
    """Return the text report: a block per loop and a verdict line.

    Parameters
    ----------
    results : sequence of :class:`~mati_monitor.replay.LoopReplay`
    bag_paths : sequence of path
        The bags, named in the heading.
    limit : int
        Violations listed per loop; the rest are counted in a ``... and N more`` line.
    """
    names = ', '.join(str(path) for path in bag_paths)
    lines = [f'replay of {names}']
    for result in results:
        status = result.status
        topics = ', '.join(chan.topic for chan in result.plan.config.channels)
        lines.append('')
        lines.append(f'loop {result.name}: MATI {format_interval_exact(result.mati_ns)} s '
                     f'({_provenance(result.plan)})')
        lines.append(f'  topics {topics}; stamp {result.stamp}; end of bag: '
                     f'{result.end_of_bag}')
        extras = [f'{value} {label}' for value, label in (
            (status.duplicates, 'duplicate(s)'), (status.late, 'late'),
            (status.zero_stamps, 'zero stamp(s)'), (result.malformed, 'malformed'),
            (status.resets, 'clock reset(s)'), (status.future_stamps, 'future stamp(s)'),
            (status.stale_stamps, 'stale stamp(s)'))
            if value]
        lines.append(f'  messages {result.messages}, transmissions {status.transmissions}'
                     + (f' ({", ".join(extras)})' if extras else ''))
        ratio = '' if status.worst_ratio is None else f' = {status.worst_ratio:.3g} x MATI'
        lines.append(f'  interval max {format_seconds(status.max_interval_ns, 6)} s{ratio}, '
                     f'p99 {format_seconds(status.p99_interval_ns, 6)} s, '
                     f'mean {format_seconds(status.mean_interval_ns, 6)} s')
        lines.append(_delay_line(result))
        lines.append(_protocol_line(result))
        lines.extend(_certificate_lines(result))
        warn = format_seconds(status.warn_ns, 6)
        causes = ', '.join(f'{value} {label}' for value, label in (
            (status.warn_intervals, f'near miss(es) >= {warn} s = '
                                    f'{result.plan.config.warn_ratio:g} x MATI'),
            (status.order_errors, 'order error(s)'),
            (status.persistence_errors, 'persistence error(s)'),
            (status.delay_warnings, 'delay warning(s)')) if value)
        lines.append(f'  warnings {status.warnings}' + (f' ({causes})' if causes else
                                                         f' (near miss: >= {warn} s)'))
        if result.recorded_violations:
            note = result.live.explain() or (f'the bags record {result.recorded_violations} '
                                             'violation(s) reported live, all found by replay')
            lines.append(f'  {note} (mati_violation records)')
        if not result.violations:
            lines.append('  violations 0')
            continue
        kinds = {}
        for violation in result.violations:
            kinds[violation.kind] = kinds.get(violation.kind, 0) + 1
        lines.append(f'  violations {len(result.violations)} ('
                     + ', '.join(f'{count} {kind}' for kind, count in kinds.items())
                     + '): VIOLATED')
        rows = [('stamp [s]', 'kind', 'interval [s]', 'bound [s]', 'x bound', 'topic',
                 'after')]
        for violation in result.violations[:limit]:
            silence = violation.kind == 'silence'
            # The MATI that was exceeded, or the h_min / delay bound that was broken.
            bound = violation.limit_ns if violation.limit_ns is not None else \
                violation.mati_ns if violation.mati_ns is not None else result.mati_ns
            rows.append((format_stamp_exact(violation.stamp_ns), violation.kind,
                         ('>=' if silence else '') + format_interval_exact(violation.interval_ns),
                         format_ns_up(bound) if violation.kind == 'short'
                         else format_ns_down(bound),
                         f'{violation.interval_ns / bound:.3f}' if bound else '-',
                         '(silence to the end of the bag)' if silence else violation.topic,
                         violation.prev_topic))
        widths = [max(len(row[col]) for row in rows) for col in range(len(rows[0]))]
        for row in rows:
            lines.append('    ' + '  '.join(cell.ljust(width) for cell, width
                                            in zip(row, widths, strict=True)).rstrip())
        if len(result.violations) > limit:
            lines.append(f'    ... and {len(result.violations) - limit} more')
    lines.append('')
    lines.append(verdict(results).line())
    return '\n'.join(lines)


def report_json(results: Sequence[LoopReplay], bag_paths: Sequence[str | os.PathLike],
                skipped: Sequence[str] = (), plot: str | os.PathLike | None = None,
                ) -> dict[str, object]:
    """Return the ``--json`` document: ``{"loops": [...], "verdict": {...}, ...}``.

    ``skipped`` are the notes of loops not in the bags; ``plot`` is where ``--plot`` wrote
    its image (None: no plot).
    """
    summary = verdict(results)
    return {'loops': [result.as_dict() for result in results],
            'bags': [str(path) for path in bag_paths],
            'violations': summary.violations,
            'verdict': summary.as_dict(),
            'skipped': list(skipped),
            'plot': None if plot is None else str(plot)}
