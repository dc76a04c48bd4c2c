r"""Monomial-basis bookkeeping of the SOS program (plain Python, exact, delta-independent).

Everything here depends only on the loop and the program's time unit, never on
:math:`\delta`, :math:`k` or a solver: the monomials of :math:`V`, the parameter monomials
:math:`\theta` with the vertices of their box (interval arithmetic), the Gram basis
:math:`z` by the Newton polytope of the structural support of :math:`p` (eq. ``eq_poly``),
and the exact coefficient vectors of each piece of :math:`p` at each vertex.
:func:`build_structure` collects them in a :class:`SosStructure`, which
:class:`mati_monitor.certify.sos.SosProgram` compiles and verifies against.
"""

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from fractions import Fraction

import numpy as np
import scipy.optimize
import scipy.sparse

from mati_monitor.certify._exact import power_of_two_near
from mati_monitor.certify._polynomial import Polynomial
from mati_monitor.certify._polynomial_loop import PolynomialLoop
from mati_monitor.errors import ModelError

__all__ = ['Monomial', 'Reduced', 'Gram', 'SosStructure', 'build_structure', 'monomials',
           'mono_text', 'newton_basis', 'monomial_interval', 'sos_time_scale', 'MAX_VERTICES',
           'MAX_BASIS']

#: Largest number of vertices of the box of parameter monomials.
MAX_VERTICES = 64
#: Largest Gram basis (monomials in x and e) of the program.
MAX_BASIS = 60

Monomial = tuple[int, ...]
Reduced = dict[Monomial, Fraction]


def _add(a: Monomial, b: Monomial) -> Monomial:
    return tuple(i + j for i, j in zip(a, b, strict=True))


def monomials(nvars: int, lo: int, hi: int) -> list[Monomial]:
    """All exponent tuples in ``nvars`` variables of total degree ``lo..hi``."""
    out = []
    for deg in range(lo, hi + 1):
        for combo in itertools.combinations_with_replacement(range(nvars), deg):
            mono = [0] * nvars
            for i in combo:
                mono[i] += 1
            out.append(tuple(mono))
    return out


def mono_text(mono: Monomial, names: Sequence[str]) -> str:
    parts = [n if a == 1 else f'{n}**{a}' for n, a in zip(names, mono, strict=True) if a]
    return '*'.join(parts) or '1'


def split_by_parameters(poly: Polynomial, width: int) -> dict[Monomial, Reduced]:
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


def monomial_interval(theta: Monomial, box: Sequence[tuple[Fraction, Fraction]]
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


def newton_basis(support: set[Monomial], nvars: int) -> list[Monomial]:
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
    candidates = [m for m in monomials(nvars, lo, hi)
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
class Gram:
    """A Gram basis and the map from a Gram matrix to polynomial coefficients."""

    basis: tuple[Monomial, ...]
    monos: tuple[Monomial, ...]          # coefficient order: support plus all pair sums
    pairs: tuple[tuple[tuple[int, int], ...], ...]   # per coefficient: ordered (i, j) pairs
    diag: tuple[int | None, ...]          # per coefficient: i with 2 basis[i] = mono, if any

    @staticmethod
    def build(basis: Sequence[Monomial], support: set[Monomial]) -> 'Gram':
        sums: dict[Monomial, list[tuple[int, int]]] = {}
        for i, a in enumerate(basis):
            for j, b in enumerate(basis):
                sums.setdefault(_add(a, b), []).append((i, j))
        monos = tuple(sorted(set(sums) | set(support),
                             key=lambda m: (sum(m), tuple(-a for a in m))))
        pairs = tuple(tuple(sums.get(m, ())) for m in monos)
        diag = tuple(next((i for i, j in p if i == j), None) for p in pairs)
        return Gram(tuple(basis), monos, pairs, diag)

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


@dataclass(frozen=True)
class SosStructure:
    r"""The exact, :math:`\delta`-independent structure of the SOS program of one loop.

    Coefficient vectors are over ``gram.monos`` and in the program's time unit
    :math:`1/\omega` (see :mod:`mati_monitor.certify.sos._program`, "Time scale").

    Attributes
    ----------
    xe_names : tuple of str
        States then errors: the variables of the Gram basis.
    G : tuple of tuple of Fraction
        :math:`G = \partial g/\partial e` at the origin (loop's unit), exactly.
    G_float : numpy.ndarray
        ``G`` as an (n_e, n_e) float array.
    G_norm : float
        Spectral norm of ``G_float``.
    v_monos : list of Monomial
        Monomials of :math:`V` (degrees 2..``V_degree`` in the states).
    theta_ranges : list of (Fraction, Fraction)
        Exact range of each parameter monomial occurring in :math:`p`.
    vertices : list of dict
        Vertices of the box of parameter monomials (theta -> value); one empty vertex when
        there are no parameters.
    basis : list of Monomial
        The Gram basis :math:`z` (:func:`newton_basis`).
    gram : Gram
        Its map from Gram matrices to coefficients.
    xx, ee, GG : list of Fraction
        Coefficients of :math:`\|x\|^2`, :math:`\|e\|^2`, :math:`\|Ge\|^2`.
    q : list of list of list of Fraction
        Per vertex, per monomial :math:`m_j` of :math:`V`: :math:`-\langle\nabla m_j, f\rangle`.
    gg, ge : list of list of Fraction
        Per vertex: :math:`\|g\|^2` and :math:`\langle g, Ge\rangle`.
    v_basis : list of Monomial
        Basis :math:`z_x` of :math:`V - \epsilon_V\|x\|^2 = z_x^\top Q_V z_x`.
    gram_v : Gram
        Its coefficient map.
    v_select : numpy.ndarray
        Maps V's coefficients onto ``gram_v.monos``.
    v_xx : list of Fraction
        :math:`\|x\|^2` over ``gram_v.monos``.
    """

    xe_names: tuple[str, ...]
    G: tuple[tuple[Fraction, ...], ...]
    G_float: np.ndarray
    G_norm: float
    v_monos: list[Monomial]
    theta_ranges: list[tuple[Fraction, Fraction]]
    vertices: list[dict[Monomial, Fraction]]
    basis: list[Monomial]
    gram: 'Gram'
    xx: list[Fraction]
    ee: list[Fraction]
    GG: list[Fraction]
    q: list[list[list[Fraction]]]
    gg: list[list[Fraction]]
    ge: list[list[Fraction]]
    v_basis: list[Monomial]
    gram_v: 'Gram'
    v_select: np.ndarray
    v_xx: list[Fraction]


def build_structure(loop: PolynomialLoop, omega: float) -> SosStructure:
    """Build the program's structure for ``loop`` solved in the time unit ``1/omega``.

    Raises
    ------
    ModelError
        If the box of parameter monomials has more than :data:`MAX_VERTICES` vertices or the
        Gram basis more than :data:`MAX_BASIS` monomials.
    """
    names = loop.variables
    nx, ne = len(loop.states), len(loop.errors)
    width = nx + ne
    xe_names = (*loop.states, *loop.errors)

    G = loop.error_jacobian()
    g_float = np.array([[float(v) for v in row] for row in G], dtype=float)
    g_float = g_float.reshape(ne, ne)
    g_norm = float(np.linalg.norm(g_float, 2)) if ne else 0.0

    # The program's data in its time unit 1/omega (exact: omega is a power of two).
    rate = 1 / Fraction(omega)
    f_s = [fi * rate for fi in loop.f]
    g_s = [gi * rate for gi in loop.g]
    xs = [Polynomial.variable(names, n) for n in loop.states]
    es = [Polynomial.variable(names, n) for n in loop.errors]
    zero = Polynomial.constant(names, 0)
    ge_vec = [sum((es[j] * (G[i][j] * rate) for j in range(ne)), zero)
              for i in range(ne)]

    # V's monomials (in the states) and, per monomial m_j, q_j = -<grad m_j, f>.
    v_monos = monomials(nx, 2, loop.V_degree)
    q_polys = []
    for mono in v_monos:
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
    split_q = [split_by_parameters(q, width) for q in q_polys]
    split_p = {key: split_by_parameters(poly, width) for key, poly in pieces.items()}

    # Parameter monomials occurring in p, their ranges, and the vertices of their box.
    box = list(loop.parameters.values())
    thetas = sorted({t for s in (*split_q, *split_p.values()) for t in s if any(t)})
    ranges = [monomial_interval(t, box) for t in thetas]
    ends = [sorted({lo, hi}) for lo, hi in ranges]
    count = math.prod(len(e) for e in ends)
    if count > MAX_VERTICES:
        raise ModelError(f'{loop.source}: the SOS program needs {count} parameter vertices '
                         f'(> {MAX_VERTICES}): too many uncertain parameter monomials')
    vertices = [dict(zip(thetas, combo, strict=True))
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
    basis = newton_basis(support, width)
    if len(basis) > MAX_BASIS:
        raise ModelError(f'{loop.source}: the SOS Gram basis has {len(basis)} '
                         f'monomials (> {MAX_BASIS}): lower V_degree or the degrees of f, g')
    gram = Gram.build(basis, support)

    # Exact coefficient vectors per vertex (over gram.monos); without parameters there
    # is one vertex, the empty one.
    xx = gram.vector(at(split_p['xx'], vertices[0]))
    ee = gram.vector(at(split_p['ee'], vertices[0]))
    GG = gram.vector(at(split_p['GG'], vertices[0]))
    q = [[gram.vector(at(s, v)) for s in split_q] for v in vertices]
    gg = [gram.vector(at(split_p['gg'], v)) for v in vertices]
    ge = [gram.vector(at(split_p['ge'], v)) for v in vertices]

    # V - eps |x|^2 = z_x^T Q_V z_x with z_x all state monomials of degree 1..V_degree/2.
    v_basis = monomials(nx, 1, loop.V_degree // 2)
    gram_v = Gram.build(v_basis, set(v_monos))
    index = {m: r for r, m in enumerate(gram_v.monos)}
    v_select = np.zeros((len(gram_v.monos), len(v_monos)))
    for j, m in enumerate(v_monos):
        v_select[index[m], j] = 1.0
    v_xx = [Fraction(0)] * len(gram_v.monos)
    for i in range(nx):
        mono = tuple(2 if j == i else 0 for j in range(nx))
        v_xx[index[mono]] = Fraction(1)

    return SosStructure(xe_names=xe_names, G=G, G_float=g_float, G_norm=g_norm,
                        v_monos=v_monos, theta_ranges=ranges, vertices=vertices, basis=basis,
                        gram=gram, xx=xx, ee=ee, GG=GG, q=q, gg=gg, ge=ge, v_basis=v_basis,
                        gram_v=gram_v, v_select=v_select, v_xx=v_xx)


def sos_time_scale(loop: PolynomialLoop) -> float:
    """The power of two nearest to the spectral norm of the Jacobian of (f, g) with respect to
    (x, e) at the origin (parameters at the centre of their box); 1 if it is zero."""
    at = {n: 0 for n in (*loop.states, *loop.errors)}
    at.update(loop.parameter_midpoint())
    rows = [[float(fi.diff(n).evaluate(at)) for n in (*loop.states, *loop.errors)]
            for fi in (*loop.f, *loop.g)]
    jac = np.array(rows, dtype=float)
    return power_of_two_near(float(np.linalg.norm(jac, 2)) if jac.size else 0.0)
