"""Which certificates a loop is monitored against: the selection policy, in one place.

:func:`certify_loop` certifies one model by every method its ``certify.method`` asks for (the
paper's method, :mod:`mati_monitor.certify._engine`; the exact discretisation,
:mod:`mati_monitor.certify.discrete`), from the cache where a stored certificate rechecks, and
returns a :class:`Selection`: every verified certificate as a :class:`Bound` -- its MATI and
the interval and delay range it holds over, in integer nanoseconds -- best first. The cache
modules only store and recheck; the ranking (:func:`best_of`) is here.

Rounding (never towards a larger claim): a certified MATI is floored to a whole ns exactly
(through :class:`fractions.Fraction`, no float product), and for sampled data, whose bound is
strict (eq. ``eq_bound_sd``), taken one ns below an exact integer; a certified ``h_min`` is
rounded up, a MAD down.
"""

import math
from collections.abc import Callable
from dataclasses import dataclass
from enum import StrEnum
from fractions import Fraction
from typing import Any

from mati_monitor.certify._certificate import DeltaResult
from mati_monitor.certify._engine import load_or_certify, require
from mati_monitor.certify._methods import CertifyMethod
from mati_monitor.certify._model import Model, with_protocol
from mati_monitor.certify._point import Verified
from mati_monitor.certify._protocol import persistent
from mati_monitor.errors import CertificationError, ConfigError
from mati_monitor.units import NS_PER_S, format_ns_down, format_ns_up, ns_ceil, ns_floor

__all__ = ['Method', 'Bound', 'Selection', 'Best', 'certify_loop', 'bounds_of', 'best_of',
           'best_point',
           'wanted', 'certified_ns', 'persistence_bounds', 'PERSISTENCE_SPAN', 'PAPER',
           'DISCRETE']

#: Certified MATIs for ``{persistent: N}`` cover N = l .. l + PERSISTENCE_SPAN.
PERSISTENCE_SPAN = 3


class Method(StrEnum):
    """The certification method of a bound (the values are the JSON words)."""

    PAPER = 'hertneck2021'
    DISCRETE = 'discrete'


#: ``best.method`` values of ``mati certify --json``.
PAPER = Method.PAPER
DISCRETE = Method.DISCRETE


def certified_ns(value_s: float, strict: bool = False) -> int:
    """A certified upper bound in seconds as whole ns, floored exactly.

    With ``strict`` (sampled data: intervals strictly below the bound, eq. ``eq_bound_sd``)
    the result is strictly below the bound, so that an interval equal to it is certified.

    Raises
    ------
    ConfigError
        If the bound is below one nanosecond (nothing could be monitored against it).
    """
    exact = Fraction(value_s) * NS_PER_S
    ns = math.floor(exact)
    if strict and ns == exact:
        ns -= 1
    if ns <= 0:
        raise ConfigError(f'MATI {value_s!r} s is below one nanosecond')
    return ns


def _ceil_ns(value_s: float) -> int | None:
    # A certified lower bound (h_min): up; 0 means none.
    return ns_ceil(value_s) if value_s > 0.0 else None


def _floor_ns(value_s: float) -> int | None:
    # A certified upper bound (MAD): down; 0 means none (delays reported, not checked).
    return ns_floor(value_s) if value_s > 0.0 else None


@dataclass(frozen=True)
class Bound:
    """One verified certificate of a loop, with the range of intervals and delays it covers.

    Attributes
    ----------
    method : Method
        The paper's method (Corollary 1 / Theorem 1 at ``k``) or the exact discretisation.
    mati_ns : int
        The largest interval covered, floored to a whole ns (strictly below the bound for
        sampled data).
    h_min_ns : int or None
        The smallest interval covered, rounded up; None where the certificate needs none.
    mad_ns : int or None
        The largest delay covered (``0 <= d_k <= min(h_k, MAD)``), rounded down; None for a
        certificate of transmissions without delay.
    verified : Verified
        How it was checked.
    mati_s : float
        The certified bound in seconds as proven (before rounding to ns; for display).
    k, gamma, L : float or None
        The paper's method: the certificate's k and its checked gamma and L.
    protocol : str
        The protocol it assumes (the model's; the monitor checks it for every certificate).
    merges : bool
        Whether it covers a transmission of several nodes at once (messages with one stamp):
        the paper's Lyapunov function drops at least as much as for each node alone (NOTES
        1.6), a discrete certificate only when its maps include the merged resets (NOTES
        1.8).
    """

    method: Method
    mati_ns: int
    h_min_ns: int | None
    mad_ns: int | None
    verified: Verified
    mati_s: float
    k: float | None = None
    gamma: float | None = None
    L: float | None = None
    protocol: str = ''
    merges: bool = True

    @property
    def label(self) -> str:
        """``'hertneck2021 k=0.893'`` or ``'discrete'`` (the plan's ``method`` text)."""
        if self.method is Method.PAPER:
            return f'{Method.PAPER} k={self.k:.4g}'
        return str(Method.DISCRETE)

    @property
    def hypotheses(self) -> str:
        """The certificate and its hypotheses in one line, e.g. ``'discrete h_min=0.001 s
        tau=0.878 s'`` (tau and MAD rounded down, h_min up: never more than proven)."""
        name = 'paper' if self.method is Method.PAPER else str(self.method)
        parts = [name]
        if self.h_min_ns is not None:
            parts.append(f'h_min={format_ns_up(self.h_min_ns)} s')
        if self.mad_ns is not None:
            parts.append(f'mad={format_ns_down(self.mad_ns)} s')
        parts.append(f'tau={format_ns_down(self.mati_ns)} s')
        if not self.merges:
            parts.append('no merges')
        return ' '.join(parts)

    def as_dict(self) -> dict[str, Any]:
        """``certificates[]`` of the JSON outputs: method, bounds in s, protocol, merges."""
        return {'method': str(self.method), 'mati_s': self.mati_ns / NS_PER_S,
                'h_min_s': None if self.h_min_ns is None else self.h_min_ns / NS_PER_S,
                'mad_s': None if self.mad_ns is None else self.mad_ns / NS_PER_S,
                'protocol': self.protocol, 'merges': self.merges,
                'verified': str(self.verified), 'label': self.hypotheses}


@dataclass(frozen=True)
class Best:
    """The MATI a loop is monitored against and where it comes from (``--json`` ``best``).

    Attributes
    ----------
    mati_s : float
        The larger verified MATI of the methods asked for.
    method : Method
    point : DiscretePoint or None
        The discrete point used (None for the paper's method).
    """

    mati_s: float
    method: Method
    point: Any = None

    def as_dict(self) -> dict[str, Any]:
        """``results[].best`` of ``mati certify --json``."""
        out: dict[str, Any] = {'mati': self.mati_s, 'method': str(self.method)}
        if self.point is not None:
            out['mad'] = self.point.mad_s
            out['h_min'] = self.point.h_min_s
        return out


def best_point(result) -> Any:
    """The verified discrete point with the largest MATI (on a tie the larger MAD)."""
    if result is None:
        return None
    ok = [p for p in result.points if p.verified is not Verified.FAILED and p.mati_s > 0.0]
    return max(ok, key=lambda p: (p.mati_s, p.mad_s), default=None)


def best_of(paper_mati_s: float | None, result) -> Best | None:
    """The larger verified MATI of the paper's point and the discrete points (None: neither).

    The paper's method certifies no delay: it counts as MAD 0 and competes only when MAD 0 is
    asked for (``certify.mad`` lists 0, the default) or the discrete method did not run. So
    ``mad: [0.1]`` means "monitor delays up to 0.1 s": the plan then uses the discrete point
    and checks delays against its MAD. On a tie the paper's method is kept (it needs no
    h_min), between discrete points the larger MAD (docs/certificates.md).
    """
    point = best_point(result)
    paper = paper_mati_s if paper_mati_s is not None and paper_mati_s > 0.0 else None
    if result is not None and all(p.mad_s > 0.0 for p in result.points):
        paper = None
    if point is not None and (paper is None or point.mati_s > paper):
        return Best(point.mati_s, Method.DISCRETE, point)
    return None if paper is None else Best(paper, Method.PAPER)


def wanted(method: CertifyMethod) -> tuple[bool, bool]:
    """``(paper, discrete)``: which certificates a ``certify.method`` computes."""
    return method is not CertifyMethod.DISCRETE, method is not CertifyMethod.PAPER


@dataclass(frozen=True)
class Selection:
    """Every verified certificate of one loop, the monitored one first.

    Attributes
    ----------
    bounds : tuple of Bound
        The certificates, best first (today the monitor checks ``bounds[0]``).
    delta : float or None
        The delta of the paper's method (None when it did not run).
    paper : DeltaResult or None
        The paper's method at ``delta`` (baseline and improved points).
    paper_origin : str or None
        ``'cache'`` or ``'computed'``.
    discrete : DiscreteResult or None
        The discrete certificate (one point per MAD), when it ran.
    discrete_origin : str or None
        ``'cache'`` or ``'computed'``.
    persistence : tuple of (int, int)
        ``(N, mati_ns)``: the paper's MATI of the same loop under ``{persistent: N}`` for
        N = l .. l + :data:`PERSISTENCE_SPAN` (the grade of ``mati_observed_s``); empty for a
        single node or without the paper's method.
    """

    bounds: tuple[Bound, ...]
    delta: float | None
    paper: DeltaResult | None = None
    paper_origin: str | None = None
    discrete: Any = None
    discrete_origin: str | None = None
    persistence: tuple[tuple[int, int], ...] = ()

    @property
    def best(self) -> Bound:
        """The certificate the loop is monitored against."""
        return self.bounds[0]

    @property
    def origin(self) -> str:
        """Where the monitored certificate came from (``'cache'`` or ``'computed'``)."""
        if self.best.method is Method.PAPER:
            return self.paper_origin or 'computed'
        return self.discrete_origin or 'computed'


def _paper_bound(model: Model, result: DeltaResult) -> Bound:
    point = result.improved
    return Bound(Method.PAPER, certified_ns(point.mati_s, model.protocol.sampled_data), None,
                 None, point.verified, point.mati_s, k=point.k, gamma=point.gamma, L=point.L,
                 protocol=str(model.protocol.name), merges=True)


def _discrete_bound(model: Model, point) -> Bound:
    # A point that does not say (older cache formats) covers merges only for sampled data,
    # whose one reset is the same map whichever channels carry it.
    merges = getattr(point, 'merges', model.protocol.sampled_data)
    return Bound(Method.DISCRETE, certified_ns(point.mati_s, model.protocol.sampled_data),
                 _ceil_ns(point.h_min_s), _floor_ns(point.mad_s), point.verified, point.mati_s,
                 protocol=str(model.protocol.name), merges=bool(merges))


def certify_loop(model: Model, delta: float | None = None, *, rr_order=None,
                 use_cache: bool = True,
                 log: Callable[[str], None] | None = None) -> Selection:
    """Certify one loop by the methods of its ``certify.method`` and rank the results.

    Parameters
    ----------
    model : Model
    delta : float, optional
        The paper's method's delta (default: the model's first ``certify.delta``).
    rr_order : sequence of int, optional
        The round-robin order the discrete certificate is for (default ascending).
    use_cache : bool
        Read (after a recheck) and fill the certificate cache.
    log : callable, optional
        Receives a line for a persistence N that could not be certified.

    Returns
    -------
    Selection
        Non-empty ``bounds``, ranked by :func:`best_of` (the paper's method counts as MAD 0
        and loses a tie to nothing; then every other verified certificate by MATI).

    Raises
    ------
    CertificationError
        When no method gives a verified MATI.
    """
    # Loaded here: the discrete method needs scipy.linalg (0.6 s), fixed-MATI loops do not.
    from mati_monitor.certify.discrete import inputs_for, load_or_certify_discrete

    delta = model.deltas[0] if delta is None else delta
    use_paper, use_discrete = wanted(model.method)
    discrete, discrete_origin = None, None
    if use_discrete:
        discrete, discrete_origin = load_or_certify_discrete(
            model, inputs_for(model, rr_order), use_cache=use_cache)
    result, origin, paper_error = None, None, None
    if use_paper:
        try:
            cert, origin = load_or_certify(model, (delta,), use_cache=use_cache)
            result = require(cert, delta)
        except CertificationError as exc:
            paper_error = exc
    bounds = bounds_of(model, result, discrete)
    if not bounds:
        if paper_error is not None:
            raise paper_error
        raise CertificationError(f'{model.name}: the discrete method proved no MATI '
                                 f'(certify.method {model.method})')
    persistence = () if result is None else persistence_bounds(
        model, delta, result.improved.mati_s, use_cache, log)
    return Selection(bounds, delta if use_paper else None, result, origin, discrete,
                     discrete_origin, persistence)


def bounds_of(model: Model, paper: DeltaResult | None, discrete) -> tuple[Bound, ...]:
    """Every verified certificate of a loop as a :class:`Bound`, the best first.

    The best is :func:`best_of`'s (the paper's point at one delta and the discrete points);
    the others follow by MATI. Empty when none is verified.
    """
    best = best_of(paper.improved.mati_s if paper is not None else None, discrete)
    if best is None:
        return ()
    bounds = [_paper_bound(model, paper) if best.method is Method.PAPER
              else _discrete_bound(model, best.point)]
    others = [] if discrete is None else [
        _discrete_bound(model, p) for p in discrete.points
        if p is not best.point and p.verified is not Verified.FAILED and p.mati_s > 0.0]
    if paper is not None and best.method is not Method.PAPER:
        others.append(_paper_bound(model, paper))
    return tuple(bounds + sorted(others, key=lambda b: -b.mati_ns))


def persistence_bounds(model: Model, delta: float, own_mati_s: float, use_cache: bool,
                       log: Callable[[str], None] | None = None
                       ) -> tuple[tuple[int, int], ...]:
    """``(N, mati_ns)`` of the paper's method under ``{persistent: N}``, N = l .. l + 3.

    A schedule that is n-persistent is N-persistent for every N >= n, so the monitor grades
    the persistence it observes with these (``mati_observed_s``). An N without a certificate
    is left out (and logged).
    """
    l_nodes = len(model.nodes)
    if l_nodes < 2:
        return ()
    out = []
    strict = model.protocol.sampled_data
    own = model.protocol
    for n in range(l_nodes, l_nodes + PERSISTENCE_SPAN + 1):
        proto = persistent(n, l_nodes)
        if (own.lam, own.M_W, own.alpha_W) == (proto.lam, proto.M_W, proto.alpha_W):
            # The same constants (RR for N = l, or the model's own persistent N): the same
            # certificate.
            out.append((n, certified_ns(own_mati_s, strict)))
            continue
        try:
            cert, _ = load_or_certify(with_protocol(model, proto), (delta,),
                                      use_cache=use_cache)
            out.append((n, certified_ns(require(cert, delta).improved.mati_s)))
        except CertificationError as exc:
            if log:
                log(f'persistence N={n}: no MATI certified ({exc})')
    return tuple(out)
