"""The MATI bound of eq. eq_bound / eq_bound_sd: reference values, continuity and limits."""

import math
import random
from decimal import Decimal, localcontext

import pytest

from mati_monitor.certify._bound import mati_bound
from mati_monitor.certify._protocol import lambda_upper

LAM = math.sqrt(0.5)
#: mati_bound rounds down by at most this much (its error bound, well-conditioned inputs).
DOWN = 1e-13


def rounded_down(value, reference, rel=DOWN):
    """value <= reference (never rounded up) and not more than rel below it."""
    return reference * (1 - rel) <= value <= reference


def printed_bound(gamma, L, lam):
    """eq_bound exactly as printed in the paper (three branches)."""
    r = math.sqrt(abs((gamma / L) ** 2 - 1))
    if lam == 0.0:
        if gamma > L:
            return math.atan(r) / (L * r)
        if gamma < L:
            return math.atanh(r) / (L * r)
        return 1.0 / L
    D = 2 * lam / (1 + lam) * (gamma / L - 1) + 1 + lam
    if gamma > L:
        return math.atan(r * (1 - lam) / D) / (L * r)
    if gamma < L:
        return math.atanh(r * (1 - lam) / D) / (L * r)
    return (1 - lam) / (L * (1 + lam))


@pytest.mark.parametrize('gamma, L', [(6.3, 1.2), (1.08, 0.129), (0.5, 2.0), (0.2, 3.0),
                                      (2.0, 1.999), (3.0, 0.01)])
@pytest.mark.parametrize('lam', [0.0, 0.3, LAM, 0.95])
def test_matches_printed_branches(gamma, L, lam):
    assert mati_bound(gamma, L, lam) == pytest.approx(printed_bound(gamma, L, lam), rel=1e-12)


@pytest.mark.parametrize('lam', [0.0, 0.2, LAM])
def test_continuous_at_gamma_equal_L(lam):
    at = mati_bound(1.0, 1.0, lam)
    expected = 1.0 if lam == 0.0 else (1 - lam) / (1 + lam)
    assert rounded_down(at, expected)
    for eps in (1e-3, 1e-6, 1e-9, 1e-12):
        above, below = mati_bound(1.0 + eps, 1.0, lam), mati_bound(1.0 - eps, 1.0, lam)
        assert abs(above - at) < 2 * eps and abs(below - at) < 2 * eps
        assert above < at < below  # decreasing in gamma


@pytest.mark.parametrize('lam', [0.1, LAM, 0.9])
def test_limit_L_to_zero(lam):
    gamma = 1.7
    limit = (math.atan(1 / lam) - math.atan(lam)) / gamma
    assert rounded_down(mati_bound(gamma, 0.0, lam), limit * (1 + 1e-15))
    for L in (1e-4, 1e-8, 1e-12):
        assert mati_bound(gamma, L, lam) == pytest.approx(limit, rel=2 * L)
        assert mati_bound(gamma, L, lam) < limit


def test_sampled_data_limit_L_to_zero():
    assert rounded_down(mati_bound(2.0, 0.0, 0.0), math.pi / 4)
    assert mati_bound(2.0, 1e-9, 0.0) == pytest.approx(math.pi / 4, rel=1e-8)


def test_decreasing_in_gamma_and_L():
    for lam in (0.0, LAM):
        assert mati_bound(1.0, 0.5, lam) > mati_bound(1.1, 0.5, lam) > mati_bound(1.1, 0.6, lam)


def test_paper_example1_numbers():
    # gamma, L of the paper's Example 1 give its tau bounds (sampled data), to rounding.
    assert mati_bound(2.151, 2.0, 0.0) == pytest.approx(0.4762, abs=2e-4)
    assert mati_bound(1.544, 0.738, 0.0) == pytest.approx(0.7909, abs=3e-4)


@pytest.mark.parametrize('args', [(0.0, 1.0, 0.5), (-1.0, 1.0, 0.5), (1.0, -1.0, 0.5),
                                  (1.0, 1.0, 1.0), (1.0, 1.0, -0.1), (math.nan, 1.0, 0.5),
                                  (1.0, math.inf, 0.5)])
def test_rejects_bad_arguments(args):
    with pytest.raises(ValueError):
        mati_bound(*args)


# -- a certificate never rounds up (issue 10 §5): a 50-digit reference -------------------------
def _atan(x):
    """arctan of a Decimal (current context precision), by halving the argument."""
    if x < 0:
        return -_atan(-x)
    halvings = 0
    while x > Decimal('0.1'):
        x = x / (1 + (1 + x * x).sqrt())
        halvings += 1
    term, total, n, x2 = x, x, 1, x * x
    while abs(term) > Decimal(10) ** -60:
        term = -term * x2
        n += 2
        total += term / n
    return total * (2 ** halvings)


def _atanh(x):
    return ((1 + x) / (1 - x)).ln() / 2


def reference_bound(gamma, L, lam):
    """eq_bound's printed branches in 50-digit decimal arithmetic from the exact doubles."""
    with localcontext() as ctx:
        ctx.prec = 50
        g, ll, la = Decimal(gamma), Decimal(L), Decimal(lam)
        ratio = g / ll
        r = abs(ratio * ratio - 1).sqrt()
        if la == 0:
            arg = r
        else:
            D = 2 * la / (1 + la) * (ratio - 1) + 1 + la
            arg = r * (1 - la) / D
        value = (_atan(arg) if ratio > 1 else _atanh(arg)) / (ll * r)
        return float(value.next_minus()) if value > 0 else 0.0  # a double <= the true value


def test_never_above_the_exact_value_on_random_inputs():
    rng = random.Random(20261214)
    worst = 0.0
    for _ in range(400):
        gamma = 10 ** rng.uniform(-2, 2)
        L = gamma * 10 ** rng.uniform(-3, 1.5)
        lam = rng.choice([0.0, LAM, lambda_upper(4), rng.uniform(0.01, 0.99)])
        if abs(gamma / L - 1) < 1e-6:
            continue
        got, ref = mati_bound(gamma, L, lam), reference_bound(gamma, L, lam)
        assert got <= ref, (gamma, L, lam, got, ref)
        worst = max(worst, 1 - got / ref)
    assert worst < 1e-9   # rounded down, but not by much


def test_lambda_rounds_up():
    # math.sqrt(3/4) is below sqrt(3)/2: the bound, decreasing in lambda, would round up.
    from fractions import Fraction
    for n in range(2, 40):
        lam = lambda_upper(n)
        assert Fraction(lam) ** 2 >= Fraction(n - 1, n)
        assert Fraction(math.nextafter(lam, 0.0)) ** 2 < Fraction(n - 1, n)
    assert lambda_upper(4) > math.sqrt(3 / 4)
