r"""A second MATI certificate for linear loops: the exact discretisation (issue 11, NOTES 1.7).

Between transmissions a linear NCS flows with :math:`\bar A = [A, E; C, F]` on
:math:`\xi = (x, e)` (eq. ``eq_sys_lin``); a transmission of node :math:`s` resets its part of
:math:`e` (:math:`J_s`). So the state after transmissions obeys
:math:`\xi_{k+1} = J_{s_k} e^{\bar A h_k}\xi_k`, and a quadratic Lyapunov function of this
switched linear system that decreases for every interval in a range certifies every interval
sequence in that range (Donkers et al. 2011; Fujioka 2009). Supported here:

- sampled data (one node, :math:`e = 0` after a transmission), every :math:`h \in (0, h_{\max}]`
  (no minimum interval);
- round robin in a given order, :math:`h \in [h_{\min}, h_{\max}]` (the map at :math:`h = 0` is
  a projection, so the certificate needs :math:`h_{\min} > 0`), single senders or with merges
  of nodes consecutive in the order;
- persistence N on the counter automaton (NOTES 1.8), single senders or with merges of any
  node set, :math:`h \in [h_{\min}, h_{\max}]`;
- sampled data with a delay :math:`0 \le d \le \min(h, d_{\max})` on the lifted state
  :math:`(x_k, \hat y_{k-1})`, :math:`h \in [h_{\min}, h_{\max}]`; one point per MAD of
  ``mad_s`` (a MATI-MAD trade-off curve);
- round robin with a delay, on the lifted state :math:`(x_k, \hat v_{k-1})` where only the
  sending node's held value is refreshed (:mod:`mati_monitor.certify.discrete._rr_delay`);
- TOD, :math:`h \in [h_{\min}, h_{\max}]`, one common :math:`P` and S-procedure multipliers
  (:mod:`mati_monitor.certify.discrete._tod`); its search's upper bound is a constant interval
  with a non-decaying TOD trajectory (:func:`~mati_monitor.certify.discrete._tod.
  tod_upper_bound`), its default :math:`h_{\min}` the round-robin one of the same loop; TOD
  sends one node at a time (no merges).

Custom protocols raise :class:`DiscreteNotSupportedError` (the caller keeps the paper's
method); so do polynomial loops.

Which points (the policy of :func:`certify_discrete`): one per (MAD, h_min, merges). RR and
persistent N with several nodes get single-sender points and a merges-covering one (the
merged maps :math:`J_S` are other maps, NOTES 1.8: a single-sender certificate says nothing
about them; the merges point is usually smaller, and covers strictly more sequences); the
monitor holds all and uses each where its hypotheses hold. By default the merges point is
computed at the smallest h_min only (it costs 3-5 times a single-sender one; the smallest
h_min covers the most). Sampled data has one node, so its points cover merges; TOD sends one
node at a time. The h_min default is two values, :data:`H_MIN_FRACTIONS` of the
single-sender constant-interval limit (sampled data without delay needs none: one point).

The proof (:mod:`mati_monitor.certify.discrete._proof`) is over the continuum of intervals
(and delays), not over grid points: the conditions are solved at cell corners, rechecked in
numpy from the returned :math:`P` alone, and extended to each whole cell by a bound on the
condition's second derivative (:mod:`mati_monitor.certify.discrete._families`); failing cells
are refined up to a cap. The MATI is the largest :math:`h_{\max}` so proven, found by
bisection below the constant-interval limit (:func:`constant_interval_limit`: the first
constant interval at which the cycle map of an admissible periodic schedule -- an elementary
circuit of the automaton, :func:`~mati_monitor.certify.discrete._graphs.simple_cycles`; for
RR the one round, for persistent N among others RR in every order -- has spectral radius 1; a
certificate at or above it would be wrong). The program runs in the time unit
:math:`1/\omega`, :math:`\omega` a power of two near :math:`\|\bar A\|` (as
:mod:`mati_monitor.certify._lmi`), so that the mapping back of every interval is exact; the
reported MATI is the proven float.

References
----------
.. [1] M. C. F. Donkers, W. P. M. H. Heemels, N. van de Wouw and L. Hetel, "Stability
   analysis of networked control systems using a switched linear systems approach",
   IEEE TAC 56(9), 2011.
.. [2] H. Fujioka, "Stability analysis of systems with aperiodic sample-and-hold devices",
   Automatica 45(3), 2009.
.. [3] G. C. Walsh, H. Ye and L. G. Bushnell, "Stability analysis of networked control
   systems", IEEE TCST 10(3), 2002 (the batch reactor, ``config/batch_reactor_*.yaml``).
"""

import math
import time
from dataclasses import replace
from typing import Any

import numpy as np
from scipy.linalg import expm

from mati_monitor.certify._exact import power_of_two_near
from mati_monitor.certify._methods import DEFAULT_MAX_TRIALS
from mati_monitor.certify._model import Model
from mati_monitor.certify._point import Verified
from mati_monitor.certify.discrete._expm_bounds import single_blas_thread
from mati_monitor.certify.discrete._families import DelayFamily, GraphFamily, SampledFamily
from mati_monitor.certify.discrete._graphs import (
    cycle_graph,
    persistent_graph,
    rr_merge_graph,
    simple_cycles,
    single_node_graph,
)
from mati_monitor.certify.discrete._proof import Proof, covers, prove_family, recheck
from mati_monitor.certify.discrete._result import DiscretePoint, DiscreteResult
from mati_monitor.certify.discrete._rr_delay import RoundRobinDelayFamily
from mati_monitor.certify.discrete._tod import TodFamily, tod_upper_bound
from mati_monitor.errors import CertificationError

__all__ = ['DiscreteNotSupportedError', 'DiscretePoint', 'DiscreteResult', 'DiscreteProblem',
           'certify_discrete', 'constant_interval_limit', 'networked_signal_map',
           'H_MIN_FRACTION', 'H_MIN_FRACTIONS', 'SEARCH_REL_TOL', 'SEARCH_MAX_TRIALS',
           'MAX_EDGES']

#: Default h_min (round robin, and sampled data with a delay) as a fraction of the
#: constant-interval limit, which is known before the search: 1/64 gives 1.03 ms for the
#: batch reactor with RR (issue 11's target uses 1 ms), and costs the MATI nothing measurable.
H_MIN_FRACTION = 1.0 / 64.0
#: The default h_min list (issue 18): 1/64 keeps the tight box of issue 11; 1/1024 (16 times
#: smaller, 1 ms for Example 2's 1.035 s RR limit) covers fast loops at a small cost in MATI,
#: so that a loop faster than the first box is still inside a certificate.
H_MIN_FRACTIONS = (H_MIN_FRACTION, 1.0 / 1024.0)
#: Automata with more edges are refused (DiscreteNotSupportedError): each edge is a condition
#: at every corner, and the SDP's size grows with the states.
MAX_EDGES = 128
#: The bisection on h_max stops when the gap between proven and unproven is below this
#: fraction of the proven value (the reported MATI is the proven end, never the other).
SEARCH_REL_TOL = 1e-2
#: Bisection trials per point after the ladder (``certify.max_trials``'s default): a limit of
#: work, not of seconds, so that the same model gives the same certificate on any machine.
SEARCH_MAX_TRIALS = DEFAULT_MAX_TRIALS
#: First trial as a fraction of the search's upper bound (the limit); then this ladder down.
SEARCH_LADDER = (0.98, 0.95, 0.9, 0.75, 0.5, 0.25, 0.1)
#: Scan of the constant-interval limit: step in the program's time unit, and its range.
LIMIT_STEP = 1.0 / 128.0
LIMIT_RANGE = 64.0
#: Relative tolerance when recovering Y = -C A^{-1} for a model given directly as an NCS.
Y_TOLERANCE = 1e-9


class DiscreteNotSupportedError(CertificationError):
    """The discrete method does not apply to this loop or protocol (the caller falls back)."""


def networked_signal_map(model: Model) -> np.ndarray:
    r"""Return :math:`Y` with :math:`e = \hat v - Y x` for the networked signal :math:`v`.

    From the plant/controller matrices (outputs :math:`[C_P\;0]`, inputs
    :math:`[D_C C_P\;C_C]`, both stacked); for a model given as an NCS,
    :math:`Y = -C A^{-1}` provided that it also gives :math:`F = -Y E` (which holds whenever
    :math:`e` is a held signal minus its current value, module docs of
    :mod:`mati_monitor.certify._model`), else DiscreteNotSupportedError.
    """
    ncs = model.loop
    if model.plant is not None:
        pl = model.plant
        n_c = pl['Ac'].shape[0]
        y_rows = np.hstack([pl['Cp'], np.zeros((pl['Cp'].shape[0], n_c))])
        u_rows = np.hstack([pl['Dc'] @ pl['Cp'], pl['Cc']])
        return {'outputs': y_rows, 'inputs': u_rows,
                'both': np.vstack([y_rows, u_rows])}[model.networked]
    ymap = -ncs.C @ np.linalg.inv(ncs.A)
    scale = max(1.0, float(np.abs(ncs.F).max()), float(np.abs(ncs.E).max()))
    if np.abs(ncs.F + ymap @ ncs.E).max() > Y_TOLERANCE * scale * max(1.0, np.abs(ymap).max()):
        raise DiscreteNotSupportedError(
            f'{model.name}: the NCS matrices do not describe a held signal (F != C A^-1 E), '
            'so the delay lift has no held value; give the loop as plant and controller')
    return ymap


class DiscreteProblem:
    """The discrete certificate's families for one loop (program time unit inside).

    Parameters
    ----------
    model : Model
        A linear loop (plant/controller or NCS).
    rr_order : sequence of int, optional
        Round-robin order (default ascending); ignored for other protocols.
    merges : bool
        Cover merged transmissions (RR: nodes consecutive in the order; persistent N: any
        non-empty node set). Sampled data covers them always (``self.merges`` is True).

    Raises
    ------
    DiscreteNotSupportedError
        For polynomial loops, protocols other than sampled data, RR, persistent N and TOD,
        and automata above :data:`MAX_EDGES` edges.
    """

    def __init__(self, model: Model, rr_order=None, merges: bool = False) -> None:
        if model.kind != 'linear':
            raise DiscreteNotSupportedError(f'{model.name}: the discrete method needs a linear '
                                            "loop (polynomial loops keep the paper's method)")
        name = model.protocol.name
        l_nodes = len(model.nodes)
        if name == 'sampled-data' or (l_nodes == 1 and name in ('TOD', 'RR', 'persistent')):
            self.protocol = 'sampled-data'
        elif name in ('RR', 'persistent', 'TOD'):
            self.protocol = str(name)
        else:
            raise DiscreteNotSupportedError(
                f'{model.name}: protocol {name} is not supported by the discrete method '
                "(sampled-data, RR, persistent N and TOD are); the paper's method applies")
        self.model = model
        ncs = model.loop
        self.n_x = ncs.n_x
        abar = np.block([[ncs.A, ncs.E], [ncs.C, ncs.F]])
        self.omega = power_of_two_near(float(np.linalg.norm(abar, 2)))
        self.abar = abar / self.omega           # exact: omega is a power of two
        self.rr_order = None
        self.persistence = None
        self.merges = bool(merges) or self.protocol == 'sampled-data'
        if self.protocol == 'TOD':
            if merges:
                raise DiscreteNotSupportedError(f'{model.name}: TOD sends one node at a time; '
                                                'no certificate with merges')
            # The RR round in ascending order: only its limit is used (the default h_min's
            # scale); TOD's own conditions are TodFamily's.
            self.graph = cycle_graph(tuple(range(l_nodes)))
        elif self.protocol == 'RR':
            order = tuple(range(l_nodes)) if rr_order is None else tuple(rr_order)
            if sorted(order) != list(range(l_nodes)):
                raise DiscreteNotSupportedError(
                    f'{model.name}: rr_order {order!r} must list each of the {l_nodes} nodes '
                    'once')
            self.rr_order = order
            self.graph = rr_merge_graph(order) if self.merges else cycle_graph(order)
        elif self.protocol == 'persistent':
            self.persistence = int(model.protocol.N)
            self.graph = persistent_graph(self.persistence, l_nodes, self.merges)
        else:
            self.graph = single_node_graph()
        if len(self.graph.edges) > MAX_EDGES:
            raise DiscreteNotSupportedError(
                f'{model.name}: the protocol automaton has {self.graph.describe()} (more than '
                f"{MAX_EDGES} edges); the paper's method applies")
        self._limit: float | None = None
        self._schedules = None
        self._resets = None

    # -- maps at a constant interval ------------------------------------------------------
    def schedules(self) -> list[tuple[int, ...]]:
        """The admissible periodic schedules checked (circuits of the automaton, edge indices)."""
        if self._schedules is None:
            self._schedules = simple_cycles(self.graph)
        return self._schedules

    def cycle_maps(self, h: float) -> list[np.ndarray]:
        r"""The map of each periodic schedule's period at the constant interval ``h`` (program
        unit); sampled data: :math:`\Phi(h)`."""
        flow = expm(self.abar * h)
        if self.protocol == 'sampled-data':
            return [flow[:self.n_x, :self.n_x]]
        if self._resets is None:
            self._resets = GraphFamily(self.abar, self.n_x, self.model.nodes, self.graph).resets
        steps = [reset @ flow for reset in self._resets]
        out = []
        for cycle in self.schedules():
            mat = np.eye(flow.shape[0])
            for k in cycle:
                mat = steps[k] @ mat
            out.append(mat)
        return out

    def cycle_map(self, h: float) -> np.ndarray:
        """Return the map of the first periodic schedule (RR: one round in the order)."""
        return self.cycle_maps(h)[0]

    def cycle_limit(self) -> float | None:
        """The smallest constant-interval limit of the schedules checked (program unit);
        TOD: of the RR round (a scale, not a bound of TOD)."""
        with single_blas_thread():
            return _first_unstable(lambda h: max(
                max(abs(np.linalg.eigvals(m))) for m in self.cycle_maps(h)) - 1.0)

    def limit(self) -> float | None:
        """The search's upper bound in the program unit (cached): the constant-interval
        limit (:meth:`cycle_limit`); for TOD a constant interval with a non-decaying TOD
        trajectory (:func:`~mati_monitor.certify.discrete._tod.tod_upper_bound`): the RR limit
        and the scan range bound nothing under TOD."""
        if self._limit is None:
            if self.protocol == 'TOD':
                with single_blas_thread():
                    self._limit = tod_upper_bound(self.abar, self.n_x, self.model.nodes)
            else:
                self._limit = self.cycle_limit()
        return self._limit

    def h_min_scale(self) -> float:
        """What :data:`H_MIN_FRACTIONS` multiply for the default h_min (program unit): the
        search's upper bound, for TOD the RR limit of the same loop (TOD's own bound can be
        far above its MATI; the RR scale keeps the defaults of the two protocols equal)."""
        lim = self.cycle_limit() if self.protocol == 'TOD' else self.limit()
        return lim if lim is not None else LIMIT_RANGE

    # -- families and proofs ----------------------------------------------------------------
    def family(self, mad: float, h_top: float, lifted: bool = False):
        """Return the family for a MAD (program unit; 0 means no delay).

        ``lifted`` takes the delay family also for MAD 0 (a cross-check of the two
        formulations: at MAD 0 both describe the same sampled loop). Round robin with a delay
        (or lifted) is :class:`~mati_monitor.certify.discrete._rr_delay.RoundRobinDelayFamily`.
        """
        if mad > 0.0 and self.protocol not in ('sampled-data', 'RR'):
            raise DiscreteNotSupportedError(
                f'{self.model.name}: delays are supported by the discrete method for '
                'sampled data and round robin only')
        if self.protocol == 'RR' and (mad > 0.0 or lifted):
            if self.merges:
                raise DiscreteNotSupportedError(
                    f'{self.model.name}: round robin with delays is certified for single '
                    'senders only (no merges)')
            return RoundRobinDelayFamily(self.abar, self.n_x, networked_signal_map(self.model),
                                         self.model.nodes, self.rr_order, mad)
        if self.protocol == 'TOD':
            return TodFamily(self.abar, self.n_x, self.model.nodes)
        if self.protocol != 'sampled-data':
            return GraphFamily(self.abar, self.n_x, self.model.nodes, self.graph)
        if mad == 0.0 and not lifted:
            return SampledFamily(self.abar, self.n_x, h_top)
        ncs = self.model.loop
        ymap = networked_signal_map(self.model)
        gmat = np.zeros((self.n_x + ymap.shape[0],) * 2)
        gmat[:self.n_x, :self.n_x] = ncs.A - ncs.E @ ymap
        gmat[:self.n_x, self.n_x:] = ncs.E
        return DelayFamily(gmat / self.omega, ymap, mad)

    def prove(self, h_max_s: float, mad_s: float = 0.0, h_min_s: float = 0.0,
              cells=None, lifted: bool = False) -> tuple[Proof, Any]:
        """Prove one range (seconds in, the proof in the program unit) and return its family."""
        w = self.omega
        with single_blas_thread():
            fam = self.family(mad_s * w, h_max_s * w, lifted)
            proof = prove_family(fam, h_min_s * w, h_max_s * w, cells=cells)
        return proof, fam

    def recheck(self, point: DiscretePoint) -> bool:
        """Recheck a point's stored certificate from its P and cells alone (numpy).

        The cells must cover the whole region the point claims (:func:`claimed_region`) in
        this problem's time unit, and the condition must hold on every cell of every edge of
        this problem's automaton with the margins of
        :func:`mati_monitor.certify.discrete.recheck` (TOD: with the stored multipliers
        ``'mu'``, each >= 0). The point's protocol and merges must be this problem's (a
        single-sender certificate is not rechecked as a merges one).
        """
        cert = point.certificate
        if not cert or point.verified is Verified.FAILED or not point.mati_s > 0.0:
            return False
        if point.protocol != self.protocol or bool(point.merges) != self.merges:
            return False
        from mati_monitor.certify.discrete._families import Cell
        try:
            if float(cert['time_scale']) != self.omega or not 0.0 <= point.h_min_s \
                    <= point.mati_s or point.mad_s < 0.0:
                return False
            fam = self.family(point.mad_s * self.omega, point.mati_s * self.omega)
            cells = [Cell(int(c[0]), *map(float, c[1:])) for c in cert['cells']]
            ps = [np.asarray(p, dtype=float) for p in cert['P']]
            extra = [float(v) for v in cert.get('mu', ())]
        except (KeyError, TypeError, ValueError, IndexError):
            return False
        if not cells or any(p.shape != (fam.n, fam.n) for p in ps) or \
                not covers(cells, self.claimed_region(fam, point)):
            return False
        with single_blas_thread():
            ok, _ = recheck(fam, ps, cells, extra)
        return ok

    def claimed_region(self, fam, point: DiscretePoint) -> dict:
        """The region ``piece -> (h_lo, h_hi, s_lo, s_hi)`` (program unit) a point claims."""
        w = self.omega
        h_lo, h_hi = point.h_min_s * w, point.mati_s * w
        d_max = getattr(fam, 'd_max', 0.0)
        if d_max <= 0.0:
            return {0: (h_lo, h_hi, 0.0, 0.0)} if not hasattr(fam, 'd_max') else \
                {1: (h_lo, h_hi, 0.0, 0.0)}
        region = {}
        if h_lo < d_max:     # d = s h, s in [0, 1]: 0 <= d <= h
            region[0] = (h_lo, min(d_max, h_hi), 0.0, 1.0)
        if d_max < h_hi:     # d = s d_max: 0 <= d <= d_max
            region[1] = (max(d_max, h_lo), h_hi, 0.0, 1.0)
        return region


def _first_unstable(excess, start: float = LIMIT_STEP) -> float | None:
    """First h > 0 where ``excess(h) >= 0`` (scan, then bisection); None if none in range."""
    prev = start
    if excess(prev) >= 0.0:
        return prev
    steps = int(LIMIT_RANGE / LIMIT_STEP)
    for j in range(2, steps + 1):
        h = j * LIMIT_STEP
        if excess(h) >= 0.0:
            lo, hi = prev, h
            for _ in range(60):
                mid = 0.5 * (lo + hi)
                if excess(mid) >= 0.0:
                    hi = mid
                else:
                    lo = mid
            return hi
        prev = h
    return None


def constant_interval_limit(model: Model, rr_order=None, merges: bool = False) -> float | None:
    r"""Return the constant-interval stability limit in seconds (None if beyond the scan).

    The smallest constant interval at which the spectral radius of the map of one period of
    an admissible periodic schedule reaches 1 (sampled data: :math:`\Phi(h)`; RR: the product
    over one round, with ``merges`` also the rounds with merged consecutive nodes; persistent
    N: the elementary circuits of the counter automaton, RR in every order among them). Every
    MATI certified for a range containing it would be wrong. A float computation, used as the
    search's upper bound and as a test oracle, not as a certificate.
    """
    prob = DiscreteProblem(model, rr_order, merges)
    lim = prob.limit()
    return None if lim is None else lim / prob.omega


def _scaled_cells(cells, lo: float, hi: float, new_lo: float, new_hi: float):
    from mati_monitor.certify.discrete._families import Cell
    span = hi - lo

    def move(h: float) -> float:
        return new_lo + (h - lo) / span * (new_hi - new_lo)
    out = [Cell(c.piece, move(c.h0), move(c.h1), c.s0, c.s1) for c in cells]
    return out


def _point(prob: DiscreteProblem, mad_s: float, h_min_s: float, upper_s: float,
           max_trials: int) -> DiscretePoint:
    start = time.monotonic()
    best: tuple[float, Proof] | None = None
    failed_at = upper_s
    last_status = 'not run'
    warm = None
    # Ladder down from just below the limit until a proof succeeds.
    for frac in SEARCH_LADDER:
        h = upper_s * frac
        if h <= h_min_s:
            break
        proof, _ = prob.prove(h, mad_s, h_min_s)
        last_status = proof.status
        if proof.ok:
            best = (h, proof)
            break
        failed_at = h
    if best is None:
        return DiscretePoint(mad_s, 0.0, h_min_s, Verified.FAILED, 0, 0,
                             time.monotonic() - start, last_status)
    # Bisection between the proven and the unproven value, warm-started from the last cells,
    # for at most max_trials proofs (the proven best is reported; a larger one stays
    # unclaimed).
    trials = 0
    while (failed_at - best[0]) > SEARCH_REL_TOL * best[0] and trials < max_trials:
        trials += 1
        h = 0.5 * (best[0] + failed_at)
        w = prob.omega
        warm = _scaled_cells(best[1].cells, h_min_s * w, best[0] * w, h_min_s * w, h * w) \
            if best[1].cells and best[1].cells[0].s1 == best[1].cells[0].s0 else None
        proof, _ = prob.prove(h, mad_s, h_min_s, cells=warm)
        if proof.ok:
            best = (h, proof)
        else:
            failed_at = h
    h, proof = best
    cert = {'P': [p.tolist() for p in proof.ps],
            'cells': [[c.piece, c.h0, c.h1, c.s0, c.s1] for c in proof.cells],
            'time_scale': prob.omega}
    if proof.extra:
        cert['mu'] = list(proof.extra)      # TOD's multipliers, rechecked with P
    return DiscretePoint(mad_s, h, h_min_s, Verified.NUMERIC, proof.lmis, proof.rounds,
                         time.monotonic() - start, proof.status, cert)


def certify_discrete(model: Model, *, mad_s=(0.0,), h_min_s=None, rr_order=None,
                     max_trials: int = SEARCH_MAX_TRIALS, merges=None) -> DiscreteResult:
    """Certify the MATI of a linear loop by the exact discretisation (module docs).

    Parameters
    ----------
    model : Model
        A linear loop with protocol sampled-data, RR, persistent N or TOD.
    mad_s : sequence of float
        Maximum allowable delays, one point each (sampled data and RR, whose delay points
        are for single senders; persistent N and TOD take only 0).
    h_min_s : float or sequence of float, optional
        Smallest intervals certified, one point each. Default: 0 for sampled data without
        delay (one point), else :data:`H_MIN_FRACTIONS` times the single-sender
        constant-interval limit (TOD: the RR limit of the same loop,
        :meth:`DiscreteProblem.h_min_scale`).
    rr_order : sequence of int, optional
        Round-robin order (default ascending).
    max_trials : int, optional
        Per point: at most this many bisection trials after the ladder (default
        :data:`SEARCH_MAX_TRIALS`); the largest value proven so far is reported, so a smaller
        limit only lowers the MATI. Work, not seconds: the result does not depend on the
        machine's load.
    merges : sequence of bool, optional
        Which certificates per (MAD, h_min): single senders (False) and merges covered
        (True). Default ``(False, True)`` for RR and persistent N with several nodes, ``(True,)``
        for sampled data (one node: a merge is the same map), ``(False,)`` for TOD.

    Returns
    -------
    DiscreteResult
        Points nested as MAD, then h_min, then merges, in the order asked (with the default
        ``merges``, the merges point at the smallest h_min only).

    Raises
    ------
    DiscreteNotSupportedError
        For protocols or loops the method does not cover.
    """
    with single_blas_thread():
        return _certify(model, mad_s, h_min_s, rr_order, max_trials, merges)


def _h_min_list(model: Model, h_min_s) -> tuple[float, ...] | None:
    if h_min_s is None:
        return None
    values = (h_min_s,) if isinstance(h_min_s, (int, float)) else tuple(h_min_s)
    out = []
    for v in values:
        v = float(v)
        if not math.isfinite(v) or v <= 0.0:
            raise DiscreteNotSupportedError(f'{model.name}: h_min values must be > 0, found '
                                            f'{v!r}')
        out.append(v)
    if not out or len(set(out)) != len(out):
        raise DiscreteNotSupportedError(f'{model.name}: h_min must list distinct values, '
                                        f'found {h_min_s!r}')
    return tuple(out)


def _certify(model, mad_s, h_min_s, rr_order, max_trials, merges) -> DiscreteResult:
    if isinstance(max_trials, bool) or not isinstance(max_trials, int) or max_trials < 0:
        raise DiscreteNotSupportedError(f'{model.name}: max_trials must be an integer '
                                        f'>= 0, found {max_trials!r}')
    single = DiscreteProblem(model, rr_order)
    # Asked for by default: the merges certificate (3-5 times the work of a single-sender
    # one) at the smallest h_min only, the one that covers the most sequences; asked for
    # explicitly: at every h_min.
    merges_at_smallest = merges is None
    if merges is None:
        merges = (True,) if single.merges else (False,) if single.protocol == 'TOD' \
            else (False, True)
    flags = tuple(dict.fromkeys(bool(m) or single.merges for m in merges))
    problems = {m: single if m == single.merges else DiscreteProblem(model, rr_order, m)
                for m in flags}
    lim = single.limit()
    uppers = {m: (LIMIT_RANGE if p.limit() is None else p.limit()) / p.omega
              for m, p in problems.items()}
    base_s = single.h_min_scale() / single.omega
    h_mins = _h_min_list(model, h_min_s)
    if h_mins is None:
        h_mins = tuple(base_s * f for f in H_MIN_FRACTIONS)
    points = []
    for mad in mad_s:
        mad = float(mad)
        if not math.isfinite(mad) or mad < 0.0:
            raise DiscreteNotSupportedError(f'{model.name}: mad values must be >= 0, found '
                                            f'{mad!r}')
        needs_min = single.protocol != 'sampled-data' or mad > 0.0
        chosen = h_mins if needs_min else (0.0,)
        for h_min in chosen:
            for m in flags:
                if m and not single.merges and (mad > 0.0 or merges_at_smallest
                                                and h_min != min(chosen)):
                    continue    # merges: without delay, by default at the smallest h_min
                prob = problems[m]
                found = _point(prob, mad, h_min, uppers[m], max_trials)
                points.append(replace(found, protocol=prob.protocol, merges=prob.merges))
    merge_prob = problems.get(True)
    merge_lim = None if merge_prob is None or merge_prob.protocol == 'sampled-data' or \
        merge_prob.limit() is None else merge_prob.limit() / merge_prob.omega
    return DiscreteResult(single.protocol, single.rr_order,
                          None if lim is None else lim / single.omega, tuple(points),
                          persistence=single.persistence, merge_limit_s=merge_lim)
