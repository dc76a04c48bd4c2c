"""A progress bar on stderr that only appears when the work takes more than a second."""

import sys
import time
from typing import TextIO

__all__ = ['Progress']


class Progress:
    """Draw ``label [#####.....] done/total`` on a terminal, after ``delay_s`` seconds.

    Nothing is drawn when the stream is not a terminal (pipes, CI logs, ``--json`` users), so
    machine-readable output is never mixed with it.
    """

    def __init__(self, total: int, label: str = '', stream: TextIO | None = None,
                 delay_s: float = 1.0, enabled: bool | None = None) -> None:
        self.total = max(1, int(total))
        self.label = label
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = self.stream.isatty() if enabled is None else enabled
        self.delay_s = delay_s
        self._start = time.monotonic()
        self._last_draw = 0.0
        self._drawn = False

    def update(self, done: int, label: str | None = None) -> None:
        """Report ``done`` units of work; redraws at most ten times a second."""
        if label is not None:
            self.label = label
        if not self.enabled:
            return
        now = time.monotonic()
        if now - self._start < self.delay_s or now - self._last_draw < 0.1:
            return
        self._last_draw = now
        width = 30
        frac = min(1.0, done / self.total)
        bar = '#' * int(frac * width) + '.' * (width - int(frac * width))
        self.stream.write(f'\r{self.label} [{bar}] {done}/{self.total} '
                          f'{now - self._start:5.1f} s')
        self.stream.flush()
        self._drawn = True

    def close(self) -> None:
        """Erase the bar so that the next output starts on a clean line."""
        if self._drawn:
            self.stream.write('\r\x1b[2K')
            self.stream.flush()
            self._drawn = False
