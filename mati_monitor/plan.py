"""What the node and replay check each loop against: its MATI and where that came from.

:func:`plan_loop` turns a :class:`~mati_monitor.loops.LoopConfig` into a :class:`LoopPlan`:
either the loop's fixed ``mati`` or the certified, checked MATI of its model for the chosen
delta (from the certificate cache when the model digest matches, else computed). The node
and ``mati replay`` both call it, so that live and offline verdicts use the same number.

With ``certify.method: best`` (the default) the MATI is the larger verified one of the
paper's method and the discrete certificate (:mod:`mati_monitor.certify.discrete_store`), and
the plan then carries that certificate's h_min and MAD for the monitor.

For a loop with l >= 2 nodes the plan also holds the certified MATI of the same loop under
the protocol ``{persistent: N}`` for N = l .. l + 3 (:attr:`LoopPlan.mati_by_n`, the paper's
method, cached like the loop's own certificate), so that the monitor can state the MATI
certified for the persistence it actually observes (:func:`mati_for_observed_n`).
"""

import math
from collections.abc import Callable
from dataclasses import dataclass

from mati_monitor.certify import Verified, load_model, load_or_certify, require
from mati_monitor.certify.display import format_down, format_up
from mati_monitor.certify.model import Model, with_protocol
from mati_monitor.certify.protocol import persistent
from mati_monitor.errors import CertificationError, ConfigError
from mati_monitor.loops import LoopConfig, check_nodes
from mati_monitor.units import NS_PER_S, ns_ceil, ns_floor

__all__ = ['LoopPlan', 'plan_loop', 'mati_to_ns', 'mati_for_observed_n', 'PERSISTENCE_SPAN',
           'h_min_to_plan', 'mad_to_plan']

#: mati_by_n covers N = l .. l + PERSISTENCE_SPAN.
PERSISTENCE_SPAN = 3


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
        The certified delta (None for a fixed MATI and the discrete method, which has none).
    method : str
        ``'fixed'``, ``'hertneck2021 k=0.893'`` (the improved bound of Corollary 1 / the SOS
        certificate at that k) or ``'discrete'`` (the exact discretisation,
        :mod:`mati_monitor.certify.discrete`): whichever verified MATI is larger under the
        model's ``certify.method: best`` (or the one asked for).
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
    protocol_checked : bool
        Whether the monitor can check the certificate's protocol assumption on the topics
        (:attr:`mati_monitor.certify.protocol.Protocol.checked`): True for RR, persistent N
        and sampled data; False for TOD (a passive monitor cannot see which node has the
        largest error), a custom protocol and a fixed MATI (whatever it assumes is unknown).
    persistent_n : int or None
        N of a ``{persistent: N}`` model (the monitor then checks it); None otherwise.
    mati_by_n : tuple of (int, float)
        Certified MATI in seconds of the same loop under ``{persistent: N}`` at the plan's
        delta, for N = l .. l + 3 (ascending; an N without a certificate is left out); empty
        for a fixed MATI or a single node.
    h_min_s, mad_s : float or None
        Shortest allowed interval (rounded up to a whole ns) and maximum allowable delay
        (rounded down to a whole ns) of the discrete point used; None for the paper's method,
        for sampled data without delay (no h_min needed) and for MAD 0 (no delay certified:
        delays are reported, not checked against a MAD). The monitor checks intervals against
        the MATI *at this MAD* and delays against this MAD: one certified box.
    max_delay_s, stamp_tolerance_s : float or None
        Copied from the loop config (the monitor's delay limit and bad-stamp tolerance).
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
    protocol_checked: bool = False
    persistent_n: int | None = None
    mati_by_n: tuple[tuple[int, float], ...] = ()
    h_min_s: float | None = None
    mad_s: float | None = None
    max_delay_s: float | None = None
    stamp_tolerance_s: float | None = None


def mati_for_observed_n(plan: LoopPlan, n: int | None) -> float | None:
    """The certified MATI (seconds) for an observed persistence ``n``.

    A schedule that is n-persistent with n < l (simultaneous messages merged into one
    transmission) is also l-persistent, so it gets the value for N = l. None when ``n`` is
    None, above the cached range, or its N had no certificate.
    """
    if n is None or not plan.mati_by_n:
        return None
    n = max(n, plan.mati_by_n[0][0])
    return next((mati for big_n, mati in plan.mati_by_n if big_n == n), None)


def _mati_by_n(model: Model, delta: float, own_mati_s: float, use_cache: bool,
               log: Callable[[str], None] | None) -> tuple[tuple[int, float], ...]:
    l_nodes = len(model.nodes)
    if l_nodes < 2:
        return ()
    out = []
    for n in range(l_nodes, l_nodes + PERSISTENCE_SPAN + 1):
        proto = persistent(n, l_nodes)
        own = model.protocol
        if (own.lam, own.M_W, own.alpha_W) == (proto.lam, proto.M_W, proto.alpha_W):
            # The same constants (RR for N = l, or the model's own persistent N): the same
            # certificate.
            out.append((n, own_mati_s))
            continue
        try:
            cert, _ = load_or_certify(with_protocol(model, proto), (delta,),
                                      use_cache=use_cache)
            out.append((n, require(cert, delta).improved.mati_s))
        except CertificationError as exc:
            if log:
                log(f'persistence N={n}: no MATI certified ({exc})')
    return tuple(out)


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
                        protocol=None, max_delay_s=loop.max_delay_s,
                        stamp_tolerance_s=loop.stamp_tolerance_s)
        if log:
            log(f'loop {loop.name}: fixed MATI {loop.mati_s:g} s from the config (not '
                'certified here)')
        return plan
    # Loaded here: the discrete method needs scipy.linalg (0.6 s), fixed-MATI loops do not.
    from mati_monitor.certify.discrete_store import (
        DISCRETE,
        PAPER,
        best_of,
        inputs_for,
        load_or_certify_discrete,
        wanted,
    )
    model = load_model(loop.model_path)
    check_nodes(loop, model.protocol.nodes)  # issue 10 §6: the node and replay alike
    delta = loop.delta if loop.delta is not None else model.deltas[0]
    use_paper, use_discrete = wanted(model.method)
    discrete, discrete_origin = None, None
    if use_discrete:
        discrete, discrete_origin = load_or_certify_discrete(
            model, inputs_for(model, loop.rr_order), use_cache=use_cache)
    result, origin, paper_error = None, None, None
    if use_paper:
        try:
            cert, origin = load_or_certify(model, (delta,), use_cache=use_cache)
            result = require(cert, delta)
        except CertificationError as exc:
            paper_error = exc
    paper = result.improved if result is not None else None
    best = best_of(paper.mati_s if paper is not None else None, discrete)
    if best is None:
        if paper_error is not None:
            raise paper_error
        raise CertificationError(f'{model.name}: the discrete method proved no MATI '
                                 f'(certify.method {model.method})')
    strict = model.protocol.sampled_data
    common = dict(config=loop, mati_ns=mati_to_ns(best.mati_s, strict), mati_s=best.mati_s,
                  protocol=model.protocol.name, baseline_mati_s=None if result is None or
                  result.baseline is None or not result.baseline.ok
                  else result.baseline.mati_s, protocol_checked=model.protocol.checked,
                  persistent_n=model.protocol.N,
                  mati_by_n=() if paper is None else
                  _mati_by_n(model, delta, paper.mati_s, use_cache, log),
                  max_delay_s=loop.max_delay_s, stamp_tolerance_s=loop.stamp_tolerance_s)
    if best.point is None:
        plan = LoopPlan(delta=delta, method=f'{PAPER} k={paper.k:.4g}',
                        verified=paper.verified, gamma=paper.gamma, L=paper.L, k=paper.k,
                        origin=origin, **common)
    else:
        point = best.point
        plan = LoopPlan(delta=None, method=DISCRETE, verified=point.verified,
                        origin=discrete_origin, h_min_s=h_min_to_plan(point.h_min_s),
                        mad_s=mad_to_plan(point.mad_s), **common)
    if log:
        _log_plan(log, loop, model, plan, paper, discrete)
    return plan


def h_min_to_plan(h_min_s: float) -> float | None:
    """The h_min the monitor checks: the certified one rounded *up* to a whole ns.

    ``monitor_for`` rounds seconds to the nearest ns; a value that is a whole number of ns
    survives that exactly, so the monitor never accepts an interval below the certified
    h_min. None when the certificate needs none (sampled data without delay).
    """
    if not h_min_s > 0.0:
        return None
    return ns_ceil(h_min_s) / NS_PER_S


def mad_to_plan(mad_s: float) -> float | None:
    """The MAD the monitor checks: the certified one rounded *down* to a whole ns.

    None for MAD 0: a certificate without delay, like the paper's method, assumes
    transmissions arrive when sent; the monitor then reports delays (and checks the loop's
    ``max_delay_s``) but does not warn on every positive one (README "Two certificates").
    """
    if not mad_s > 0.0:
        return None
    return ns_floor(mad_s) / NS_PER_S


def _log_plan(log, loop, model, plan, paper, discrete) -> None:
    # Rounded down (MATIs) and up (gamma, L, h_min): a log line never claims more than checked.
    if paper is not None:
        log(f"loop {loop.name}: paper's method MATI {format_down(paper.mati_s, 6)} s "
            f'(delta={loop.delta if loop.delta is not None else model.deltas[0]:g}, '
            f'k={paper.k:.4g}, gamma={format_up(paper.gamma, 6)}, L={format_up(paper.L, 6)}, '
            f'protocol {model.protocol.name}, verified {paper.verified})')
    if discrete is not None:
        log(f'loop {loop.name}: discrete method ' + ', '.join(
            f'MAD {format_down(p.mad_s, 6)} s: ' +
            (f'MATI {format_down(p.mati_s, 6)} s (h_min {format_up(p.h_min_s, 6)} s, '
             f'{p.verified})' if p.mati_s > 0.0 else 'no MATI proven')
            for p in discrete.points))
    checks = ''
    if plan.h_min_s is not None:
        checks += f', h_min {format_up(plan.h_min_s, 6)} s'
    if plan.mad_s is not None:
        checks += f', MAD {format_down(plan.mad_s, 6)} s'
    log(f'loop {loop.name}: monitoring MATI {format_down(plan.mati_s, 6)} s from '
        f'{plan.method}{checks} (verified {plan.verified}; certificate {plan.origin})')
    if not plan.protocol_checked:
        log(f'loop {loop.name}: protocol {model.protocol.name}: assumed, not observable '
            'by a passive monitor')
    if plan.mati_by_n:
        log(f"loop {loop.name}: paper's method MATI for persistence " + ', '.join(
            f'N={n}: {format_down(mati, 6)} s' for n, mati in plan.mati_by_n))
