r"""The MATI bound :math:`\tau(\gamma, L, \lambda)` of eq. ``eq_bound`` and ``eq_bound_sd``.

The three branches of eq. ``eq_bound`` (:math:`\gamma > L`, :math:`=`, :math:`<`) are one
analytic function. With :math:`a = L/\gamma`, :math:`c^2 = 1 - a^2` and

.. math:: q = \frac{1 - \lambda^2}{2\lambda + a (1 + \lambda^2)},

the bound is :math:`\tau = (q/\gamma)\, S(c^2 q^2)` with :math:`S(z) = \arctan(\sqrt z)/\sqrt z`
for :math:`z > 0`, :math:`\operatorname{arctanh}(\sqrt{-z})/\sqrt{-z}` for :math:`z < 0` and
:math:`S(0) = 1`. This is the time :math:`\phi` of eq. ``eq_phi`` needs to fall from
:math:`1/\lambda` to :math:`\lambda`. Evaluating it this way avoids the cancellation of the
printed branches near :math:`\gamma = L` and stays exact as :math:`L \to 0`, where the
improved certificate of Table 1 sits (:math:`k \to 1`): there
:math:`q \to (1-\lambda^2)/(2\lambda)` and
:math:`\tau \to (\arctan(1/\lambda) - \arctan\lambda)/\gamma`.
For sampled data (:math:`\lambda = 0`), :math:`q = \gamma/L` and the formula is
``eq_bound_sd``; then the MATI must stay strictly below the bound.

**Rounding.** The returned value is rounded *down*: the float evaluation's error is bounded
(:func:`_relative_error_bound`: a few ulps per operation, amplified where ``arctanh`` is
ill-conditioned near 1) and four times that bound is subtracted, then one more ulp. With
gamma, L and lambda rounded up by the callers, a certified MATI can only shrink.
"""

import math

__all__ = ['mati_bound']

# Below this |z| the series of S is exact to double precision (next term ~ z**4 / 9).
_SERIES_LIMIT = 1e-4
_EPS = 2.0 ** -52


def _relative_error_bound(a: float, q: float, z: float) -> float:
    """A bound on the relative float error of ``q / gamma * S(z)`` as evaluated below.

    q: a few operations on positive terms (<= 6 eps with gamma's division); z = (1 - a^2) q^2
    has an absolute error dz <= 3 eps (max(1, a^2) q^2 + |z|). With w = sqrt(|z|) and
    c = w / ((1 - w^2) arctanh w) for z < 0 (w / ((1 + w^2) arctan w) for z > 0), the
    relative sensitivity of S to z is |c - 1| / (2 |z|) (<= 1/3 near z = 0) and the arctanh /
    arctan evaluation (2 eps in w, 2 eps in the function) is amplified by at most max(1, c).
    """
    dz = 3.0 * _EPS * (max(1.0, a * a) * q * q + abs(z))
    if abs(z) < _SERIES_LIMIT:
        return _EPS * 16.0 + dz / 3.0
    w = math.sqrt(abs(z))
    c = w / ((1.0 - w * w) * math.atanh(w)) if z < 0.0 else w / ((1.0 + w * w) * math.atan(w))
    return _EPS * (12.0 + 4.0 * max(1.0, c)) + abs(c - 1.0) / (2.0 * abs(z)) * dz


def _s(z: float) -> float:
    if abs(z) < _SERIES_LIMIT:
        return 1.0 - z / 3.0 + z * z / 5.0 - z ** 3 / 7.0
    if z > 0.0:
        w = math.sqrt(z)
        return math.atan(w) / w
    w = math.sqrt(-z)
    return math.atanh(w) / w


def mati_bound(gamma: float, L: float, lam: float) -> float:
    r"""Return the MATI bound of eq. ``eq_bound`` (``eq_bound_sd`` when ``lam == 0``).

    Parameters
    ----------
    gamma : float
        :math:`\mathcal{L}_2` gain :math:`\gamma > 0` of eq. ``eq_V_bound``.
    L : float
        Growth bound :math:`L \ge 0` of eq. ``eq_h`` (0 is the limit :math:`k \to 1`).
    lam : float
        :math:`\lambda \in [0, 1)` of eq. ``eq_w_jump``.

    Returns
    -------
    float
        The bound in seconds, rounded down (module docs). For ``lam > 0`` any MATI up to and
        including it is certified; for ``lam == 0`` (sampled data) the MATI must be strictly
        smaller.

    Raises
    ------
    ValueError
        If an argument is outside its range or not finite.

    Examples
    --------
    >>> round(mati_bound(1.0, 1.0, 0.5), 12)   # gamma = L: (1 - lam) / (L (1 + lam))
    0.333333333333
    """
    if not (math.isfinite(gamma) and gamma > 0.0):
        raise ValueError(f'gamma must be finite and > 0, found {gamma!r}')
    if not (math.isfinite(L) and L >= 0.0):
        raise ValueError(f'L must be finite and >= 0, found {L!r}')
    if not (math.isfinite(lam) and 0.0 <= lam < 1.0):
        raise ValueError(f'lambda must be in [0, 1), found {lam!r}')
    a = L / gamma
    if lam == 0.0:
        if a == 0.0:
            return math.nextafter(math.pi / (2.0 * gamma) * (1.0 - 8.0 * _EPS), 0.0)
        q = 1.0 / a
    else:
        q = (1.0 - lam * lam) / (2.0 * lam + a * (1.0 + lam * lam))
    z = (1.0 - a * a) * q * q
    tau = q / gamma * _s(z)
    return math.nextafter(tau * (1.0 - 4.0 * _relative_error_bound(a, q, z)), 0.0)
