"""What the node and replay check each loop against: its MATI and where that came from.

:func:`plan_loop` turns a :class:`~mati_monitor.loops.LoopConfig` into a :class:`LoopPlan`:
either the loop's fixed ``mati`` or the certified, checked MATI of its model for the chosen
delta (from the certificate cache when the model digest matches, else computed). The node
and ``mati replay`` both call it, so that live and offline verdicts use the same number.
"""

import math
from collections.abc import Callable
from dataclasses import dataclass

from mati_monitor.certify import Verified, load_model, load_or_certify, require
from mati_monitor.errors import ConfigError
from mati_monitor.loops import LoopConfig, check_nodes
from mati_monitor.units import NS_PER_S

__all__ = ['LoopPlan', 'plan_loop', 'mati_to_ns']


@dataclass(frozen=True)
class LoopPlan:
    """A loop's MATI with its provenance.

    Attributes
    ----------
    config : LoopConfig
    mati_ns : int
        The MATI the monitor checks, in ns (rounded down, and strictly below the bound for
        sampled data).
    mati_s : float
        The certified (or fixed) value in seconds, before rounding.
    delta : float or None
        The certified delta (None for a fixed MATI).
    method : str
        ``'fixed'``, or ``'hertneck2021 k=0.893'`` (the improved bound of Corollary 1 / the SOS
        certificate at that k).
    verified : Verified
        ``'exact'``, ``'numeric'``, or ``'fixed'`` for a configured MATI.
    protocol : str or None
        Scheduling protocol name of the model (None for a fixed MATI).
    gamma, L, k : float or None
        The certificate's values.
    baseline_mati_s : float or None
        The baseline (k = 0) MATI, for comparison.
    origin : str
        ``'config'``, ``'cache'`` or ``'computed'``.
    """

    config: LoopConfig
    mati_ns: int
    mati_s: float
    delta: float | None
    method: str
    verified: Verified
    protocol: str | None
    gamma: float | None = None
    L: float | None = None
    k: float | None = None
    baseline_mati_s: float | None = None
    origin: str = 'config'


def mati_to_ns(mati_s: float, strict: bool = False) -> int:
    """Convert a MATI bound in seconds to integer ns, never rounding up.

    With ``strict`` (sampled data, eq. ``eq_bound_sd``) the result is strictly below the
    bound, so that an interval equal to the returned value is still certified.
    """
    exact = mati_s * NS_PER_S
    ns = math.floor(exact)
    if strict and ns >= exact:
        ns -= 1
    if ns <= 0:
        raise ConfigError(f'MATI {mati_s!r} s is below one nanosecond')
    return ns


def plan_loop(loop: LoopConfig, use_cache: bool = True,
              log: Callable[[str], None] | None = None) -> LoopPlan:
    """Resolve the MATI of one configured loop.

    Parameters
    ----------
    loop : LoopConfig
    use_cache : bool
        Use (and fill) the certificate cache.
    log : callable, optional
        Receives one informational line (certificate values and where they came from).

    Raises
    ------
    MatiError
        ``ModelError`` for a bad model file, ``CertificationError`` when no MATI can be
        certified for the delta, ``ConfigError`` when the certified MATI is below one
        nanosecond. Any delta may be asked for, listed in the model's ``certify.delta`` or
        not: it is certified (or taken from the cache) on demand.
    """
    if loop.mati_s is not None:
        plan = LoopPlan(config=loop, mati_ns=mati_to_ns(loop.mati_s), mati_s=loop.mati_s,
                        delta=None, method='fixed', verified=Verified.FIXED,
                        protocol=None)
        if log:
            log(f'loop {loop.name}: fixed MATI {loop.mati_s:g} s from the config (not '
                'certified here)')
        return plan
    model = load_model(loop.model_path)
    check_nodes(loop, model.protocol.nodes)  # issue 10 §6: the node and replay alike
    delta = loop.delta if loop.delta is not None else model.deltas[0]
    cert, origin = load_or_certify(model, (delta,), use_cache=use_cache)
    result = require(cert, delta)
    best = result.improved
    strict = model.protocol.sampled_data
    plan = LoopPlan(config=loop, mati_ns=mati_to_ns(best.mati_s, strict), mati_s=best.mati_s,
                    delta=delta, method=f'hertneck2021 k={best.k:.4g}', verified=best.verified,
                    protocol=model.protocol.name, gamma=best.gamma, L=best.L, k=best.k,
                    baseline_mati_s=None if result.baseline is None or not result.baseline.ok
                    else result.baseline.mati_s, origin=origin)
    if log:
        log(f'loop {loop.name}: MATI {best.mati_s:.6g} s (delta={delta:g}, k={best.k:.4g}, '
            f'gamma={best.gamma:.6g}, L={best.L:.6g}, protocol {model.protocol.name}, '
            f'verified {best.verified}; certificate {origin})')
    return plan
