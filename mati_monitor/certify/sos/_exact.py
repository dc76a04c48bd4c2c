r"""The exact verification of SOS certificates: Gram matrices checked in rational arithmetic.

A solver's Gram matrices only nearly match the polynomial :math:`p` of eq. ``eq_poly``.
:func:`exact_target` computes the coefficients :math:`p` must have, exactly, at one vertex
of the parameter box; :func:`check_gram` writes the exact residual into the Gram matrix and
decides :math:`Q + R \succ 0` exactly (or, for large bases, by a rigorous floating-point
eigenvalue bound). :class:`SosCertificate` is what a verified point records; its
:meth:`SosCertificate.to_json` form is the certificate saved in files.
"""

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from fractions import Fraction
from typing import Any

import numpy as np

from mati_monitor.certify._exact import fraction_matrix, is_positive_definite_exact
from mati_monitor.certify._polynomial import Polynomial
from mati_monitor.certify._protocol import Protocol
from mati_monitor.certify.sos._basis import Gram, SosStructure

__all__ = ['GramCheck', 'check_gram', 'exact_target', 'GramRecord', 'SosCertificate',
           'display_V', 'finite']

# Relative bound on the rounding of M_W and alpha_W to doubles: used to make M_W^2 an upper
# and alpha_W^2 a lower bound of the true constants in the exact check.
_CONSTANT_SLACK = Fraction(1, 2 ** 48)


@dataclass(frozen=True)
class GramCheck:
    """The outcome of :func:`check_gram` for one Gram matrix."""

    ok: bool
    residual: float      # largest |coefficient residual|
    bound: float         # row-sum bound on ||R||
    min_eig: float       # smallest eigenvalue of the solver's Gram matrix (float)
    method: str          # 'exact', 'numeric' or the reason of failure


def check_gram(gram: Gram, target: list[Fraction], q_float: np.ndarray,
               exact_limit: int | None) -> GramCheck:
    r"""Check that ``target`` (exact coefficients) is :math:`z^\top (Q + R) z`, :math:`Q + R
    \succ 0`.

    The residual :math:`r = \text{target} - \text{coef}(z^\top Q z)` is computed exactly.
    Every residual coefficient :math:`r_s` is written as :math:`z^\top R z` by putting it on
    the diagonal entry :math:`R_{ii}` if :math:`s = 2\alpha_i`, otherwise spreading it evenly
    over the pairs :math:`(i, j)` with :math:`\alpha_i + \alpha_j = s` (:math:`R` symmetric);
    a nonzero :math:`r_s` with no pair at all cannot be absorbed and fails the check. Then
    target :math:`= z^\top (Q + R) z` holds exactly, and target is SOS if :math:`Q + R \succ 0`,
    which is decided exactly (rational elimination) for bases up to ``exact_limit``
    (:data:`mati_monitor.certify.sos.EXACT_LIMIT`; None: always); above that, numerically:
    :math:`M = Q + R` rounded to doubles must have a computed
    :math:`\lambda_{\min} > (8N + 1)\,\epsilon_{\rm mach} \|M\|_F`, which covers the rounding of
    :math:`M` and the backward error of LAPACK's symmetric eigensolver (Weyl's inequality).
    """
    size = len(gram.basis)
    q_float = (q_float + q_float.T) / 2.0
    q = fraction_matrix(q_float)
    r_mat = [[Fraction(0)] * size for _ in range(size)]
    worst = Fraction(0)
    for s, plist in enumerate(gram.pairs):
        have = sum((q[i][j] for i, j in plist), Fraction(0))
        res = target[s] - have
        if not res:
            continue
        worst = max(worst, abs(res))
        if not plist:
            return GramCheck(False, float(worst), math.inf, math.nan,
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
        return GramCheck(ok, float(worst), float(bound), min_eig,
                          'exact' if ok else 'Gram matrix not positive definite')
    # Rounding Q + R to doubles moves each entry by <= eps/2 relatively, and LAPACK's
    # eigenvalues are those of a matrix within c N eps |M| (backward stability).
    total_f = np.array([[float(v) for v in row] for row in total])
    rounding = (8.0 * size + 1.0) * np.finfo(float).eps * float(np.linalg.norm(total_f))
    ok = float(np.linalg.eigvalsh(total_f)[0]) > rounding
    return GramCheck(ok, float(worst), float(bound), min_eig,
                      'numeric' if ok else 'Gram matrix eigenvalue below the rounding bound')


def exact_target(structure: SosStructure, protocol: Protocol, vi: int,
                 coef: Sequence[Fraction], gamma2: Fraction, delta: Fraction,
                 s: Fraction) -> list[Fraction]:
    r"""Exact coefficients of :math:`p` (eq. ``eq_poly``) at vertex ``vi``, over
    ``structure.gram.monos``.

    Parameters
    ----------
    structure : SosStructure
    protocol : Protocol
        :math:`M_W^2` is rounded up and :math:`\underline\alpha_W^2` down by
        :math:`2^{-48}` relative, so that they bound the true constants.
    vi : int
        Vertex index.
    coef : sequence of Fraction
        :math:`V`'s coefficients (program's time unit).
    gamma2, delta, s : Fraction
        :math:`\gamma^2`, :math:`\delta` (program's time unit) and :math:`1 - k`.
    """
    m2 = Fraction(protocol.M_W) ** 2 * (1 + _CONSTANT_SLACK)
    a2 = Fraction(protocol.alpha_W) ** 2 * (1 - _CONSTANT_SLACK)
    d2 = delta * delta
    ee, xx, GG = structure.ee, structure.xx, structure.GG
    gg, ge = structure.gg[vi], structure.ge[vi]
    out = []
    q_rows = structure.q[vi]
    for r in range(len(structure.gram.monos)):
        value = sum((c * q[r] for c, q in zip(coef, q_rows, strict=True)), Fraction(0))
        value += (gamma2 - d2) * a2 * ee[r] - d2 * xx[r]
        value -= m2 * (gg[r] - 2 * s * ge[r] + s * s * GG[r])
        out.append(value)
    return out


@dataclass(frozen=True)
class GramRecord:
    """The Gram data of an SOS certificate (program's time unit).

    Attributes
    ----------
    basis : list of str
        The Gram basis :math:`z`.
    vertices : list of dict
        Vertices of the box of parameter monomials (monomial text -> value).
    Q : list
        One Gram matrix per vertex, as the solver returned it.
    V_basis : list of str
        Basis of :math:`V - \\epsilon_V\\|x\\|^2`.
    Q_V : list
        Its Gram matrix.
    margin : float
        :math:`\\mu` of :math:`Q \\succeq \\mu I` in the program.
    min_eigenvalue : float
        Smallest eigenvalue of the solver's Gram matrices (float).
    """

    basis: list[str]
    vertices: list[dict[str, float]]
    Q: list[list[list[float]]]
    V_basis: list[str]
    Q_V: list[list[float]]
    margin: float
    min_eigenvalue: float


@dataclass(frozen=True)
class SosCertificate:
    """What proves one SOS point; :meth:`to_json` is its saved form (the field names are the
    JSON keys, in this order).

    Attributes
    ----------
    V : str
        V with 6 significant digits, solver noise below 1e-9 of the largest coefficient
        dropped (:func:`display_V`).
    V_exact : str
        The checked V, exactly.
    V_coefficients : dict
        Monomial text -> coefficient (loop's unit).
    epsilon_V : float
    time_scale : float
        :math:`\\omega`: the Gram data and residuals are in the program's unit, all else in
        the loop's.
    gamma_solver : float
        The solver's :math:`\\gamma`.
    gamma_checked : float or None
        The inflated :math:`\\gamma` that passed (None when none passed).
    inflation : float or None
        Its relative inflation.
    G : list of list of float
        :math:`\\partial g/\\partial e` at the origin.
    gram : GramRecord
    solver_residual : float
        Largest coefficient mismatch at the solver's gamma.
    residual : float
        The same at the checked gamma, inflation included: what :math:`R` absorbs.
    residual_bound : float
        Largest row sum of :math:`|R|`.
    proof : list of str
        The methods that decided the Gram checks (``'exact'``, ``'numeric'``, or a reason).
    grid_check : dict
        :meth:`mati_monitor.certify.sos.SosProgram.grid_check`.
    """

    V: str
    V_exact: str
    V_coefficients: dict[str, float]
    epsilon_V: float
    time_scale: float
    gamma_solver: float
    gamma_checked: float | None
    inflation: float | None
    G: list[list[float]]
    gram: GramRecord
    solver_residual: float
    residual: float
    residual_bound: float
    proof: list[str]
    grid_check: dict[str, Any]

    def to_json(self) -> dict[str, Any]:
        """The certificate as strict JSON data (non-finite floats become None)."""
        return finite(dataclasses.asdict(self))


def display_V(V: Polynomial) -> str:
    """V with 6 significant digits, without terms below 1e-9 of the largest (solver noise)."""
    top = max((abs(c) for c in V.terms.values()), default=Fraction(0))
    kept = {m: c for m, c in V.terms.items() if abs(c) > top * Fraction(1, 10 ** 9)}
    return Polynomial(V.variables, kept).text(digits=6)


def finite(obj: Any) -> Any:
    """Replace non-finite floats by None so that the certificate is strict JSON."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {key: finite(v) for key, v in obj.items()}
    if isinstance(obj, list):
        return [finite(v) for v in obj]
    return obj

