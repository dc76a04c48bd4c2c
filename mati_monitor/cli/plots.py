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
from mati_monitor.units import NS_PER_S

__all__ = ['check_plot_format', 'check_plot_path', 'plot_certify', 'plot_replay', 'plot_demo']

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


def plot_replay(results: Sequence, path: str | os.PathLike, bags: Sequence = ()) -> Path:
    """Draw per loop (a :class:`~mati_monitor.replay.LoopReplay`) the interval timeline
    against the MATI and warn lines, and a histogram.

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
    rows = max(1, len(results))
    fig = _figure(figsize=(11, 3.4 * rows))
    axes = fig.subplots(rows, 2, squeeze=False, gridspec_kw={'width_ratios': (3, 1)})
    for (timeline, histogram), result in zip(axes, results, strict=False):
        mati_s = result.mati_ns / NS_PER_S
        warn_s = result.status.warn_ns / NS_PER_S
        steps = np.diff(result.timeline_ns)
        keep = steps > 0
        intervals = steps[keep] / NS_PER_S
        # Time on the loop's own line: after a clock reset the sequence goes on where it was.
        elapsed = np.cumsum(steps[keep]) / NS_PER_S
        if intervals.size > _PLOT_POINTS:
            x, low, high = _envelope(elapsed, intervals, _PLOT_POINTS // 4)
            timeline.fill_between(x, low, high, step='post', color='tab:blue', alpha=0.35,
                                  lw=0, label='min-max per bin')
            timeline.plot(x, high, drawstyle='steps-post', color='tab:blue', lw=0.6)
        elif intervals.size:
            timeline.plot(elapsed, intervals, '.-', color='tab:blue', ms=2, lw=0.5,
                          label='interval')
        over = intervals > result.mati_ns / NS_PER_S
        if over.any():
            timeline.plot(elapsed[over], intervals[over], 'x', color='tab:red', ms=6,
                          label=f'{int(over.sum())} violation(s)')
        timeline.axhline(mati_s, color='tab:red', lw=1.2, label=f'MATI {mati_s:.4g} s')
        timeline.axhline(warn_s, color='tab:orange', lw=1, ls='--',
                         label=f'warn {warn_s:.4g} s')
        exact = '' if result.timeline_exact else ' (reorder window: sorted stamps)'
        timeline.set_title(f'{result.name}: transmission intervals{exact}', fontsize=10)
        timeline.set_xlabel('time since the first transmission [s]')
        timeline.set_ylabel('interval [s]')
        timeline.grid(alpha=0.3)
        top = max(float(intervals.max()) if intervals.size else 0.0, mati_s)
        timeline.set_ylim(0.0, top * 1.3)  # room for the legend above the data
        timeline.legend(fontsize=7, loc='upper right', ncol=4)
        if intervals.size:
            histogram.hist(intervals, bins=np.linspace(0.0, top * 1.05, 60),
                           color='tab:blue', orientation='horizontal', log=True)
            histogram.set_xlim(left=0.5)
        histogram.axhline(mati_s, color='tab:red', lw=1.2)
        histogram.axhline(warn_s, color='tab:orange', lw=1, ls='--')
        histogram.set_xlabel('count')
        histogram.set_title('histogram', fontsize=10)
        histogram.grid(alpha=0.3)
        histogram.sharey(timeline)
    fig.tight_layout()
    temp = target.with_name(f'.{target.name}.part')
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(temp, format=kind, dpi=110)
        os.replace(temp, target)
    except OSError as exc:
        try:
            temp.unlink(missing_ok=True)
        except OSError:
            pass  # e.g. the directory is not one: there is no temporary file either
        raise ConfigError(f'--plot {target}: cannot write: {exc.strerror or exc}') from None
    return target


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
        :mod:`mati_monitor.demo.analysis`.
    plan : LoopPlan
        The loop's MATI; the warning band starts at its config's ``warn_ratio`` x MATI, as in
        the monitor.
    cut_ns : int
        The stamp of the monitor's last status (a dashed line).
    reported : int or None
        The violations the monitor reported (None: no status arrived).
    """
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
        for kick in t[plant['kick']]:
            top.axvline(kick, color='0.6', ls=':', lw=0.8)
    top.set_ylabel('state')
    top.set_title(f'Example 2 over ROS 2 ({plan.protocol}): plant states; dotted lines = '
                  'impulsive disturbances')
    top.grid(alpha=0.3)
    top.legend(fontsize=8, ncol=2, loc='upper right')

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
    bottom.axhline(mati, color='tab:red', lw=1.2, label=f'MATI {mati:.4f} s (improved)')
    if plan.baseline_mati_s:
        bottom.axhline(plan.baseline_mati_s, color='0.3', ls=':', lw=1.0,
                       label=f'baseline {plan.baseline_mati_s:.4f} s (k = 0)')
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
    tmp = path.with_name(path.name + '.part.png')
    fig.savefig(tmp, dpi=110)
    tmp.replace(path)
