r"""Round robin with delays: the lifted family of the discrete certificate (NOTES 1.7, 1.8).

Node :math:`o_i` (position :math:`i` of the round-robin order :math:`o`) transmits at
:math:`t_k`; the value it sampled at :math:`t_k` takes effect at :math:`t_k + d_k`, with
:math:`0 \le d_k \le \min(h_k, d_{\max})` and :math:`h_k = t_{k+1} - t_k` (so it takes effect
before the next transmission).

The lifted map
--------------
As for sampled data with a delay
(:class:`~mati_monitor.certify.discrete._families.DelayFamily`) the state is lifted with the
held (networked) values :math:`v`: on :math:`(x(t_k), v(t_k^-))` the loop flows with
:math:`G = [A - EY, E; 0, 0]` (held values constant between updates), and a transmission of
:math:`o_i` is :math:`e^{G(h-d)}(W_i e^{Gd} + R_i)`, with :math:`W_i` the identity with the rows
of :math:`o_i`'s held value zeroed (keep :math:`x` and the *other* nodes' held values, forget
:math:`o_i`'s old one) and :math:`R_i = [0\;0; S_iY\;0]` (:math:`o_i`'s new value, sampled at
:math:`t_k`; :math:`S_i` keeps :math:`o_i`'s rows). With one node, :math:`W_i, R_i` are
DelayFamily's :math:`W = \mathrm{diag}(I, 0)`, :math:`R = [0\;0; Y\;0]`.

The program uses the equivalent coordinates :math:`\zeta_k = (x(t_k), e(t_k^-))`,
:math:`e = v - Yx`, i.e. :math:`T = [I\;0; -Y\;I]`, :math:`TGT^{-1} = \bar A` (the NCS's
:math:`[A, E; C, F]`, since :math:`C = -YA`, :math:`F = -YE` for a held signal; checked): the
same lift, but its SDPs are better conditioned (Example 2 RR, :math:`h_{\max} = 0.93` s: margin
289 against Clarabel's NumericalError in :math:`(x, v)`). There

.. math:: M_i(h, d) = e^{\bar A(h-d)}\,(W_i e^{\bar A d} + R_i), \quad
   W_i = \begin{bmatrix} I & 0 \\ -S_iY & I - S_i\end{bmatrix}, \quad
   R_i = \begin{bmatrix} 0 & 0 \\ S_iY & 0\end{bmatrix}

(:math:`TW_iT^{-1}`, :math:`TR_iT^{-1}`): during the delay :math:`e_{o_i}` flows on from the old
value; at the update it becomes :math:`Y_{o_i}(x(t_k) - x(t_k + d))`. With :math:`d = 0`,
:math:`W_i + R_i = J_{o_i}` and :math:`M_i(h, 0) = e^{\bar A h}J_{o_i}`: the round-robin map
:math:`J_{o_i}e^{\bar A h}` of :class:`~mati_monitor.certify.discrete._families.
RoundRobinFamily` with the reset at the start of the interval instead of its end (the same
cycle products up to a shift, so the same MATI up to the search's tolerance; a test checks it).

Periodic :math:`P_i` as for round robin: :math:`M_i^\top P_{i+1} M_i - P_i \prec 0` for
:math:`h \in [h_{\min}, h_{\max}]`, :math:`0 \le d \le \min(h, d_{\max})`, indices modulo the
number of nodes. The region is covered by DelayFamily's two pieces with :math:`s \in [0, 1]`:
piece 0 (:math:`h \le d_{\max}`) :math:`d = s h`, piece 1 (:math:`h \ge d_{\max}`)
:math:`d = s\,d_{\max}`; with :math:`d_{\max} = 0` only piece 1 at :math:`s = 0`.

Between corners
---------------
DelayFamily's bound, which holds for any flow generator :math:`Z` and any :math:`W, R`, here
with :math:`Z = \bar A` and :math:`W_i, R_i` per mode. With :math:`u = h - d`,
:math:`\partial_d^a\partial_u^b M_i = \bar A^b e^{\bar A u}(W_i\bar A^a e^{\bar A d} +
[a = 0]R_i)`, and on a cell :math:`u \ge u_0`, :math:`d \ge d_0` (the cell's smallest), so with
:math:`\mu^+ = \max(\mu(\bar A), 0)` (:math:`\|e^{\bar A t}\| \le e^{\mu^+ t}`, :math:`t \ge 0`)

.. math:: \|\partial_d^a\partial_u^b M_i\| \le b_{ab} =
   \|\bar A^b e^{\bar A u_0}\|e^{\mu^+(u_1-u_0)}\,
   \bigl(\|W_i\bar A^ae^{\bar A d_0}\|e^{\mu^+(d_1-d_0)} + [a = 0]\|R_i\|\bigr).

The pieces' :math:`(d, u)(h, s)` are linear in each of :math:`h` and :math:`s`
(piece 0: :math:`\partial_h = s\partial_d + (1-s)\partial_u`, :math:`\partial_s =
h(\partial_d - \partial_u)`; piece 1: :math:`\partial_h = \partial_u`, :math:`\partial_s =
d_{\max}(\partial_d - \partial_u)`), which gives :math:`m_k \ge \sup\|\partial^k M_i\|` along
each direction; :math:`P_i` does not depend on :math:`(h, s)`, so
:math:`\|\partial^2(M_i^\top P_{i+1}M_i)\| \le \|P_{i+1}\|(2m_2m_0 + 2m_1^2)`, and the cell's
interpolation bound is :math:`\sum_{\text{dir}} w^2/8 \cdot \|P_{i+1}\|(2m_2m_0 + 2m_1^2)`
(:mod:`mati_monitor.certify.discrete._families`). What changes from DelayFamily: the mode
(:math:`W_i, R_i`), the coordinates (:math:`\bar A` for :math:`G`), and the norm of the *next*
:math:`P` (DelayFamily has one).

References
----------
.. [1] M. C. F. Donkers, W. P. M. H. Heemels, N. van de Wouw and L. Hetel, "Stability
   analysis of networked control systems using a switched linear systems approach",
   IEEE TAC 56(9), 2011 (round robin with delays on a lifted state).
"""

import math

import numpy as np
from scipy.linalg import expm

from mati_monitor.certify.discrete._expm_bounds import NORM_INFLATION, log_norm, norm_up
from mati_monitor.certify.discrete._families import (
    FLOAT_ALLOWANCE,
    Cell,
    delay_cells,
    delay_split,
)

__all__ = ['RoundRobinDelayFamily', 'HELD_TOLERANCE']

#: Relative tolerance of the check that e is a held signal (C = -Y A, F = -Y E).
HELD_TOLERANCE = 1e-9


def _symmetric(mat: np.ndarray) -> np.ndarray:
    return 0.5 * (mat + mat.T)


class RoundRobinDelayFamily:
    r"""Round robin with a delay: :math:`M_i(h, d) = e^{\bar A(h-d)}(W_ie^{\bar Ad} + R_i)`.

    Parameters
    ----------
    abar : numpy.ndarray
        :math:`\bar A = [A, E; C, F]` in the program's time unit.
    n_x : int
        Dimension of :math:`x` (the rows of :math:`e` follow).
    ymap : numpy.ndarray
        :math:`Y` (:math:`n_e \times n_x`, :math:`e = \hat v - Yx`), time-free.
    nodes : tuple of tuple of int
        The partition of :math:`e` into nodes.
    order : tuple of int
        The round-robin order (node indices, each once).
    d_max : float
        Largest delay (program's time unit); 0 gives the delay-free round robin on the lifted
        state (reset at the start of each interval).

    Raises
    ------
    ValueError
        When the shapes disagree, ``d_max`` is not finite and >= 0, or :math:`\bar A`'s rows of
        :math:`e` are not :math:`-Y` times those of :math:`x` (then :math:`e` is no held signal).
    """

    flow_form = False

    def __init__(self, abar: np.ndarray, n_x: int, ymap: np.ndarray, nodes, order,
                 d_max: float) -> None:
        if not (math.isfinite(d_max) and d_max >= 0.0):
            raise ValueError(f'd_max must be finite and >= 0, found {d_max!r}')
        self.abar = np.asarray(abar, dtype=float)
        ymap = np.asarray(ymap, dtype=float)
        self.n = self.abar.shape[0]
        if ymap.shape != (self.n - n_x, n_x):
            raise ValueError(f'expected Y of shape {(self.n - n_x, n_x)} but found '
                             f'{ymap.shape}')
        held_rows = -ymap @ self.abar[:n_x, :]
        if np.abs(self.abar[n_x:, :] - held_rows).max() > \
                HELD_TOLERANCE * max(1.0, float(np.abs(held_rows).max())):
            raise ValueError('the rows of e in Abar are not -Y times those of x: e is not a '
                             'held signal minus its current value')
        self.d_max = float(d_max)
        self.order = tuple(order)
        self.modes = len(self.order)
        # The proof's interface (mati_monitor.certify.discrete._proof): one condition per
        # position (its edge to the next), one P per position.
        self.edges = tuple(range(self.modes))
        self.states = self.modes
        self.keeps, self.helds = [], []
        for node in self.order:
            rows = [n_x + r for r in nodes[node]]
            pick = np.zeros((self.n, n_x))            # S_i Y in o_i's rows of e
            pick[rows, :] = ymap[list(nodes[node]), :]
            keep = np.eye(self.n)
            keep[rows, rows] = 0.0
            keep[:, :n_x] -= pick
            held = np.zeros((self.n, self.n))
            held[:, :n_x] = pick
            self.keeps.append(keep)
            self.helds.append(held)
        self.mu_plus = max(log_norm(self.abar), 0.0)
        self._a_pow = [np.eye(self.n), self.abar, self.abar @ self.abar]
        self._r_norms = [norm_up(held) for held in self.helds]
        self._penalty_cache: dict = {}
        self._norm_cache: dict = {}

    # -- the protocol's modes -------------------------------------------------------------
    def next_mode(self, mode: int) -> int:
        """Return the position after ``mode`` in the round-robin order (cyclic)."""
        return (mode + 1) % self.modes

    def weight(self, h: float) -> float:
        """Return the margin's scale at ``h`` (the jump condition is divided by h)."""
        return h

    # -- cells and matrices ---------------------------------------------------------------
    def cells(self, h_lo: float, h_hi: float, count: int) -> list[Cell]:
        """Return about ``count`` cells covering the region (:func:`delay_cells`)."""
        return delay_cells(self.d_max, h_lo, h_hi, count)

    def evaluate(self, mode: int, piece: int, h: float, s: float) -> np.ndarray:
        """Return :math:`M_i(h, d)` at the piece's :math:`d(h, s)`."""
        d, rest = delay_split(self.d_max, piece, h, s)
        return expm(self.abar * rest) @ (self.keeps[mode] @ expm(self.abar * d) + self.helds[mode])

    # -- the condition --------------------------------------------------------------------
    def condition(self, ps: list[np.ndarray], mode: int, mat: np.ndarray,
                  h: float) -> np.ndarray:
        r"""Return :math:`M_i^\top P_{i+1}M_i - P_i` in numpy (symmetrised)."""
        return _symmetric(mat.T @ ps[self.next_mode(mode)] @ mat - ps[mode])

    def condition_expr(self, ps: list, mode: int, mat: np.ndarray, h: float):
        """Return the condition as a cvxpy expression (affine in the P variables)."""
        out = mat.T @ ps[self.next_mode(mode)] @ mat - ps[mode]
        return 0.5 * (out + out.T)

    def images(self, mode: int, mat: np.ndarray, h: float, basis: np.ndarray) -> dict:
        """Return the condition's images of a basis of symmetric matrices, per P index."""
        nxt = self.next_mode(mode)
        nxt_img = np.einsum('ki,bkl,lj->bij', mat, basis, mat)
        if nxt == mode:
            return {mode: nxt_img - basis}
        return {nxt: nxt_img, mode: -basis}

    def allowance(self, p_norms: list[float], mode: int, mat: np.ndarray, h: float) -> float:
        """Return the float-error allowance of the recomputed condition."""
        return FLOAT_ALLOWANCE * (p_norms[self.next_mode(mode)] * norm_up(mat) ** 2
                                  + p_norms[mode])

    def penalty(self, p_norms: list[float], mode: int, cell: Cell, ps=None) -> float:
        r"""Return the interpolation-error bound on the cell (directions :math:`h`, :math:`s`).

        :math:`\|P_{i+1}\|` times the mode's bound for a unit :math:`P` (module docs); ``ps``
        is not used (the bound holds for any :math:`P` of these norms).
        """
        key = (mode, cell.piece, cell.h0, cell.h1, cell.s0, cell.s1)
        if key not in self._penalty_cache:
            self._penalty_cache[key] = self._unit_penalty(mode, cell)
        return p_norms[self.next_mode(mode)] * self._penalty_cache[key]

    def _flow_norms(self, mode: int | None, t0: float, t1: float) -> list[float]:
        # Bounds of ||X Abar^k e^{Abar t}|| on [t0, t1] for k = 0, 1, 2 (X = I for mode None,
        # else W_i): ||X Abar^k e^{Abar t0}|| e^{mu+ (t1 - t0)}. Shared by the cells and modes
        # with the same range.
        key = (mode, t0, t1)
        if key not in self._norm_cache:
            grow = math.exp(self.mu_plus * (t1 - t0)) * (1.0 + NORM_INFLATION)
            flow = expm(self.abar * t0)
            left = np.eye(self.n) if mode is None else self.keeps[mode]
            self._norm_cache[key] = [norm_up(left @ power @ flow) * grow
                                     for power in self._a_pow]
        return self._norm_cache[key]

    def _unit_penalty(self, mode: int, cell: Cell) -> float:
        # Ranges of (d, u) over the cell: (d0, u0) its smallest, from the lowest corner.
        if cell.piece == 0:
            d0, d1 = cell.s0 * cell.h0, cell.s1 * cell.h1
            u0, u1 = (1.0 - cell.s1) * cell.h0, (1.0 - cell.s0) * cell.h1
        else:
            d0, d1 = cell.s0 * self.d_max, cell.s1 * self.d_max
            u0, u1 = cell.h0 - cell.s1 * self.d_max, cell.h1 - cell.s0 * self.d_max
        if u0 < 0.0 or d0 < 0.0:
            raise ValueError(f'cell {cell!r} leaves the region 0 <= d <= h')
        gu = self._flow_norms(None, u0, u1)
        wd = self._flow_norms(mode, d0, d1)
        r_norm = self._r_norms[mode]
        b = {(i, j): gu[j] * (wd[i] + (r_norm if i == 0 else 0.0))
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
