"""The MATI bound of eq. eq_bound / eq_bound_sd: reference values, continuity and limits."""

import math

import pytest

from mati_monitor.certify.bound import mati_bound

LAM = math.sqrt(0.5)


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
    assert at == pytest.approx(expected, rel=1e-15)
    for eps in (1e-3, 1e-6, 1e-9, 1e-12):
        above, below = mati_bound(1.0 + eps, 1.0, lam), mati_bound(1.0 - eps, 1.0, lam)
        assert abs(above - at) < 2 * eps and abs(below - at) < 2 * eps
        assert above < at < below  # decreasing in gamma


@pytest.mark.parametrize('lam', [0.1, LAM, 0.9])
def test_limit_L_to_zero(lam):
    gamma = 1.7
    limit = (math.atan(1 / lam) - math.atan(lam)) / gamma
    assert mati_bound(gamma, 0.0, lam) == pytest.approx(limit, rel=1e-15)
    for L in (1e-4, 1e-8, 1e-12):
        assert mati_bound(gamma, L, lam) == pytest.approx(limit, rel=2 * L)
        assert mati_bound(gamma, L, lam) < limit


def test_sampled_data_limit_L_to_zero():
    assert mati_bound(2.0, 0.0, 0.0) == pytest.approx(math.pi / 4, rel=1e-15)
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
