r"""The matrix families of the discrete certificate and their between-grid-point bounds.

A *family* is a map from an interval (and, with delays, a delay) to the matrix of one
transmission along each *edge* of its protocol automaton, together with the Lyapunov condition
on it and a bound on how much that condition can change inside a cell of parameters. Every
family has ``states`` (the number of P matrices) and ``edges`` (one condition each, with the P
indices ``cur`` and ``nxt``); sampled data has one state and one edge.
:mod:`mati_monitor.certify.discrete._proof` solves the conditions at the corners of the cells
and proves them on the whole cells with these bounds; it knows nothing about the loop.

Conditions (all in the program's time unit, see :mod:`mati_monitor.certify.discrete._problem`):

- :class:`SampledFamily` (one node, :math:`e = 0` after every transmission, Fujioka 2009):
  :math:`\Phi(h) = [I\;0]\,e^{\bar A h}[I;0] = I + h\Psi(h)` with
  :math:`\Psi(h) = \int_0^1 [I\;0]\bar A e^{\bar A h u}[I;0]\,du`, and
  :math:`Q(h) = (\Phi^\top P\Phi - P)/h = \Psi^\top P + P\Psi + h\Psi^\top P\Psi \prec 0`
  on :math:`[0, h_{\max}]` (:math:`Q(0) = A^\top P + PA`: no minimum interval).
- :class:`GraphFamily` (a protocol automaton of :mod:`mati_monitor.certify.discrete._graphs`):
  one condition per edge :math:`k = (c, S, c')`, :math:`M_k(h) = J_S e^{\bar A h}` and
  :math:`M_k^\top P_{c'} M_k - P_c \prec 0` on :math:`[h_{\min}, h_{\max}]`, one :math:`P_c`
  per state; :class:`RoundRobinFamily` is its cycle graph (Donkers et al. 2011: one
  :math:`P_i` per position :math:`i` of the round-robin order :math:`o`, edge
  :math:`i \to i + 1` sending :math:`o_i`).
- :class:`DelayFamily` (sampled data with a delay :math:`d \le \min(h, d_{\max})`): on
  :math:`\zeta = (x_k, \hat y_{k-1})` the flow is
  :math:`G = \begin{bmatrix} A - EY & E \\ 0 & 0\end{bmatrix}`, and
  :math:`M(h, d) = e^{G(h-d)}\,(W e^{G d} + R)` with :math:`W = \mathrm{diag}(I, 0)` (keep
  :math:`x`, forget the old held value) and :math:`R = [0\;0; Y\;0]` (the new held value
  :math:`Y x_k`, sampled at :math:`t_k`); :math:`M^\top P M - P \prec 0` on the region.

Between corners (the proof)
---------------------------
:math:`\lambda_{\max}` is convex, and the multilinear interpolant of the corner values is a
convex combination of them, so on a cell
:math:`\lambda_{\max}(f(p)) \le \max_{\text{corners}} \lambda_{\max}(f) + \sum_i
\tfrac{w_i^2}{8}\sup_{\text{cell}}\|\partial_i^2 f\|` (interpolation error of a
:math:`C^2` function, one direction after the other; :math:`w_i` the cell's widths). The
second derivatives are bounded from :math:`\|X Z^k\|` and :math:`\sup\|e^{Zt}\|`
(:mod:`mati_monitor.certify.discrete._expm_bounds`); e.g. for a map :math:`M`,
:math:`\|\partial^2(M^\top P M)\| \le \|P\|(2\,m_2 m_0 + 2\,m_1^2)` with
:math:`m_k \ge \sup\|\partial^k M\|`.

References
----------
.. [1] H. Fujioka, "Stability analysis of systems with aperiodic sample-and-hold devices",
   Automatica 45(3), 2009 / IEEE TAC 54(10), 2009.
.. [2] M. C. F. Donkers, W. P. M. H. Heemels, N. van de Wouw and L. Hetel, "Stability
   analysis of networked control systems using a switched linear systems approach",
   IEEE TAC 56(9), 2011.
"""

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm

from mati_monitor.certify.discrete._expm_bounds import (
    NORM_INFLATION,
    ExpNormTable,
    log_norm,
    norm_up,
    phi1,
)
from mati_monitor.certify.discrete._graphs import Graph, cycle_graph, single_node_graph

__all__ = ['Cell', 'delay_cells', 'delay_split', 'SampledFamily', 'GraphFamily',
           'RoundRobinFamily', 'DelayFamily', 'FLOAT_ALLOWANCE']

#: Float-error allowance of a recomputed condition, relative to the norms of its terms: the
#: products and the symmetric eigenvalue solver err by a few n * eps (n < 50, eps 2.2e-16,
#: i.e. < 1e-13), scipy's expm by a similar relative amount at the scaled norms met here.
FLOAT_ALLOWANCE = 1e-9


@dataclass(frozen=True)
class Cell:
    """A cell of parameters: interval ``[h0, h1]`` times ``[s0, s1]`` of the family's piece.

    ``s`` is the family's second parameter (the delay's share, see :class:`DelayFamily`);
    families without a delay use ``s0 = s1 = 0``.
    """

    piece: int
    h0: float
    h1: float
    s0: float = 0.0
    s1: float = 0.0

    def corners(self) -> tuple[tuple[int, float, float], ...]:
        """Return the distinct corners as ``(piece, h, s)``."""
        hs = (self.h0, self.h1)
        ss = (self.s0,) if self.s1 == self.s0 else (self.s0, self.s1)
        return tuple((self.piece, h, s) for h in hs for s in ss)

    def split(self, along_s: bool) -> tuple['Cell', 'Cell']:
        """Return the two halves (along ``s`` or along ``h``)."""
        if along_s:
            mid = 0.5 * (self.s0 + self.s1)
            return (Cell(self.piece, self.h0, self.h1, self.s0, mid),
                    Cell(self.piece, self.h0, self.h1, mid, self.s1))
        mid = 0.5 * (self.h0 + self.h1)
        return (Cell(self.piece, self.h0, mid, self.s0, self.s1),
                Cell(self.piece, mid, self.h1, self.s0, self.s1))


def delay_cells(d_max: float, h_lo: float, h_hi: float, count: int) -> list[Cell]:
    """About ``count`` cells covering a delay region, per piece, ``s`` in halves.

    The region ``h in [h_lo, h_hi]``, ``0 <= d <= min(h, d_max)`` is two pieces with
    ``s in [0, 1]``: piece 0 (``h <= d_max``) ``d = s h``, piece 1 (``h >= d_max``)
    ``d = s d_max`` (:func:`delay_split`); ``d_max = 0`` gives piece 1 with ``s = 0`` only.
    """
    out = []
    s_parts = ((0.0, 0.0),) if d_max == 0.0 else ((0.0, 0.5), (0.5, 1.0))
    spans = []
    if h_lo < d_max:
        spans.append((0, h_lo, min(d_max, h_hi)))
    if d_max < h_hi:
        spans.append((1, max(d_max, h_lo), h_hi))
    total = sum(b - a for _, a, b in spans)
    for piece, a, b in spans:
        parts = max(1, round(count * (b - a) / total))
        edges = np.linspace(a, b, parts + 1)
        for h0, h1 in zip(edges[:-1], edges[1:], strict=True):
            out.extend(Cell(piece, float(h0), float(h1), s0, s1) for s0, s1 in s_parts)
    return out


def delay_split(d_max: float, piece: int, h: float, s: float) -> tuple[float, float]:
    """``(d, h - d)`` of a delay piece's parameters ``(h, s)`` (:func:`delay_cells`)."""
    if piece == 0:
        return s * h, (1.0 - s) * h
    d = s * d_max
    return d, h - d


def _jump(p_next: np.ndarray, p_cur: np.ndarray, mat: np.ndarray) -> np.ndarray:
    out = mat.T @ p_next @ mat - p_cur
    return 0.5 * (out + out.T)


def _jump_expr(p_next, p_cur, mat: np.ndarray):
    out = mat.T @ p_next @ mat - p_cur
    return 0.5 * (out + out.T)


class _JumpFamily:
    """Common part of the families with a jump condition M' P_nxt M - P_cur < 0 per edge."""

    flow_form = False
    states = 1
    edges = single_node_graph().edges

    def weight(self, h: float) -> float:
        """Return the margin's scale at ``h`` (the jump condition is divided by h)."""
        return h

    def condition(self, ps: list[np.ndarray], edge: int, mat: np.ndarray,
                  h: float) -> np.ndarray:
        """Return the condition matrix of ``edge`` in numpy (symmetrised)."""
        e = self.edges[edge]
        return _jump(ps[e.nxt], ps[e.cur], mat)

    def condition_expr(self, ps: list, edge: int, mat: np.ndarray, h: float):
        """Return the condition as a cvxpy expression (affine in the P variables)."""
        e = self.edges[edge]
        return _jump_expr(ps[e.nxt], ps[e.cur], mat)

    def images(self, edge: int, mat: np.ndarray, h: float, basis: np.ndarray) -> dict:
        """Return the condition's images of a basis of symmetric matrices, per P index."""
        e = self.edges[edge]
        nxt_img = np.einsum('ki,bkl,lj->bij', mat, basis, mat)
        if e.nxt == e.cur:
            return {e.cur: nxt_img - basis}
        return {e.nxt: nxt_img, e.cur: -basis}

    def allowance(self, p_norms: list[float], edge: int, mat: np.ndarray, h: float) -> float:
        """Return the float-error allowance of the recomputed condition."""
        e = self.edges[edge]
        return FLOAT_ALLOWANCE * (p_norms[e.nxt] * norm_up(mat) ** 2 + p_norms[e.cur])


class SampledFamily:
    r"""One node, :math:`e` reset to 0 at each transmission: :math:`Q(h) \prec 0` on [0, H].

    Parameters
    ----------
    abar : numpy.ndarray
        :math:`\bar A = [A, E; C, F]` in the program's time unit.
    n_x : int
        Dimension of :math:`x`.
    h_top : float
        Largest interval that will be asked for (sizes the norm table).
    """

    flow_form = True
    states = 1
    edges = single_node_graph().edges

    def __init__(self, abar: np.ndarray, n_x: int, h_top: float) -> None:
        self.abar = abar
        self.n = n_x
        self.table = ExpNormTable(abar, h_top)
        power = np.eye(abar.shape[0])
        self._sel_norms = []
        for _ in range(3):
            power = power @ abar
            self._sel_norms.append(norm_up(power[:n_x, :]))   # ||X Abar^{k+1}||

    def weight(self, h: float) -> float:
        """Return 1: :math:`Q` is already divided by h."""
        return 1.0

    def cells(self, h_lo: float, h_hi: float, count: int) -> list[Cell]:
        """Return ``count`` equal cells covering ``[h_lo, h_hi]``."""
        edges = np.linspace(h_lo, h_hi, count + 1)
        return [Cell(0, float(a), float(b)) for a, b in zip(edges[:-1], edges[1:], strict=False)]

    def evaluate(self, edge: int, piece: int, h: float, s: float) -> np.ndarray:
        r"""Return :math:`\Psi(h) = [I\;0]\bar A\varphi_1(\bar A h)[I;0]`."""
        n = self.n
        return (self.abar[:n, :] @ phi1(self.abar * h))[:, :n]

    def condition(self, ps: list[np.ndarray], edge: int, psi: np.ndarray,
                  h: float) -> np.ndarray:
        """Return :math:`Q(h)` in numpy (symmetrised)."""
        p = ps[0]
        out = psi.T @ p + p @ psi + h * (psi.T @ p @ psi)
        return 0.5 * (out + out.T)

    def condition_expr(self, ps: list, edge: int, psi: np.ndarray, h: float):
        """Return :math:`Q(h)` as a cvxpy expression."""
        p = ps[0]
        out = psi.T @ p + p @ psi + h * (psi.T @ p @ psi)
        return 0.5 * (out + out.T)

    def images(self, edge: int, psi: np.ndarray, h: float, basis: np.ndarray) -> dict:
        """Return :math:`Q`'s images of a basis of symmetric matrices (one P)."""
        left = np.einsum('ki,bkj->bij', psi, basis)
        img = left + np.transpose(left, (0, 2, 1)) + h * np.einsum('bik,kj->bij', left, psi)
        return {0: img}

    def allowance(self, p_norms: list[float], edge: int, psi: np.ndarray, h: float) -> float:
        """Return the float-error allowance of the recomputed :math:`Q`."""
        g = norm_up(psi)
        return FLOAT_ALLOWANCE * p_norms[0] * (2.0 * g + h * g * g)

    def penalty(self, p_norms: list[float], edge: int, cell: Cell, ps=None) -> float:
        r"""Return :math:`\tfrac{w^2}{8}\sup\|Q''\|` on the cell.

        :math:`\Psi^{(k)}(h) = \int_0^1 u^k X\bar A^{k+1}e^{\bar A h u}du`, so
        :math:`\|\Psi^{(k)}\| \le \|X\bar A^{k+1}\|\sup\|e^{\bar A t}\|/(k+1)`, and
        :math:`Q'' = \Psi''^\top P + P\Psi'' + 2g' + h g''` with :math:`g = \Psi^\top P\Psi`.
        """
        e_sup = self.table.sup(cell.h1)
        psi0, psi1, psi2 = (self._sel_norms[k] * e_sup / (k + 1) for k in range(3))
        curv = p_norms[0] * (2.0 * psi2 + 4.0 * psi1 * psi0
                             + 2.0 * cell.h1 * (psi2 * psi0 + psi1 * psi1))
        return (cell.h1 - cell.h0) ** 2 / 8.0 * curv


class GraphFamily(_JumpFamily):
    r"""A protocol automaton: :math:`M_k(h) = J_{S_k} e^{\bar A h}`, one P per state.

    Parameters
    ----------
    abar : numpy.ndarray
        :math:`\bar A` in the program's time unit.
    n_x : int
        Dimension of :math:`x` (the rows of :math:`e` follow).
    nodes : tuple of tuple of int
        The partition of :math:`e` into nodes.
    graph : Graph
        The automaton (:mod:`mati_monitor.certify.discrete._graphs`); edge ``k`` resets the
        rows of every node of ``graph.edges[k].nodes``.
    """

    def __init__(self, abar: np.ndarray, n_x: int, nodes, graph: Graph) -> None:
        self.abar = abar
        self.n = abar.shape[0]
        self.graph = graph
        self.states = len(graph.states)
        self.edges = graph.edges
        self.mu_plus = max(log_norm(abar), 0.0)
        self._curv = 2.0 * norm_up(abar @ abar) + 2.0 * norm_up(abar) ** 2
        self._penalty_cache: dict = {}
        self._flows: dict = {}
        self.resets = []
        for edge in graph.edges:
            reset = np.eye(self.n)
            for node in edge.nodes:
                for i in nodes[node]:
                    reset[n_x + i, n_x + i] = 0.0
            self.resets.append(reset)

    def cells(self, h_lo: float, h_hi: float, count: int) -> list[Cell]:
        """Return ``count`` equal cells covering ``[h_lo, h_hi]``."""
        edges = np.linspace(h_lo, h_hi, count + 1)
        return [Cell(0, float(a), float(b)) for a, b in zip(edges[:-1], edges[1:], strict=False)]

    def flow(self, h: float) -> np.ndarray:
        r"""Return :math:`e^{\bar A h}` (kept per h: the edges share it)."""
        out = self._flows.get(h)
        if out is None:
            out = self._flows[h] = expm(self.abar * h)
        return out

    def evaluate(self, edge: int, piece: int, h: float, s: float) -> np.ndarray:
        """Return :math:`M_k(h)`."""
        return self.resets[edge] @ self.flow(h)

    def penalty(self, p_norms: list[float], edge: int, cell: Cell, ps=None) -> float:
        r"""Return the interpolation-error bound of the jump condition on the cell.

        :math:`M^{(k)}(h) = J e^{\bar A h}\bar A^k = M(h)\bar A^k` (:math:`\bar A`
        commutes with its exponential), so with :math:`N(h) = M^\top P_{c'} M \succeq 0`:
        :math:`f'' = \bar A^{2\top} N + 2\bar A^\top N\bar A + N\bar A^2` and
        :math:`\|f''\| \le \|N\|(2\|\bar A^2\| + 2\|\bar A\|^2)`, with
        :math:`N(h) = e^{\bar A^\top(h-h_0)}N(h_0)e^{\bar A(h-h_0)}`, so
        :math:`\|N\| \le \|N(h_0)\|e^{2\mu^+ w}` on the cell. Without ``ps`` (only norms)
        :math:`\|N(h_0)\| \le \|P_{c'}\|\,\|M(h_0)\|^2`.
        """
        width = cell.h1 - cell.h0
        key = (edge, cell.h0)
        if key not in self._penalty_cache:
            self._penalty_cache[key] = self.resets[edge] @ self.flow(cell.h0)
        mat = self._penalty_cache[key]
        nxt = self.edges[edge].nxt
        if ps is None:
            n0 = p_norms[nxt] * norm_up(mat) ** 2
        else:
            nmat = mat.T @ ps[nxt] @ mat
            n0 = float(np.linalg.eigvalsh(0.5 * (nmat + nmat.T))[-1])
            n0 = max(n0, 0.0) + self.allowance(p_norms, edge, mat, cell.h0)
        grow = math.exp(2.0 * self.mu_plus * width) * (1.0 + NORM_INFLATION)
        return width ** 2 / 8.0 * n0 * grow * self._curv


class RoundRobinFamily(GraphFamily):
    r"""Round robin in ``order``: the cycle graph, :math:`M_i(h) = J_{o_i} e^{\bar A h}`.

    Parameters
    ----------
    abar : numpy.ndarray
        :math:`\bar A` in the program's time unit.
    n_x : int
        Dimension of :math:`x` (the rows of :math:`e` follow).
    nodes : tuple of tuple of int
        The partition of :math:`e` into nodes.
    order : tuple of int
        The round-robin order (node indices, each once).
    """

    def __init__(self, abar: np.ndarray, n_x: int, nodes, order) -> None:
        super().__init__(abar, n_x, nodes, cycle_graph(order))


class DelayFamily(_JumpFamily):
    r"""Sampled data with a delay: :math:`M(h, d) = e^{G(h-d)}(We^{Gd} + R)`.

    The region :math:`h \in [h_{\min}, h_{\max}]`, :math:`0 \le d \le \min(h, d_{\max})` is
    covered exactly by two pieces with :math:`s \in [0, 1]`: piece 0 (:math:`h \le d_{\max}`)
    :math:`d = s h`, piece 1 (:math:`h \ge d_{\max}`) :math:`d = s\,d_{\max}`.

    Parameters
    ----------
    gmat : numpy.ndarray
        :math:`G` in the program's time unit, size :math:`n_x + n_y`.
    ymap : numpy.ndarray
        :math:`Y` (:math:`n_y \times n_x`).
    d_max : float
        Largest delay (program's time unit); 0 gives the delay-free map on the lifted state.
    """

    def __init__(self, gmat: np.ndarray, ymap: np.ndarray, d_max: float) -> None:
        self.g = gmat
        self.n = gmat.shape[0]
        n_x = ymap.shape[1]
        self.d_max = float(d_max)
        self.keep = np.zeros((self.n, self.n))
        self.keep[:n_x, :n_x] = np.eye(n_x)
        self.held = np.zeros((self.n, self.n))
        self.held[n_x:, :n_x] = ymap
        self.mu_plus = max(log_norm(gmat), 0.0)
        self._penalty_cache: dict = {}
        self._g_pow = [np.eye(self.n), gmat, gmat @ gmat]
        self._r_norm = norm_up(self.held)

    def cells(self, h_lo: float, h_hi: float, count: int) -> list[Cell]:
        """Return about ``count`` cells covering the region (:func:`delay_cells`)."""
        return delay_cells(self.d_max, h_lo, h_hi, count)

    def evaluate(self, edge: int, piece: int, h: float, s: float) -> np.ndarray:
        """Return :math:`M(h, d)` at the piece's :math:`d(h, s)`."""
        d, u = delay_split(self.d_max, piece, h, s)
        return expm(self.g * u) @ (self.keep @ expm(self.g * d) + self.held)

    def penalty(self, p_norms: list[float], edge: int, cell: Cell, ps=None) -> float:
        r"""Return the interpolation-error bound on the cell (directions :math:`h`, :math:`s`).

        With :math:`b_{ij} \ge \sup\|\partial_d^i\partial_u^j M\|
        = \|G^j e^{Gu}(WG^ie^{Gd} + [i=0]R)\|` and the chain rule of the piece's
        :math:`(d, u)(h, s)`, which is linear in each of :math:`h` and :math:`s`.
        """
        key = (cell.piece, cell.h0, cell.h1, cell.s0, cell.s1)
        if key not in self._penalty_cache:
            self._penalty_cache[key] = self._unit_penalty(cell)
        return p_norms[0] * self._penalty_cache[key]

    def _unit_penalty(self, cell: Cell) -> float:
        # The bound for ||P|| = 1. Ranges of (d, u) over the cell, from its lowest corner.
        if cell.piece == 0:
            d0, d1 = cell.s0 * cell.h0, cell.s1 * cell.h1
            u0, u1 = (1.0 - cell.s1) * cell.h0, (1.0 - cell.s0) * cell.h1
        else:
            d0, d1 = cell.s0 * self.d_max, cell.s1 * self.d_max
            u0, u1 = cell.h0 - cell.s1 * self.d_max, cell.h1 - cell.s0 * self.d_max
        inflate = 1.0 + NORM_INFLATION
        grow_u = math.exp(self.mu_plus * (u1 - u0)) * inflate
        grow_d = math.exp(self.mu_plus * (d1 - d0)) * inflate
        flow_u, flow_d = expm(self.g * u0), expm(self.g * d0)
        gu = [norm_up(self._g_pow[j] @ flow_u) * grow_u for j in range(3)]
        wd = [norm_up(self.keep @ self._g_pow[i] @ flow_d) * grow_d for i in range(3)]
        b = {(i, j): gu[j] * (wd[i] + (self._r_norm if i == 0 else 0.0))
             for i in range(3) for j in range(3) if i + j <= 2}
        diff1 = b[1, 0] + b[0, 1]                       # ||(D_d - D_u) M||
        diff2 = b[2, 0] + 2.0 * b[1, 1] + b[0, 2]       # ||(D_d - D_u)^2 M||
        if cell.piece == 0:
            a, c = cell.s1, 1.0 - cell.s0               # d/dh = s D_d + (1 - s) D_u
            h_1 = a * b[1, 0] + c * b[0, 1]
            h_2 = a * a * b[2, 0] + 2.0 * a * c * b[1, 1] + c * c * b[0, 2]
            s_1, s_2 = cell.h1 * diff1, cell.h1 ** 2 * diff2
        else:
            h_1, h_2 = b[0, 1], b[0, 2]                 # d/dh = D_u
            s_1, s_2 = self.d_max * diff1, self.d_max ** 2 * diff2
        m0 = b[0, 0]
        curv_h = 2.0 * h_2 * m0 + 2.0 * h_1 * h_1
        curv_s = 2.0 * s_2 * m0 + 2.0 * s_1 * s_1
        return ((cell.h1 - cell.h0) ** 2 * curv_h + (cell.s1 - cell.s0) ** 2 * curv_s) / 8.0

