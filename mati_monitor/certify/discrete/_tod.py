r"""Try-once-discard (TOD) for the discrete certificate: the S-procedure family and a search bound.

TOD (Walsh, Ye & Bushnell 2002): at a transmission the node with the largest error
:math:`|e_s|` sends, decided on the state just before it, :math:`\eta = e^{\bar A h}\xi`; then
:math:`\xi^+ = J_s\eta`. With :math:`V(\xi) = \xi^\top P\xi` and :math:`\xi = \Phi^{-1}\eta`,
:math:`\Phi = e^{\bar A h}`:

.. math:: V(\xi^+) - V(\xi) = \eta^\top (J_s^\top P J_s - \Phi^{-\top} P \Phi^{-1})\,\eta,

and node :math:`s` sends only where :math:`\eta^\top (E_s - E_j)\eta = |e_s|^2 - |e_j|^2 \ge 0`
for every :math:`j` (:math:`E_s = S_s^\top S_s` selects :math:`e_s`). So (S-procedure,
Donkers et al. 2011, Thm. IV.2) one common :math:`P` with, for every node :math:`s` and every
:math:`h \in [h_{\min}, h_{\max}]`,

.. math:: G_s(h) = J_s^\top P J_s - e^{-\bar A^\top h} P e^{-\bar A h}
          + \sum_{j \ne s} \mu_{sj}(E_s - E_j) \preceq -\epsilon h I,
          \qquad \mu_{sj} \ge 0,

gives :math:`V(\xi^+) - V(\xi) \le -\epsilon h |\eta|^2` on every TOD step (the added term is
:math:`\ge 0` where :math:`s` sends; ties are covered whichever node wins them), hence
exponential stability for every interval sequence in the range. As for round robin the map at
:math:`h = 0` is a projection, so :math:`h_{\min} > 0`.

The multipliers are constants per pair :math:`(s, j)`, the same for all :math:`h`. An
:math:`h`-dependent :math:`\mu` would also be sound pointwise, but the proof needs
:math:`G_s` on the continuum between the corners: with one value per corner and nothing in
between the points inside a cell would have no multiplier at all. (A :math:`\mu` affine on
each cell, continuous across cells, would keep the bound below -- its term is affine in
:math:`h` and adds nothing to the second derivative -- at the price of a multiplier per
corner, tied to the grid; constants are simpler, are stored as :math:`l(l-1)` numbers beside
:math:`P`, and are what Donkers et al. use.)

Between corners
---------------
:math:`J_s^\top P J_s` and the :math:`\mu`-term do not depend on :math:`h`; with
:math:`Q(h) = e^{-\bar A^\top h} P e^{-\bar A h} \succeq 0`,
:math:`Q'' = \bar A^{2\top} Q + 2\bar A^\top Q\bar A + Q\bar A^2`, so
:math:`\|G_s''\| \le \|Q\|(2\|\bar A^2\| + 2\|\bar A\|^2)`, and on a cell from :math:`h_0` of
width :math:`w`, :math:`\|Q(h)\| \le \lambda_{\max}(Q(h_0))\,e^{2\mu^+(-\bar A) w}`
(:math:`\mu^+` the positive part of the logarithmic norm). The interpolation bound of
:mod:`mati_monitor.certify.discrete._families` then holds whatever the :math:`\mu_{sj} \ge 0`.

The search's upper bound
------------------------
TOD is not linear at a constant interval, so there is no spectral-radius limit; the
round-robin limit and the scan range of :func:`~mati_monitor.certify.discrete._problem.
constant_interval_limit` bound nothing here (Example 2 under TOD decays at constant intervals
of 1.5 s, well above its RR limit 1.035 s). Since a certificate makes :math:`V` decrease along
*every* TOD trajectory with intervals in its range (every tie-breaking), a trajectory at a
constant interval :math:`h` that does not decay bounds every certificate: :math:`h_{\max} <
h`. :func:`tod_witness` finds one: it simulates TOD at constant :math:`h`, reads the periodic
sequence of senders it settles into, and accepts :math:`h` only if the eigenvector of that
cycle's map for an eigenvalue of modulus :math:`\ge 1` is itself a TOD orbit (each sender
largest, up to a tie tolerance). Like the constant-interval limit it is a float computation:
the search's upper bound and a test oracle, not a certificate.

References
----------
.. [1] M. C. F. Donkers, W. P. M. H. Heemels, N. van de Wouw and L. Hetel, "Stability
   analysis of networked control systems using a switched linear systems approach",
   IEEE TAC 56(9), 2011, Section IV (TOD, Theorem IV.2).
.. [2] G. C. Walsh, H. Ye and L. G. Bushnell, "Stability analysis of networked control
   systems", IEEE TCST 10(3), 2002.
"""

import math

import numpy as np
from scipy.linalg import expm

from mati_monitor.certify.discrete._expm_bounds import NORM_INFLATION, log_norm, norm_up
from mati_monitor.certify.discrete._families import FLOAT_ALLOWANCE, Cell

__all__ = ['TodFamily', 'tod_witness', 'tod_upper_bound', 'WITNESS_STEP', 'WITNESS_RANGE']

#: Scan of :func:`tod_upper_bound` (program time unit): step and range.
WITNESS_STEP = 1.0 / 16.0
WITNESS_RANGE = 64.0
#: TOD steps simulated before the sender sequence is read, and the longest cycle looked for.
WITNESS_SETTLE = 300
WITNESS_PERIOD = 12
#: Bisections after the scan (the bound is the ladder's top: 1/16 / 2^12 is fine enough).
WITNESS_BISECTIONS = 12
#: Relative tolerance of a tie in the witness's orbit check (the sender's |e| may fall short
#: of another node's by this fraction of |eta|: a tie, which TOD may give either way).
WITNESS_TIE = 1e-9


class TodFamily:
    r"""TOD with one common :math:`P`: the conditions :math:`G_s(h) \prec 0` (module docs).

    Parameters
    ----------
    abar : numpy.ndarray
        :math:`\bar A = [A, E; C, F]` in the program's time unit.
    n_x : int
        Dimension of :math:`x` (the rows of :math:`e` follow).
    nodes : tuple of tuple of int
        The partition of :math:`e` into nodes (at least two).

    Attributes
    ----------
    modes : int
        One condition per node (the sender).
    edges : tuple of int
        The conditions as the proof iterates them (one per sender).
    states : int
        1: one common :math:`P`.
    extra_vars : int
        The multipliers :math:`\mu_{sj}`, :math:`j \ne s`, in the order of :attr:`pairs`.
    """

    flow_form = False
    states = 1

    def __init__(self, abar: np.ndarray, n_x: int, nodes) -> None:
        if len(nodes) < 2:
            raise ValueError('TOD with one node is sampled data (SampledFamily)')
        self.abar = abar
        self.n = abar.shape[0]
        self.modes = len(nodes)
        self.edges = tuple(range(self.modes))
        self.mu_plus = max(log_norm(-abar), 0.0)
        self._curv = 2.0 * norm_up(abar @ abar) + 2.0 * norm_up(abar) ** 2
        self._penalty_cache: dict = {}
        self.resets, self.selectors = [], []
        for node in nodes:
            reset, select = np.eye(self.n), np.zeros((self.n, self.n))
            for i in node:
                reset[n_x + i, n_x + i] = 0.0
                select[n_x + i, n_x + i] = 1.0
            self.resets.append(reset)
            self.selectors.append(select)
        self.pairs = tuple((s, j) for s in range(self.modes) for j in range(self.modes)
                           if j != s)
        self.extra_vars = len(self.pairs)
        self._own = [tuple(k for k, (s, _) in enumerate(self.pairs) if s == mode)
                     for mode in range(self.modes)]

    def next_mode(self, mode: int) -> int:
        """Return 0: every condition is on the one common P."""
        return 0

    def weight(self, h: float) -> float:
        """Return the margin's scale at ``h`` (the condition is divided by h, NOTES 1.7)."""
        return h

    def cells(self, h_lo: float, h_hi: float, count: int) -> list[Cell]:
        """Return ``count`` equal cells covering ``[h_lo, h_hi]``."""
        edges = np.linspace(h_lo, h_hi, count + 1)
        return [Cell(0, float(a), float(b)) for a, b in zip(edges[:-1], edges[1:], strict=False)]

    def evaluate(self, mode: int, piece: int, h: float, s: float) -> np.ndarray:
        r"""Return :math:`e^{-\bar A h}` (the same for every sender)."""
        return expm(-self.abar * h)

    def _mu_term(self, mode: int, extra) -> np.ndarray:
        out = np.zeros((self.n, self.n))
        for k in self._own[mode]:
            _, j = self.pairs[k]
            out += extra[k] * (self.selectors[mode] - self.selectors[j])
        return out

    def condition(self, ps: list[np.ndarray], mode: int, inv: np.ndarray, h: float,
                  extra) -> np.ndarray:
        r"""Return :math:`G_s(h)` in numpy (symmetrised); ``inv`` is :math:`e^{-\bar A h}`."""
        p, reset = ps[0], self.resets[mode]
        out = reset.T @ p @ reset - inv.T @ p @ inv + self._mu_term(mode, extra)
        return 0.5 * (out + out.T)

    def images(self, mode: int, inv: np.ndarray, h: float, basis: np.ndarray) -> dict:
        """Return the P-part's images of a basis of symmetric matrices (one P)."""
        reset = self.resets[mode]
        img = (np.einsum('ki,bkl,lj->bij', reset, basis, reset)
               - np.einsum('ki,bkl,lj->bij', inv, basis, inv))
        return {0: img}

    def extra_images(self, mode: int, h: float) -> dict:
        r"""Return the matrix of each multiplier in :math:`G_s`: :math:`E_s - E_j`."""
        return {k: self.selectors[mode] - self.selectors[self.pairs[k][1]]
                for k in self._own[mode]}

    def allowance(self, p_norms: list[float], mode: int, inv: np.ndarray, h: float,
                  extra) -> float:
        """Return the float-error allowance of the recomputed condition."""
        p = p_norms[0]
        mu = sum(extra[k] for k in self._own[mode])
        return FLOAT_ALLOWANCE * (p + p * norm_up(inv) ** 2 + 2.0 * mu)

    def penalty(self, p_norms: list[float], mode: int, cell: Cell, ps=None) -> float:
        r"""Return :math:`\tfrac{w^2}{8}\sup\|G_s''\|` on the cell (module docs).

        With ``ps`` the bound uses :math:`\lambda_{\max}(Q(h_0))` (plus its float allowance),
        else :math:`\|P\|\,\|e^{-\bar A h_0}\|^2`. Independent of the multipliers and of
        the sender.
        """
        width = cell.h1 - cell.h0
        if cell.h0 not in self._penalty_cache:
            self._penalty_cache[cell.h0] = expm(-self.abar * cell.h0)
        inv = self._penalty_cache[cell.h0]
        bound = p_norms[0] * norm_up(inv) ** 2
        if ps is not None:
            qmat = inv.T @ ps[0] @ inv
            q0 = float(np.linalg.eigvalsh(0.5 * (qmat + qmat.T))[-1])
            bound = min(bound, max(q0, 0.0) + FLOAT_ALLOWANCE * bound)
        grow = math.exp(2.0 * self.mu_plus * width) * (1.0 + NORM_INFLATION)
        return width ** 2 / 8.0 * bound * grow * self._curv


def _node_rows(n_x: int, nodes) -> list[np.ndarray]:
    return [np.array([n_x + i for i in node], dtype=int) for node in nodes]


def _is_tod_orbit(flow, vec, rows, cycle) -> bool:
    xi = vec
    for sender in cycle:
        eta = flow @ xi
        sizes = [float(np.linalg.norm(eta[r])) for r in rows]
        if sizes[sender] < max(sizes) - WITNESS_TIE * float(np.linalg.norm(eta)):
            return False
        eta[rows[sender]] = 0.0
        xi = eta
    return True


def tod_witness(abar: np.ndarray, n_x: int, nodes, h: float, seed: int = 0) -> bool:
    r"""Whether TOD at the constant interval ``h`` has a trajectory that does not decay.

    Simulates :data:`WITNESS_SETTLE` TOD steps from a random state, takes the shortest period
    (up to :data:`WITNESS_PERIOD`) of the last senders, and checks an eigenvector of that
    cycle's map with an eigenvalue of modulus :math:`\ge 1` (real, so that the orbit is a
    real trajectory) for being a TOD orbit (module docs). False means "no witness found", not
    "stable".
    """
    flow = expm(abar * h)
    rows = _node_rows(n_x, nodes)
    rng = np.random.default_rng(seed)
    xi = rng.standard_normal(abar.shape[0])
    xi[n_x:] = 0.0
    senders = []
    for _ in range(WITNESS_SETTLE):
        eta = flow @ xi
        sender = int(np.argmax([eta[r] @ eta[r] for r in rows]))
        eta[rows[sender]] = 0.0
        norm = float(np.linalg.norm(eta))
        if not math.isfinite(norm) or norm == 0.0:
            return False
        xi = eta / norm
        senders.append(sender)
    tail = senders[-4 * WITNESS_PERIOD:]
    for period in range(1, WITNESS_PERIOD + 1):
        cycle = tail[-period:]
        if any(tail[i] != tail[i + period] for i in range(len(tail) - period)):
            continue
        cyc = np.eye(abar.shape[0])
        for sender in cycle:
            step = flow.copy()
            step[rows[sender], :] = 0.0
            cyc = step @ cyc
        vals, vecs = np.linalg.eig(cyc)
        for val, vec in zip(vals, vecs.T, strict=True):
            if abs(val.imag) <= 1e-12 * max(1.0, abs(val)) and abs(val.real) >= 1.0:
                if _is_tod_orbit(flow, np.real(vec), rows, cycle):
                    return True
        return False
    return False


def tod_upper_bound(abar: np.ndarray, n_x: int, nodes) -> float | None:
    """Return a constant interval (program unit) with a non-decaying TOD trajectory, or None.

    The first point of the scan (step :data:`WITNESS_STEP` up to :data:`WITNESS_RANGE`) where
    :func:`tod_witness` holds, then a bisection that keeps a witnessed end: the result is
    always an interval with a witness, so no certificate reaches it (module docs).
    """
    prev = 0.0
    for j in range(1, int(WITNESS_RANGE / WITNESS_STEP) + 1):
        h = j * WITNESS_STEP
        if tod_witness(abar, n_x, nodes, h):
            lo, hi = prev, h
            for _ in range(WITNESS_BISECTIONS):
                mid = 0.5 * (lo + hi)
                if tod_witness(abar, n_x, nodes, mid):
                    hi = mid
                else:
                    lo = mid
            return hi
        prev = h
    return None
