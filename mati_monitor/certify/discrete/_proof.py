r"""Prove a family's Lyapunov conditions on a continuum of intervals (grid, SDP, recheck, refine).

For a family of :mod:`mati_monitor.certify.discrete._families` and an interval range
:math:`[h_{lo}, h_{hi}]` (program time unit):

1. cover the range by cells and collect their corners;
2. solve one SDP: :math:`I \preceq P_c \preceq p_{\max} I` (one per state of the family's
   automaton) and, at every corner and edge,
   condition :math:`\preceq t\,w(h)\,I` (:math:`w(h) = h` for the jump conditions, i.e. the
   margin is taken after dividing by :math:`h`, NOTES 1.7), minimising :math:`t`; the
   solver's status is checked here and :math:`t \le -` :data:`SDP_MARGIN` is required;
3. recheck in numpy from the returned, symmetrised :math:`P_i` alone (and the family's
   extra nonnegative scalars, e.g. the S-procedure multipliers of
   :class:`~mati_monitor.certify.discrete._tod.TodFamily`, checked :math:`\ge 0`): on each cell
   :math:`\max_{\text{corners}}\lambda_{\max} + \text{interpolation bound} +
   \text{float allowance} < 0`, and :math:`\lambda_{\min}(P_i) >` :data:`P_MIN_REL`
   :math:`\lambda_{\max}(P_i)`;
4. bisect the cells that fail and go back to 2, until every cell holds (a proof over the
   whole continuum) or the grid reaches :data:`MAX_LMIS` / :data:`MAX_ROUNDS` (not proven).

:func:`recheck` repeats step 3 for given :math:`P_i` and cells, e.g. for a stored
certificate or a tampered one.

A family may have ``extra_vars`` nonnegative scalar decision variables (default 0; TOD's
S-procedure multipliers) entering its conditions linearly through ``extra_images(edge, h)``;
its ``condition`` and ``allowance`` then take them as a last argument, and its ``penalty``
must hold for any values.
"""

import math
import time
from dataclasses import dataclass, field

import clarabel
import numpy as np
from scipy import sparse

from mati_monitor.certify.discrete._families import Cell

__all__ = ['Proof', 'prove_family', 'recheck', 'covers', 'P_MAX', 'SDP_MARGIN', 'MAX_LMIS',
           'MAX_ROUNDS', 'INITIAL_CELLS', 'P_MIN_REL']

#: Upper bound P <= P_MAX I with P >= I (NOTES 1.7: with P >= 1e-6 I the programs came back
#: infeasible or inaccurate; with I <= P <= 1e5 I they solved cleanly).
P_MAX = 1e5
#: The SDP's optimum t (condition <= t w(h) I) must be <= -SDP_MARGIN (NOTES 1.7: margin
#: 1e-3 after dividing by h); a t closer to 0 is a point too close to the limit to prove.
SDP_MARGIN = 1e-3
#: Recheck: lambda_min(P) must exceed this fraction of lambda_max(P) (P_MAX bounds the
#: ratio by 1e-5 in the program; well above float noise of the eigenvalue solver).
P_MIN_REL = 1e-7
#: Cap on the number of corner conditions (corners x edges) of one proof: the refinement
#: stops there and the range is "not proven" (keeps one proof below ~10 s on 2 cores).
MAX_LMIS = 800
#: Cap on SDP solves of one proof (each refinement round is one).
MAX_ROUNDS = 10
#: Cells of the first grid.
INITIAL_CELLS = 16
#: A failing 1-D cell is split into at most this many parts per round.
MAX_SPLIT = 8
#: Parts = SPLIT_SAFETY * sqrt(penalty / margin): a little more than the bound predicts, since
#: the next P differs.
SPLIT_SAFETY = 1.25


@dataclass(frozen=True)
class Proof:
    """Outcome of :func:`prove_family` (program time unit).

    Attributes
    ----------
    ok : bool
        Whether every cell passed the recheck (the conditions hold on the whole range).
    h_lo, h_hi : float
        The range of intervals.
    ps : tuple of numpy.ndarray
        The symmetrised P_i that were checked (empty when the SDP failed).
    cells : tuple of Cell
        The final cells.
    lmis : int
        Corner conditions in the last SDP.
    rounds : int
        SDP solves.
    worst : float
        Largest cell bound of the last recheck (< 0 when ok; inf when not rechecked).
    status : str
        The last solver status, or why the proof stopped.
    seconds : float
        Wall time.
    extra : tuple of float
        The family's extra nonnegative scalars that were checked (empty if it has none).
    """

    ok: bool
    h_lo: float
    h_hi: float
    ps: tuple = field(repr=False)
    cells: tuple = field(repr=False)
    lmis: int
    rounds: int
    worst: float
    status: str
    seconds: float
    extra: tuple = field(default=(), repr=False)


def _extra_count(family) -> int:
    return getattr(family, 'extra_vars', 0)


def _condition(family, ps, extra, edge: int, mat: np.ndarray, h: float) -> np.ndarray:
    if _extra_count(family):
        return family.condition(ps, edge, mat, h, extra)
    return family.condition(ps, edge, mat, h)


def _allowance(family, norms, extra, edge: int, mat: np.ndarray, h: float) -> float:
    if _extra_count(family):
        return family.allowance(norms, edge, mat, h, extra)
    return family.allowance(norms, edge, mat, h)


def _corner_keys(family, cells) -> list[tuple[int, int, float, float]]:
    keys = {(edge,) + corner for cell in cells for corner in cell.corners()
            for edge in range(len(family.edges))}
    return sorted(keys)


def _svec_index(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    # Clarabel's PSD triangle cone: upper triangle column by column, off-diagonal entries
    # scaled by sqrt(2) (so that the inner product is the trace one).
    rows, cols = [], []
    for j in range(n):
        for i in range(j + 1):
            rows.append(i)
            cols.append(j)
    rows, cols = np.array(rows), np.array(cols)
    scale = np.where(rows == cols, 1.0, np.sqrt(2.0))
    return rows, cols, scale


def _basis(n: int) -> np.ndarray:
    rows, cols, _ = _svec_index(n)
    basis = np.zeros((len(rows), n, n))
    for b, (i, j) in enumerate(zip(rows, cols, strict=False)):
        basis[b, i, j] = 1.0
        basis[b, j, i] = 1.0
    return basis


def _solve_sdp(family, keys, mats):
    """Solve the corner SDP with Clarabel directly (cvxpy's compile of 1000+ small LMIs
    took longer than the solve); variables: the upper triangles of the P_i, the family's
    extra scalars, then t."""
    n, states, n_extra = family.n, family.states, _extra_count(family)
    rows, cols, scale = _svec_index(n)
    nb = len(rows)
    basis = _basis(n)
    n_var = states * nb + n_extra + 1
    eye_vec = scale * (rows == cols)
    blocks_a, blocks_b = [], []
    svec_p = np.diag(scale)                      # svec(P_m) as a function of its entries
    for m in range(states):
        a = np.zeros((nb, n_var))
        a[:, m * nb:(m + 1) * nb] = -svec_p      # s = svec(P_m) - svec(I) >= 0
        blocks_a.append(a)
        blocks_b.append(-eye_vec)
        a = np.zeros((nb, n_var))
        a[:, m * nb:(m + 1) * nb] = svec_p       # s = P_MAX svec(I) - svec(P_m) >= 0
        blocks_a.append(a)
        blocks_b.append(P_MAX * eye_vec)
    for key in keys:
        edge, _, h, _ = key
        a = np.zeros((nb, n_var))
        for m, img in family.images(edge, mats[key], h, basis).items():
            a[:, m * nb:(m + 1) * nb] += (img[:, rows, cols] * scale).T
        for k, img in (family.extra_images(edge, h).items() if n_extra else ()):
            a[:, states * nb + k] += img[rows, cols] * scale
        a[:, -1] = -family.weight(h) * eye_vec   # s = t w I - condition >= 0
        blocks_a.append(a)
        blocks_b.append(np.zeros(nb))
    cones = [clarabel.PSDTriangleConeT(n)] * (2 * states + len(keys))
    if n_extra:
        a = np.zeros((n_extra, n_var))
        a[:, states * nb:states * nb + n_extra] = -np.eye(n_extra)   # s = extra >= 0
        blocks_a.append(a)
        blocks_b.append(np.zeros(n_extra))
        cones.append(clarabel.NonnegativeConeT(n_extra))
    a_mat = sparse.csc_matrix(np.vstack(blocks_a))
    b_vec = np.concatenate(blocks_b)
    q = np.zeros(n_var)
    q[-1] = 1.0
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    try:
        sol = clarabel.DefaultSolver(sparse.csc_matrix((n_var, n_var)), q, a_mat, b_vec,
                                     cones, settings).solve()
    except Exception as exc:  # noqa: BLE001 - any solver failure is a failed proof
        return None, (), f'solver_error: {exc}'
    status = str(sol.status)
    if status not in ('Solved', 'AlmostSolved'):
        return None, (), status
    z = np.asarray(sol.x, dtype=float)
    if not np.all(np.isfinite(z)):
        return None, (), f'{status}: non-finite solution'
    if z[-1] > -SDP_MARGIN:
        return None, (), f'{status}: margin {-float(z[-1]):.3g} < {SDP_MARGIN:g}'
    out = []
    for m in range(states):
        p = np.zeros((n, n))
        p[rows, cols] = z[m * nb:(m + 1) * nb]
        p[cols, rows] = z[m * nb:(m + 1) * nb]
        out.append(p)
    # The solver's slightly negative values (interior point) are taken as 0; the recheck
    # sees the values actually used.
    extra = tuple(max(float(v), 0.0) for v in z[states * nb:states * nb + n_extra])
    return out, extra, status


def _p_norms(ps) -> list[float] | None:
    norms = []
    for p in ps:
        if not np.all(np.isfinite(p)):
            return None
        eig = np.linalg.eigvalsh(p)
        if not eig[0] > P_MIN_REL * eig[-1] or not eig[-1] > 0.0:
            return None
        norms.append(float(eig[-1]) * (1.0 + 1e-9))
    return norms


def _cell_bounds(family, ps, norms, cells, mats, extra=()) -> tuple[np.ndarray, np.ndarray]:
    """Return per cell (rigorous bound of lambda_max on the cell, worst corner value)."""
    corner_val: dict = {}
    bounds = np.empty(len(cells))
    corners = np.empty(len(cells))
    for idx, cell in enumerate(cells):
        worst, worst_corner = -np.inf, -np.inf
        for edge in range(len(family.edges)):
            for corner in cell.corners():
                key = (edge,) + corner
                if key not in corner_val:
                    h = corner[1]
                    cond = _condition(family, ps, extra, edge, mats[key], h)
                    if not np.all(np.isfinite(cond)):
                        corner_val[key] = np.inf  # a NaN must fail, never pass
                    else:
                        corner_val[key] = (float(np.linalg.eigvalsh(cond)[-1])
                                           + _allowance(family, norms, extra, edge,
                                                        mats[key], h))
                worst_corner = max(worst_corner, corner_val[key])
                worst = max(worst, corner_val[key] + family.penalty(norms, edge, cell, ps))
        bounds[idx] = worst
        corners[idx] = worst_corner
    return bounds, corners


def _evaluate(family, keys, mats) -> None:
    for key in keys:
        if key not in mats:
            edge, piece, h, s = key
            mats[key] = family.evaluate(edge, piece, h, s)


def recheck(family, ps, cells, extra=()) -> tuple[bool, float]:
    """Recheck given P_i on given cells (numpy only); return (ok, worst cell bound).

    Parameters
    ----------
    family : SampledFamily or GraphFamily or DelayFamily
        The family the certificate is for.
    ps : sequence of numpy.ndarray
        One P per state of the family's automaton (symmetrised here).
    cells : sequence of Cell
        Cells that cover the certified range.
    extra : sequence of float
        The family's extra scalars (``extra_vars`` of them, each finite and >= 0).
    """
    ps = [0.5 * (np.asarray(p, dtype=float) + np.asarray(p, dtype=float).T) for p in ps]
    norms = _p_norms(ps)
    if norms is None or len(ps) != family.states:
        return False, np.inf
    try:
        extra = tuple(float(v) for v in extra)
    except (TypeError, ValueError):
        return False, np.inf
    if len(extra) != _extra_count(family) or \
            not all(math.isfinite(v) and v >= 0.0 for v in extra):
        return False, np.inf
    mats: dict = {}
    _evaluate(family, _corner_keys(family, cells), mats)
    bounds, _ = _cell_bounds(family, ps, norms, list(cells), mats, extra)
    worst = float(bounds.max())
    return bool(worst < 0.0), worst


def _check_cover(cells, h_lo: float, h_hi: float) -> None:
    # 1-D cells only (warm starts): sorted, contiguous, from h_lo to h_hi.
    cells.sort(key=lambda c: c.h0)
    ok = cells and cells[0].h0 <= h_lo and cells[-1].h1 >= h_hi and all(
        a.h1 >= b.h0 for a, b in zip(cells[:-1], cells[1:], strict=False))
    if not ok:
        raise ValueError('initial cells do not cover the range')


def covers(cells, pieces) -> bool:
    """Whether ``cells`` cover each piece's rectangle (a loaded certificate's check).

    Parameters
    ----------
    cells : sequence of Cell
    pieces : dict
        ``piece -> (h_lo, h_hi, s_lo, s_hi)``: the region the certificate claims, per piece
        (``s_lo = s_hi`` for a family without a second parameter).

    Every elementary rectangle between the cells' edges inside a piece's rectangle must lie in
    one cell of that piece (so overlaps and gaps are both seen; a degenerate ``s`` range is
    checked as a segment).
    """
    for piece, (h_lo, h_hi, s_lo, s_hi) in pieces.items():
        own = [c for c in cells if c.piece == piece]
        if not own or h_hi < h_lo:
            return False
        box = np.array([[c.h0, c.h1, c.s0, c.s1] for c in own], dtype=float)
        if not np.isfinite(box).all():
            return False
        h_edges = np.unique(np.clip(np.r_[box[:, 0], box[:, 1], h_lo, h_hi], h_lo, h_hi))
        flat = not s_hi > s_lo
        s_edges = np.array([s_lo, s_lo]) if flat else \
            np.unique(np.clip(np.r_[box[:, 2], box[:, 3], s_lo, s_hi], s_lo, s_hi))
        hit = np.zeros((max(h_edges.size - 1, 1), s_edges.size - 1), dtype=bool)
        for h0, h1, s0, s1 in box:
            if h1 < h0 or s1 < s0 or (flat and not s0 <= s_lo <= s1):
                continue
            # Elementary rectangles between the edges that this cell contains.
            i0 = np.searchsorted(h_edges, h0, side='left')
            i1 = np.searchsorted(h_edges, h1, side='right') - 1
            if flat:
                j0, j1 = 0, 1
            else:
                j0 = np.searchsorted(s_edges, s0, side='left')
                j1 = np.searchsorted(s_edges, s1, side='right') - 1
            if h_edges.size == 1:
                i0, i1 = (0, 1) if h0 <= h_lo <= h1 else (0, 0)
            hit[i0:i1, j0:j1] = True
        if not hit.all():
            return False
        # The ends themselves (a closed range: h_max is certified).
        if not any(c.h0 <= h_lo <= c.h1 for c in own) or \
                not any(c.h0 <= h_hi <= c.h1 for c in own):
            return False
    return True


def _split(family, norms, cell, corner: float, bound: float):
    """Split a failing cell: 1-D cells into as many parts as the bound predicts are needed
    (the penalty scales with the width squared; at most MAX_SPLIT), 2-D cells in two along
    the direction whose penalty is larger."""
    if cell.s1 == cell.s0:
        parts = 2
        penalty = bound - corner
        if corner < 0.0 and penalty > 0.0:
            parts = min(MAX_SPLIT, max(2, math.ceil(SPLIT_SAFETY * math.sqrt(penalty / -corner))))
        edges = np.linspace(cell.h0, cell.h1, parts + 1)
        return tuple(Cell(cell.piece, float(a), float(b), cell.s0, cell.s1)
                     for a, b in zip(edges[:-1], edges[1:], strict=False))
    best = None
    for along_s in (False, True):
        halves = cell.split(along_s)
        worst = max(family.penalty(norms, k, c) for c in halves
                    for k in range(len(family.edges)))
        if best is None or worst < best[0]:
            best = (worst, halves)
    return best[1]


def prove_family(family, h_lo: float, h_hi: float, *, initial_cells: int = INITIAL_CELLS,
                 max_lmis: int = MAX_LMIS, max_rounds: int = MAX_ROUNDS,
                 cells=None) -> Proof:
    """Prove the family's conditions on ``[h_lo, h_hi]`` (module docs, steps 1-4).

    ``cells`` optionally gives the first grid (e.g. a neighbouring proof's cells moved to
    this range); it must cover ``[h_lo, h_hi]``, which is checked.

    Returns
    -------
    Proof
        ``ok`` only when the recheck passed on every cell.
    """
    start = time.monotonic()
    if cells is None:
        cells = family.cells(h_lo, h_hi, initial_cells)
    else:
        cells = list(cells)
        _check_cover(cells, h_lo, h_hi)
    mats: dict = {}
    status, worst, rounds = 'not_run', np.inf, 0
    ps_out: tuple = ()
    extra_out: tuple = ()
    while True:
        keys = _corner_keys(family, cells)
        if len(keys) > max_lmis:
            status = f'grid cap reached ({len(keys)} > {max_lmis} corner conditions)'
            break
        if rounds >= max_rounds:
            status = f'round cap reached ({max_rounds})'
            break
        _evaluate(family, keys, mats)
        ps, extra, status = _solve_sdp(family, keys, mats)
        rounds += 1
        if ps is None:
            break
        norms = _p_norms(ps)
        if norms is None:
            status = 'P not positive definite with margin'
            break
        ps_out, extra_out = tuple(ps), extra
        bounds, corners = _cell_bounds(family, ps, norms, cells, mats, extra)
        worst = float(bounds.max())
        if worst < 0.0:
            return Proof(True, h_lo, h_hi, ps_out, tuple(cells), len(keys), rounds, worst,
                         status, time.monotonic() - start, extra_out)
        new_cells = []
        for cell, bound, corner in zip(cells, bounds, corners, strict=False):
            new_cells.extend(_split(family, norms, cell, corner, bound) if bound >= 0.0
                             else (cell,))
        cells = new_cells
    return Proof(False, h_lo, h_hi, ps_out, tuple(cells), len(_corner_keys(family, cells)),
                 rounds, worst, status, time.monotonic() - start, extra_out)
