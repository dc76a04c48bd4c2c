r"""The independent grid check of an SOS certificate: eq. ``eq_V_bound`` on dense grids.

This path shares no code with the Gram matrices and the coefficient matching of
:mod:`mati_monitor.certify.sos._exact`: it evaluates :math:`f`, :math:`g` and :math:`V` in
floating point at the actual parameter values. A grid check is not a proof over a continuum;
it only guards the exact proof against a modelling slip.
"""

import math
from typing import Any

import numpy as np

from mati_monitor.certify._polynomial import Polynomial
from mati_monitor.certify._polynomial_loop import PolynomialLoop
from mati_monitor.certify._protocol import Protocol

__all__ = ['make_grids', 'grid_check']

# Relative tolerance of the float evaluation of eq_V_bound.
_GRID_TOL = 1e-9


def make_grids(loop: PolynomialLoop, points: int, radius: float) -> list[dict[str, Any]]:
    """The two grids (half-width ``radius`` and ``radius / 50``, about ``points`` points each)
    with :math:`f` and :math:`g` evaluated on them (they do not depend on k, V, gamma)."""
    nxe = len(loop.states) + len(loop.errors)
    par_axes = [np.array([float(lo)]) if lo == hi else np.linspace(float(lo), float(hi), 7)
                for lo, hi in loop.parameters.values()]
    par_count = math.prod(len(a) for a in par_axes)
    per_axis = max(5, int((points / par_count) ** (1.0 / nxe)))
    per_axis += 1 - per_axis % 2   # odd: 0 is on the grid
    grids = []
    for half in (radius, radius / 50.0):
        axes = [np.linspace(-half, half, per_axis)] * nxe + par_axes
        mesh = np.meshgrid(*axes, indexing='ij')
        values = {n: a.ravel() for n, a in zip(loop.variables, mesh, strict=True)}
        grids.append({
            'values': values,
            'x': np.array([values[n] for n in loop.states]),
            'e': np.array([values[n] for n in loop.errors]),
            'f': np.array([fi.evaluate_array(values) for fi in loop.f]),
            'g': np.array([gi.evaluate_array(values) for gi in loop.g]),
        })
    return grids


def grid_check(loop: PolynomialLoop, protocol: Protocol, G_float: np.ndarray,
               grids: list[dict[str, Any]], radius: float, epsilon_V: float, k: float,
               delta: float, gamma: float, V: Polynomial) -> dict[str, Any]:
    r"""Evaluate eq. ``eq_V_bound`` on two dense grids of :math:`(x, e, d)`.

    The inequality :math:`\langle\nabla V, f\rangle \le -\delta^2\|x\|^2 - \delta^2 W^2 -
    H_k^2 + \gamma^2 W^2` is evaluated in floating point at the actual parameter values
    (not the vertices), with :math:`H_k = M_W\|g - (1-k)Ge\|` from :math:`g` itself and
    :math:`W = \underline\alpha_W\|e\|` (the worst :math:`W` for :math:`\gamma \ge \delta`;
    :math:`W = \|e\|` for TOD and sampled data). This path shares no code with the Gram
    matrices and the coefficient matching. A point is a violation if the margin is below
    ``-1e-9`` times the sum of the magnitudes of the terms; :math:`V \ge \epsilon_V \|x\|^2`
    is checked on the same points. ``grids`` are from :func:`make_grids` with half-width
    ``radius``; ``G_float`` is :math:`G` as floats.

    Returns
    -------
    dict
        ``points``, ``violations``, ``min_margin`` (the smallest rhs - lhs),
        ``min_normalized`` (of margin / (|x|^2 + |e|^2)), ``V_violations``.
    """
    p = protocol
    dV = [V.diff(n) for n in loop.states]
    totals = {'points': 0, 'violations': 0, 'min_margin': math.inf,
              'min_normalized': math.inf, 'V_violations': 0}
    for grid in grids:
        values, xs, es, fs, gs = (grid[key] for key in ('values', 'x', 'e', 'f', 'g'))
        grad = np.array([d.evaluate_array(values) for d in dV])
        lhs = np.sum(grad * fs, axis=0)
        h = gs - (1.0 - k) * (G_float @ es)
        h2 = p.M_W ** 2 * np.sum(h * h, axis=0)
        x2 = np.sum(xs * xs, axis=0)
        w2 = p.alpha_W ** 2 * np.sum(es * es, axis=0)
        rhs = -delta ** 2 * x2 - delta ** 2 * w2 - h2 + gamma ** 2 * w2
        margin = rhs - lhs
        scale = np.abs(lhs) + delta ** 2 * (x2 + w2) + h2 + gamma ** 2 * w2
        norm2 = x2 + np.sum(es * es, axis=0)
        nonzero = norm2 > 0
        v_raw = V.evaluate_array(values)
        v_val = v_raw - epsilon_V * x2
        totals['points'] += int(margin.size)
        totals['violations'] += int(np.count_nonzero(margin < -_GRID_TOL * scale))
        totals['min_margin'] = min(totals['min_margin'], float(margin.min()))
        totals['min_normalized'] = min(totals['min_normalized'],
                                       float((margin[nonzero] / norm2[nonzero]).min()))
        v_scale = np.abs(v_raw) + epsilon_V * x2
        totals['V_violations'] += int(np.count_nonzero(v_val < -_GRID_TOL * v_scale))
    totals['radius'] = radius
    return totals

