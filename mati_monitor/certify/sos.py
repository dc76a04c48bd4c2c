r"""Sum-of-squares certificates of :math:`(\gamma_k, L_k)` for polynomial loops (paper, Ex. 1).

For a :class:`~mati_monitor.certify.polynomial.PolynomialLoop` :math:`\dot x = f(x, e, d)`,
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
:math:`k` with Clarabel.

**Time scale.** As for the LMI (:func:`mati_monitor.certify.lmi.time_scale`), the program's margins
are fixed numbers, so it is solved with time in the unit :math:`1/\omega`: :math:`f/\omega`,
:math:`g/\omega`, :math:`\delta/\omega`, with :math:`\omega` the power of two nearest to
the norm of the Jacobian of :math:`(f, g)` at the origin. Then :math:`p = \omega^2\tilde p`
for :math:`V = \omega\tilde V`, :math:`\gamma = \omega\tilde\gamma`, and the exact
proof for the scaled loop is one for the loop as given. Results are reported in the loop's
own unit.

**Verification.** See :meth:`SosProgram.solve`: the returned :math:`V`, Gram matrices and an
inflated :math:`\gamma` are checked in exact rational arithmetic (``verified='exact'``), or,
for large bases, with a floating-point eigenvalue bound (``'numeric'``); a dense grid check of
eq. ``eq_V_bound`` with the actual parameter values is run independently.
"""

import itertools
import math
import numbers
import time
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, replace
from fractions import Fraction
from typing import Any

import cvxpy as cp
import numpy as np
import scipy.optimize
import scipy.sparse

from mati_monitor.certify.bound import mati_bound
from mati_monitor.certify.lmi import L_INFLATION, is_positive_definite_exact, power_of_two_near
from mati_monitor.certify.polynomial import Polynomial, PolynomialLoop
from mati_monitor.certify.protocol import Protocol
from mati_monitor.certify.search import KPoint
from mati_monitor.errors import ModelError

__all__ = ['SosProgram', 'recheck_point', 'GRAM_MARGIN', 'EPSILON_V', 'INFLATIONS', 'MAX_VERTICES',
           'MAX_BASIS', 'EXACT_LIMIT']

#: :math:`\mu` of :math:`Q \succeq \mu I` in the program (relative to the data's scale 1).
GRAM_MARGIN = 1e-6
#: :math:`\epsilon_V` of :math:`V - \epsilon_V \|x\|^2` SOS.
EPSILON_V = 1e-6
#: Relative inflations of the solver's :math:`\gamma` tried, in order, by the verification.
INFLATIONS = (1e-6, 1e-5, 1e-4, 1e-3)
#: Largest number of vertices of the box of parameter monomials.
MAX_VERTICES = 64
#: Largest Gram basis (monomials in x and e) of the program.
MAX_BASIS = 60
#: Largest Gram basis checked in exact rational arithmetic; larger ones are checked numerically.
EXACT_LIMIT = 40

# Relative bound on the rounding of M_W and alpha_W to doubles: used to make M_W^2 an upper
# and alpha_W^2 a lower bound of the true constants in the exact check.
_CONSTANT_SLACK = Fraction(1, 2 ** 48)
# Grid check: relative tolerance of the float evaluation of eq_V_bound.
_GRID_TOL = 1e-9

Monomial = tuple[int, ...]
Reduced = dict[Monomial, Fraction]


# -- monomial bookkeeping (plain Python) -------------------------------------------------
def _add(a: Monomial, b: Monomial) -> Monomial:
    return tuple(i + j for i, j in zip(a, b, strict=True))


def _monomials(nvars: int, lo: int, hi: int) -> list[Monomial]:
    """All exponent tuples in ``nvars`` variables of total degree ``lo..hi``."""
    out = []
    for deg in range(lo, hi + 1):
        for combo in itertools.combinations_with_replacement(range(nvars), deg):
            mono = [0] * nvars
            for i in combo:
                mono[i] += 1
            out.append(tuple(mono))
    return out


def _mono_text(mono: Monomial, names: Sequence[str]) -> str:
    parts = [n if a == 1 else f'{n}**{a}' for n, a in zip(names, mono, strict=True) if a]
    return '*'.join(parts) or '1'


def _split(poly: Polynomial, width: int) -> dict[Monomial, Reduced]:
    """Split by parameter monomial: theta-exponent -> {(x, e)-exponent: coefficient}."""
    out: dict[Monomial, Reduced] = {}
    for mono, coef in poly.terms.items():
        out.setdefault(mono[width:], {})[mono[:width]] = coef
    return out


def _interval_power(lo: Fraction, hi: Fraction, power: int) -> tuple[Fraction, Fraction]:
    if power == 0:
        return Fraction(1), Fraction(1)
    if power % 2 or lo >= 0:
        return lo ** power, hi ** power
    if hi <= 0:
        return hi ** power, lo ** power
    return Fraction(0), max(lo ** power, hi ** power)


def _monomial_interval(theta: Monomial, box: Sequence[tuple[Fraction, Fraction]]
                       ) -> tuple[Fraction, Fraction]:
    """Exact range of the monomial over the box (interval arithmetic; exact per factor)."""
    lo, hi = Fraction(1), Fraction(1)
    for power, (a, b) in zip(theta, box, strict=True):
        c, d = _interval_power(a, b, power)
        ends = (lo * c, lo * d, hi * c, hi * d)
        lo, hi = min(ends), max(ends)
    return lo, hi


def _in_hull(point: Monomial, support: np.ndarray) -> bool:
    """Whether ``point`` lies in the convex hull of the rows of ``support`` (an LP)."""
    count = support.shape[0]
    a_eq = np.vstack([support.T.astype(float), np.ones((1, count))])
    b_eq = np.array([*point, 1.0])
    res = scipy.optimize.linprog(np.zeros(count), A_eq=a_eq, b_eq=b_eq, bounds=(0, None),
                                 method='highs')
    return res.status == 0


def _newton_basis(support: set[Monomial], nvars: int) -> list[Monomial]:
    r"""Monomials :math:`\alpha` with :math:`2\alpha` in the Newton polytope of ``support``.

    Then monomials whose square :math:`2\alpha` is neither in the support nor a sum of two
    other basis monomials are dropped repeatedly: their diagonal Gram entry would be forced
    to 0, so their row too (positive semidefiniteness). Both steps only drop monomials that
    no SOS decomposition of a polynomial with this support can use, so they lose nothing.
    """
    pts = np.array(sorted(support), dtype=int)
    degrees = pts.sum(axis=1)
    lo, hi = (int(degrees.min()) + 1) // 2, int(degrees.max()) // 2
    caps = pts.max(axis=0) // 2
    floors = -(-pts.min(axis=0) // 2)
    candidates = [m for m in _monomials(nvars, lo, hi)
                  if all(f <= a <= c for a, f, c in zip(m, floors, caps, strict=True))]
    basis = [m for m in candidates
             if tuple(2 * a for a in m) in support or _in_hull(tuple(2 * a for a in m), pts)]
    changed = True
    while changed:
        changed = False
        cross = {_add(a, b) for a, b in itertools.combinations(basis, 2)}
        keep = [m for m in basis if tuple(2 * a for a in m) in support
                or tuple(2 * a for a in m) in cross]
        if len(keep) != len(basis):
            basis, changed = keep, True
    return sorted(basis, key=lambda m: (sum(m), tuple(-a for a in m)))


@dataclass(frozen=True)
class _Gram:
    """A Gram basis and the map from a Gram matrix to polynomial coefficients."""

    basis: tuple[Monomial, ...]
    monos: tuple[Monomial, ...]          # coefficient order: support plus all pair sums
    pairs: tuple[tuple[tuple[int, int], ...], ...]   # per coefficient: ordered (i, j) pairs
    diag: tuple[int | None, ...]          # per coefficient: i with 2 basis[i] = mono, if any

    @staticmethod
    def build(basis: Sequence[Monomial], support: set[Monomial]) -> '_Gram':
        sums: dict[Monomial, list[tuple[int, int]]] = {}
        for i, a in enumerate(basis):
            for j, b in enumerate(basis):
                sums.setdefault(_add(a, b), []).append((i, j))
        monos = tuple(sorted(set(sums) | set(support),
                             key=lambda m: (sum(m), tuple(-a for a in m))))
        pairs = tuple(tuple(sums.get(m, ())) for m in monos)
        diag = tuple(next((i for i, j in p if i == j), None) for p in pairs)
        return _Gram(tuple(basis), monos, pairs, diag)

    def matrix(self) -> scipy.sparse.csr_matrix:
        """Sparse map vec(Q) (column-major) -> coefficients of z^T Q z."""
        size = len(self.basis)
        rows, cols = [], []
        for r, plist in enumerate(self.pairs):
            for i, j in plist:
                rows.append(r)
                cols.append(i + j * size)
        data = np.ones(len(rows))
        return scipy.sparse.csr_matrix((data, (rows, cols)), shape=(len(self.monos), size ** 2))

    def vector(self, reduced: Reduced) -> list[Fraction]:
        index = {m: r for r, m in enumerate(self.monos)}
        out = [Fraction(0)] * len(self.monos)
        for m, c in reduced.items():
            out[index[m]] += c
        return out


def _fraction_matrix(values: np.ndarray) -> list[list[Fraction]]:
    return [[Fraction(float(v)) for v in row] for row in values]


@dataclass(frozen=True)
class _GramCheck:
    ok: bool
    residual: float      # largest |coefficient residual|
    bound: float         # row-sum bound on ||R||
    min_eig: float       # smallest eigenvalue of the solver's Gram matrix (float)
    method: str          # 'exact', 'numeric' or the reason of failure


def _check_gram(gram: _Gram, target: list[Fraction], q_float: np.ndarray,
                exact_limit: int | None) -> _GramCheck:
    r"""Check that ``target`` (exact coefficients) is :math:`z^\top (Q + R) z`, :math:`Q + R
    \succ 0`.

    The residual :math:`r = \text{target} - \text{coef}(z^\top Q z)` is computed exactly.
    Every residual coefficient :math:`r_s` is written as :math:`z^\top R z` by putting it on
    the diagonal entry :math:`R_{ii}` if :math:`s = 2\alpha_i`, otherwise spreading it evenly
    over the pairs :math:`(i, j)` with :math:`\alpha_i + \alpha_j = s` (:math:`R` symmetric);
    a nonzero :math:`r_s` with no pair at all cannot be absorbed and fails the check. Then
    target :math:`= z^\top (Q + R) z` holds exactly, and target is SOS if :math:`Q + R \succ 0`,
    which is decided exactly (rational elimination) for bases up to ``exact_limit``
    (:data:`EXACT_LIMIT`; None: always); above that, numerically: :math:`M = Q + R` rounded
    to doubles must have a computed :math:`\lambda_{\min} > (8N + 1)\,\epsilon_{\rm mach}
    \|M\|_F`, which covers the rounding of :math:`M` and the backward error of LAPACK's
    symmetric eigensolver (Weyl's inequality).
    """
    size = len(gram.basis)
    q_float = (q_float + q_float.T) / 2.0
    q = _fraction_matrix(q_float)
    r_mat = [[Fraction(0)] * size for _ in range(size)]
    worst = Fraction(0)
    for s, plist in enumerate(gram.pairs):
        have = sum((q[i][j] for i, j in plist), Fraction(0))
        res = target[s] - have
        if not res:
            continue
        worst = max(worst, abs(res))
        if not plist:
            return _GramCheck(False, float(worst), math.inf, math.nan,
                              'residual on a monomial outside the Gram basis')
        if gram.diag[s] is not None:
            i = gram.diag[s]
            r_mat[i][i] += res
        else:
            share = res / len(plist)
            for i, j in plist:
                r_mat[i][j] += share
    bound = max(sum(abs(v) for v in row) for row in r_mat) if size else Fraction(0)
    min_eig = float(np.linalg.eigvalsh(q_float)[0]) if size else math.inf
    total = [[q[i][j] + r_mat[i][j] for j in range(size)] for i in range(size)]
    if exact_limit is None or size <= exact_limit:
        ok = is_positive_definite_exact(total)
        return _GramCheck(ok, float(worst), float(bound), min_eig,
                          'exact' if ok else 'Gram matrix not positive definite')
    # Rounding Q + R to doubles moves each entry by <= eps/2 relatively, and LAPACK's
    # eigenvalues are those of a matrix within c N eps |M| (backward stability).
    total_f = np.array([[float(v) for v in row] for row in total])
    rounding = (8.0 * size + 1.0) * np.finfo(float).eps * float(np.linalg.norm(total_f))
    ok = float(np.linalg.eigvalsh(total_f)[0]) > rounding
    return _GramCheck(ok, float(worst), float(bound), min_eig,
                      'numeric' if ok else 'Gram matrix eigenvalue below the rounding bound')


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
        checked numerically (and can be proved later by :meth:`prove_exact`).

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
    """

    def __init__(self, loop: PolynomialLoop, protocol: Protocol, *,
                 margin: float = GRAM_MARGIN, epsilon_V: float = EPSILON_V,
                 grid_points: int = 20000, grid_radius: float = 2.0,
                 exact_limit: int = EXACT_LIMIT) -> None:
        self.loop = loop
        self.protocol = protocol
        self.margin = float(margin)
        self.epsilon_V = float(epsilon_V)
        self.grid_points = int(grid_points)
        self.grid_radius = float(grid_radius)
        self.exact_limit = int(exact_limit)
        #: Name of the cvxpy solver (recorded in certificates).
        self.solver = 'CLARABEL'
        #: Wall time spent inside the solver (all solves, compile included) and solve count.
        self.solve_seconds = 0.0
        self.solves = 0
        self._compiled: dict[float, _Compiled] = {}
        self._grid_cache: list[dict[str, Any]] | None = None
        #: The rate the program is solved in (see the module's "Time scale").
        self.omega = _time_scale(loop)
        self._setup()

    # -- structure (exact, delta-independent) -------------------------------------------
    def _setup(self) -> None:
        loop = self.loop
        names = loop.variables
        nx, ne = len(loop.states), len(loop.errors)
        width = nx + ne
        self._width = width
        self._xe_names = (*loop.states, *loop.errors)

        self.G = loop.error_jacobian()
        g_float = np.array([[float(v) for v in row] for row in self.G], dtype=float)
        self._G_float = g_float.reshape(ne, ne)
        self._G_norm = float(np.linalg.norm(self._G_float, 2)) if ne else 0.0

        # The program's data in its time unit 1/omega (exact: omega is a power of two).
        rate = 1 / Fraction(self.omega)
        f_s = [fi * rate for fi in loop.f]
        g_s = [gi * rate for gi in loop.g]
        xs = [Polynomial.variable(names, n) for n in loop.states]
        es = [Polynomial.variable(names, n) for n in loop.errors]
        zero = Polynomial.constant(names, 0)
        ge_vec = [sum((es[j] * (self.G[i][j] * rate) for j in range(ne)), zero)
                  for i in range(ne)]

        # V's monomials (in the states) and, per monomial m_j, q_j = -<grad m_j, f>.
        self._v_monos = _monomials(nx, 2, loop.V_degree)
        q_polys = []
        for mono in self._v_monos:
            term = Polynomial(names, {(*mono, *([0] * (len(names) - nx))): Fraction(1)})
            flow = (term.diff(n) * fi for n, fi in zip(loop.states, f_s, strict=True))
            q_polys.append(-sum(flow, zero))
        pieces = {
            'xx': sum((x * x for x in xs), zero),
            'ee': sum((e * e for e in es), zero),
            'gg': sum((gi * gi for gi in g_s), zero),
            'ge': sum((gi * gei for gi, gei in zip(g_s, ge_vec, strict=True)), zero),
            'GG': sum((gei * gei for gei in ge_vec), zero),
        }
        split_q = [_split(q, width) for q in q_polys]
        split_p = {key: _split(poly, width) for key, poly in pieces.items()}

        # Parameter monomials occurring in p, their ranges, and the vertices of their box.
        box = list(loop.parameters.values())
        thetas = sorted({t for s in (*split_q, *split_p.values()) for t in s if any(t)})
        ranges = [_monomial_interval(t, box) for t in thetas]
        ends = [sorted({lo, hi}) for lo, hi in ranges]
        count = math.prod(len(e) for e in ends)
        if count > MAX_VERTICES:
            raise ModelError(f'{loop.source}: the SOS program needs {count} parameter vertices '
                             f'(> {MAX_VERTICES}): too many uncertain parameter monomials')
        self._thetas = thetas
        self.theta_ranges = ranges
        self._vertices = [dict(zip(thetas, combo, strict=True))
                          for combo in itertools.product(*ends)]

        def at(split: dict[Monomial, Reduced], vertex: dict[Monomial, Fraction]) -> Reduced:
            out: Reduced = {}
            for theta, reduced in split.items():
                value = vertex[theta] if any(theta) else Fraction(1)
                for m, c in reduced.items():
                    out[m] = out.get(m, Fraction(0)) + c * value
            return out

        support: set[Monomial] = set()
        for s in (*split_q, *split_p.values()):
            for reduced in s.values():
                support.update(reduced)
        self._basis = _newton_basis(support, width)
        if len(self._basis) > MAX_BASIS:
            raise ModelError(f'{loop.source}: the SOS Gram basis has {len(self._basis)} '
                             f'monomials (> {MAX_BASIS}): lower V_degree or the degrees of f, g')
        self._gram = _Gram.build(self._basis, support)
        gram = self._gram

        # Exact coefficient vectors per vertex (over gram.monos); without parameters there
        # is one vertex, the empty one.
        vertices = self._vertices
        self._xx = gram.vector(at(split_p['xx'], vertices[0]))
        self._ee = gram.vector(at(split_p['ee'], vertices[0]))
        self._GG = gram.vector(at(split_p['GG'], vertices[0]))
        self._q = [[gram.vector(at(s, v)) for s in split_q] for v in vertices]
        self._gg = [gram.vector(at(split_p['gg'], v)) for v in vertices]
        self._ge = [gram.vector(at(split_p['ge'], v)) for v in vertices]

        # V - eps |x|^2 = z_x^T Q_V z_x with z_x all state monomials of degree 1..V_degree/2.
        self._v_basis = _monomials(nx, 1, loop.V_degree // 2)
        self._gram_v = _Gram.build(self._v_basis, set(self._v_monos))
        index = {m: r for r, m in enumerate(self._gram_v.monos)}
        self._v_select = np.zeros((len(self._gram_v.monos), len(self._v_monos)))
        for j, m in enumerate(self._v_monos):
            self._v_select[index[m], j] = 1.0
        self._v_xx = [Fraction(0)] * len(self._gram_v.monos)
        for i in range(nx):
            mono = tuple(2 if j == i else 0 for j in range(nx))
            self._v_xx[index[mono]] = Fraction(1)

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
        return tuple(_mono_text(m, self._xe_names) for m in self._basis)

    @property
    def vertices(self) -> tuple[dict[str, float], ...]:
        """Vertices of the box of parameter monomials (monomial text -> value)."""
        names = tuple(self.loop.parameters)
        return tuple({_mono_text(t, names): float(v) for t, v in vertex.items() if any(t)}
                     for vertex in self._vertices)

    @property
    def V_monomials(self) -> tuple[str, ...]:
        """The monomials of :math:`V` (degrees 2..``V_degree`` in the states)."""
        return tuple(_mono_text(m, self.loop.states) for m in self._v_monos)

    def L(self, k: float) -> float:
        r""":math:`L_k = (1-k) M_W \|G\|_2 / \underline\alpha_W` of eq. ``eq_h``, rounded up.

        The float spectral norm is raised by ``L_INFLATION`` (as for the LMI path) so that
        rounding can only make the reported MATI smaller (eq. ``eq_bound`` decreases in L).
        """
        return ((1.0 - k) * self.protocol.M_W * self._G_norm / self.protocol.alpha_W
                * (1.0 + L_INFLATION))

    # -- compile per delta ------------------------------------------------------------------
    def _compile(self, delta: float) -> _Compiled:
        # delta in the program's time unit.
        p = self.protocol
        m2, a2, d2 = p.M_W ** 2, p.alpha_W ** 2, delta ** 2
        gram = self._gram
        size = len(gram.basis)
        to_coef = gram.matrix()
        xx = np.array([float(v) for v in self._xx])
        ee = np.array([float(v) for v in self._ee])
        gg_kk = np.array([float(v) for v in self._GG])

        gamma2 = cp.Variable(name='gamma2')
        v_coef = cp.Variable(len(self._v_monos), name='V')
        s1 = cp.Parameter(name='one_minus_k')
        s2 = cp.Parameter(name='one_minus_k_sq')
        constraints = [gamma2 >= d2]
        grams = []
        eye = np.eye(size)
        for vi in range(len(self._vertices)):
            q_mat = np.array([[float(v) for v in col] for col in self._q[vi]]).T
            gg = np.array([float(v) for v in self._gg[vi]])
            ge = np.array([float(v) for v in self._ge[vi]])
            c0 = -d2 * xx - d2 * a2 * ee - m2 * gg
            gram_q = cp.Variable((size, size), symmetric=True, name=f'Q{vi}')
            grams.append(gram_q)
            lhs = (q_mat @ v_coef + (a2 * ee) * gamma2 + c0 + s1 * (2.0 * m2 * ge)
                   + s2 * (-m2 * gg_kk))
            constraints += [gram_q >> self.margin * eye,
                            to_coef @ cp.vec(gram_q, order='F') == lhs]
        size_v = len(self._gram_v.basis)
        gram_v = cp.Variable((size_v, size_v), symmetric=True, name='QV')
        v_xx = np.array([float(v) for v in self._v_xx])
        constraints += [gram_v >> self.margin * np.eye(size_v),
                        self._gram_v.matrix() @ cp.vec(gram_v, order='F')
                        == self._v_select @ v_coef - self.epsilon_V * v_xx]
        problem = cp.Problem(cp.Minimize(gamma2), constraints)
        if not problem.is_dpp():
            raise RuntimeError('internal error: the SOS program is not DPP')
        return _Compiled(problem, gamma2, v_coef, s1, s2, grams, gram_v)

    # -- exact coefficients ---------------------------------------------------------------
    def _target(self, vi: int, coef: Sequence[Fraction], gamma2: Fraction, delta: Fraction,
                s: Fraction) -> list[Fraction]:
        """Exact coefficients of p at vertex ``vi`` with rigorous bounds on M_W and alpha_W
        (all in the program's time unit)."""
        p = self.protocol
        m2 = Fraction(p.M_W) ** 2 * (1 + _CONSTANT_SLACK)
        a2 = Fraction(p.alpha_W) ** 2 * (1 - _CONSTANT_SLACK)
        d2 = delta * delta
        out = []
        q_rows = self._q[vi]
        for r in range(len(self._gram.monos)):
            value = sum((c * q[r] for c, q in zip(coef, q_rows, strict=True)), Fraction(0))
            value += (gamma2 - d2) * a2 * self._ee[r] - d2 * self._xx[r]
            value -= m2 * (self._gg[vi][r] - 2 * s * self._ge[vi][r] + s * s * self._GG[r])
            out.append(value)
        return out

    def V_polynomial(self, coef: Sequence[float]) -> Polynomial:
        """The storage function with coefficients ``coef`` over the loop variables.

        Each coefficient is the exact decimal of the double's shortest repr (what the text
        and JSON forms show).
        """
        names = self.loop.variables
        pad = (0,) * (len(names) - len(self.loop.states))
        return Polynomial(names, {(*m, *pad): Fraction(repr(float(c)))
                                  for m, c in zip(self._v_monos, coef, strict=True)})

    # -- grid check -------------------------------------------------------------------------
    def grid_check(self, k: float, delta: float, gamma: float, V: Polynomial) -> dict[str, Any]:
        r"""Evaluate eq. ``eq_V_bound`` on two dense grids of :math:`(x, e, d)`.

        The inequality :math:`\langle\nabla V, f\rangle \le -\delta^2\|x\|^2 - \delta^2 W^2 -
        H_k^2 + \gamma^2 W^2` is evaluated in floating point at the actual parameter values
        (not the vertices), with :math:`H_k = M_W\|g - (1-k)Ge\|` from :math:`g` itself and
        :math:`W = \underline\alpha_W\|e\|` (the worst :math:`W` for :math:`\gamma \ge \delta`;
        :math:`W = \|e\|` for TOD and sampled data). This path shares no code with the Gram
        matrices and the coefficient matching. A point is a violation if the margin is below
        ``-1e-9`` times the sum of the magnitudes of the terms; :math:`V \ge \epsilon_V \|x\|^2`
        is checked on the same points.

        Returns
        -------
        dict
            ``points``, ``violations``, ``min_margin`` (the smallest rhs - lhs),
            ``min_normalized`` (of margin / (|x|^2 + |e|^2)), ``V_violations``.
        """
        p = self.protocol
        dV = [V.diff(n) for n in self.loop.states]
        totals = {'points': 0, 'violations': 0, 'min_margin': math.inf,
                  'min_normalized': math.inf, 'V_violations': 0}
        for grid in self._grids():
            values, xs, es, fs, gs = (grid[key] for key in ('values', 'x', 'e', 'f', 'g'))
            grad = np.array([d.evaluate_array(values) for d in dV])
            lhs = np.sum(grad * fs, axis=0)
            h = gs - (1.0 - k) * (self._G_float @ es)
            h2 = p.M_W ** 2 * np.sum(h * h, axis=0)
            x2 = np.sum(xs * xs, axis=0)
            w2 = p.alpha_W ** 2 * np.sum(es * es, axis=0)
            rhs = -delta ** 2 * x2 - delta ** 2 * w2 - h2 + gamma ** 2 * w2
            margin = rhs - lhs
            scale = np.abs(lhs) + delta ** 2 * (x2 + w2) + h2 + gamma ** 2 * w2
            norm2 = x2 + np.sum(es * es, axis=0)
            nonzero = norm2 > 0
            v_raw = V.evaluate_array(values)
            v_val = v_raw - self.epsilon_V * x2
            totals['points'] += int(margin.size)
            totals['violations'] += int(np.count_nonzero(margin < -_GRID_TOL * scale))
            totals['min_margin'] = min(totals['min_margin'], float(margin.min()))
            totals['min_normalized'] = min(totals['min_normalized'],
                                           float((margin[nonzero] / norm2[nonzero]).min()))
            v_scale = np.abs(v_raw) + self.epsilon_V * x2
            totals['V_violations'] += int(np.count_nonzero(v_val < -_GRID_TOL * v_scale))
        totals['radius'] = self.grid_radius
        return totals

    def _grids(self) -> list[dict[str, Any]]:
        """The two grids with f and g evaluated on them (they do not depend on k, V, gamma)."""
        if self._grid_cache is not None:
            return self._grid_cache
        loop = self.loop
        nxe = len(self._xe_names)
        par_axes = [np.array([float(lo)]) if lo == hi else np.linspace(float(lo), float(hi), 7)
                    for lo, hi in loop.parameters.values()]
        par_count = math.prod(len(a) for a in par_axes)
        per_axis = max(5, int((self.grid_points / par_count) ** (1.0 / nxe)))
        per_axis += 1 - per_axis % 2   # odd: 0 is on the grid
        grids = []
        for radius in (self.grid_radius, self.grid_radius / 50.0):
            axes = [np.linspace(-radius, radius, per_axis)] * nxe + par_axes
            mesh = np.meshgrid(*axes, indexing='ij')
            values = {n: a.ravel() for n, a in zip(loop.variables, mesh, strict=True)}
            grids.append({
                'values': values,
                'x': np.array([values[n] for n in loop.states]),
                'e': np.array([values[n] for n in loop.errors]),
                'f': np.array([fi.evaluate_array(values) for fi in loop.f]),
                'g': np.array([gi.evaluate_array(values) for gi in loop.g]),
            })
        self._grid_cache = grids
        return grids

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
        start = time.perf_counter()
        try:
            with warnings.catch_warnings():
                # optimal_inaccurate is only a warning in cvxpy; the status is handled here
                # and every answer goes through the verification anyway.
                warnings.simplefilter('ignore')
                compiled.problem.solve(solver=cp.CLARABEL)
            status = compiled.problem.status
        except cp.error.SolverError as exc:
            return KPoint(k, 0.0, None, L, 'solver_error', 'failed',
                          {'reason': f'solver error: {exc}'})
        finally:
            self.solve_seconds += time.perf_counter() - start
            self.solves += 1
        if status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) or compiled.gamma2.value is None:
            return KPoint(k, 0.0, None, L, str(status), 'failed',
                          {'reason': f'SOS program {status} for k={k}, delta={delta}'})
        values = [compiled.gamma2.value, compiled.v_coef.value, compiled.gram_v.value,
                  *(g.value for g in compiled.grams)]
        if any(v is None or not np.all(np.isfinite(v)) for v in values):
            return KPoint(k, 0.0, None, L, str(status), 'failed',
                          {'reason': f'SOS program {status} without finite values'})
        gamma_solver = math.sqrt(max(float(compiled.gamma2.value), 0.0))
        return self._point(k, delta, str(status), np.asarray(compiled.v_coef.value, dtype=float),
                           [np.asarray(g.value, dtype=float) for g in compiled.grams],
                           np.asarray(compiled.gram_v.value, dtype=float), gamma_solver,
                           INFLATIONS)

    def prove_exact(self, point: KPoint, delta: float) -> KPoint:
        """Return ``point`` proved in exact arithmetic if it is only ``'numeric'``.

        :meth:`solve` already proves exactly when the Gram basis has at most
        :data:`EXACT_LIMIT` monomials; for larger ones this repeats the check of
        :func:`recheck_point` with the exact test forced (slow, but a proof).
        """
        if point.verified != 'numeric':
            return point
        return _recheck(self, point, delta, force_exact=True)

    def _point(self, k: float, delta: float, status: str, coef_f: np.ndarray,
               grams: Sequence[np.ndarray], gram_v: np.ndarray, gamma_solver: float,
               inflations: Sequence[float], force_exact: bool = False) -> KPoint:
        """Verify a candidate (V, Gram matrices, gamma) and build its KPoint.

        ``delta`` is in the loop's time unit; ``coef_f``, the Gram matrices and
        ``gamma_solver`` are the program's, in its unit (:attr:`omega`).
        """
        exact_limit = None if force_exact else self.exact_limit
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
        nvert = len(self._vertices)
        if len(grams) != nvert or any(np.shape(g) != (len(self._basis),) * 2 for g in grams) \
                or np.shape(gram_v) != (len(self._v_basis),) * 2:
            raise ValueError('Gram matrices do not fit the program')

        # V - eps |x|^2 does not depend on gamma: check it once.
        eps_v = Fraction(self.epsilon_V)
        v_target = [sum((Fraction(self._v_select[r, j]) * coef[j]
                         for j in range(len(coef))), Fraction(0)) - eps_v * self._v_xx[r]
                    for r in range(len(self._gram_v.monos))]
        v_check = _check_gram(self._gram_v, v_target, gram_v, exact_limit)
        # The solver's own coefficient mismatch (at its gamma, before any inflation).
        g2_solver = Fraction(gamma_solver) ** 2
        solver_residual = max(
            (float(abs(t - sum((Fraction(float(grams[vi][i, j])) for i, j in plist),
                               Fraction(0))))
             for vi in range(nvert)
             for t, plist in zip(self._target(vi, coef, g2_solver, delta_q, s),
                                 self._gram.pairs, strict=True)), default=0.0)

        checks: list[_GramCheck] = []
        gamma_c, eta = math.nan, math.nan
        passed = False
        if v_check.ok:
            for eta in inflations:
                gamma_c = max(gamma_solver, delta / omega) * (1.0 + eta)
                gamma2_q = Fraction(gamma_c) ** 2
                if gamma2_q < delta_q * delta_q:   # the derivation assumes gamma >= delta
                    continue
                checks = [_check_gram(self._gram, self._target(vi, coef, gamma2_q, delta_q, s),
                                      grams[vi], exact_limit) for vi in range(nvert)]
                if all(c.ok for c in checks):
                    passed = True
                    break
        # Back to the loop's unit; the grid check runs there, on f and g as given.
        gamma_c, gamma_solver = gamma_c * omega, gamma_solver * omega
        grid = self.grid_check(k, delta, gamma_c if passed else gamma_solver, V)
        methods = {c.method for c in (*checks, v_check)}
        if passed and grid['violations'] == 0 and grid['V_violations'] == 0:
            verified = 'exact' if methods == {'exact'} else 'numeric'
            mati = mati_bound(gamma_c, L, self.protocol.lam)
            gamma_out = gamma_c
        else:
            verified, mati, gamma_out = 'failed', 0.0, gamma_solver
        names = tuple(self.loop.parameters)
        certificate = {
            'V': _display(V),
            'V_exact': V.text(),
            'V_coefficients': {_mono_text(m, self.loop.states): float(c)
                               for m, c in zip(self._v_monos, coef_out, strict=True)},
            'epsilon_V': self.epsilon_V,
            'time_scale': omega,
            'gamma_solver': gamma_solver,
            'gamma_checked': gamma_c if passed else None,
            'inflation': eta if passed else None,
            'G': [[float(v) for v in row] for row in self.G],
            'gram': {
                'basis': list(self.basis),
                'vertices': [{_mono_text(t, names): float(v) for t, v in vx.items() if any(t)}
                             for vx in self._vertices],
                'Q': [np.asarray(g, dtype=float).tolist() for g in grams],
                'V_basis': [_mono_text(m, self.loop.states) for m in self._v_basis],
                'Q_V': np.asarray(gram_v, dtype=float).tolist(),
                'margin': self.margin,
                'min_eigenvalue': min([c.min_eig for c in checks] + [v_check.min_eig]),
            },
            'solver_residual': solver_residual,
            'residual': max([c.residual for c in checks] + [v_check.residual]),
            'residual_bound': max([c.bound for c in checks] + [v_check.bound]),
            'proof': sorted(methods),
            'grid_check': grid,
        }
        return KPoint(k, mati, gamma_out, L, status, verified, _finite(certificate))


def _display(V: Polynomial) -> str:
    """V with 6 significant digits, without terms below 1e-9 of the largest (solver noise)."""
    top = max((abs(c) for c in V.terms.values()), default=Fraction(0))
    kept = {m: c for m, c in V.terms.items() if abs(c) > top * Fraction(1, 10 ** 9)}
    return Polynomial(V.variables, kept).text(digits=6)


def _finite(obj: Any) -> Any:
    """Replace non-finite floats by None so that the certificate is strict JSON."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {key: _finite(v) for key, v in obj.items()}
    if isinstance(obj, list):
        return [_finite(v) for v in obj]
    return obj


def _recheck(program: SosProgram, point: KPoint, delta: float,
             force_exact: bool = False) -> KPoint:
    failed = replace(point, verified='failed', mati_s=0.0)
    cert = point.certificate
    try:
        gram = cert['gram']
        coefficients = cert['V_coefficients']
        if list(gram['basis']) != list(program.basis) \
                or sorted(coefficients) != sorted(program.V_monomials):
            return failed
        stored = [dict(v) for v in gram['vertices']]
        if stored != [dict(v) for v in program.vertices]:
            return failed
        if float(cert.get('time_scale', 1.0)) != program.omega:
            return failed      # Gram matrices of another time unit
        omega = program.omega
        coef_f = np.array([float(coefficients[m]) for m in program.V_monomials]) / omega
        grams = [np.array(q, dtype=float) for q in gram['Q']]
        gram_v = np.array(gram['Q_V'], dtype=float)
        gamma = float(cert['gamma_checked']) / omega
        fresh = program._point(point.k, delta, point.status, coef_f, grams, gram_v, gamma,
                               (0.0,), force_exact)
    except (TypeError, KeyError, ValueError, IndexError):
        return failed
    if not fresh.ok:
        return failed
    # Keep the solver's record (gamma before inflation) from the original certificate.
    certificate = dict(fresh.certificate, gamma_solver=cert.get('gamma_solver'),
                       inflation=cert.get('inflation'))
    return replace(fresh, certificate=certificate)


def recheck_point(loop: PolynomialLoop, protocol: Protocol, point: KPoint | None,
                  delta: float) -> KPoint | None:
    """Check a stored SOS point again from its certificate alone (e.g. loaded from JSON).

    The program's structure (Gram basis, parameter vertices, V's monomials) is rebuilt from
    ``loop`` and must match the stored one; then the stored V, Gram matrices and checked
    gamma go through the same verification as in :meth:`SosProgram.solve` (no inflation, no
    solver). ``mati_s`` and ``L`` are recomputed.

    Returns
    -------
    KPoint or None
        ``point`` itself if it is None or not a checked point; otherwise the rechecked point,
        with ``verified='failed'`` and ``mati_s=0`` if anything does not match or hold.
    """
    if point is None or not point.ok:
        return point
    if not isinstance(point.certificate, dict):
        return replace(point, verified='failed', mati_s=0.0)
    return _recheck(SosProgram(loop, protocol), point, delta)


def _time_scale(loop: PolynomialLoop) -> float:
    """The power of two nearest to the spectral norm of the Jacobian of (f, g) with respect to
    (x, e) at the origin (parameters at the centre of their box); 1 if it is zero."""
    at = {n: 0 for n in (*loop.states, *loop.errors)}
    at.update(loop.parameter_midpoint())
    rows = [[float(fi.diff(n).evaluate(at)) for n in (*loop.states, *loop.errors)]
            for fi in (*loop.f, *loop.g)]
    jac = np.array(rows, dtype=float)
    return power_of_two_near(float(np.linalg.norm(jac, 2)) if jac.size else 0.0)
