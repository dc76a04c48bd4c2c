"""What the node and replay check each loop against: the contract between certify and monitor.

:func:`plan_loop` turns a :class:`~mati_monitor.loops.LoopConfig` into a :class:`LoopPlan`:
either the loop's configured ``mati`` (:meth:`LoopPlan.fixed`) or the certificates of its
model (:func:`mati_monitor.certify.certify_loop`: every verified certificate, the monitored one
first, from the cache when it rechecks). The node and ``mati replay`` both call it, and both
build their monitor with :func:`monitor_for`, so live and offline verdicts use the same
numbers.

The plan holds integers and objects only: times in ns (``mati_ns``, ``h_min_ns``,
``mad_ns``; seconds are derived properties for display), the :class:`Protocol` object, the
round-robin order, the certificates (:class:`~mati_monitor.certify.Bound`). A certified bound
is floored to a whole ns exactly; a configured ``mati:`` is the decimal the user wrote,
converted exactly (:func:`mati_monitor.loops.decimal_ns`: ``0.3`` is 300 000 000 ns).
"""

from collections.abc import Callable
from dataclasses import dataclass

from mati_monitor.certify import (
    Bound,
    Protocol,
    Verified,
    certify_loop,
    load_model,
)
from mati_monitor.errors import ConfigError
from mati_monitor.loops import LoopConfig, check_nodes
from mati_monitor.monitor import ChannelSpec, Hypotheses, LoopMonitor, MonitorSettings
from mati_monitor.units import NS_PER_S, format_down, format_up

__all__ = ['LoopPlan', 'plan_loop', 'monitor_for', 'rr_order_for', 'FIXED']

#: ``method`` of a plan whose MATI is configured, not certified.
FIXED = 'fixed'


@dataclass(frozen=True)
class LoopPlan:
    """A loop's certificates and what its monitor checks (integer ns inside).

    Attributes
    ----------
    config : LoopConfig
    mati_ns : int
        The MATI the monitor checks (a certified bound floored to a whole ns, strictly below
        it for sampled data; a configured one as written).
    method : str
        ``'fixed'``, ``'hertneck2021 k=0.893'`` (the paper's method at that k) or
        ``'discrete'`` (the exact discretisation): the monitored certificate.
    verified : Verified
        ``exact``, ``numeric``, or ``fixed`` for a configured MATI.
    protocol : Protocol or None
        The model's scheduling protocol (None for a configured MATI).
    certificates : tuple of Bound
        Every verified certificate of the loop, the monitored one first (empty for a
        configured MATI).
    h_min_ns, mad_ns : int or None
        The monitored certificate's smallest interval (rounded up) and largest delay
        (rounded down); None where it has none (the paper's method, sampled data without
        delay, MAD 0: delays are then reported, not checked against a MAD).
    rr_order : tuple of int or None
        The cyclic order the monitor checks (round robin, or given in the config).
    delta : float or None
        The paper's method's delta (None for a configured MATI and the discrete method).
    gamma, L, k : float or None
        The paper's certificate's values (None otherwise).
    baseline_mati_s : float or None
        The paper's baseline (k = 0) MATI, for comparison.
    origin : str
        ``'config'``, ``'cache'`` or ``'computed'``.
    mati_by_n : tuple of (int, int)
        ``(N, mati_ns)``: the paper's MATI of the same loop under ``{persistent: N}``, N = l
        .. l + 3 (an N without a certificate left out); empty for a configured MATI or a
        single node.
    """

    config: LoopConfig
    mati_ns: int
    method: str
    verified: Verified
    protocol: Protocol | None = None
    certificates: tuple[Bound, ...] = ()
    h_min_ns: int | None = None
    mad_ns: int | None = None
    rr_order: tuple[int, ...] | None = None
    delta: float | None = None
    gamma: float | None = None
    L: float | None = None
    k: float | None = None
    baseline_mati_s: float | None = None
    origin: str = 'config'
    mati_by_n: tuple[tuple[int, int], ...] = ()

    @classmethod
    def fixed(cls, config: LoopConfig, mati_ns: int | None = None) -> 'LoopPlan':
        """The plan of a configured MATI (default: the config's ``mati``), not certified.

        An explicit ``rr_order`` is checked even then (no model, no protocol).

        Raises
        ------
        ConfigError
            When neither is given.
        """
        mati_ns = config.mati_ns if mati_ns is None else mati_ns
        if mati_ns is None:
            raise ConfigError(f'loop {config.name}: no MATI configured (mati) and none given')
        return cls(config=config, mati_ns=mati_ns, method=FIXED, verified=Verified.FIXED,
                   rr_order=config.rr_order)

    # -- seconds, for display --------------------------------------------------------------
    @property
    def mati_s(self) -> float:
        """``mati_ns`` in seconds."""
        return self.mati_ns / NS_PER_S

    @property
    def h_min_s(self) -> float | None:
        """``h_min_ns`` in seconds (None: no minimum)."""
        return None if self.h_min_ns is None else self.h_min_ns / NS_PER_S

    @property
    def mad_s(self) -> float | None:
        """``mad_ns`` in seconds (None: no delay certified)."""
        return None if self.mad_ns is None else self.mad_ns / NS_PER_S

    @property
    def protocol_name(self) -> str | None:
        """The protocol's name (None for a configured MATI)."""
        return None if self.protocol is None else str(self.protocol.name)

    @property
    def protocol_checked(self) -> bool:
        """Whether the monitor can check the certificate's protocol assumption on the topics.

        True for RR, persistent N and sampled data; False for TOD (a passive monitor cannot
        see which node has the largest error), a custom protocol and a configured MATI
        (whatever it assumes is unknown).
        """
        return self.protocol is not None and self.protocol.checked

    @property
    def persistent_n(self) -> int | None:
        """N of a ``{persistent: N}`` model (the monitor then checks it); None otherwise."""
        return None if self.protocol is None else self.protocol.N


def plan_loop(loop: LoopConfig, use_cache: bool = True,
              log: Callable[[str], None] | None = None) -> LoopPlan:
    """Resolve the certificates of one configured loop.

    Parameters
    ----------
    loop : LoopConfig
    use_cache : bool
        Use (and fill) the certificate cache.
    log : callable, optional
        Receives informational lines (certificate values and where they came from).

    Raises
    ------
    MatiError
        ``ModelError`` for a bad model file, ``CertificationError`` when no MATI can be
        certified for the delta, ``ConfigError`` when the loop's channels do not match the
        model's nodes, ``rr_order`` is given for a protocol other than round robin, or the
        certified MATI is below one nanosecond.
    """
    if loop.mati_ns is not None:
        if log:
            log(f'loop {loop.name}: fixed MATI {loop.mati_s:g} s from the config (not '
                'certified here)')
        return LoopPlan.fixed(loop)
    model = load_model(loop.model_path)
    protocol = model.protocol
    check_nodes(loop, protocol.nodes)  # the node and replay alike
    rr_order = rr_order_for(loop, protocol)
    delta = loop.delta if loop.delta is not None else model.deltas[0]
    selection = certify_loop(model, delta, rr_order=loop.rr_order, use_cache=use_cache,
                             log=log)
    best = selection.best
    paper = selection.paper
    baseline = None if paper is None or paper.baseline is None or not paper.baseline.ok \
        else paper.baseline.mati_s
    plan = LoopPlan(config=loop, mati_ns=best.mati_ns, method=best.label,
                    verified=best.verified, protocol=protocol,
                    certificates=selection.bounds, h_min_ns=best.h_min_ns,
                    mad_ns=best.mad_ns, rr_order=rr_order,
                    delta=delta if best.k is not None else None, gamma=best.gamma,
                    L=best.L, k=best.k, baseline_mati_s=baseline, origin=selection.origin,
                    mati_by_n=selection.persistence)
    if log:
        _log_plan(log, plan, selection)
    return plan


def rr_order_for(loop: LoopConfig, protocol: Protocol | None) -> tuple[int, ...] | None:
    """The cyclic order the monitor checks for a loop under ``protocol``.

    The config's ``rr_order`` when given (also for a custom protocol, and for a configured
    MATI, ``protocol`` None), else the ascending nodes for round robin; None otherwise.

    Raises
    ------
    ConfigError
        If ``rr_order`` is given for TOD, persistent N or sampled data.
    """
    if loop.rr_order is not None:
        if protocol is not None and not protocol.round_robin and protocol.name != 'custom':
            raise ConfigError(f'loop {loop.name}: rr_order is given, but the protocol of its '
                              f'model is {protocol.name}, not round robin')
        return loop.rr_order
    return loop.nodes if protocol is not None and protocol.round_robin else None


def monitor_for(plan: LoopPlan, *, error_hold_ns: int = NS_PER_S,
                reset_threshold_ns: int | None = None) -> LoopMonitor:
    """Build the :class:`~mati_monitor.monitor.LoopMonitor` of a planned loop.

    The one place where the node and ``mati replay`` turn a loop into its monitor, so both
    check the same rules with the same settings: the plan's MATI, round-robin order,
    persistence N, h_min and MAD, and the config's warn ratio, reorder window, delay limit
    and stamp tolerance.

    Parameters
    ----------
    plan : LoopPlan
        From :func:`plan_loop` or :meth:`LoopPlan.fixed`.
    error_hold_ns : int, optional
        How long ERROR and WARN stay latched.
    reset_threshold_ns : int, optional
        Jump back of the stamps that restarts the sequence (default: max(1 s, 10 MATI)).

    Raises
    ------
    ConfigError
        If a setting is out of range.
    """
    loop = plan.config
    certificates = hypotheses_of(plan)
    settings = MonitorSettings(
        mati_ns=max(cert.mati_ns for cert in certificates), warn_ratio=loop.warn_ratio,
        error_hold_ns=error_hold_ns,
        reorder_window_ns=loop.reorder_window_ns, reset_threshold_ns=reset_threshold_ns,
        rr_order=plan.rr_order, persistent_n=plan.persistent_n, h_min_ns=plan.h_min_ns,
        mad_ns=plan.mad_ns, max_delay_ns=loop.max_delay_ns,
        stamp_tolerance_ns=loop.stamp_tolerance_ns, graded_mati_ns=plan.mati_by_n,
        certificates=certificates)
    channels = [ChannelSpec(chan.topic, chan.node) for chan in loop.channels]
    return LoopMonitor(loop.name, channels, settings)


def hypotheses_of(plan: LoopPlan) -> tuple[Hypotheses, ...]:
    """What the monitor checks of each certificate of a plan (one for a configured MATI).

    Delays are judged only when a certificate has a MAD (``certify.mad`` lists one > 0);
    then a certificate without one assumes no delay (MAD 0). With MAD 0 alone they are
    measured and reported, not checked, since a recorder's log time is not the loop's
    arrival time.
    """
    if not plan.certificates:
        return (Hypotheses(FIXED, plan.mati_ns, plan.h_min_ns or 0, True, plan.mad_ns),)
    judged = any(bound.mad_ns is not None for bound in plan.certificates)
    return tuple(Hypotheses(bound.hypotheses, bound.mati_ns, bound.h_min_ns or 0,
                            bound.merges, bound.mad_ns if bound.mad_ns is not None or not judged
                            else 0) for bound in plan.certificates)


def _log_plan(log, plan: LoopPlan, selection) -> None:
    # Rounded down (MATIs) and up (gamma, L, h_min): a log line never claims more than checked.
    name, protocol = plan.config.name, plan.protocol
    paper, discrete = selection.paper, selection.discrete
    if paper is not None:
        point = paper.improved
        log(f"loop {name}: paper's method MATI {format_down(point.mati_s, 6)} s "
            f'(delta={selection.delta:g}, k={point.k:.4g}, gamma={format_up(point.gamma, 6)}, '
            f'L={format_up(point.L, 6)}, protocol {protocol.name}, verified {point.verified})')
    if discrete is not None:
        log(f'loop {name}: discrete method ' + ', '.join(
            f'MAD {format_down(p.mad_s, 6)} s: ' +
            (f'MATI {format_down(p.mati_s, 6)} s (h_min {format_up(p.h_min_s, 6)} s, '
             f'{p.verified})' if p.mati_s > 0.0 else 'no MATI proven')
            for p in discrete.points))
    checks = ''
    if plan.h_min_ns is not None:
        checks += f', h_min {format_up(plan.h_min_s, 6)} s'
    if plan.mad_ns is not None:
        checks += f', MAD {format_down(plan.mad_s, 6)} s'
    log(f'loop {name}: monitoring MATI {format_down(plan.mati_s, 6)} s from '
        f'{plan.method}{checks} (verified {plan.verified}; certificate {plan.origin})')
    if not plan.protocol_checked:
        log(f'loop {name}: protocol {protocol.name}: assumed, not observable by a passive '
            'monitor')
    if plan.mati_by_n:
        log(f"loop {name}: paper's method MATI for persistence " + ', '.join(
            f'N={n}: {format_down(mati_ns / NS_PER_S, 6)} s' for n, mati_ns in plan.mati_by_n))
