"""``mati fleet --report DIR``: an HTML page with a fleet histogram and the worst bags' plots.

The page (``index.html``) links only files beside it (``fleet_histogram.png``,
``worst_<n>.png``) and holds its style inline, so it can be opened offline or archived as a
CI artifact. Every file is written under a temporary name and renamed; ``index.html`` last.
"""

import html
import io
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from mati_monitor.fleet._collect import FleetCollector, FleetTotals, LoopRow
from mati_monitor.fleet._outputs import write_atomic
from mati_monitor.fleet._task import HIST_BINS, HIST_STEP
from mati_monitor.units import format_down

__all__ = ['write_report', 'REPORT_WORST', 'REPORT_ROWS']

#: Bags whose interval plots the report shows.
REPORT_WORST = 6
#: Rows of the table on the page (the rest are counted; all are in --json).
REPORT_ROWS = 500

_STYLE = """
body { font-family: sans-serif; margin: 1.5em; color: #222; }
table { border-collapse: collapse; font-size: 0.85em; }
th, td { border: 1px solid #bbb; padding: 0.2em 0.5em; text-align: right; }
th { background: #eee; } td.text { text-align: left; }
tr.violated td { background: #fde2e2; } tr.error td { background: #fff0c2; }
img { max-width: 100%; border: 1px solid #ddd; margin: 0.5em 0; }
.ok { color: #186a2e; } .bad { color: #a11; }
"""


def _png(fig) -> bytes:
    buffer = io.BytesIO()
    fig.savefig(buffer, format='png', dpi=100)
    return buffer.getvalue()


def _histogram_png(counts: np.ndarray) -> bytes:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(9, 3.6))
    axes = fig.subplots()
    edges = np.arange(HIST_BINS) * HIST_STEP
    colors = ['tab:red' if edge >= 1.0 else 'tab:blue' for edge in edges]
    axes.bar(edges, np.maximum(counts, 0), width=HIST_STEP, align='edge', color=colors,
             log=bool(counts.any()))
    axes.axvline(1.0, color='tab:red', lw=1.2, label='MATI')
    axes.set_xlim(0.0, HIST_BINS * HIST_STEP)
    axes.set_xlabel('transmission interval / MATI (bins closed on the right; red: above the '
                    f'MATI; last bin: > {HIST_STEP * (HIST_BINS - 1):g})')
    axes.set_ylabel('intervals (all bags and loops)')
    axes.set_title('fleet histogram of interval / MATI', fontsize=10)
    axes.grid(alpha=0.3)
    axes.legend(fontsize=8)
    fig.tight_layout()
    return _png(fig)


def _traces_png(bag: str, traces: Sequence) -> bytes:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10, 2.8 * max(1, len(traces))))
    axes_list = fig.subplots(max(1, len(traces)), 1, squeeze=False)[:, 0]
    for axes, trace in zip(axes_list, traces, strict=False):
        if trace.elapsed_s.size:
            axes.fill_between(trace.elapsed_s, trace.low, trace.high, step='post',
                              color='tab:blue', alpha=0.35, lw=0)
            axes.plot(trace.elapsed_s, trace.high, drawstyle='steps-post', color='tab:blue',
                      lw=0.7, label='interval (max per bin)')
            over = trace.high > trace.mati_s
            if over.any():
                axes.plot(trace.elapsed_s[over], trace.high[over], 'x', color='tab:red',
                          ms=6, label='above the MATI')
        axes.axhline(trace.mati_s, color='tab:red', lw=1.2,
                     label=f'MATI {format_down(trace.mati_s)} s')
        axes.axhline(trace.warn_s, color='tab:orange', lw=1, ls='--',
                     label=f'warn {trace.warn_s:.4g} s')
        top = max(float(trace.high.max()) if trace.high.size else 0.0, trace.mati_s)
        axes.set_ylim(0.0, top * 1.3)
        axes.set_title(f'{bag}: loop {trace.loop}', fontsize=9)
        axes.set_xlabel('time since the first transmission [s]')
        axes.set_ylabel('interval [s]')
        axes.grid(alpha=0.3)
        axes.legend(fontsize=7, loc='upper right', ncol=4)
    fig.tight_layout()
    return _png(fig)


def _row_html(row: LoopRow) -> str:
    def cell(value, spec=''):
        return '-' if value is None else html.escape(format(value, spec))

    if row.error is not None:
        return (f'<tr class="error"><td class="text">{html.escape(row.bag)}</td><td>-</td>'
                f'<td>-</td><td>-</td><td>-</td><td>-</td><td>-</td><td>-</td>'
                f'<td class="text">{html.escape(row.error)}</td></tr>')
    kind = ' class="violated"' if row.violations else ''
    return (f'<tr{kind}><td class="text">{html.escape(row.bag)}</td>'
            f'<td class="text">{html.escape(row.loop or "-")}</td>'
            f'<td>{row.transmissions}</td><td>{cell(row.ratio, ".3f")}</td>'
            f'<td>{row.violations}</td><td>{cell(row.persistence_errors)}</td>'
            f'<td>{cell(row.order_errors)}</td><td>{cell(row.max_delay_s, ".6g")}</td>'
            f'<td class="text">-</td></tr>')


def write_report(directory: Path, collector: FleetCollector, totals: FleetTotals,
                 title: str = 'mati fleet report') -> Path:
    """Write the report into ``directory`` (created if missing); return ``index.html``."""
    import matplotlib
    matplotlib.use('Agg')

    target = Path(directory)
    rows = collector.sorted_rows()
    write_atomic(target / 'fleet_histogram.png',
                 lambda stream: stream.write(_histogram_png(collector.histogram)),
                 '--report', binary=True)
    plots = []
    for number, (bag, ratio, traces) in enumerate(collector.worst_traces(), start=1):
        name = f'worst_{number}.png'
        write_atomic(target / name, lambda stream, b=bag, t=traces:
                     stream.write(_traces_png(b, t)), '--report', binary=True)
        plots.append((name, bag, ratio))
    if totals.errors:
        verdict = (f'<p class="bad">{totals.errors} bag(s) could not be checked '
                   '(exit code 2)</p>')
    elif totals.violations:
        verdict = (f'<p class="bad">{totals.violations} violation(s) of the MATI in '
                   f'{totals.bags_with_violations} bag(s) (exit code 1)</p>')
    else:
        verdict = '<p class="ok">no violation of the MATI (exit code 0)</p>'
    worst = '' if totals.worst_ratio is None else f', largest interval / MATI ' \
        f'{totals.worst_ratio:.3f}'
    parts = [
        '<!DOCTYPE html>', '<html lang="en"><head><meta charset="utf-8">',
        f'<title>{html.escape(title)}</title><style>{_STYLE}</style></head><body>',
        f'<h1>{html.escape(title)}</h1>', verdict,
        f'<p>{totals.checked} of {totals.bags} bag(s) checked, {totals.loops} loop(s), '
        f'{totals.messages} message(s) in {totals.seconds:.1f} s{worst}.</p>',
        '<h2>Fleet histogram</h2>',
        '<img src="fleet_histogram.png" alt="histogram of interval / MATI">',
        '<h2>Bags, worst first</h2><table><tr><th>bag</th><th>loop</th><th>transmissions</th>'
        '<th>max interval / MATI</th><th>violations</th><th>persistence errors</th>'
        '<th>order errors</th><th>max delay [s]</th><th>error</th></tr>',
    ]
    parts += [_row_html(row) for row in rows[:REPORT_ROWS]]
    parts.append('</table>')
    if len(rows) > REPORT_ROWS:
        parts.append(f'<p>... and {len(rows) - REPORT_ROWS} more row(s) (all in --json).</p>')
    if plots:
        parts.append('<h2>Worst bags: intervals over time</h2>')
        for name, bag, ratio in plots:
            parts.append(f'<h3>{html.escape(bag)} (max interval / MATI {ratio:.3f})</h3>'
                         f'<img src="{name}" alt="intervals of {html.escape(bag)}">')
    parts.append('</body></html>')
    return write_atomic(target / 'index.html', lambda stream: stream.write('\n'.join(parts)),
                        '--report')
