"""Tests of the SOS certificates for polynomial loops (the paper's Example 1 and Example 2)."""

import json
import math
from dataclasses import replace
from fractions import Fraction

import cvxpy as cp
import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from mati_monitor.certify._bound import mati_bound
from mati_monitor.certify._exact import L_INFLATION
from mati_monitor.certify._polynomial import parse_expression
from mati_monitor.certify._polynomial_loop import parse_polynomial_section
from mati_monitor.certify._protocol import make_protocol
from mati_monitor.certify._search import search_k
from mati_monitor.certify.sos._program import MAX_VERTICES, SosProgram
from mati_monitor.errors import ModelError

DELTA = 0.1
SD = make_protocol('sampled-data', 1)
TOD2 = make_protocol('TOD', 2)

# The paper's Example 2: x' = A x + E e, e' = C x + F e with A = A_P - B_P K, E = -B_P K,
# C = -A, F = -E.
A_P = np.array([[-4.0, 1.0], [-2.0, 3.0]]) / 5.0
B_P = np.array([[-1.0], [2.0]])
K = np.array([[-0.2, 0.5]])
A2 = A_P - B_P @ K
E2 = -B_P @ K
C2, F2 = -A2, -E2


@pytest.fixture(scope='module')
def example1(request):
    path = request.config.rootpath / 'config' / 'example1.yaml'
    doc = yaml.safe_load(path.read_text())
    return parse_polynomial_section(doc['polynomial'], 'example1.yaml')


@pytest.fixture(scope='module')
def prog1(example1):
    return SosProgram(example1, SD)


@pytest.fixture(scope='module')
def search1(prog1):
    return search_k(lambda k: prog1.solve(k, DELTA))


def _linear_section(A, E, C, F):
    def rows(M, N):
        return [' + '.join([f'({float(M[i, j])!r})*x{j + 1}' for j in range(M.shape[1])]
                           + [f'({float(N[i, j])!r})*e{j + 1}' for j in range(N.shape[1])])
                for i in range(M.shape[0])]
    return {'states': [f'x{i + 1}' for i in range(A.shape[0])],
            'errors': [f'e{i + 1}' for i in range(E.shape[1])],
            'f': rows(A, E), 'g': rows(C, F), 'V_degree': 2}


@pytest.fixture(scope='module')
def prog2():
    loop = parse_polynomial_section(_linear_section(A2, E2, C2, F2), 'example2')
    return SosProgram(loop, TOD2)


def _lmi_gamma(k, delta, M=1.0, alpha=1.0):
    """gamma_k of eq_lmi (NOTES 1.3), solved here with cvxpy directly."""
    P = cp.Variable((2, 2), symmetric=True)
    g2 = cp.Variable()
    l11 = A2.T @ P + P @ A2 + delta ** 2 * np.eye(2) + M ** 2 * C2.T @ C2
    l12 = k * M ** 2 * C2.T @ F2 + P @ E2
    l22 = -alpha ** 2 * (g2 - delta ** 2) * np.eye(2) + M ** 2 * k ** 2 * F2.T @ F2
    lam = cp.bmat([[l11, l12], [l12.T, l22]])
    problem = cp.Problem(cp.Minimize(g2), [0.5 * (lam + lam.T) << 0, P >> 1e-9 * np.eye(2)])
    problem.solve(solver=cp.CLARABEL)
    assert problem.status == cp.OPTIMAL
    return math.sqrt(g2.value)


# -- Example 1 ---------------------------------------------------------------------------------
def test_example1_program_structure(prog1):
    # Newton polytope of p: the basis is {x, e, x^2, x^3} (not all 9 monomials of degree <= 3).
    assert set(prog1.basis) == {'x', 'e', 'x**2', 'x**3'}
    # The paper's vertices (d, d^2) in {-1, 1} x {0, 1}.
    assert sorted((v['d'], v['d**2']) for v in prog1.vertices) == \
        [(-1.0, 0.0), (-1.0, 1.0), (1.0, 0.0), (1.0, 1.0)]
    assert prog1.V_monomials == ('x**2', 'x**3', 'x**4')
    assert prog1.G == ((Fraction(2),),)
    # L_k = (1 - k) M_W |G| / alpha_W = 2 (1 - k): the paper's 2 - k_paper with k_paper = 2k.
    # L_k is rounded up by L_INFLATION (relative) and one ulp, never down.
    assert prog1.L(0.0) == math.nextafter(2.0 * (1 + L_INFLATION), math.inf)
    assert prog1.L(0.631) == pytest.approx(0.738, abs=1e-12) and prog1.L(0.631) >= 0.738
    problem = prog1.problem(DELTA)
    assert problem.is_dpp()
    prog1.solve(0.3, DELTA)
    prog1.solve(0.4, DELTA)
    assert prog1.compiled_deltas == (DELTA,)


def test_example1_baseline(prog1):
    point = prog1.solve(0.0, DELTA)
    assert point.status == 'optimal' and point.verified == 'exact' and point.ok
    assert point.L == math.nextafter(2.0 * (1 + L_INFLATION), math.inf)
    # Paper: gamma = 2.151, tau < 0.4762 with V = 0.5 x^4 + 2 x^2.
    assert point.gamma == pytest.approx(2.151, rel=0.01)
    assert point.mati_s == pytest.approx(0.4762, rel=0.005)
    assert point.mati_s == mati_bound(point.gamma, point.L, 0.0)
    coef = point.certificate['V_coefficients']
    assert coef['x**4'] == pytest.approx(0.5, rel=0.01)
    assert coef['x**2'] == pytest.approx(2.0, rel=0.01)
    assert abs(coef['x**3']) < 1e-6
    assert point.certificate['grid_check']['violations'] == 0
    assert point.certificate['grid_check']['points'] > 30000


def test_example1_improved(search1):
    best = search1.best
    assert best is not None and best.verified == 'exact'
    # Paper: tau < 0.7909 with gamma = 1.544, L = 0.738 (k = 0.631 in our scaling of k).
    assert best.mati_s >= 0.79
    assert best.gamma == pytest.approx(1.544, rel=0.03)
    assert best.L == pytest.approx(0.738, rel=0.03)
    assert best.k == pytest.approx(0.631, abs=0.02)
    coef = best.certificate['V_coefficients']
    assert coef['x**4'] == pytest.approx(0.3578, rel=0.02)
    assert coef['x**2'] == pytest.approx(1.431, rel=0.02)
    assert best.certificate['V'] == f"{coef['x**4']:.6g}*x**4 + {coef['x**2']:.6g}*x**2"
    base = next(p for p in search1.points if p.k == 0.0)
    assert best.mati_s / base.mati_s - 1.0 > 0.66          # the paper's "more than 66 %"
    assert search1.solves <= 60


@pytest.mark.parametrize('speed', [0.01, 100.0])
def test_certified_mati_does_not_depend_on_the_time_unit(search1, example1, speed):
    # The loop with f, g (and delta) times `speed` is Example 1 in another time unit: tau
    # divides by speed, the baseline included (fixed Gram margins used to eat it).
    factor = Fraction(repr(speed))
    fast = replace(example1, f=tuple(p * factor for p in example1.f),
                   g=tuple(p * factor for p in example1.g))
    program = SosProgram(fast, SD)
    found = search_k(lambda k: program.solve(k, DELTA * speed))
    base = next(p for p in found.points if p.k == 0.0)
    ref_base = next(p for p in search1.points if p.k == 0.0)
    assert base.verified == 'exact' and found.best.verified == 'exact'
    assert base.mati_s * speed == pytest.approx(ref_base.mati_s, rel=1e-4)
    assert found.best.mati_s * speed == pytest.approx(search1.best.mati_s, rel=1e-4)
    # V is a rate (V = omega V~): it scales with the speed, and the stored certificate
    # rechecks in the loop's own unit.
    coef = found.best.certificate['V_coefficients']
    assert coef['x**4'] / speed == pytest.approx(
        search1.best.certificate['V_coefficients']['x**4'], rel=1e-3)
    again = SosProgram(fast, SD).recheck(found.best, DELTA * speed)
    assert again.verified == 'exact' and again.mati_s == found.best.mati_s


def test_paper_certificates_hold_with_the_corrected_H(prog1, example1):
    """The paper's own V and gamma satisfy eq_V_bound with H_k = |g - (1-k) G e| (NOTES 1.4)."""
    names = example1.variables
    for k, gamma, V in ((0.0, 2.151, '0.5*x**4 + 2*x**2'),
                        (0.631, 1.544, '0.3578*x**4 + 1.431*x**2')):
        check = prog1.grid_check(k, DELTA, gamma, parse_expression(V, names))
        assert check['violations'] == 0 and check['min_normalized'] > 0.0
    # ... and the grid check does catch a gamma that is too small.
    check = prog1.grid_check(0.631, DELTA, 1.50, parse_expression('0.3578*x**4 + 1.431*x**2',
                                                                  names))
    assert check['violations'] > 0 and check['min_margin'] < 0.0


@settings(max_examples=40, deadline=None)
@given(st.fractions(-3, 3, max_denominator=64), st.fractions(-3, 3, max_denominator=64),
       st.fractions(-1, 1, max_denominator=64))
def test_certificate_holds_exactly_at_random_points(search1, example1, x, e, d):
    """Independent exact evaluation of eq_poly with the reported V, gamma and k."""
    best = search1.best
    names = example1.variables
    V = parse_expression(best.certificate['V_exact'], names)
    point = {'x': x, 'e': e, 'd': d}
    f = example1.f[0].evaluate(point)
    g = example1.g[0].evaluate(point)
    h = g - (1 - Fraction(best.k)) * 2 * e
    delta = Fraction(1, 10)
    gamma2 = Fraction(best.gamma) ** 2
    p = -V.diff('x').evaluate(point) * f - delta ** 2 * x * x \
        + (gamma2 - delta ** 2) * e * e - h * h
    assert p >= 0


def test_certificate_is_json_and_rechecks(search1, example1):
    best = search1.best
    cert = best.certificate
    for key in ('V', 'V_exact', 'V_coefficients', 'gram', 'residual', 'grid_check',
                'gamma_checked', 'gamma_solver', 'proof'):
        assert key in cert
    assert cert['proof'] == ['exact']
    assert cert['gamma_checked'] == best.gamma > cert['gamma_solver']
    assert cert['solver_residual'] < 1e-7
    assert cert['gram']['min_eigenvalue'] > 0.0
    # The text V_exact is exactly the checked V (decimal coefficients read back exactly).
    names = example1.variables
    checked = SosProgram(example1, SD).V_polynomial(
        [cert['V_coefficients'][m] for m in ('x**2', 'x**3', 'x**4')])
    assert parse_expression(cert['V_exact'], names) == checked
    loaded = replace(best, certificate=json.loads(json.dumps(cert, allow_nan=False)))
    again = SosProgram(example1, SD).recheck(loaded, DELTA)
    assert again.verified == 'exact' and again.mati_s == best.mati_s
    # A tampered certificate fails: a smaller gamma, another V, a missing Gram matrix.
    for change in (lambda c: c.update(gamma_checked=best.gamma * 0.99),
                   lambda c: c['V_coefficients'].update({'x**4': 0.9 * c['V_coefficients']
                                                         ['x**4']}),
                   lambda c: c['gram'].pop('Q'),
                   lambda c: c['gram'].update(basis=['x', 'e'])):
        bad = json.loads(json.dumps(cert))
        change(bad)
        out = SosProgram(example1, SD).recheck(replace(best, certificate=bad), DELTA)
        assert out.verified == 'failed' and out.mati_s == 0.0 and not out.ok


def test_numeric_check_and_exact_proof(example1):
    prog = SosProgram(example1, SD, exact_limit=0)
    point = prog.solve(0.5, DELTA)
    assert point.verified == 'numeric' and point.certificate['proof'] == ['numeric']
    proved = prog.prove(point, DELTA)
    assert proved.verified == 'exact' and proved.mati_s == pytest.approx(point.mati_s, rel=1e-12)
    assert prog.prove(proved, DELTA) is proved


# -- Example 2: the SOS path on a linear loop agrees with the LMI ------------------------------
@pytest.mark.parametrize('delta', [0.1, 0.5, 2.0])
@pytest.mark.parametrize('k', [0.0, 0.5, 0.983])
def test_linear_loop_matches_lmi(prog2, k, delta):
    point = prog2.solve(k, delta)
    assert point.verified == 'exact'
    gamma_lmi = _lmi_gamma(k, delta)
    # The SOS gamma is the LMI's up to the program's margin and the verification's inflation.
    assert point.gamma == pytest.approx(gamma_lmi, rel=2e-5)
    assert point.gamma >= gamma_lmi * (1 - 1e-8)
    norm = (1 - k) * np.linalg.norm(F2, 2)
    assert point.L == pytest.approx(norm * (1 + L_INFLATION), rel=1e-15) and point.L >= norm
    assert point.mati_s == pytest.approx(mati_bound(gamma_lmi, point.L, TOD2.lam), rel=2e-5)


def test_linear_loop_table1_baseline(prog2):
    assert set(prog2.basis) == {'x1', 'x2', 'e1', 'e2'}
    assert prog2.solve(0.0, 0.1).mati_s == pytest.approx(0.1399, abs=1e-4)
    # Table 1 gives 0.2817 at k = 0.983; the LMI itself gives 0.28133 there (SeDuMi's
    # rounding in the paper, presumably), 0.13 % less: the 0.5 % of the LMI tests.
    assert prog2.solve(0.983, 0.1).mati_s == pytest.approx(0.2817, rel=5e-3)


def test_linear_loop_matches_the_lmi_program(prog2, config_dir):
    from mati_monitor.certify._lmi import LmiProgram
    from mati_monitor.certify._model import load_model

    model = load_model(config_dir / 'example2_tod.yaml')
    lmi = LmiProgram(model.loop, model.protocol)
    for k, delta in ((0.0, 0.1), (0.916, 0.2), (0.999, 1.0)):
        a, b = prog2.solve(k, delta), lmi.solve(k, delta)
        assert a.ok and b.ok
        assert a.gamma == pytest.approx(b.gamma, rel=2e-5)
        assert a.mati_s == pytest.approx(b.mati_s, rel=2e-5)


# -- other loops and bad input ------------------------------------------------------------------
def _loop(**section):
    return parse_polynomial_section(section, 'test.yaml')


def test_unstable_loop_is_infeasible():
    prog = SosProgram(_loop(states=['x'], errors=['e'], f=['x + e'], g=['-x - e']), SD)
    point = prog.solve(0.0, DELTA)
    assert point.status == 'infeasible' and point.verified == 'failed'
    assert point.mati_s == 0.0 and point.gamma is None and not point.ok
    assert 'infeasible' in point.certificate['reason']
    result = search_k(lambda k: prog.solve(k, DELTA), coarse=5, max_solves=8)
    assert result.best is None
    assert all(p.status == 'infeasible' and p.mati_s == 0.0 for p in result.points)


def test_odd_degree_loop_is_infeasible():
    prog = SosProgram(_loop(states=['x'], errors=['e'], f=['-x - x**2 + e'],
                            g=['x + x**2 - e']), SD)
    point = prog.solve(0.0, DELTA)
    assert point.status == 'infeasible' and point.mati_s == 0.0


def test_parameter_dependent_jacobian():
    loop = _loop(states=['x'], errors=['e'], parameters={'d': [0, 1]}, f=['-2*x - e'],
                 g=['2*x + e + d*e'])
    prog = SosProgram(loop, SD)
    assert prog.G == ((Fraction(3, 2),),)     # the centre of the box
    assert prog.L(0.0) == math.nextafter(1.5 * (1 + L_INFLATION), math.inf)
    point = prog.solve(0.0, DELTA)
    assert point.verified == 'exact' and point.mati_s > 0.0
    assert point.certificate['grid_check']['violations'] == 0


def test_box_of_parameter_monomials():
    loop = _loop(states=['x'], errors=['e'], parameters={'a': [1, 2], 'b': [-1, 1]},
                 f=['-a*x - x**3 + b*x**2 - e'], g=['a*x + x**3 - b*x**2 + e'], V_degree=4)
    prog = SosProgram(loop, SD)
    ranges = {name: rng for name, rng in zip(prog.vertices[0], prog.theta_ranges,
                                             strict=True)}
    assert ranges == {'b': (-1, 1), 'b**2': (0, 1), 'a': (1, 2), 'a*b': (-2, 2),
                      'a**2': (1, 4)}
    assert len(prog.vertices) == 32
    point = prog.solve(0.0, DELTA)
    assert point.verified == 'exact' and point.mati_s > 0.0


def test_too_many_vertices():
    names = [f'p{i}' for i in range(7)]
    term = ' + '.join(f'{n}*x**2' for n in names)
    loop = _loop(states=['x'], errors=['e'], parameters={n: [0, 1] for n in names},
                 f=[f'-x - e + {term}'], g=['x + e'])
    with pytest.raises(ModelError, match=rf'128 parameter vertices \(> {MAX_VERTICES}\)'):
        SosProgram(loop, SD)


def test_bad_k_and_delta(prog1):
    with pytest.raises(ValueError, match=r'k must be in \[0, 1\)'):
        prog1.solve(1.0, DELTA)
    with pytest.raises(ValueError, match=r'k must be in \[0, 1\)'):
        prog1.solve(-0.1, DELTA)
    with pytest.raises(ValueError, match='delta must be finite and > 0'):
        prog1.solve(0.0, 0.0)
    with pytest.raises(ValueError, match='delta must be finite and > 0'):
        prog1.solve(0.0, float('nan'))
