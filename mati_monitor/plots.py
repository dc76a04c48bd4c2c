"""The ``--plot`` images of ``mati certify``, ``mati replay`` and ``mati demo``.

Every figure is a :class:`matplotlib.figure.Figure` on its own ``FigureCanvasAgg``: nothing here
selects a global backend (``matplotlib.use``) or goes through pyplot, so importing or calling
this module never changes the backend of the program around it. matplotlib itself is imported
by the functions, not at import time, so that building the ``mati`` parser stays fast.

The path checks (:func:`check_plot_path`) run before the work, so that a bad ``--plot`` costs
nothing; every image is written under a temporary name and renamed when complete.
"""

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from mati_monitor.errors import ConfigError
from mati_monitor.files import write_atomic
from mati_monitor.units import NS_PER_S
from mati_monitor.units import format_down as _down

__all__ = ['check_plot_format', 'check_plot_path', 'plot_certify', 'plot_replay', 'plot_demo',
           'replay_figure', 'demo_figure']

#: Timelines longer than this are drawn as a per-bin envelope (min and max of each bin).
_PLOT_POINTS = 20_000


def _figure(**kwargs):
    """A Figure with an Agg canvas of its own (no pyplot, no global backend)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(**kwargs)
    FigureCanvasAgg(fig)
    return fig


# --------------------------------------------------------------------------------------------
# Path checks


def check_plot_format(path: Path) -> str:
    """Return the image type of ``path`` (its suffix, png by default) if matplotlib writes it.

    Raises
    ------
    ConfigError
        For an image type matplotlib does not know.
    """
    kind = path.suffix.lstrip('.').lower() or 'png'
    supported = _figure().canvas.get_supported_filetypes()
    if kind not in supported:
        raise ConfigError(f'--plot {path}: unknown image type {kind!r} (use one of '
                          f'{", ".join(sorted(supported))})')
    return kind


def check_plot_path(path: Path) -> str:
    """Check ``--plot`` before the work: a known image type in a directory that exists and is
    writable, or can be made; return the image type.

    Raises
    ------
    ConfigError
        With one line naming the path and what is wrong with it.
    """
    kind = check_plot_format(path)
    if path.is_dir():
        raise ConfigError(f'--plot {path}: is a directory; give the image file name')
    ancestor = path.parent
    while not ancestor.exists() and ancestor != ancestor.parent:
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise ConfigError(f'--plot {path}: {ancestor} is not a directory')
    if not os.access(ancestor, os.W_OK | os.X_OK):
        raise ConfigError(f'--plot {path}: directory {ancestor} is not writable')
    return kind


# --------------------------------------------------------------------------------------------
# mati certify --plot


def plot_certify(cert, path: Path) -> None:
    """Draw tau(k) per delta with the baseline (k = 0) dotted and the best k starred.

    Raises
    ------
    ConfigError
        When the image cannot be written.
    """
    fig = _figure(figsize=(7, 4.5))
    ax = fig.subplots()
    for r in cert.results:
        ks = [k for k, _ in r.curve]
        taus = [t for _, t in r.curve]
        line, = ax.plot(ks, taus, '.-', ms=3, lw=1, label=f'delta={r.delta:g}')
        if r.baseline is not None and r.baseline.ok:
            ax.axhline(r.baseline.mati_s, color=line.get_color(), ls=':', lw=1)
            ax.plot([0.0], [r.baseline.mati_s], 'o', color=line.get_color(), mfc='none')
        ax.plot([r.improved.k], [r.improved.mati_s], '*', color=line.get_color(), ms=10)
    ax.set_xlabel('k')
    ax.set_ylabel('certified MATI tau(k) [s]')
    ax.set_title(f'{cert.model_name}: tau(k); dotted = baseline (k = 0), star = best')
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    tmp = path.with_name(path.name + '.part' + (path.suffix or '.png'))
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(tmp, dpi=120)
        tmp.replace(path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        reason = exc.strerror or exc
        raise ConfigError(f'--plot {path}: cannot write the image: {reason}') from None


# --------------------------------------------------------------------------------------------
# mati replay --plot


def _envelope(x: np.ndarray, y: np.ndarray, points: int) -> tuple[np.ndarray, ...]:
    """Per bin of consecutive samples: first x, min y and max y (the worst stays visible)."""
    bins = np.linspace(0, x.size, points + 1).astype(np.int64)
    starts = bins[:-1][np.diff(bins) > 0]
    return x[starts], np.minimum.reduceat(y, starts), np.maximum.reduceat(y, starts)


def _loop_line_s(timeline_ns: np.ndarray) -> np.ndarray:
    """Seconds of each transmission on the loop's own time line: the sum of the positive
    steps (after a clock reset the line goes on where it was)."""
    steps = np.diff(timeline_ns)
    return np.concatenate(([0.0], np.cumsum(np.where(steps > 0, steps, 0)))) / NS_PER_S


def _x_of(timeline_ns: np.ndarray, line_s: np.ndarray, stamps_ns) -> np.ndarray:
    """Positions on the loop's time line of transmissions given by their stamps."""
    wanted = np.asarray(list(stamps_ns), dtype=np.int64)
    if not wanted.size or not timeline_ns.size:
        return np.zeros(0)
    found = np.isin(timeline_ns, wanted)
    return line_s[found]


def _stems(ax, x: np.ndarray, y: np.ndarray, color: str, label: str, points: int) -> None:
    """One stem and dot per value (no line joins two of them), or a per-bin envelope."""
    if not x.size:
        return
    if x.size > points:
        ex, low, high = _envelope(x, y, points // 4)
        ax.vlines(ex, low, high, color=color, lw=0.8, label=f'{label} (min-max per bin)')
        return
    ax.vlines(x, 0.0, y, color=color, lw=0.5, alpha=0.35)
    ax.plot(x, y, '.', color=color, ms=3, label=label)


def _save(fig, target: Path, kind: str) -> None:
    try:
        write_atomic(target, lambda stream: fig.savefig(stream, format=kind, dpi=110),
                     binary=True)
    except OSError as exc:
        raise ConfigError(f'--plot {target}: cannot write: {exc.strerror or exc}') from None


def plot_replay(results: Sequence, path: str | os.PathLike, bags: Sequence = ()) -> Path:
    """Draw per loop (a :class:`~mati_monitor.replay.LoopReplay`) its intervals against the
    MATI, with a histogram, and below them each network node's own intervals.

    Every transmission is one stem and dot (an interval is a value at the time it ended, so
    no line joins two of them: a long gap is one tall stem, not a ramp); violations are red
    crosses, a final silence a red bar to the end of the bag; RR order, persistence, delay
    and h_min errors are triangles on the top edge at the transmission that broke the
    assumption. The figure's title names the bags and the verdict line, each loop's panel
    its own counts. Above ``_PLOT_POINTS`` values a per-bin min-max envelope is drawn.

    Returns
    -------
    Path
        The image file.

    Raises
    ------
    ConfigError
        For an unknown image type, or when the image cannot be written.
    """
    target = Path(path)
    kind = check_plot_format(target)
    _save(replay_figure(results, bags), target, kind)
    return target


def replay_figure(results: Sequence, bags: Sequence = ()):
    """The figure of :func:`plot_replay` (not saved)."""
    import textwrap

    from mati_monitor.replay import verdict

    loops = max(1, len(results))
    fig = _figure(figsize=(11, 5.6 * loops))
    axes = fig.subplots(2 * loops, 2, squeeze=False,
                        gridspec_kw={'width_ratios': (3, 1), 'height_ratios': (3, 2) * loops})
    for number, result in enumerate(results):
        timeline, histogram = axes[2 * number]
        per_node, node_hist = axes[2 * number + 1]
        mati_s = result.mati_ns / NS_PER_S
        warn_s = result.status.warn_ns / NS_PER_S
        stamps = result.timeline_ns
        line_s = _loop_line_s(stamps)
        steps = np.diff(stamps)
        keep = steps > 0
        intervals = steps[keep] / NS_PER_S
        x = line_s[1:][keep]
        # The monitor's violations (not a recomputation): the intervals they closed.
        closed = [v.stamp_ns for v in result.violations if v.kind == 'interval']
        over = np.isin(stamps[1:][keep], np.asarray(closed, dtype=np.int64))
        _stems(timeline, x[~over], intervals[~over], 'tab:blue', 'interval', _PLOT_POINTS)
        if over.any():
            timeline.vlines(x[over], 0.0, intervals[over], color='tab:red', lw=1.0)
            timeline.plot(x[over], intervals[over], 'x', color='tab:red', ms=7,
                          label=f'{int(over.sum())} interval(s) > MATI')
        top = max(float(intervals.max()) if intervals.size else 0.0, mati_s)
        silences = [v for v in result.violations if v.kind == 'silence']
        for silence in silences:
            start = _x_of(stamps, line_s, [silence.prev_stamp_ns])
            at = (float(start[0]) if start.size else float(line_s[-1]) if line_s.size else 0.0)
            length = silence.interval_ns / NS_PER_S
            # The silent span shaded, and its length as the stem at its end (the end of the
            # bag), like the interval it would have been.
            timeline.axvspan(at, at + length, color='tab:red', alpha=0.1, lw=0)
            timeline.vlines([at + length], 0.0, [length], color='tab:red', lw=1.0, ls=':')
            timeline.plot([at + length], [length], 's', color='tab:red', ms=5, mfc='none',
                          label=f'silence to the end of the bag ({length:.4g} s)')
            top = max(top, length)
        marks = result.assumption_events
        styles = {'order': ('v', 'tab:purple', 'RR order error'),
                  'persistence': ('v', 'tab:brown', 'persistence error'),
                  'delay': ('^', 'tab:olive', 'delay above the limit'),
                  'short': ('^', 'tab:cyan', 'interval below h_min')}
        for cause, (marker, color, label) in styles.items():
            where = _x_of(stamps, line_s, [stamp for what, stamp in marks if what == cause])
            if where.size:
                timeline.plot(where, np.full(where.size, top * 1.06), marker, color=color,
                              ms=7, ls='none', label=f'{where.size} {label}(s)')
        timeline.axhline(mati_s, color='tab:red', lw=1.2, label=f'MATI {_down(mati_s)} s')
        timeline.axhline(warn_s, color='tab:orange', lw=1, ls='--',
                         label=f'warn {warn_s:.4g} s')
        exact = '' if result.timeline_exact else ' (reorder window: sorted stamps)'
        status = result.status
        timeline.set_title(
            f'loop {result.name}: {len(result.violations)} violation(s), '
            f'{status.order_errors} order / {status.persistence_errors} persistence error(s), '
            f'observed_N {status.observed_n if status.observed_n is not None else "n/a"}'
            f'{exact}', fontsize=10)
        timeline.set_xlabel('time since the first transmission [s]')
        timeline.set_ylabel('loop interval [s]')
        timeline.grid(alpha=0.3)
        timeline.set_ylim(0.0, top * 1.5)  # room for the marks and the legend above the data
        timeline.legend(fontsize=7, loc='upper left', ncol=4)
        if intervals.size:
            histogram.hist(intervals, bins=np.linspace(0.0, top * 1.05, 60),
                           color='tab:blue', orientation='horizontal', log=True)
            histogram.set_xlim(left=0.5)
        histogram.axhline(mati_s, color='tab:red', lw=1.2)
        histogram.axhline(warn_s, color='tab:orange', lw=1, ls='--')
        histogram.set_xlabel('count')
        histogram.set_ylabel('loop interval [s]')
        histogram.set_title('histogram', fontsize=10)
        histogram.grid(alpha=0.3)
        histogram.sharey(timeline)

        # Each node's own intervals: a node silent for long while the others go on.
        nodes = result.timeline_nodes
        node_top = 0.0
        if nodes.size == stamps.size and stamps.size:
            colors = ('tab:green', 'tab:purple', 'tab:brown', 'tab:pink', 'tab:gray')
            own_all = []
            for index, node in enumerate(sorted(set(nodes.tolist()))):
                at = line_s[nodes == node]
                own = np.diff(at)
                if not own.size:
                    continue
                own_all.append(own)
                _stems(per_node, at[1:], own, colors[index % len(colors)],
                       f'node {node}: max {own.max():.4g} s', _PLOT_POINTS)
                node_top = max(node_top, float(own.max()))
            if own_all:
                node_hist.hist(np.concatenate(own_all),
                               bins=np.linspace(0.0, max(node_top, mati_s) * 1.05, 40),
                               color='0.5', orientation='horizontal', log=True)
                node_hist.set_xlim(left=0.5)
        per_node.set_title('per-node intervals (time between two transmissions of one node; '
                           'a transmission counts for the node of its first message)',
                           fontsize=9)
        per_node.set_xlabel('time since the first transmission [s]')
        per_node.set_ylabel('node interval [s]')
        per_node.set_ylim(0.0, max(node_top, mati_s) * 1.3)
        per_node.grid(alpha=0.3)
        if per_node.get_legend_handles_labels()[0]:
            per_node.legend(fontsize=7, loc='upper left', ncol=4)
        per_node.sharex(timeline)
        node_hist.set_xlabel('count')
        node_hist.set_ylabel('node interval [s]')
        node_hist.grid(alpha=0.3)
        node_hist.sharey(per_node)
    names = ', '.join(Path(bag).name for bag in bags) or 'replay'
    line = verdict(results).line() if results else 'no loop'
    fig.suptitle(textwrap.fill(f'{names}: {line}', 130), fontsize=10)
    fig.tight_layout()
    return fig


# --------------------------------------------------------------------------------------------
# mati demo: demo.png


def plot_demo(path: Path, sched: dict, plant: dict, plan, cut_ns: int,
              reported: int | None) -> None:
    """Draw the demo's plant states and transmission intervals against the MATI.

    Parameters
    ----------
    path : Path
        The PNG to write.
    sched, plant : dict of numpy.ndarray
        The network's schedule and the plant's log, as read by
        :mod:`mati_monitor.demo._analysis`.
    plan : LoopPlan
        The loop's MATI; the warning band starts at its config's ``warn_ratio`` x MATI, as in
        the monitor.
    cut_ns : int
        The stamp of the monitor's last status (a dashed line).
    reported : int or None
        The violations the monitor reported (None: no status arrived).
    """
    fig = demo_figure(sched, plant, plan, cut_ns, reported)
    tmp = path.with_name(path.name + '.part.png')
    fig.savefig(tmp, dpi=110)
    tmp.replace(path)


def demo_figure(sched: dict, plant: dict, plan, cut_ns: int, reported: int | None):
    """The figure of :func:`plot_demo` (not saved)."""
    stamps = sched['stamp_ns']
    origin = int(stamps[0]) if stamps.size else int(plant['stamp_ns'][0])
    mati = plan.mati_s
    warn_ratio = plan.config.warn_ratio
    fig = _figure(figsize=(9.5, 6.5))
    top, bottom = fig.subplots(2, 1, sharex=True, gridspec_kw={'height_ratios': [3, 2]})
    if plant['stamp_ns'].size:
        t = (plant['stamp_ns'] - origin) / NS_PER_S
        for i in range(plant['x'].shape[1]):
            line, = top.plot(t, plant['x'][:, i], lw=1.3, label=f'x{i + 1} (plant)')
            mask = sched['node'] == i
            if np.any(mask):
                top.step((stamps[mask] - origin) / NS_PER_S, sched['value'][mask], where='post',
                         color=line.get_color(), lw=0.8, ls='--', alpha=0.8,
                         label=f'x{i + 1} transmitted (held)')
        for number, kick in enumerate(t[plant['kick']]):
            top.axvline(kick, color='0.6', ls=':', lw=0.8,
                        label='impulsive disturbance' if not number else None)
    if stamps.size > 1:
        # The gaps longer than the MATI, on the states too: what the loop did meanwhile.
        gaps = np.diff(stamps) / NS_PER_S
        ends = (stamps[1:] - origin) / NS_PER_S
        for number, (end, gap) in enumerate(zip(ends[gaps > mati], gaps[gaps > mati],
                                                strict=True)):
            top.axvspan(end - gap, end, color='tab:red', alpha=0.15, lw=0,
                        label='interval > MATI (violation)' if not number else None)
    top.set_xlabel('time since the first transmission [s]')
    top.set_ylabel('plant state x_i')
    top.tick_params(labelbottom=True)
    top.set_title(f'Example 2 over ROS 2 ({plan.protocol_name}): plant states; dashed = the '
                  'values '
                  'as last transmitted (held)', fontsize=10)
    top.grid(alpha=0.3)
    top.legend(fontsize=7, ncol=3, loc='upper right')

    if stamps.size > 1:
        intervals = np.diff(stamps) / NS_PER_S
        t_end = (stamps[1:] - origin) / NS_PER_S
        over = intervals > mati
        warn = ~over & (intervals >= warn_ratio * mati)
        fine = ~over & ~warn
        bottom.vlines(t_end, 0, intervals, color='0.75', lw=0.6)
        bottom.plot(t_end[fine], intervals[fine], '.', color='tab:blue', ms=4, label='interval')
        bottom.plot(t_end[warn], intervals[warn], '.', color='tab:orange', ms=5,
                    label=f'>= {warn_ratio:g} MATI (warn)')
        bottom.plot(t_end[over], intervals[over], 'o', color='tab:red', ms=6,
                    label='> MATI (violation)')
    bottom.axhline(mati, color='tab:red', lw=1.2, label=f'MATI {_down(mati)} s (improved)')
    if plan.baseline_mati_s:
        bottom.axhline(plan.baseline_mati_s, color='0.3', ls=':', lw=1.0,
                       label=f'baseline {_down(plan.baseline_mati_s)} s (k = 0)')
    bottom.axvline((cut_ns - origin) / NS_PER_S, color='0.4', ls='--', lw=0.8)
    shown = '?' if reported is None else reported
    bottom.set_title(f'transmission intervals; the monitor reported {shown} violation(s); '
                     'dashed: its last status', fontsize=10)
    bottom.set_xlabel('time since the first transmission [s]')
    bottom.set_ylabel('interval [s]')
    bottom.set_ylim(0, max(2.1 * mati, bottom.get_ylim()[1]))  # room for the legend
    bottom.grid(alpha=0.3)
    bottom.legend(fontsize=7, ncol=3, loc='upper left')
    fig.tight_layout()
    return fig
