r"""Streaming quantiles of transmission intervals in bounded memory.

:class:`QuantileSketch` is a fixed histogram with logarithmically spaced bins (the idea of
DDSketch, Masson et al., VLDB 2019, without its bin collapsing since the range is fixed). A
value :math:`x \in [lo, hi]` falls into bin :math:`k = \lfloor \log(x/lo) / \log\gamma
\rfloor + 1` covering :math:`[lo\,\gamma^{k-1}, lo\,\gamma^k)` and is represented by
:math:`2\,lo\,\gamma^k / (\gamma + 1)`, whose relative distance to any point of the bin is at
most :math:`(\gamma - 1)/(\gamma + 1)`. With :math:`\gamma` chosen so that this is
``0.999 * rel_error`` (the margin absorbs the rounding of the logarithm at bin edges), every
estimate of a sample of rank :math:`r` is within ``rel_error`` of that sample.

Accuracy
--------
- ``count``, ``total``, ``min``, ``max`` and ``mean`` are exact (``total`` is a Python int for
  int input, so the mean is the correctly rounded float of ``total / count``).
- ``quantile(q)`` estimates :func:`numpy.quantile` with its default ``'linear'`` method: with
  :math:`h = (n - 1) q` it interpolates between the samples of rank :math:`\lfloor h \rfloor`
  and :math:`\lceil h \rceil`. Both are estimated within relative error ``rel_error`` (ranks
  0 and :math:`n-1` exactly, as ``min`` and ``max``; every estimate is clamped into
  ``[min, max]``), and since interpolation between two non-negative values preserves a
  relative bound, :math:`|\hat q - q| \le \text{rel\_error} \cdot q` for all samples in
  ``[lo, hi]``.
- Values below ``lo`` (including 0) share one underflow bin represented by ``min``, values
  above ``hi`` one overflow bin represented by ``max``: exact when such a bin holds a single
  distinct value, otherwise off by at most ``lo`` resp. unbounded (above ``hi``).

With the defaults (``lo = 1`` ns, ``hi = 1e13`` ns = 10 000 s, 1 %) the histogram has
1 502 cells of 8 bytes; ``add`` is O(1) (one logarithm), a query is O(bins) but vectorised.
"""

import math
from array import array
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

__all__ = ['QuantileSketch', 'SketchSnapshot', 'DEFAULT_REL_ERROR', 'DEFAULT_LO', 'DEFAULT_HI']

#: Default relative error bound of the quantile estimates.
DEFAULT_REL_ERROR = 0.01
#: Default lower end of the log-spaced range (1 ns for intervals in integer nanoseconds).
DEFAULT_LO = 1.0
#: Default upper end of the log-spaced range (1e4 s in nanoseconds).
DEFAULT_HI = 1e13

# Part of rel_error the bins use; the rest absorbs rounding of log() at the bin edges.
_MARGIN = 0.999


@dataclass(frozen=True)
class SketchSnapshot:
    """The complete state of a :class:`QuantileSketch`: two with equal snapshots agree on
    every query and stay equal under the same additions."""

    counts: tuple[int, ...]
    count: int
    total: int | float
    min: int | float | None
    max: int | float | None


class QuantileSketch:
    """Streaming estimator of quantiles of non-negative values with bounded relative error.

    Parameters
    ----------
    rel_error : float, optional
        Bound on the relative error of :meth:`quantile` for values in ``[lo, hi]``, in (0, 0.5).
    lo, hi : float, optional
        Range of the log-spaced bins, ``0 < lo < hi``.

    Raises
    ------
    ValueError
        If a parameter is out of range.

    Examples
    --------
    >>> sketch = QuantileSketch()
    >>> for value in range(1, 1001):
    ...     sketch.add(value)
    >>> abs(sketch.quantile(0.5) - 500.5) <= 0.01 * 500.5
    True
    >>> sketch.max, sketch.mean
    (1000, 500.5)
    """

    __slots__ = ('rel_error', 'lo', 'hi', '_log_lo', '_inv_log_gamma', '_gamma', '_counts',
                 'count', 'total', 'min', 'max')

    def __init__(self, rel_error: float = DEFAULT_REL_ERROR, lo: float = DEFAULT_LO,
                 hi: float = DEFAULT_HI) -> None:
        if not 0.0 < rel_error < 0.5:
            raise ValueError(f'rel_error must be in (0, 0.5), found {rel_error!r}')
        if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 < lo < hi):
            raise ValueError(f'need finite 0 < lo < hi, found lo={lo!r}, hi={hi!r}')
        self.rel_error = float(rel_error)
        self.lo = float(lo)
        self.hi = float(hi)
        alpha = _MARGIN * self.rel_error
        self._gamma = (1.0 + alpha) / (1.0 - alpha)
        self._inv_log_gamma = 1.0 / math.log(self._gamma)
        self._log_lo = math.log(self.lo)
        # Bin 0: underflow, 1..n: log bins (one spare for rounding at hi), n + 1: overflow.
        bins = int(math.log(self.hi / self.lo) * self._inv_log_gamma) + 2
        self._counts = array('q', bytes(8 * (bins + 2)))
        self.clear()

    @property
    def bins(self) -> int:
        """Number of cells of the histogram, including underflow and overflow."""
        return len(self._counts)

    @property
    def mean(self) -> float | None:
        """Exact mean of the values added (correctly rounded), or None when empty."""
        if not self.count:
            return None
        return self.total / self.count

    def snapshot(self) -> SketchSnapshot:
        """Return the histogram cells and the exact summaries, as plain values."""
        return SketchSnapshot(tuple(self._counts), self.count, self.total, self.min, self.max)

    def clear(self) -> None:
        """Forget all values."""
        self._counts = array('q', bytes(8 * len(self._counts)))
        self.count = 0
        self.total = 0
        self.min = None
        self.max = None

    def add(self, value: int | float) -> None:
        """Add one value (O(1)).

        Raises
        ------
        ValueError
            If the value is negative or not a number.
        """
        if value < self.lo:
            if not value >= 0:  # also rejects NaN
                raise ValueError(f'QuantileSketch takes values >= 0, found {value!r}')
            index = 0
        elif value > self.hi:
            if value == math.inf:
                raise ValueError(f'QuantileSketch takes finite values, found {value!r}')
            index = len(self._counts) - 1
        else:
            index = int((math.log(value) - self._log_lo) * self._inv_log_gamma) + 1
        self._counts[index] += 1
        self.count += 1
        self.total += value
        if self.min is None:
            self.min = value
            self.max = value
        elif value > self.max:
            self.max = value
        elif value < self.min:
            self.min = value

    def update(self, values: Iterable[int | float] | np.ndarray) -> None:
        """Add every value of an iterable; an integer numpy array is added vectorised.

        The result is the same as :meth:`add` for each value in turn: the same cells (the
        logarithm is taken by numpy and, for the few values whose cell position lies within
        ``1e-7`` of a bin edge, again by :func:`math.log` as :meth:`add` does, since the two
        may differ in the last bit), the same exact ``total``, ``min`` and ``max``.

        Raises
        ------
        ValueError
            If a value is negative or not a number (nothing is added then, for arrays).
        """
        if isinstance(values, np.ndarray) and values.dtype.kind in 'iu':
            self._update_integers(values.reshape(-1))
            return
        for value in values:
            self.add(value)

    def _update_integers(self, values: np.ndarray) -> None:
        if not values.size:
            return
        low, high = int(values.min()), int(values.max())
        if low < 0:
            raise ValueError(f'QuantileSketch takes values >= 0, found {low!r}')
        counts = np.frombuffer(self._counts, dtype=np.int64)
        last = counts.size - 1
        # Integer bounds: an integer v satisfies v < lo iff v < ceil(lo), v > hi iff
        # v > floor(hi); comparing integers keeps values above 2**53 exact.
        floor_lo, ceil_hi = math.ceil(self.lo), math.floor(self.hi)
        if low >= floor_lo and high <= ceil_hi:
            # All in the log range (the usual case): no masks.
            counts[1:] += np.bincount(self._cells(values), minlength=last)[:last]
        else:
            under = values < floor_lo
            over = values > ceil_hi
            inside = ~(under | over)
            counts[0] += int(np.count_nonzero(under))
            counts[last] += int(np.count_nonzero(over))
            if inside.any():
                counts[1:] += np.bincount(self._cells(values[inside]), minlength=last)[:last]
        self.count += int(values.size)
        # Without overflow of int64, numpy's sum is exact; else split into 32-bit halves.
        self.total += int(values.sum()) if high <= (2**63 - 1) // values.size \
            else _exact_sum(values)
        if self.min is None:
            self.min, self.max = low, high
        else:
            self.min = min(self.min, low)
            self.max = max(self.max, high)

    def _cells(self, values: np.ndarray) -> np.ndarray:
        """Cell of each value in [lo, hi], minus 1 (the underflow cell), as :meth:`add`."""
        position = (np.log(values, dtype=np.float64) - self._log_lo) * self._inv_log_gamma
        cells = position.astype(np.int64)  # truncation, like int() in add(); position >= 0
        # np.log and math.log may differ in the last bit: near a cell edge, ask math.log.
        edge = np.flatnonzero(np.abs(position - cells - 0.5) > 0.5 - 1e-7)
        if edge.size:
            log_lo, inv = self._log_lo, self._inv_log_gamma
            cells[edge] = [int((math.log(value) - log_lo) * inv)
                           for value in values[edge].tolist()]
        return cells

    def _representative(self, index: int) -> float:
        if index == 0:
            return float(self.min)
        if index == len(self._counts) - 1:
            return float(self.max)
        rep = 2.0 * self.lo * self._gamma ** index / (self._gamma + 1.0)
        return float(min(max(rep, self.min), self.max))

    def quantiles(self, qs: Iterable[float]) -> tuple[float | None, ...]:
        """Estimate several quantiles in one pass over the histogram.

        Parameters
        ----------
        qs : iterable of float
            Quantile levels in [0, 1] (0.5 is the median, 0.99 the 99th percentile).

        Returns
        -------
        tuple of float or None
            One estimate per level (see the module's accuracy notes), None when empty.

        Raises
        ------
        ValueError
            If a level is outside [0, 1].
        """
        qs = tuple(qs)
        for q in qs:
            if not 0.0 <= q <= 1.0:
                raise ValueError(f'quantile level must be in [0, 1], found {q!r}')
        if not self.count:
            return tuple(None for _ in qs)
        last = self.count - 1
        cumulative = np.cumsum(np.frombuffer(self._counts, dtype=np.int64))
        results = []
        for q in qs:
            h = last * q
            below = math.floor(h)
            above = min(below + 1, last)
            low_value = self._rank_value(below, last, cumulative)
            frac = h - below
            if frac == 0.0:
                results.append(low_value)
                continue
            high_value = self._rank_value(above, last, cumulative)
            results.append(low_value + frac * (high_value - low_value))
        return tuple(results)

    def _rank_value(self, rank: int, last: int, cumulative: np.ndarray) -> float:
        if rank == 0:
            return float(self.min)
        if rank == last:
            return float(self.max)
        # First cell whose cumulative count exceeds the 0-based rank holds that sample.
        index = int(np.searchsorted(cumulative, rank + 1, side='left'))
        return self._representative(index)

    def quantile(self, q: float) -> float | None:
        """Estimate the quantile of level ``q`` in [0, 1] (None when empty)."""
        return self.quantiles((q,))[0]


def _exact_sum(values: np.ndarray) -> int:
    """Exact Python-int sum of non-negative integers (no int64 overflow)."""
    total = 0
    step = 1 << 24  # per piece, the sums of both 32-bit halves stay below 2**63
    for start in range(0, values.size, step):
        piece = values[start:start + step].astype(np.uint64)
        total += (int((piece >> np.uint64(32)).sum()) << 32) \
            + int((piece & np.uint64(0xFFFFFFFF)).sum())
    return total
