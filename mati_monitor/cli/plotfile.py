"""Checks of a ``--plot FILE`` argument, made before the work so that a bad path costs nothing."""

import os
from pathlib import Path

from mati_monitor.errors import ConfigError

__all__ = ['check_plot_format', 'check_plot_path']


def check_plot_format(path: Path) -> str:
    """Return the image type of ``path`` (its suffix, png by default) if matplotlib writes it.

    Raises
    ------
    ConfigError
        For an image type matplotlib does not know.
    """
    import matplotlib
    matplotlib.use('Agg')
    from matplotlib.figure import Figure

    kind = path.suffix.lstrip('.').lower() or 'png'
    supported = Figure().canvas.get_supported_filetypes()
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
