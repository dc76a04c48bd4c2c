r"""Search of the tuning parameter :math:`k` of Corollary 1 (and its polynomial analogue).

For each :math:`k` a certificate program (the LMI ``eq_lmi`` or the SOS program of
``eq_poly``) gives a checked pair :math:`(\gamma_k, L_k)` and so a bound
:math:`\tau(k)` from eq. ``eq_bound``. The paper grids :math:`k \in [0, 1)` uniformly with
step 0.001 and keeps the best; :func:`search_k` does that (``method='grid'``) or finds the
same optimum with far fewer solves (``method='adaptive'``): a coarse grid that brackets the
best :math:`k`, then golden-section refinement inside the bracket, which converges to the
bracket's maximum when :math:`\tau(k)` is unimodal there (it is in all the paper's examples;
the coarse grid guards against a second, distant maximum).
"""

import math
from collections.abc import Callable
from dataclasses import dataclass

from mati_monitor.certify._point import KPoint

__all__ = ['SearchResult', 'search_k', 'SEARCH_METHODS']

SEARCH_METHODS = ('adaptive', 'grid')

_GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0


@dataclass(frozen=True)
class SearchResult:
    """All points a search evaluated, in evaluation order, and the best one."""

    best: KPoint | None
    points: tuple[KPoint, ...]

    @property
    def solves(self) -> int:
        """Number of certificate programs solved."""
        return len(self.points)


def _grid(k_max: float, step: float) -> list[float]:
    count = int(math.floor(k_max / step + 1e-9))
    return [round(i * step, 12) for i in range(count + 1)]


def search_k(solve: Callable[[float], KPoint], method: str = 'adaptive', step: float = 1e-3,
             max_solves: int = 60, coarse: int = 21,
             progress: Callable[[int], None] | None = None) -> SearchResult:
    r"""Find the :math:`k \in [0, 1 - \text{step}]` with the largest certified MATI.

    Parameters
    ----------
    solve : callable
        ``solve(k) -> KPoint``; called once per distinct :math:`k`.
    method : {'adaptive', 'grid'}
        ``'grid'`` evaluates every multiple of ``step`` in :math:`[0, 1)` (the paper's
        procedure, 1000 solves for the default step). ``'adaptive'`` evaluates ``coarse``
        evenly spaced points including both ends, then refines the bracket around the best
        by golden section until it is narrower than ``step`` or ``max_solves`` is reached.
    step : float
        Grid step; also sets the largest :math:`k`, ``1 - step``, and the adaptive tolerance.
    max_solves : int
        Budget of the adaptive search.
    coarse : int
        Points of the adaptive search's first pass.
    progress : callable, optional
        Called with the number of solves done after each solve.

    Returns
    -------
    SearchResult
        ``best`` is the checked point with the largest ``mati_s`` (None if none is checked).
    """
    if method not in SEARCH_METHODS:
        raise ValueError(f'unknown search method {method!r}: expected adaptive or grid')
    if not 0.0 < step < 1.0:
        raise ValueError(f'step must be in (0, 1), found {step!r}')
    k_max = round(1.0 - step, 12)
    cache: dict[float, KPoint] = {}
    order: list[KPoint] = []

    def value(k: float) -> float:
        k = min(max(round(k, 12), 0.0), k_max)
        if k not in cache:
            point = solve(k)
            cache[k] = point
            order.append(point)
            if progress is not None:
                progress(len(order))
        point = cache[k]
        return point.mati_s if point.ok else 0.0

    if method == 'grid':
        for k in _grid(k_max, step):
            value(k)
    else:
        coarse = max(3, min(coarse, max_solves))
        ks = [k_max * i / (coarse - 1) for i in range(coarse)]
        taus = [value(k) for k in ks]
        i_best = max(range(coarse), key=lambda i: taus[i])
        lo, hi = ks[max(i_best - 1, 0)], ks[min(i_best + 1, coarse - 1)]
        # Golden section on [lo, hi]; the bracket's ends are known values.
        x1 = hi - _GOLDEN * (hi - lo)
        x2 = lo + _GOLDEN * (hi - lo)
        f1, f2 = value(x1), value(x2)
        while hi - lo > step and len(order) < max_solves - 1:
            if f1 >= f2:
                hi, x2, f2 = x2, x1, f1
                x1 = hi - _GOLDEN * (hi - lo)
                f1 = value(x1)
            else:
                lo, x1, f1 = x1, x2, f2
                x2 = lo + _GOLDEN * (hi - lo)
                f2 = value(x2)
    checked = [p for p in order if p.ok]
    best = max(checked, key=lambda p: p.mati_s) if checked else None
    return SearchResult(best, tuple(order))
