r"""The LMI certificate of Corollary 1 for linear NCS (paper eq. ``eq_lmi``, ``eq_L_lin``).

For fixed :math:`k \in [0, 1)` and :math:`\delta > 0`, minimise :math:`\gamma_k^2` over
:math:`P \succ 0` subject to

.. math::
   \Lambda(P, \gamma_k^2) = \begin{bmatrix}
   A^\top P + P A + \delta^2 I + M_W^2 C^\top C & k M_W^2 C^\top F + P E \\
   \star & -\underline{\alpha}_W^2 (\gamma_k^2 - \delta^2) I + M_W^2 k^2 F^\top F
   \end{bmatrix} \preceq 0,

and take :math:`L_k = M_W \underline{\alpha}_W^{-1} \|(1 - k) F\|`. :math:`k = 0` is the LMI
of Heijmans et al. (2017, Thm. 3), i.e. the baseline of Carnevale, Teel & Nesic (2007).
Since :math:`k`, :math:`k^2` and :math:`\delta^2` enter affinely, they are cvxpy Parameters:
the problem is compiled once per loop and re-solved for every :math:`(k, \delta)`.

**Time scale.** The program's slack and floor are fixed numbers, so they would weigh
differently on a loop a hundred times faster or slower than 1 rad/s. With :math:`t = t'/\omega`
the loop's matrices and :math:`\delta` are rates (:math:`\tilde A = A/\omega`, ...,
:math:`\tilde\delta = \delta/\omega`), and :math:`P = \omega\tilde P`,
:math:`\gamma = \omega\tilde\gamma` give :math:`\Lambda = \omega^2\tilde\Lambda`, so
the program is solved for the loop in the time unit :math:`1/\omega` (a power of two near the
norm of the loop's matrix, so that the rescaling is exact in binary) and its answer is mapped
back. :math:`\tau` scales as :math:`1/\omega`; the checks below run on the loop as given.

A solver's answer is not a proof. :meth:`LmiProgram.solve` rebuilds :math:`\Lambda` in numpy
from the returned :math:`P` and an inflated :math:`\gamma^2` and requires
:math:`\lambda_{\max}(\Lambda) < 0` and :math:`\lambda_{\min}(P) > 0` with a margin
(``verified='numeric'``). :meth:`LmiProgram.prove` (:func:`prove_exact`) then repeats the
check in exact rational arithmetic (the model's numbers as written, :math:`P` and
:math:`\gamma^2` as the exact binary fractions of the floats) by an :math:`LDL^\top`
factorisation whose pivots must all be positive
(:func:`mati_monitor.certify._exact.is_positive_definite_exact`), and also proves
:math:`L_k \ge M_W \underline{\alpha}_W^{-1}\|(1-k)F\|`
(``verified='exact'``). :meth:`LmiProgram.recheck` repeats both checks for a point loaded
from a file, from its stored :math:`P` and :math:`\gamma^2` alone.
"""

import math
from dataclasses import replace
from fractions import Fraction

import cvxpy as cp
import numpy as np

from mati_monitor.certify._bound import mati_bound
from mati_monitor.certify._exact import (
    L_INFLATION,
    eye_exact,
    is_positive_definite_exact,
    power_of_two_near,
)
from mati_monitor.certify._model import LinearNCS
from mati_monitor.certify._point import KPoint, Verified
from mati_monitor.certify._protocol import Protocol
from mati_monitor.certify._solver import run_solver

__all__ = ['LmiProgram', 'lmi_matrix', 'gain_bound_L', 'check_numeric', 'prove_exact',
           'time_scale', 'gamma_upper', 'PROVE_INFLATIONS']

#: Relative inflations of gamma^2 tried, in order, until the LMI holds with a margin.
INFLATIONS = (1e-7, 1e-6, 1e-5, 1e-4, 1e-3)
#: Required margin, relative to the size of the entries (floating-point error is relative):
#: lambda_max(Lambda) <= -MARGIN * max|Lambda| and lambda_min(P) >= MARGIN * lambda_max(P).
MARGIN = 1e-10
#: Lower bound P >= P_FLOOR I imposed in the program (cvxpy has no strict inequalities), in
#: the program's time unit (see :func:`time_scale`).
P_FLOOR = 1e-7
#: The program asks for Lambda <= -LMI_SLACK I, not Lambda <= 0. Without this slack an
#: interior-point solver may return Lambda tight (to its tolerance, ~1e-9 positive) in a
#: direction without an e-component, where inflating gamma cannot restore the sign. In the
#: program's time unit.
LMI_SLACK = 1e-6
#: Above this size (n_x + n_e) the exact proof is skipped: rational elimination gets slow.
#: Only such a point stays 'numeric'; a point whose exact proof fails is 'failed'.
EXACT_MAX_SIZE = 40
#: Relative inflations of gamma^2 and L_k tried, after the point's own values, when the exact
#: proof fails (the float check can pass where the exact one is a hair short).
PROVE_INFLATIONS = (1e-9, 1e-7, 1e-5)


def gamma_upper(gamma2: float) -> float:
    """The next double above ``sqrt(gamma2)``: sqrt is correctly rounded, so this is
    :math:`\\ge \\sqrt{\\gamma^2}` and the MATI (decreasing in gamma) can only shrink."""
    return math.nextafter(math.sqrt(gamma2), math.inf)


def time_scale(ncs: LinearNCS) -> float:
    """Return the rate :math:`\\omega` the program is solved in: the power of two nearest
    (in ratio) to the spectral norm of :math:`[A, E; C, F]` (1 for a zero loop).

    A power of two makes :math:`A/\\omega`, ... and the mapping back of :math:`P` and
    :math:`\\gamma^2` exact in floating point.
    """
    full = np.block([[ncs.A, ncs.E], [ncs.C, ncs.F]]) if ncs.n_e else ncs.A
    return power_of_two_near(float(np.linalg.norm(full, 2)) if full.size else 0.0)


def _m_w2_exact(protocol: Protocol) -> Fraction:
    # RR and persistent N have M_W = sqrt(l), sqrt(N): their squares are exact integers.
    # Otherwise the number as written.
    if protocol.M_W2_exact is not None:
        return protocol.M_W2_exact
    return Fraction(repr(protocol.M_W)) ** 2


def lmi_matrix(ncs: LinearNCS, protocol: Protocol, P: np.ndarray, gamma2: float, k: float,
               delta: float) -> np.ndarray:
    """Return :math:`\\Lambda` of eq. ``eq_lmi`` in float arithmetic.

    Parameters
    ----------
    ncs : LinearNCS
    protocol : Protocol
    P : numpy.ndarray
        Symmetric (n_x, n_x) matrix.
    gamma2, k, delta : float
        :math:`\\gamma_k^2`, :math:`k` and :math:`\\delta`.

    Returns
    -------
    numpy.ndarray
        The symmetric (n_x + n_e) square matrix that must be negative semidefinite.
    """
    A, E, C, F = ncs.A, ncs.E, ncs.C, ncs.F
    m2, a2, d2 = protocol.M_W ** 2, protocol.alpha_W ** 2, delta * delta
    top_left = A.T @ P + P @ A + d2 * np.eye(ncs.n_x) + m2 * C.T @ C
    top_right = k * m2 * C.T @ F + P @ E
    bottom = -a2 * (gamma2 - d2) * np.eye(ncs.n_e) + m2 * k * k * F.T @ F
    lam = np.block([[top_left, top_right], [top_right.T, bottom]])
    return 0.5 * (lam + lam.T)


def gain_bound_L(ncs: LinearNCS, protocol: Protocol, k: float) -> float:
    """Return :math:`L_k` of eq. ``eq_L_lin``, rounded up by ``L_INFLATION`` and one ulp
    (the float norm's error is far below ``L_INFLATION``; the exact proof checks it)."""
    norm = float(np.linalg.norm((1.0 - k) * ncs.F, 2)) if ncs.n_e else 0.0
    if norm == 0.0:
        return 0.0
    return math.nextafter(protocol.M_W / protocol.alpha_W * norm * (1.0 + L_INFLATION),
                          math.inf)


class LmiProgram:
    """The parametrised LMI of eq. ``eq_lmi`` for one loop, compiled once.

    Parameters
    ----------
    ncs : LinearNCS
        The loop (eq. ``eq_sys_lin``).
    protocol : Protocol
        Supplies :math:`M_W`, :math:`\\underline{\\alpha}_W` and :math:`\\lambda`.
    solver : str
        cvxpy solver name; Clarabel (interior point) by default.

    Attributes
    ----------
    omega : float
        The rate the program is solved in (:func:`time_scale`); ``P`` and ``gamma2`` of the
        returned points are in the loop's own unit.
    solve_seconds : float
        Wall time spent inside the solver, all solves.

    Notes
    -----
    This is the back end (:class:`mati_monitor.certify.Backend`) of linear models.
    """

    #: Name of the program in messages.
    name = 'LMI'
    #: Corollary 1 gives a quadratic V, so uniform global exponential stability.
    stability = 'UGES'

    def __init__(self, ncs: LinearNCS, protocol: Protocol, solver: str = 'CLARABEL') -> None:
        self.ncs = ncs
        self.protocol = protocol
        self.solver = solver
        self.omega = omega = time_scale(ncs)
        n_x, n_e = ncs.n_x, ncs.n_e
        m2, a2 = protocol.M_W ** 2, protocol.alpha_W ** 2
        A, E, C, F = (ncs.A / omega, ncs.E / omega, ncs.C / omega, ncs.F / omega)
        self._k = cp.Parameter(nonneg=True, name='k')
        self._k2 = cp.Parameter(nonneg=True, name='k2')
        self._d2 = cp.Parameter(pos=True, name='delta2')
        self._P = cp.Variable((n_x, n_x), symmetric=True, name='P')
        self._g2 = cp.Variable(name='gamma2')
        P, g2 = self._P, self._g2
        top_left = A.T @ P + P @ A + self._d2 * np.eye(n_x) + m2 * C.T @ C
        top_right = self._k * (m2 * C.T @ F) + P @ E
        bottom = -a2 * g2 * np.eye(n_e) + a2 * self._d2 * np.eye(n_e) \
            + self._k2 * (m2 * F.T @ F)
        lam = cp.bmat([[top_left, top_right], [top_right.T, bottom]])
        constraints = [0.5 * (lam + lam.T) << -LMI_SLACK * np.eye(n_x + n_e),
                       P >> P_FLOOR * np.eye(n_x)]
        self._problem = cp.Problem(cp.Minimize(g2), constraints)
        if not self._problem.is_dpp():  # pragma: no cover - guards the formulation
            raise RuntimeError('the LMI is not DPP: it would be recompiled at every solve')
        self.solve_seconds = 0.0

    def solve(self, k: float, delta: float) -> KPoint:
        """Minimise :math:`\\gamma_k^2` at one :math:`(k, \\delta)` and check the answer.

        Returns
        -------
        KPoint
            ``verified='numeric'`` with the MATI of the checked (inflated) gamma, or
            ``'failed'`` with ``mati_s = 0`` when the solver failed or the check did not pass.
        """
        if not 0.0 <= k < 1.0:
            raise ValueError(f'k must be in [0, 1), found {k!r}')
        L = gain_bound_L(self.ncs, self.protocol, k)
        omega = self.omega
        self._k.value, self._k2.value, self._d2.value = k, k * k, (delta / omega) ** 2
        status, seconds, _ = run_solver(self._problem, self.solver)
        self.solve_seconds += seconds
        if status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) or self._g2.value is None:
            return KPoint(k, 0.0, None, L, status, Verified.FAILED)
        # Back to the loop's own time unit (exact: omega is a power of two).
        P = omega * np.array(self._P.value, dtype=float)
        P = 0.5 * (P + P.T)
        gamma2 = omega * omega * float(self._g2.value)
        checked = check_numeric(self.ncs, self.protocol, P, gamma2, k, delta)
        if checked is None:
            return KPoint(k, 0.0, None, L, status, Verified.FAILED, {'P': P.tolist()})
        gamma = gamma_upper(checked)
        return KPoint(k, mati_bound(gamma, L, self.protocol.lam), gamma, L, status,
                      Verified.NUMERIC, {'P': P.tolist(), 'gamma2': checked,
                                         'gamma2_solver': gamma2})

    def prove(self, point: KPoint, delta: float) -> KPoint:
        """Prove a numerically checked point exactly; see :func:`prove_exact`."""
        return prove_exact(self.ncs, self.protocol, point, delta)

    def recheck(self, point: KPoint | None, delta: float) -> KPoint | None:
        r"""Check a stored point again from its ``P`` and ``gamma2`` alone (e.g. from JSON).

        :math:`L_k` is recomputed and may not exceed the stored one; eq. ``eq_lmi`` is
        rebuilt from ``P`` with the stored (already inflated) :math:`\gamma^2` or a
        slightly larger one (:func:`check_numeric` with ``(0.0,) + INFLATIONS``), and the
        MATI is recomputed from the rechecked values. A point stored as exact is proved
        exactly again.

        Returns
        -------
        KPoint or None
            ``point`` itself if it is None or not a checked point; otherwise the rechecked
            point, with ``verified='failed'`` and ``mati_s=0`` if anything does not hold.
        """
        if point is None or not point.ok:
            return point
        failed = replace(point, verified=Verified.FAILED, mati_s=0.0)
        try:
            P = np.array(point.certificate['P'], dtype=float)
            gamma2 = float(point.certificate['gamma2'])
        except (TypeError, KeyError, ValueError):
            return failed
        L = gain_bound_L(self.ncs, self.protocol, point.k)
        checked = check_numeric(self.ncs, self.protocol, P, gamma2, point.k, delta,
                                inflations=(0.0,) + INFLATIONS)
        if checked is None or L > point.L * (1 + 1e-9):
            return failed
        gamma = gamma_upper(checked)
        fresh = replace(point, gamma=gamma, L=L, verified=Verified.NUMERIC,
                        mati_s=mati_bound(gamma, L, self.protocol.lam),
                        certificate=dict(point.certificate, gamma2=checked))
        return self.prove(fresh, delta) if point.verified == Verified.EXACT else fresh


def check_numeric(ncs: LinearNCS, protocol: Protocol, P: np.ndarray, gamma2: float, k: float,
                  delta: float, inflations: tuple[float, ...] = INFLATIONS) -> float | None:
    """Return the smallest inflated :math:`\\gamma^2` for which eq. ``eq_lmi`` holds.

    The LMI is rebuilt from ``P`` in numpy; it must hold with the margin ``MARGIN``
    relative to the size of its entries, and ``P`` must be positive definite with the same
    relative margin. None when no inflation in ``inflations`` passes (a saved, already
    inflated value is rechecked with ``(0.0,) + INFLATIONS``).
    """
    if not (np.all(np.isfinite(P)) and math.isfinite(gamma2) and gamma2 > 0.0):
        return None
    p_eig = np.linalg.eigvalsh(P)
    if p_eig[0] <= MARGIN * abs(p_eig[-1]):
        return None
    for inflation in inflations:
        g2 = gamma2 * (1.0 + inflation)
        lam = lmi_matrix(ncs, protocol, P, g2, k, delta)
        # Relative, so that the same loop in another time unit passes alike.
        scale = float(np.max(np.abs(lam)))
        if scale > 0.0 and np.linalg.eigvalsh(lam)[-1] <= -MARGIN * scale:
            return g2
    return None


def prove_exact(ncs: LinearNCS, protocol: Protocol, point: KPoint, delta: float) -> KPoint:
    """Turn a numerically checked point into an exact proof, or fail it.

    Rebuilds :math:`-\\Lambda`, :math:`P` and
    :math:`(\\underline\\alpha_W L_k)^2 I - M_W^2 (1-k)^2 F^\\top F` in rational
    arithmetic and requires each to be positive definite, first with the point's own
    :math:`\\gamma^2` and :math:`L_k`, then with both inflated by each of
    :data:`PROVE_INFLATIONS` (the MATI recomputed from the inflated values).

    Returns
    -------
    KPoint
        ``verified='exact'`` when a try holds; ``'failed'`` with ``mati_s = 0`` when none
        does (a failed proof is never reported as ``'numeric'``); unchanged (``'numeric'``)
        only when the loop is too large for an exact proof (:data:`EXACT_MAX_SIZE`).
    """
    if point.verified != Verified.NUMERIC or point.certificate is None:
        return point
    if ncs.n_x + ncs.n_e > EXACT_MAX_SIZE:
        return point
    g2_float = float(point.certificate['gamma2'])
    for eta in (0.0, *PROVE_INFLATIONS):
        g2, L = (g2_float, point.L) if eta == 0.0 else (g2_float * (1.0 + eta),
                                                        point.L * (1.0 + eta))
        if _holds_exact(ncs, protocol, point.certificate['P'], g2, L, point.k, delta):
            if eta == 0.0:
                return replace(point, verified=Verified.EXACT)
            gamma = gamma_upper(g2)
            return replace(point, gamma=gamma, L=L, verified=Verified.EXACT,
                           mati_s=mati_bound(gamma, L, protocol.lam),
                           certificate=dict(point.certificate, gamma2=g2))
    return replace(point, verified=Verified.FAILED, mati_s=0.0)


def _holds_exact(ncs: LinearNCS, protocol: Protocol, P_rows, gamma2: float, L_k: float,
                 k_float: float, delta: float) -> bool:
    A, E, C, F = (ncs.exact[key] for key in ('A', 'E', 'C', 'F'))
    P = np.array([[Fraction(v) for v in row] for row in P_rows], dtype=object)
    P = (P + P.T) / 2
    g2 = Fraction(gamma2)
    k = Fraction(k_float)
    d2 = Fraction(repr(delta)) ** 2
    m2 = _m_w2_exact(protocol)
    a2 = Fraction(repr(protocol.alpha_W)) ** 2
    eye_x, eye_e = eye_exact(ncs.n_x), eye_exact(ncs.n_e)
    top_left = A.T @ P + P @ A + eye_x * d2 + (C.T @ C) * m2
    top_right = (C.T @ F) * (k * m2) + P @ E
    bottom = eye_e * (-a2 * (g2 - d2)) + (F.T @ F) * (m2 * k * k)
    neg_lam = -np.block([[top_left, top_right], [top_right.T, bottom]])
    L = Fraction(L_k)
    l_gap = eye_e * (a2 * L * L) - (F.T @ F) * (m2 * (1 - k) ** 2)
    return bool(is_positive_definite_exact(P) and is_positive_definite_exact(neg_lam)
                and (ncs.n_e == 0 or not F.any() or is_positive_definite_exact(l_gap)))
