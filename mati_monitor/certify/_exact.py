r"""Exact rational arithmetic shared by the LMI and the SOS certificates.

A solver returns floats; a proof needs exact arithmetic. Both back ends turn the returned
matrices into :class:`fractions.Fraction` (every double is an exact binary fraction) and
decide positive definiteness exactly with :func:`is_positive_definite_exact`. Both solve in
a rescaled time unit :math:`1/\omega` with :math:`\omega` a power of two
(:func:`power_of_two_near`), so that the rescaling and the mapping back are exact in binary,
and both round :math:`L_k` up by :data:`L_INFLATION` so that rounding can only make the
reported MATI smaller (eq. ``eq_bound`` decreases in :math:`L`).
"""

import math
from collections.abc import Iterable
from fractions import Fraction

import numpy as np

__all__ = ['L_INFLATION', 'is_positive_definite_exact', 'fraction_matrix', 'eye_exact',
           'power_of_two_near']

#: L_k is rounded up by this relative amount so that the exact check of eq_L_lin (and the
#: float spectral norm of the SOS growth bound) errs only towards a smaller MATI.
L_INFLATION = 1e-12


def is_positive_definite_exact(S) -> bool:
    """Decide exactly whether a symmetric matrix of Fractions is positive definite.

    Parameters
    ----------
    S : numpy.ndarray or sequence of sequences
        Square, symmetric; entries Fractions or ints. It is not modified.

    Returns
    -------
    bool
        Decided by symmetric Gaussian elimination (:math:`LDL^\\top` without pivoting): a
        symmetric matrix is positive definite iff every pivot is positive (Sylvester's
        criterion).
    """
    n = len(S)
    work = [[Fraction(S[i][j]) for j in range(n)] for i in range(n)]
    for p in range(n):
        pivot = work[p][p]
        if pivot <= 0:
            return False
        row = work[p]
        for i in range(p + 1, n):
            factor = work[i][p] / pivot
            if factor:
                target = work[i]
                for j in range(p + 1, n):
                    target[j] -= factor * row[j]
    return True


def fraction_matrix(values: Iterable[Iterable[float]]) -> list[list[Fraction]]:
    """Each float of a matrix as the exact binary fraction it is (rows of Fractions)."""
    return [[Fraction(float(v)) for v in row] for row in values]


def eye_exact(n: int) -> np.ndarray:
    """The (n, n) identity as a numpy object array of Fractions."""
    out = np.full((n, n), Fraction(0), dtype=object)
    for i in range(n):
        out[i, i] = Fraction(1)
    return out


def power_of_two_near(rate: float) -> float:
    """The power of two nearest to ``rate`` in ratio; 1 for 0 or a non-finite rate."""
    if not math.isfinite(rate) or rate <= 0.0:
        return 1.0
    # Far from float range limits, so that scaled data and the mapping back stay exact.
    return math.ldexp(1.0, max(-200, min(200, round(math.log2(rate)))))
