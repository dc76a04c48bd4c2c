"""Tests of the streaming quantile sketch against numpy."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mati_monitor.monitor._quantiles import DEFAULT_REL_ERROR, QuantileSketch

LEVELS = (0.0, 0.01, 0.25, 0.5, 0.9, 0.99, 1.0)
# The documented bound, plus float rounding of numpy's own interpolation.
REL = DEFAULT_REL_ERROR
ABS = 1e-6


def _close(estimate: float, reference: float) -> bool:
    return abs(estimate - reference) <= REL * abs(reference) + ABS


@settings(max_examples=200, deadline=None)
@given(st.lists(st.integers(min_value=0, max_value=10**13), min_size=1, max_size=300))
def test_quantiles_within_documented_error_of_numpy(values):
    sketch = QuantileSketch()
    sketch.update(values)
    data = np.array(values, dtype=np.float64)
    estimates = sketch.quantiles(LEVELS)
    for q, estimate in zip(LEVELS, estimates, strict=True):
        reference = float(np.quantile(data, q))
        assert _close(estimate, reference), (q, estimate, reference)
    assert sketch.quantile(0.0) == min(values)
    assert sketch.quantile(1.0) == max(values)


@settings(max_examples=100, deadline=None)
@given(st.lists(st.integers(min_value=0, max_value=10**15), min_size=1, max_size=100))
def test_exact_moments(values):
    sketch = QuantileSketch()
    sketch.update(values)
    assert sketch.count == len(values)
    assert sketch.total == sum(values)
    assert sketch.min == min(values)
    assert sketch.max == max(values)
    # Python's int / int is correctly rounded: exactly the float nearest the true mean.
    assert sketch.mean == sum(values) / len(values)


def test_relative_error_at_bin_edges():
    # A lone middle sample is represented by its bin; probe the edges where rounding bites.
    sketch = QuantileSketch()
    gamma = sketch._gamma
    probes = []
    for k in range(0, 1500, 7):
        edge = sketch.lo * gamma ** k
        probes += [edge * (1 - 1e-12), edge, edge * (1 + 1e-12)]
    worst = 0.0
    for x in probes:
        if not 2.0 <= x <= 1e13 - 1:
            continue
        probe = QuantileSketch()
        probe.update((1.0, x, 1e13))
        estimate = probe.quantile(0.5)
        worst = max(worst, abs(estimate - x) / x)
    assert worst <= REL
    assert worst > 0.9 * REL  # the bound is tight, so the probes did reach the edges


def test_empty_and_invalid():
    sketch = QuantileSketch()
    assert sketch.quantiles((0.5, 0.99)) == (None, None)
    assert sketch.mean is None and sketch.min is None and sketch.max is None
    for bad in (-1, -0.5, math.nan, math.inf):
        with pytest.raises(ValueError):
            sketch.add(bad)
    assert sketch.count == 0
    sketch.add(5)
    for q in (-0.1, 1.5):
        with pytest.raises(ValueError, match='quantile level'):
            sketch.quantile(q)
    with pytest.raises(ValueError, match='rel_error'):
        QuantileSketch(rel_error=0.0)
    with pytest.raises(ValueError, match='lo < hi'):
        QuantileSketch(lo=10.0, hi=1.0)


def test_memory_is_bounded_and_clear_forgets():
    sketch = QuantileSketch()
    cells = sketch.bins
    assert cells < 1600  # 1 % over [1 ns, 1e4 s]
    rng = np.random.default_rng(7)
    sketch.update(rng.integers(1, 10**14, size=20_000).tolist())  # some above hi
    assert sketch.bins == cells
    assert sketch.quantile(1.0) == sketch.max
    sketch.clear()
    assert sketch.count == 0 and sketch.quantile(0.5) is None


def test_out_of_range_values_are_clamped_to_min_and_max():
    sketch = QuantileSketch(lo=1000.0, hi=1e6)
    sketch.update([0, 0, 5, 2e7, 3e7])
    assert sketch.quantile(0.0) == 0.0
    assert sketch.quantile(0.25) == 0.0  # underflow cell represented by min
    assert sketch.quantile(1.0) == 3e7
    assert 0.0 <= sketch.quantile(0.5) <= 1000.0


def test_coarser_tolerance_is_honoured():
    rng = np.random.default_rng(3)
    values = rng.lognormal(10, 2, size=5000)
    sketch = QuantileSketch(rel_error=0.05)
    sketch.update(values.tolist())
    assert sketch.bins < 400
    for q in LEVELS:
        reference = float(np.quantile(values, q))
        assert abs(sketch.quantile(q) - reference) <= 0.05 * reference
