r"""Sum-of-squares certificates of :math:`(\gamma_k, L_k)` for polynomial loops (paper, Ex. 1).

For a :class:`~mati_monitor.certify.PolynomialLoop` :math:`\dot x = f(x, e, d)`,
:math:`\dot e = g(x, e, d)` and a protocol with constants :math:`(\lambda, M_W,
\underline\alpha_W)` this module finds, for each tuning parameter :math:`k \in [0, 1)`, a
polynomial :math:`V(x)` and a small gain :math:`\gamma_k` satisfying Assumption 1.

**Growth bound** (eq. ``eq_h``). With :math:`G = \partial g/\partial e` at the origin and
:math:`W` any protocol function with :math:`\|\partial W/\partial e\| \le M_W`,
:math:`W \ge \underline\alpha_W \|e\|`,

.. math:: \langle \partial W/\partial e, g\rangle \le M_W \|g - (1-k) G e\|
          + (1-k) M_W \|G\| \|e\| \le H_k(x, e) + L_k W,

so :math:`H_k = M_W \|g(x, e) - (1-k) G e\|` and :math:`L_k = (1-k) M_W \|G\|_2 /
\underline\alpha_W`. For linear loops this is eq. ``eq_L_lin``; for the paper's Example 1 it
is :math:`H = |2x - d x^2 + x^3 + 2k e|`, :math:`L = 2(1-k)`, i.e. the paper's :math:`k \in
[0, 2)` halved and with the sign slip of its printed :math:`H` corrected
(``NOTES.md`` §1.4).

**Gain** (eq. ``eq_V_bound`` with :math:`\varrho(s) = \delta^2 s^2`). If :math:`\gamma^2 \ge
\delta^2`, then :math:`(\gamma^2 - \delta^2) W^2 \ge \underline\alpha_W^2 (\gamma^2 -
\delta^2) \|e\|^2`, so eq. ``eq_V_bound`` follows from :math:`p \ge 0` with (cf. eq.
``eq_poly``)

.. math:: p(x, e; d) = -\langle\nabla V(x), f(x, e, d)\rangle - \delta^2\|x\|^2
          + \underline\alpha_W^2(\gamma^2 - \delta^2)\|e\|^2 - H_k(x, e, d)^2 .

:math:`p` is affine in the parameter monomials :math:`\theta(d)` (e.g. :math:`(d, d^2)`)
occurring in it. Each monomial is bounded over the parameter box by interval arithmetic; if
:math:`p` is a sum of squares (SOS) in :math:`(x, e)` at every vertex of that box of
monomials, then :math:`p \ge 0` at every :math:`\theta` of the box by convexity, hence at
every :math:`d` (the paper's vertices :math:`(d, d^2) \in \{-1, 1\} \times \{0, 1\}`).
:math:`V(x)` ranges over the polynomials with monomials of degrees :math:`2..`\ ``V_degree``
and must make :math:`V - \epsilon_V \|x\|^2` SOS (positive definite, radially unbounded).

**Program.** Minimise :math:`\gamma^2` subject to :math:`p_v = z^\top Q_v z` at each vertex
:math:`v`, :math:`Q_v \succeq \mu I`, and :math:`V - \epsilon_V\|x\|^2 = z_x^\top Q_V z_x`,
:math:`Q_V \succeq \mu I` (the small margin :math:`\mu` makes the answer strictly feasible,
which the verification needs). The monomial basis :math:`z` is chosen by the Newton polytope
of the structural support of :math:`p` and pruned of monomials whose diagonal cannot be
matched; the bookkeeping is plain Python, the cvxpy problem is built once per
:math:`\delta` with Parameters :math:`1-k` and :math:`(1-k)^2` (DPP) and re-solved per
:math:`k` (Clarabel unless another cvxpy solver is given). The basis bookkeeping is
:mod:`mati_monitor.certify.sos._basis`.

**Time scale.** As for the LMI (``_lmi.time_scale``), the program's margins
are fixed numbers, so it is solved with time in the unit :math:`1/\omega`: :math:`f/\omega`,
:math:`g/\omega`, :math:`\delta/\omega`, with :math:`\omega` the power of two nearest to
the norm of the Jacobian of :math:`(f, g)` at the origin. Then :math:`p = \omega^2\tilde p`
for :math:`V = \omega\tilde V`, :math:`\gamma = \omega\tilde\gamma`, and the exact
proof for the scaled loop is one for the loop as given. Results are reported in the loop's
own unit.

**Verification.** See :meth:`SosProgram.solve`: the returned :math:`V`, Gram matrices and an
inflated :math:`\gamma` are checked in exact rational arithmetic (``verified='exact'``), or,
for large bases, with a floating-point eigenvalue bound (``'numeric'``), by
:mod:`mati_monitor.certify.sos._exact`; a dense grid check of eq. ``eq_V_bound`` with the actual
parameter values is run independently. :meth:`SosProgram.recheck` repeats the verification for
a point loaded from a file.
"""

import math
import numbers
from collections.abc import Sequence
from dataclasses import dataclass, replace
from fractions import Fraction
from typing import Any

import cvxpy as cp
import numpy as np

from mati_monitor.certify._bound import mati_bound
from mati_monitor.certify._exact import L_INFLATION
from mati_monitor.certify._point import KPoint, Verified
from mati_monitor.certify._polynomial import Polynomial
from mati_monitor.certify._polynomial_loop import PolynomialLoop
from mati_monitor.certify._protocol import Protocol
from mati_monitor.certify._solver import run_solver
from mati_monitor.certify.sos._basis import (
    MAX_BASIS,
    MAX_VERTICES,
    build_structure,
    mono_text,
    sos_time_scale,
)
from mati_monitor.certify.sos._exact import (
    GramCheck,
    GramRecord,
    SosCertificate,
    check_gram,
    display_V,
    exact_target,
)
from mati_monitor.certify.sos._grid import grid_check, make_grids

__all__ = ['SosProgram', 'GRAM_MARGIN', 'EPSILON_V', 'INFLATIONS', 'MAX_VERTICES', 'MAX_BASIS',
           'EXACT_LIMIT']

#: :math:`\mu` of :math:`Q \succeq \mu I` in the program (relative to the data's scale 1).
GRAM_MARGIN = 1e-6
#: :math:`\epsilon_V` of :math:`V - \epsilon_V \|x\|^2` SOS.
EPSILON_V = 1e-6
#: Relative inflations of the solver's :math:`\gamma` tried, in order, by the verification.
INFLATIONS = (1e-6, 1e-5, 1e-4, 1e-3)
#: Largest Gram basis checked in exact rational arithmetic; larger ones are checked numerically.
EXACT_LIMIT = 40


# -- the program -------------------------------------------------------------------------
@dataclass
class _Compiled:
    problem: cp.Problem
    gamma2: cp.Variable
    v_coef: cp.Variable
    one_minus_k: cp.Parameter
    one_minus_k_sq: cp.Parameter
    grams: list[cp.Variable]
    gram_v: cp.Variable


class SosProgram:
    r"""The SOS program of eq. ``eq_poly`` for one polynomial loop and one protocol.

    Parameters
    ----------
    loop : PolynomialLoop
        The loop; ``loop.V_degree`` sets the degree of :math:`V`.
    protocol : Protocol
        Supplies :math:`\lambda` (for the bound ``eq_bound`` / ``eq_bound_sd``), :math:`M_W`
        and :math:`\underline\alpha_W`. :math:`W` is taken as :math:`\|e\|`-like through these
        constants, exactly as for the LMI ``eq_lmi``.
    margin : float
        :math:`\mu` of :math:`Q \succeq \mu I` in the program.
    epsilon_V : float
        :math:`\epsilon_V` of :math:`V - \epsilon_V\|x\|^2` SOS.
    grid_points : int
        Approximate number of points of each of the two grids of the independent check.
    grid_radius : float
        Half-width of the outer grid in every state and error; the inner grid has 1/50 of it.
    exact_limit : int
        Largest Gram basis proved in exact arithmetic by :meth:`solve`; larger ones are
        checked numerically (and can be proved later by :meth:`prove`).
    solver : str
        cvxpy solver name; Clarabel (interior point) by default. Every answer goes through
        the same verification whatever the solver.

    Raises
    ------
    ModelError
        If the box of parameter monomials has more than :data:`MAX_VERTICES` vertices or the
        Gram basis more than :data:`MAX_BASIS` monomials.

    Notes
    -----
    :math:`G = \partial g/\partial e` at the origin; if it depends on the parameters it is
    taken at the centre of their box (any constant :math:`G` keeps eq. ``eq_h`` valid, see
    :meth:`PolynomialLoop.error_jacobian`).

    This is the back end (:class:`mati_monitor.certify.Backend`) of polynomial models.
    """

    #: Name of the program in messages.
    name = 'SOS program'
    #: Theorem 1 with a polynomial V (degree > 2 in general: V is not bounded by a quadratic)
    #: gives uniform global asymptotic stability only.
    stability = 'UGAS'

    def __init__(self, loop: PolynomialLoop, protocol: Protocol, *,
                 margin: float = GRAM_MARGIN, epsilon_V: float = EPSILON_V,
                 grid_points: int = 20000, grid_radius: float = 2.0,
                 exact_limit: int = EXACT_LIMIT, solver: str = 'CLARABEL') -> None:
        self.loop = loop
        self.protocol = protocol
        self.margin = float(margin)
        self.epsilon_V = float(epsilon_V)
        self.grid_points = int(grid_points)
        self.grid_radius = float(grid_radius)
        self.exact_limit = int(exact_limit)
        #: Name of the cvxpy solver (recorded in certificates).
        self.solver = solver
        #: Wall time spent inside the solver (all solves, compile included) and solve count.
        self.solve_seconds = 0.0
        self.solves = 0
        self._compiled: dict[float, _Compiled] = {}
        self._grid_cache: list[dict[str, Any]] | None = None
        #: The rate the program is solved in (see the module's "Time scale").
        self.omega = sos_time_scale(loop)
        #: The exact, delta-independent structure (Gram basis, vertices, coefficients).
        self.structure = build_structure(loop, self.omega)
        #: :math:`G = \partial g/\partial e` at the origin and the ranges of the parameter
        #: monomials (exact).
        self.G = self.structure.G
        self.theta_ranges = self.structure.theta_ranges

    # -- public inspection ----------------------------------------------------------------
    @property
    def compiled_deltas(self) -> tuple[float, ...]:
        """The deltas for which the cvxpy problem has been compiled (once each)."""
        return tuple(self._compiled)

    def problem(self, delta: float) -> cp.Problem:
        """The compiled (DPP) cvxpy problem for ``delta``, compiling it if needed (in the
        program's time unit: for :math:`\\delta/\\omega`)."""
        delta = float(delta)
        if delta not in self._compiled:
            self._compiled[delta] = self._compile(delta / self.omega)
        return self._compiled[delta].problem

    @property
    def basis(self) -> tuple[str, ...]:
        """The Gram basis :math:`z` (monomials in states and errors) as text."""
        return tuple(mono_text(m, self.structure.xe_names) for m in self.structure.basis)

    @property
    def vertices(self) -> tuple[dict[str, float], ...]:
        """Vertices of the box of parameter monomials (monomial text -> value)."""
        names = tuple(self.loop.parameters)
        return tuple({mono_text(t, names): float(v) for t, v in vertex.items() if any(t)}
                     for vertex in self.structure.vertices)

    @property
    def V_monomials(self) -> tuple[str, ...]:
        """The monomials of :math:`V` (degrees 2..``V_degree`` in the states)."""
        return tuple(mono_text(m, self.loop.states) for m in self.structure.v_monos)

    def L(self, k: float) -> float:
        r""":math:`L_k = (1-k) M_W \|G\|_2 / \underline\alpha_W` of eq. ``eq_h``, rounded up.

        The float spectral norm is raised by ``L_INFLATION`` (as for the LMI path) so that
        rounding can only make the reported MATI smaller (eq. ``eq_bound`` decreases in L).
        """
        value = ((1.0 - k) * self.protocol.M_W * self.structure.G_norm / self.protocol.alpha_W
                 * (1.0 + L_INFLATION))
        return math.nextafter(value, math.inf) if value > 0.0 else 0.0

    # -- compile per delta ------------------------------------------------------------------
    def _compile(self, delta: float) -> _Compiled:
        # delta in the program's time unit.
        p = self.protocol
        m2, a2, d2 = p.M_W ** 2, p.alpha_W ** 2, delta ** 2
        gram = self.structure.gram
        size = len(gram.basis)
        to_coef = gram.matrix()
        xx = np.array([float(v) for v in self.structure.xx])
        ee = np.array([float(v) for v in self.structure.ee])
        gg_kk = np.array([float(v) for v in self.structure.GG])

        gamma2 = cp.Variable(name='gamma2')
        v_coef = cp.Variable(len(self.structure.v_monos), name='V')
        s1 = cp.Parameter(name='one_minus_k')
        s2 = cp.Parameter(name='one_minus_k_sq')
        constraints = [gamma2 >= d2]
        grams = []
        eye = np.eye(size)
        for vi in range(len(self.structure.vertices)):
            q_mat = np.array([[float(v) for v in col] for col in self.structure.q[vi]]).T
            gg = np.array([float(v) for v in self.structure.gg[vi]])
            ge = np.array([float(v) for v in self.structure.ge[vi]])
            c0 = -d2 * xx - d2 * a2 * ee - m2 * gg
            gram_q = cp.Variable((size, size), symmetric=True, name=f'Q{vi}')
            grams.append(gram_q)
            lhs = (q_mat @ v_coef + (a2 * ee) * gamma2 + c0 + s1 * (2.0 * m2 * ge)
                   + s2 * (-m2 * gg_kk))
            constraints += [gram_q >> self.margin * eye,
                            to_coef @ cp.vec(gram_q, order='F') == lhs]
        size_v = len(self.structure.gram_v.basis)
        gram_v = cp.Variable((size_v, size_v), symmetric=True, name='QV')
        v_xx = np.array([float(v) for v in self.structure.v_xx])
        constraints += [gram_v >> self.margin * np.eye(size_v),
                        self.structure.gram_v.matrix() @ cp.vec(gram_v, order='F')
                        == self.structure.v_select @ v_coef - self.epsilon_V * v_xx]
        problem = cp.Problem(cp.Minimize(gamma2), constraints)
        if not problem.is_dpp():
            raise RuntimeError('internal error: the SOS program is not DPP')
        return _Compiled(problem, gamma2, v_coef, s1, s2, grams, gram_v)

    def V_polynomial(self, coef: Sequence[float]) -> Polynomial:
        """The storage function with coefficients ``coef`` over the loop variables.

        Each coefficient is the exact decimal of the double's shortest repr (what the text
        and JSON forms show).
        """
        names = self.loop.variables
        pad = (0,) * (len(names) - len(self.loop.states))
        return Polynomial(names, {(*m, *pad): Fraction(repr(float(c)))
                                  for m, c in zip(self.structure.v_monos, coef, strict=True)})

    # -- grid check -------------------------------------------------------------------------
    def grid_check(self, k: float, delta: float, gamma: float, V: Polynomial) -> dict[str, Any]:
        """Evaluate eq. ``eq_V_bound`` on two dense grids of :math:`(x, e, d)`; see
        :func:`mati_monitor.certify.sos._grid.grid_check` (same keys)."""
        if self._grid_cache is None:
            self._grid_cache = make_grids(self.loop, self.grid_points, self.grid_radius)
        return grid_check(self.loop, self.protocol, self.structure.G_float, self._grid_cache,
                          self.grid_radius, self.epsilon_V, k, delta, gamma, V)

    # -- solve --------------------------------------------------------------------------------
    def solve(self, k: float, delta: float) -> KPoint:
        r"""Minimise :math:`\gamma_k^2` subject to eq. ``eq_poly`` being SOS, and check it.

        Parameters
        ----------
        k : float
            Tuning parameter in :math:`[0, 1)`.
        delta : float
            :math:`\delta > 0` of :math:`\varrho(s) = \delta^2 s^2`. The program is compiled
            on the first solve with this :math:`\delta` and cached.

        Returns
        -------
        KPoint
            With the *checked* :math:`\gamma` and :math:`\tau` = :func:`mati_bound`
            :math:`(\gamma, L_k, \lambda)` (eq. ``eq_bound`` / ``eq_bound_sd``, strict for
            sampled data) when verified, else ``mati_s = 0``.

        Notes
        -----
        Verification, for :math:`\gamma_c = \gamma_{\rm solver}(1 + \eta)`,
        :math:`\eta \in` :data:`INFLATIONS` (first that passes), with :math:`\delta`
        = ``Fraction(repr(delta))``, the exact value of :math:`k`, :math:`V`'s coefficients
        as the decimals of their shortest repr, the Gram matrices as the exact doubles the
        solver returned, and
        :math:`M_W^2` rounded up, :math:`\underline\alpha_W^2` rounded down by
        :math:`2^{-48}` relative:

        1. :math:`\gamma_c \ge \delta`;
        2. at every vertex, the coefficients of :math:`p` are computed exactly and
           :math:`p = z^\top(Q_v + R_v)z` with :math:`Q_v + R_v \succ 0` decided exactly
           (``'exact'``) or, for large bases, by an eigenvalue bound (``'numeric'``); the same
           for :math:`V - \epsilon_V\|x\|^2`;
        3. the grid check :meth:`grid_check` finds no violation.

        (1)-(2) prove eq. ``eq_V_bound`` for all :math:`x, e` and all parameters in the box,
        with eq. ``eq_h`` holding by construction; so Theorem 1 gives the bound. :math:`L_k`
        and :math:`\tau` themselves are evaluated in floating point. With ``V_degree > 2``,
        :math:`V` is not bounded by :math:`a_2\|x\|^2`, so Theorem 1 gives UGAS (as in the
        paper's Example 1), not UGES.

        The certificate (JSON-serialisable) holds ``V`` (6 significant digits, solver noise
        below 1e-9 of the largest coefficient dropped), ``V_exact`` (the checked V, exactly),
        ``V_coefficients``, ``epsilon_V``, ``gamma_solver``, ``gamma_checked``, ``inflation``,
        ``G``, ``gram`` (``basis``, ``vertices``, ``Q`` per vertex, ``V_basis``, ``Q_V``,
        ``margin``, ``min_eigenvalue``), ``solver_residual`` (largest coefficient mismatch
        at the solver's gamma), ``residual`` (the same at the checked gamma, inflation
        included: what :math:`R` absorbs), ``residual_bound`` (largest row sum of
        :math:`|R|`), ``proof``, ``grid_check`` and ``time_scale`` (:attr:`omega`; the Gram
        data and residuals are in the program's time unit, all else in the loop's); a failed
        solve only ``reason``.
        """
        if isinstance(k, bool) or not (isinstance(k, numbers.Real) and 0.0 <= k < 1.0):
            raise ValueError(f'k must be in [0, 1), found {k!r}')
        if isinstance(delta, bool) or not (isinstance(delta, numbers.Real)
                                           and math.isfinite(delta) and delta > 0.0):
            raise ValueError(f'delta must be finite and > 0, found {delta!r}')
        k, delta = float(k), float(delta)
        L = self.L(k)
        self.problem(delta)
        compiled = self._compiled[delta]
        compiled.one_minus_k.value = 1.0 - k
        compiled.one_minus_k_sq.value = (1.0 - k) ** 2
        # Every answer, optimal_inaccurate included, goes through the verification anyway.
        status, seconds, error = run_solver(compiled.problem, self.solver)
        self.solve_seconds += seconds
        self.solves += 1
        if error is not None:
            return KPoint(k, 0.0, None, L, 'solver_error', Verified.FAILED,
                          {'reason': f'solver error: {error}'})
        if status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) or compiled.gamma2.value is None:
            return KPoint(k, 0.0, None, L, str(status), Verified.FAILED,
                          {'reason': f'SOS program {status} for k={k}, delta={delta}'})
        values = [compiled.gamma2.value, compiled.v_coef.value, compiled.gram_v.value,
                  *(g.value for g in compiled.grams)]
        if any(v is None or not np.all(np.isfinite(v)) for v in values):
            return KPoint(k, 0.0, None, L, str(status), Verified.FAILED,
                          {'reason': f'SOS program {status} without finite values'})
        gamma_solver = math.sqrt(max(float(compiled.gamma2.value), 0.0))
        return self._point(k, delta, str(status), np.asarray(compiled.v_coef.value, dtype=float),
                           [np.asarray(g.value, dtype=float) for g in compiled.grams],
                           np.asarray(compiled.gram_v.value, dtype=float), gamma_solver,
                           INFLATIONS)

    def prove(self, point: KPoint, delta: float) -> KPoint:
        """Return ``point`` proved in exact arithmetic if it is only ``'numeric'``, else failed.

        :meth:`solve` already proves exactly when the Gram basis has at most
        :data:`EXACT_LIMIT` monomials; for larger ones this repeats the check of
        :meth:`recheck` with the exact test forced (slow, but a proof), retrying with the
        inflations of gamma in :data:`INFLATIONS`; ``verified='failed'`` if none holds.
        """
        if point.verified != Verified.NUMERIC:
            return point
        # A failed proof is retried with gamma inflated (INFLATIONS); if none holds, the point
        # is 'failed' (from _recheck), never left 'numeric'.
        return self._recheck(point, delta, force_exact=True, inflations=(0.0, *INFLATIONS))

    def recheck(self, point: KPoint | None, delta: float) -> KPoint | None:
        """Check a stored SOS point again from its certificate alone (e.g. loaded from JSON).

        The program's structure (Gram basis, parameter vertices, V's monomials) must match
        the stored one; then the stored V, Gram matrices and checked gamma go through the
        same verification as in :meth:`solve` (no inflation, no solver). ``mati_s`` and
        ``L`` are recomputed.

        Returns
        -------
        KPoint or None
            ``point`` itself if it is None or not a checked point; otherwise the rechecked
            point, with ``verified='failed'`` and ``mati_s=0`` if anything does not match or
            hold.
        """
        if point is None or not point.ok:
            return point
        if not isinstance(point.certificate, dict):
            return replace(point, verified=Verified.FAILED, mati_s=0.0)
        return self._recheck(point, delta)

    def _recheck(self, point: KPoint, delta: float, force_exact: bool = False,
                 inflations: Sequence[float] = (0.0,)) -> KPoint:
        failed = replace(point, verified=Verified.FAILED, mati_s=0.0)
        cert = point.certificate
        try:
            gram = cert['gram']
            coefficients = cert['V_coefficients']
            if list(gram['basis']) != list(self.basis) \
                    or sorted(coefficients) != sorted(self.V_monomials):
                return failed
            stored = [dict(v) for v in gram['vertices']]
            if stored != [dict(v) for v in self.vertices]:
                return failed
            if float(cert.get('time_scale', 1.0)) != self.omega:
                return failed      # Gram matrices of another time unit
            omega = self.omega
            coef_f = np.array([float(coefficients[m]) for m in self.V_monomials]) / omega
            grams = [np.array(q, dtype=float) for q in gram['Q']]
            gram_v = np.array(gram['Q_V'], dtype=float)
            gamma = float(cert['gamma_checked']) / omega
            fresh = self._point(point.k, delta, point.status, coef_f, grams, gram_v, gamma,
                                inflations, force_exact)
        except (TypeError, KeyError, ValueError, IndexError):
            return failed
        if not fresh.ok:
            return failed
        # Keep the solver's record (gamma before inflation) from the original certificate.
        certificate = dict(fresh.certificate, gamma_solver=cert.get('gamma_solver'),
                           inflation=cert.get('inflation'))
        return replace(fresh, certificate=certificate)

    def _point(self, k: float, delta: float, status: str, coef_f: np.ndarray,
               grams: Sequence[np.ndarray], gram_v: np.ndarray, gamma_solver: float,
               inflations: Sequence[float], force_exact: bool = False) -> KPoint:
        """Verify a candidate (V, Gram matrices, gamma) and build its KPoint.

        ``delta`` is in the loop's time unit; ``coef_f``, the Gram matrices and
        ``gamma_solver`` are the program's, in its unit (:attr:`omega`).
        """
        exact_limit = None if force_exact else self.exact_limit
        st = self.structure
        L = self.L(k)
        omega = self.omega
        # V's coefficients (in the loop's unit) are taken as the decimals of the doubles'
        # shortest repr: then the text V_exact (and a JSON round trip) gives back exactly the
        # V that was checked. omega is a power of two: omega * coef_f is exact.
        coef_out = omega * np.asarray(coef_f, dtype=float)
        coef = [Fraction(repr(float(c))) / Fraction(omega) for c in coef_out]
        delta_q = Fraction(repr(delta)) / Fraction(omega)
        s = 1 - Fraction(k)
        V = self.V_polynomial(coef_out)
        nvert = len(st.vertices)
        if len(grams) != nvert or any(np.shape(g) != (len(st.basis),) * 2 for g in grams) \
                or np.shape(gram_v) != (len(st.v_basis),) * 2:
            raise ValueError('Gram matrices do not fit the program')

        def target(vi: int, gamma2: Fraction) -> list[Fraction]:
            return exact_target(st, self.protocol, vi, coef, gamma2, delta_q, s)

        # V - eps |x|^2 does not depend on gamma: check it once.
        eps_v = Fraction(self.epsilon_V)
        v_target = [sum((Fraction(st.v_select[r, j]) * coef[j] for j in range(len(coef))),
                        Fraction(0)) - eps_v * st.v_xx[r]
                    for r in range(len(st.gram_v.monos))]
        v_check = check_gram(st.gram_v, v_target, gram_v, exact_limit)
        # The solver's own coefficient mismatch (at its gamma, before any inflation).
        g2_solver = Fraction(gamma_solver) ** 2
        solver_residual = max(
            (float(abs(t - sum((Fraction(float(grams[vi][i, j])) for i, j in plist),
                               Fraction(0))))
             for vi in range(nvert)
             for t, plist in zip(target(vi, g2_solver), st.gram.pairs, strict=True)),
            default=0.0)

        checks: list[GramCheck] = []
        gamma_c, eta = math.nan, math.nan
        passed = False
        if v_check.ok:
            for eta in inflations:
                gamma_c = max(gamma_solver, delta / omega) * (1.0 + eta)
                gamma2_q = Fraction(gamma_c) ** 2
                if gamma2_q < delta_q * delta_q:   # the derivation assumes gamma >= delta
                    continue
                checks = [check_gram(st.gram, target(vi, gamma2_q), grams[vi], exact_limit)
                          for vi in range(nvert)]
                if all(c.ok for c in checks):
                    passed = True
                    break
        # Back to the loop's unit; the grid check runs there, on f and g as given.
        gamma_c, gamma_solver = gamma_c * omega, gamma_solver * omega
        grid = self.grid_check(k, delta, gamma_c if passed else gamma_solver, V)
        methods = {c.method for c in (*checks, v_check)}
        if passed and grid['violations'] == 0 and grid['V_violations'] == 0:
            verified = Verified.EXACT if methods == {'exact'} else Verified.NUMERIC
            mati = mati_bound(gamma_c, L, self.protocol.lam)
            gamma_out = gamma_c
        else:
            verified, mati, gamma_out = Verified.FAILED, 0.0, gamma_solver
        gram_record = GramRecord(
            basis=list(self.basis), vertices=[dict(v) for v in self.vertices],
            Q=[np.asarray(g, dtype=float).tolist() for g in grams],
            V_basis=[mono_text(m, self.loop.states) for m in st.v_basis],
            Q_V=np.asarray(gram_v, dtype=float).tolist(), margin=self.margin,
            min_eigenvalue=min([c.min_eig for c in checks] + [v_check.min_eig]))
        certificate = SosCertificate(
            V=display_V(V), V_exact=V.text(),
            V_coefficients={mono_text(m, self.loop.states): float(c)
                            for m, c in zip(st.v_monos, coef_out, strict=True)},
            epsilon_V=self.epsilon_V, time_scale=omega, gamma_solver=gamma_solver,
            gamma_checked=gamma_c if passed else None, inflation=eta if passed else None,
            G=[[float(v) for v in row] for row in self.G], gram=gram_record,
            solver_residual=solver_residual,
            residual=max([c.residual for c in checks] + [v_check.residual]),
            residual_bound=max([c.bound for c in checks] + [v_check.bound]),
            proof=sorted(methods), grid_check=grid)
        return KPoint(k, mati, gamma_out, L, status, verified, certificate.to_json())
