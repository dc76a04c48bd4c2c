"""Tests of the exact polynomials, the whitelist parser and the ``polynomial:`` section."""

from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from mati_monitor.certify._polynomial import (
    MAX_DEGREE,
    MAX_EXPONENT,
    MAX_TEXT,
    Polynomial,
    parse_expression,
)
from mati_monitor.certify._polynomial_loop import (
    MAX_V_DEGREE,
    PolynomialLoop,
    parse_polynomial_section,
)
from mati_monitor.errors import ExpressionError, ModelError

VARS = ('x', 'e', 'd')


def poly(text: str) -> Polynomial:
    return parse_expression(text, VARS, 'test')


def section(**changes):
    base = {'states': ['x'], 'errors': ['e'], 'parameters': {'d': [-1, 1]},
            'f': ['-2*x + d*x**2 - x**3 - 2*e'], 'g': ['2*x - d*x**2 + x**3 + 2*e'],
            'V_degree': 4}
    base.update(changes)
    return {k: v for k, v in base.items() if v is not None}


# -- arithmetic ------------------------------------------------------------------------------
def test_expansion_and_exact_coefficients():
    p = poly('(x + 2*e)**2 - 0.1*x')
    assert dict(p.terms) == {(2, 0, 0): 1, (1, 1, 0): 4, (0, 2, 0): 4,
                             (1, 0, 0): Fraction(-1, 10)}
    # A literal is exact as written: 0.1 is 1/10, not the binary double.
    assert poly('0.1').constant_term() == Fraction(1, 10)
    assert poly('1e-3*x').terms[(1, 0, 0)] == Fraction(1, 1000)
    assert poly('(x + e)/2') == poly('0.5*x + e/2')
    assert poly('x/(1/4)') == poly('4*x')
    assert poly('x**0') == 1
    assert poly('-(-x)') == poly('+x')


def test_diff_substitute_evaluate():
    p = poly('-2*x + d*x**2 - x**3 - 2*e')
    assert p.diff('x') == poly('-2 + 2*d*x - 3*x**2')
    assert p.diff('e') == -2
    assert p.substitute({'x': 0, 'e': 0}).is_zero()
    assert p.substitute({'d': Fraction(1, 2)}) == poly('-2*x + x**2/2 - x**3 - 2*e')
    # -2 - 1 - 1 - 2/3 at x = 1, e = 1/3, d = -1
    assert p.evaluate({'x': 1, 'e': Fraction(1, 3), 'd': -1}) == Fraction(-14, 3)
    grid = {'x': np.array([0.5, -1.5]), 'e': np.array([0.25, 2.0]), 'd': np.array([1.0, -1.0])}
    exact = [float(p.evaluate({'x': Fraction(a), 'e': Fraction(b), 'd': Fraction(c)}))
             for a, b, c in zip(grid['x'], grid['e'], grid['d'], strict=True)]
    assert np.allclose(p.evaluate_array(grid), exact, rtol=1e-15, atol=0)
    assert p.degree() == 3 and p.degree(['e']) == 1 and p.depends_on('d')
    with pytest.raises(ValueError, match='different variables'):
        _ = p + Polynomial.variable(('x',), 'x')
    with pytest.raises(TypeError, match='int or Fraction'):
        _ = p * 0.5


def test_text_is_readable_and_reads_back():
    p = poly('0.5*x**4 + 2*x**2 - x*e/3 + 7')
    assert p.text() == '0.5*x**4 + 2*x**2 - (1/3)*x*e + 7'
    assert p.text(digits=3) == '0.5*x**4 + 2*x**2 - 0.333*x*e + 7'
    assert poly(p.text()) == p
    assert Polynomial(VARS).text() == '0'
    assert poly('-x').text() == '-x'


_coef = st.fractions(min_value=-100, max_value=100, max_denominator=50)
_mono = st.tuples(*(st.integers(0, 2) for _ in VARS))


@settings(max_examples=60, deadline=None)
@given(st.dictionaries(_mono, _coef, max_size=6), st.dictionaries(_mono, _coef, max_size=6),
       st.tuples(*(st.fractions(-3, 3, max_denominator=7) for _ in VARS)))
def test_arithmetic_properties(a_terms, b_terms, point):
    a, b = Polynomial(VARS, a_terms), Polynomial(VARS, b_terms)
    values = dict(zip(VARS, point, strict=True))
    assert (a * b).evaluate(values) == a.evaluate(values) * b.evaluate(values)
    assert (a - b).evaluate(values) == a.evaluate(values) - b.evaluate(values)
    assert (a ** 2) == a * a
    # The text form parses back to the same polynomial.
    assert poly(a.text()) == a
    assert poly(f'({a.text()}) * ({b.text()})') == a * b


# -- the whitelist parser ---------------------------------------------------------------------
@pytest.mark.parametrize(('text', 'message'), [
    ('sin(x)', r"function call 'sin\(x\)'"),
    ("__import__('os').system('true')", r'function call'),
    ('x.real', r"attribute access 'x.real'"),
    ('lambda: x', r'lambda'),
    ('[x for x in e]', r'comprehension'),
    ('(x for x in e)', r'comprehension'),
    ('x[0]', r"subscript 'x\[0\]'"),
    ('y + x', r"unknown name 'y' \(declared: x, e, d\)"),
    ('x / e', r"division by the non-constant 'e'"),
    ('x / (d - 1)', r'division by the non-constant'),
    ('x / (2 - 2)', r'division by zero'),
    ('x**2.0', r"exponent other than a non-negative integer literal: '2.0'"),
    ('x**-1', r'exponent other than a non-negative integer literal'),
    ('x**e', r'exponent other than a non-negative integer literal'),
    ('x**2**2', r'exponent other than a non-negative integer literal'),
    ('x**True', r'exponent other than a non-negative integer literal'),
    (f'x**{MAX_EXPONENT + 1}', r'exponent outside 0\.\.16'),
    ('x**99999999', r'exponent outside'),
    ('(x + e)**9 * (x + e)**9', rf'degree 18 > {MAX_DEGREE}'),
    ('x // 2', r"operator '//'"),
    ('x % 2', r"operator '%'"),
    ('x @ e', r"operator '@'"),
    ('~x', r"operator '~'"),
    ('not x', r"operator 'not'"),
    ('x if e else d', r'conditional expression'),
    ('x < 1', r'comparison'),
    ('x and e', r'boolean operator'),
    ("'x'", r'str constant'),
    ('True * x', r'boolean'),
    ('1j * x', r'complex number'),
    ('1e999 * x', r'non-finite number'),
    ('(x := 2)', r'assignment expression'),
    ("f'{x}'", r'f-string'),
    ('x, e', r'tuple'),
    ('x +', r'not an expression'),
    ('import os', r'not an expression'),
    ('', r'empty expression'),
])
def test_parser_rejects(text, message):
    with pytest.raises(ExpressionError, match=message) as info:
        parse_expression(text, VARS, 'm.yaml: polynomial.f[0]')
    line = str(info.value)
    assert line.startswith('m.yaml: polynomial.f[0]') and '\n' not in line


def test_parser_rejects_oversized_input():
    with pytest.raises(ExpressionError, match=f'longer than {MAX_TEXT}'):
        parse_expression('x + ' * MAX_TEXT + 'x', VARS)
    with pytest.raises(ExpressionError, match='expected an expression string'):
        parse_expression(3, VARS)
    with pytest.raises(ExpressionError, match='nested|cannot be parsed|not an expression'):
        parse_expression('(' * 1000 + 'x' + ')' * 1000, VARS)
    # Many variables at a moderate degree: stopped by the term cap, not by a long stall.
    many = tuple(f'v{i}' for i in range(12))
    with pytest.raises(ExpressionError, match='terms|expansion'):
        parse_expression(f'({" + ".join(many)} + 1)**12', many)


def test_parser_never_evaluates(tmp_path, monkeypatch):
    marker = tmp_path / 'touched'
    monkeypatch.chdir(tmp_path)
    for text in (f"__import__('pathlib').Path('{marker}').touch()",
                 f"open('{marker}', 'w')", "exec('1')", 'globals()'):
        with pytest.raises(ExpressionError):
            parse_expression(text, VARS)
    assert not marker.exists()


# -- the section -------------------------------------------------------------------------------
def test_example1_yaml(config_dir):
    doc = yaml.safe_load((config_dir / 'example1.yaml').read_text())
    loop = parse_polynomial_section(doc['polynomial'], 'example1.yaml')
    assert isinstance(loop, PolynomialLoop)
    assert loop.states == ('x',) and loop.errors == ('e',) and loop.V_degree == 4
    assert dict(loop.parameters) == {'d': (Fraction(-1), Fraction(1))}
    assert loop.variables == ('x', 'e', 'd')
    assert loop.f[0] == poly('-2*x + d*x**2 - x**3 - 2*e')
    assert loop.g[0] == -loop.f[0]
    assert loop.error_jacobian() == ((Fraction(2),),)
    assert not loop.jacobian_depends_on_parameters()
    assert loop.as_dict()['f'] == ['-2*x + d*x**2 - x**3 - 2*e']
    assert doc['network'] == {'nodes': 1, 'protocol': 'sampled-data'}
    assert doc['certify'] == {'delta': 0.1}


def test_canonical_form_ignores_how_it_is_written():
    a = parse_polynomial_section(section(), 'a.yaml')
    b = parse_polynomial_section(section(f=['-(2*x + 2*e) + x*x*d - x**3'],
                                         parameters={'d': [-1.0, 1.0]}), 'b.yaml')
    assert a.canonical() == b.canonical()
    c = parse_polynomial_section(section(parameters={'d': [-0.5, 1]}), 'c.yaml')
    assert c.canonical()['parameters'] == {'d': ['-1/2', '1']}


def test_defaults_and_degenerate_box():
    loop = parse_polynomial_section(
        {'states': 'x', 'errors': 'e', 'f': '-x - e', 'g': 'x + e'}, 'm.yaml')
    assert loop.V_degree == 2 and dict(loop.parameters) == {}
    # With d fixed to 1, f(0, 0, d) = d - 1 = 0: the origin is an equilibrium.
    fixed = parse_polynomial_section(section(parameters={'d': [1, 1]},
                                             f=['-x - e + d - 1']), 'm.yaml')
    assert fixed.f[0] == poly('-x - e + d - 1')


def test_parameter_dependent_jacobian_uses_box_centre():
    loop = parse_polynomial_section(section(parameters={'d': [0, 1]},
                                            g=['2*x + (1 + d)*e']), 'm.yaml')
    assert loop.jacobian_depends_on_parameters()
    assert loop.error_jacobian() == ((Fraction(3, 2),),)


@pytest.mark.parametrize(('changes', 'message'), [
    ({'states': None}, r'polynomial\.states is missing'),
    ({'states': []}, r'non-empty list of names'),
    ({'states': ['2x']}, r"'2x' is not a valid name"),
    ({'states': ['lambda']}, r"'lambda' is not a valid name"),
    ({'errors': [3]}, r'3 is not a valid name'),
    ({'errors': ['x']}, r"name 'x' is declared twice \(in states and errors\)"),
    ({'parameters': {'e': [0, 1]}}, r"name 'e' is declared twice"),
    ({'parameters': [1, 2]}, r'must be a mapping name: \[lo, hi\]'),
    ({'parameters': {'d': 1}}, r'polynomial\.parameters\.d must be a box \[lo, hi\]'),
    ({'parameters': {'d': [1, 2, 3]}}, r'must be a box'),
    ({'parameters': {'d': [1, -1]}}, r'lower end 1 exceeds upper end -1'),
    ({'parameters': {'d': ['a', 1]}}, r"lower end must be a number, found 'a'"),
    ({'parameters': {'d': [-1, float('inf')]}}, r'upper end must be finite'),
    ({'parameters': {'d': [True, 1]}}, r'must be a number, found True'),
    ({'parameters': {'1d': [0, 1]}}, r"'1d' is not a valid name"),
    ({'f': None}, r'polynomial\.f is missing'),
    ({'f': ['-x', '-x']}, r'f has 2 expression\(s\) but there are 1 state\(s\)'),
    ({'g': []}, r'g has 0 expression\(s\) but there are 1 error\(s\)'),
    ({'f': 'x'}, None),
    ({'f': [['x']]}, r'f\[0\] must be an expression string'),
    ({'f': {'x': 1}}, r'must be a list of expression strings'),
    ({'V_degree': 3}, rf'V_degree must be even, between 2 and {MAX_V_DEGREE}, found 3'),
    ({'V_degree': 0}, r'V_degree must be even'),
    ({'V_degree': MAX_V_DEGREE + 2}, r'V_degree must be even, between 2 and 8, found 10'),
    ({'V_degree': 4.0}, r'V_degree must be an integer'),
    ({'V_degree': True}, r'V_degree must be an integer'),
    ({'f': ['-x - e + 1']}, r"f\[0\] '-x - e \+ 1' is 1 at x = 0 and e = 0: the origin"),
    ({'g': ['x + e + d']}, r"g\[0\] 'x \+ e \+ d' is d at x = 0"),
    ({'f': ['-x + sin(e)']}, r"polynomial\.f\[0\] '-x \+ sin\(e\)': a function call"),
    ({'g': ['x + e + z']}, r"unknown name 'z'"),
    ({'extra': 1}, r'unknown key\(s\) extra'),
])
def test_section_rejects(changes, message):
    if message is None:   # a bare string for a single state is accepted
        assert parse_polynomial_section(section(**changes), 'm.yaml').f[0] == poly('x')
        return
    with pytest.raises(ModelError, match=message) as info:
        parse_polynomial_section(section(**changes), 'm.yaml')
    assert str(info.value).startswith('m.yaml: polynomial') and '\n' not in str(info.value)


def test_section_must_be_a_mapping():
    with pytest.raises(ModelError, match='m.yaml: polynomial must be a mapping'):
        parse_polynomial_section(['x'], 'm.yaml')
    assert issubclass(ExpressionError, ModelError)


# -- issue 10 §5: y derives g = -(dy/dx) f under zero-order hold ------------------------------
def _example1_doc(**changes):
    section = {'states': ['x'], 'errors': ['e'], 'parameters': {'d': [-1, 1]},
               'f': ['-2*x + d*x**2 - x**3 - 2*e'], 'y': ['x'], 'V_degree': 4}
    section.update(changes)
    section = {k: v for k, v in section.items() if v is not None}
    return {'polynomial': section, 'network': {'nodes': 1, 'protocol': 'sampled-data'},
            'certify': {'delta': 0.1}}


def test_y_derives_g_and_gives_the_shipped_example1():
    from mati_monitor.certify._model import load_model, parse_model
    derived = parse_model(_example1_doc())
    shipped = load_model(Path(__file__).resolve().parent.parent / 'config' / 'example1.yaml')
    assert derived.loop.g == shipped.loop.g and derived.digest == shipped.digest
    both = parse_model(_example1_doc(g=['2*x - d*x**2 + x**3 + 2*e']))
    assert both.loop.g == derived.loop.g


def test_a_wrong_g_is_refused_naming_the_difference():
    from mati_monitor.certify._model import parse_model
    # The paper's sign slip (NOTES 1.4): H_k written with g = 2x + d x^2 - x^3 - ... .
    with pytest.raises(ModelError, match=r"polynomial\.g\[0\] '2\*x \+ d\*x\*\*2 - x\*\*3 "
                                         r"- 2\*e' is not -\(dy/dx\) f .* g - \(-\(dy/dx\) f\) "
                                         r"= -2\*x\*\*3 \+ 2\*x\*\*2\*d - 4\*e"):
        parse_model(_example1_doc(g=['2*x + d*x**2 - x**3 - 2*e']))


def test_y_of_two_states_and_errors_in_y_refused():
    from mati_monitor.certify._model import parse_model
    doc = _example1_doc(states=['x', 'z'], f=['-x + z - e', '-z'], y=['x + z**2'],
                        parameters=None, V_degree=2)
    loop = parse_model(doc).loop
    # g = -(f_x + 2 z f_z) = x - z + e + 2 z^2
    from mati_monitor.certify._polynomial import parse_expression
    assert loop.g[0] == parse_expression('x - z + e + 2*z**2', loop.variables)
    with pytest.raises(ModelError, match=r'y\[0\] depends on the error e'):
        parse_model(_example1_doc(y=['x + e']))
