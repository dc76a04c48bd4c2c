r"""Exact polynomials, a whitelist expression parser, and the ``polynomial:`` model section.

A polynomial loop (paper, Section 3, eq. ``eq_NCS1``-``eq_NCS2``) is
:math:`\dot x = f(x, e, d)`, :math:`\dot e = g(x, e, d)` with polynomial :math:`f, g` and
uncertain constants :math:`d` in a box, as in the paper's Example 1
(:math:`f = -2x + d x^2 - x^3 - 2e`, :math:`g = -f`, :math:`|d| \le 1`).

The expressions come from model files, i.e. from users: they are parsed with
:func:`ast.parse` and only an explicit whitelist of node types is interpreted (numbers,
declared names, unary ``+ -``, binary ``+ - *``, ``/`` by a constant and ``**`` by a
non-negative integer literal). Nothing is ever evaluated by Python itself, and anything else
raises :class:`~mati_monitor.errors.ExpressionError` naming the string and the offending part.
Coefficients are exact :class:`fractions.Fraction`; a literal ``0.1`` is exactly 1/10.
"""

import ast
import keyword
import math
import operator
import types
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from fractions import Fraction
from typing import Any

import numpy as np

from mati_monitor.errors import ExpressionError, ModelError

__all__ = [
    'Polynomial', 'PolynomialLoop', 'parse_expression', 'parse_polynomial_section',
    'MAX_EXPONENT', 'MAX_DEGREE', 'MAX_TERMS', 'MAX_TEXT', 'MAX_V_DEGREE',
]

#: Largest literal exponent accepted after ``**``.
MAX_EXPONENT = 16
#: Largest total degree of any (intermediate) polynomial of an expression.
MAX_DEGREE = 16
#: Largest number of terms of any (intermediate) polynomial of an expression.
MAX_TERMS = 5000
#: Longest expression string accepted.
MAX_TEXT = 10_000
#: Largest degree of the storage function V: the Gram matrices grow fast with it.
MAX_V_DEGREE = 8

# Work bound of one product (pairs of terms), so that no expression can stall the parser.
_MAX_PRODUCT = 250_000

Monomial = tuple[int, ...]
Scalar = int | Fraction


def _exact(value: Any) -> Fraction:
    """Return ``value`` (int or Fraction; never float) as a Fraction."""
    if isinstance(value, bool) or not isinstance(value, (int, Fraction)):
        raise TypeError(f'polynomial coefficients must be int or Fraction, found {value!r}')
    return Fraction(value)


def _format_number(value: Fraction, digits: int | None) -> str:
    if digits is not None:
        return f'{float(value):.{digits}g}'
    if value.denominator == 1:
        return str(value.numerator)
    as_float = float(value)
    if Fraction(repr(as_float)) == value:   # a short decimal that reads back exactly
        return repr(as_float)
    return f'{value.numerator}/{value.denominator}'


@dataclass(frozen=True, eq=False)
class Polynomial:
    r"""A multivariate polynomial with exact rational coefficients.

    Attributes
    ----------
    variables : tuple of str
        Names of the variables; every operand of an operation must have the same tuple.
    terms : Mapping
        Exponent tuple (one entry per variable) :math:`\to` nonzero Fraction coefficient.
        Read only.
    """

    variables: tuple[str, ...]
    terms: Mapping[Monomial, Fraction] = field(default_factory=dict)

    def __post_init__(self) -> None:
        width = len(self.variables)
        clean: dict[Monomial, Fraction] = {}
        for mono, coef in self.terms.items():
            mono = tuple(int(a) for a in mono)
            if len(mono) != width or any(a < 0 for a in mono):
                raise ValueError(f'bad exponent {mono!r} for variables {self.variables!r}')
            coef = _exact(coef)
            if coef:
                clean[mono] = clean.get(mono, Fraction(0)) + coef
        clean = {m: c for m, c in clean.items() if c}
        object.__setattr__(self, 'variables', tuple(self.variables))
        object.__setattr__(self, 'terms', types.MappingProxyType(clean))

    # -- construction --------------------------------------------------------------------
    @classmethod
    def constant(cls, variables: Iterable[str], value: Scalar) -> 'Polynomial':
        """Return the constant polynomial ``value``."""
        variables = tuple(variables)
        return cls(variables, {(0,) * len(variables): _exact(value)})

    @classmethod
    def variable(cls, variables: Iterable[str], name: str) -> 'Polynomial':
        """Return the polynomial consisting of the variable ``name``."""
        variables = tuple(variables)
        mono = tuple(1 if v == name else 0 for v in variables)
        if sum(mono) != 1:
            raise ValueError(f'{name!r} is not one of the variables {variables!r}')
        return cls(variables, {mono: Fraction(1)})

    # -- inspection ----------------------------------------------------------------------
    def is_zero(self) -> bool:
        """Whether this is the zero polynomial."""
        return not self.terms

    def is_constant(self) -> bool:
        """Whether no variable occurs."""
        return all(not any(m) for m in self.terms)

    def constant_term(self) -> Fraction:
        """Coefficient of the monomial 1."""
        return self.terms.get((0,) * len(self.variables), Fraction(0))

    def degree(self, names: Iterable[str] | None = None) -> int:
        """Total degree (in the variables ``names`` only, if given); 0 for the zero polynomial."""
        if names is None:
            idx = range(len(self.variables))
        else:
            idx = [self.variables.index(n) for n in names]
        return max((sum(m[i] for i in idx) for m in self.terms), default=0)

    def depends_on(self, name: str) -> bool:
        """Whether the variable ``name`` occurs."""
        i = self.variables.index(name)
        return any(m[i] for m in self.terms)

    # -- arithmetic ----------------------------------------------------------------------
    def _coerce(self, other: Any) -> 'Polynomial':
        if isinstance(other, Polynomial):
            if other.variables != self.variables:
                raise ValueError('polynomials over different variables: '
                                 f'{self.variables!r} and {other.variables!r}')
            return other
        return Polynomial.constant(self.variables, _exact(other))

    def __add__(self, other: Any) -> 'Polynomial':
        other = self._coerce(other)
        out = dict(self.terms)
        for m, c in other.terms.items():
            out[m] = out.get(m, Fraction(0)) + c
        return Polynomial(self.variables, out)

    __radd__ = __add__

    def __neg__(self) -> 'Polynomial':
        return Polynomial(self.variables, {m: -c for m, c in self.terms.items()})

    def __pos__(self) -> 'Polynomial':
        return self

    def __sub__(self, other: Any) -> 'Polynomial':
        return self + (-self._coerce(other))

    def __rsub__(self, other: Any) -> 'Polynomial':
        return self._coerce(other) - self

    def __mul__(self, other: Any) -> 'Polynomial':
        other = self._coerce(other)
        out: dict[Monomial, Fraction] = {}
        for m1, c1 in self.terms.items():
            for m2, c2 in other.terms.items():
                m = tuple(map(operator.add, m1, m2))
                out[m] = out.get(m, Fraction(0)) + c1 * c2
        return Polynomial(self.variables, out)

    __rmul__ = __mul__

    def __pow__(self, exponent: int) -> 'Polynomial':
        if isinstance(exponent, bool) or not isinstance(exponent, int) or exponent < 0:
            raise ValueError(f'exponent must be an integer >= 0, found {exponent!r}')
        result = Polynomial.constant(self.variables, 1)
        base = self
        while exponent:
            if exponent & 1:
                result = result * base
            exponent >>= 1
            if exponent:
                base = base * base
        return result

    def __eq__(self, other: object) -> bool:
        if isinstance(other, Polynomial):
            return self.variables == other.variables and dict(self.terms) == dict(other.terms)
        if isinstance(other, (int, Fraction)) and not isinstance(other, bool):
            return self == Polynomial.constant(self.variables, other)
        return NotImplemented

    def __hash__(self) -> int:
        return hash((self.variables, frozenset(self.terms.items())))

    # -- calculus and evaluation ---------------------------------------------------------
    def diff(self, name: str) -> 'Polynomial':
        """Partial derivative with respect to the variable ``name``."""
        i = self.variables.index(name)
        out: dict[Monomial, Fraction] = {}
        for m, c in self.terms.items():
            if m[i]:
                mm = list(m)
                mm[i] -= 1
                out[tuple(mm)] = c * m[i]
        return Polynomial(self.variables, out)

    def substitute(self, values: Mapping[str, Scalar]) -> 'Polynomial':
        """Replace the named variables by exact numbers (the variable tuple is kept)."""
        idx = {self.variables.index(n): _exact(v) for n, v in values.items()}
        out: dict[Monomial, Fraction] = {}
        for m, c in self.terms.items():
            mm = list(m)
            for i, v in idx.items():
                if mm[i]:
                    c = c * v ** mm[i]
                    mm[i] = 0
            key = tuple(mm)
            out[key] = out.get(key, Fraction(0)) + c
        return Polynomial(self.variables, out)

    def evaluate(self, values: Mapping[str, Scalar]) -> Fraction:
        """Exact value at a point that gives every variable a number."""
        rest = self.substitute(values)
        if not rest.is_constant():
            missing = [n for n in self.variables if n not in values]
            raise ValueError(f'no value for {", ".join(missing)}')
        return rest.constant_term()

    def evaluate_array(self, values: Mapping[str, np.ndarray]) -> np.ndarray:
        """Floating-point value at many points at once (arrays broadcast together)."""
        arrays = [np.asarray(values[n], dtype=float) if n in values else None
                  for n in self.variables]
        shape = np.broadcast_shapes(*(a.shape for a in arrays if a is not None))
        total = np.zeros(shape)
        powers: dict[tuple[int, int], np.ndarray] = {}
        for m, c in self.terms.items():
            term: Any = float(c)
            for i, power in enumerate(m):
                if power:
                    if arrays[i] is None:
                        raise ValueError(f'no value for {self.variables[i]!r}')
                    term = term * self._power(arrays[i], i, power, powers)
            total = total + term
        return total

    @staticmethod
    def _power(base: np.ndarray, i: int, power: int,
               cache: dict[tuple[int, int], np.ndarray]) -> np.ndarray:
        # Integer powers by multiplication (much faster than a float pow on arrays).
        key = (i, power)
        if key not in cache:
            if power == 1:
                cache[key] = base
            else:
                half = Polynomial._power(base, i, power // 2, cache)
                square = half * half
                cache[key] = square * base if power % 2 else square
        return cache[key]

    # -- text ----------------------------------------------------------------------------
    def text(self, digits: int | None = None) -> str:
        """Return the polynomial as an expression :func:`parse_expression` reads back.

        Parameters
        ----------
        digits : int, optional
            Significant digits of the coefficients; by default they are exact (an integer,
            the shortest float text that is exactly the coefficient, or ``p/q``).
        """
        if not self.terms:
            return '0'

        def order(item: tuple[Monomial, Fraction]) -> tuple[int, Monomial]:
            return (-sum(item[0]), tuple(-a for a in item[0]))

        parts: list[str] = []
        for m, c in sorted(self.terms.items(), key=order):
            factors = [v if a == 1 else f'{v}**{a}'
                       for v, a in zip(self.variables, m, strict=True) if a]
            sign = '-' if c < 0 else '+'
            mag = abs(c)
            number = _format_number(mag, digits)
            if '/' in number:
                number = f'({number})'
            if factors and mag == 1:
                body = '*'.join(factors)
            else:
                body = '*'.join([number, *factors])
            parts.append(f'{sign} {body}')
        head = parts[0]
        head = head[2:] if head.startswith('+') else '-' + head[2:]
        return ' '.join([head, *parts[1:]])

    def __repr__(self) -> str:
        return f'Polynomial({self.text()!r}, variables={self.variables!r})'


# -- the whitelist parser ----------------------------------------------------------------
_GRAMMAR = ('only numbers, declared names, + - *, / by a number and ** by an integer '
            'literal are allowed')

_FORBIDDEN = {
    ast.Call: 'function call',
    ast.Attribute: 'attribute access',
    ast.Subscript: 'subscript',
    ast.Lambda: 'lambda',
    ast.ListComp: 'comprehension',
    ast.SetComp: 'comprehension',
    ast.DictComp: 'comprehension',
    ast.GeneratorExp: 'comprehension',
    ast.Compare: 'comparison',
    ast.BoolOp: 'boolean operator',
    ast.IfExp: 'conditional expression',
    ast.NamedExpr: 'assignment expression',
    ast.JoinedStr: 'f-string',
    ast.List: 'list',
    ast.Tuple: 'tuple',
    ast.Set: 'set',
    ast.Dict: 'dict',
    ast.Starred: 'starred expression',
    ast.Await: 'await',
    ast.Yield: 'yield',
    ast.YieldFrom: 'yield',
    ast.Slice: 'slice',
}

_OPERATOR_TEXT = {
    ast.FloorDiv: '//', ast.Mod: '%', ast.MatMult: '@', ast.LShift: '<<', ast.RShift: '>>',
    ast.BitOr: '|', ast.BitXor: '^', ast.BitAnd: '&', ast.Invert: '~', ast.Not: 'not',
}


class _Parser:
    def __init__(self, text: str, variables: tuple[str, ...], where: str) -> None:
        self.text = text
        self.variables = variables
        self.where = where

    def fail(self, node: ast.AST | None, what: str, grammar: bool = True) -> ExpressionError:
        segment = None
        if node is not None:
            segment = ast.get_source_segment(self.text, node)
        part = f' {segment!r}' if segment else ''
        hint = f' ({_GRAMMAR})' if grammar else ''
        return ExpressionError(f'{self.where} {self.text!r}: {what}{part} is not allowed{hint}')

    def check_size(self, node: ast.AST, poly: Polynomial) -> Polynomial:
        if poly.degree() > MAX_DEGREE:
            raise self.fail(node, f'degree {poly.degree()} > {MAX_DEGREE} in', grammar=False)
        if len(poly.terms) > MAX_TERMS:
            raise self.fail(node, f'more than {MAX_TERMS} terms in', grammar=False)
        return poly

    def number(self, node: ast.Constant) -> Fraction:
        value = node.value
        if isinstance(value, bool):
            raise self.fail(node, 'the boolean')
        if isinstance(value, int):
            return Fraction(value)
        if isinstance(value, float):
            if not math.isfinite(value):
                raise self.fail(node, 'the non-finite number')
            # The literal's own text is exact: '0.1' is 1/10, not the binary double.
            return Fraction(repr(value))
        if isinstance(value, complex):
            raise self.fail(node, 'the complex number')
        raise self.fail(node, f'the {type(value).__name__} constant')

    def visit(self, node: ast.AST) -> Polynomial:
        if isinstance(node, ast.Constant):
            return Polynomial.constant(self.variables, self.number(node))
        if isinstance(node, ast.Name):
            if node.id not in self.variables:
                raise ExpressionError(
                    f'{self.where} {self.text!r}: unknown name {node.id!r} (declared: '
                    f'{", ".join(self.variables)})')
            return Polynomial.variable(self.variables, node.id)
        if isinstance(node, ast.UnaryOp):
            if isinstance(node.op, ast.USub):
                return -self.visit(node.operand)
            if isinstance(node.op, ast.UAdd):
                return self.visit(node.operand)
            raise self.fail(node, f'the operator {_OPERATOR_TEXT.get(type(node.op), "?")!r} in')
        if isinstance(node, ast.BinOp):
            return self.binop(node)
        for kind, what in _FORBIDDEN.items():
            if isinstance(node, kind):
                raise self.fail(node, f'a {what}')
        raise self.fail(node, f'the {type(node).__name__} expression')

    def binop(self, node: ast.BinOp) -> Polynomial:
        op = node.op
        if isinstance(op, ast.Pow):
            exp = node.right
            if not (isinstance(exp, ast.Constant) and isinstance(exp.value, int)
                    and not isinstance(exp.value, bool)):
                raise self.fail(exp, 'an exponent other than a non-negative integer literal:')
            if not 0 <= exp.value <= MAX_EXPONENT:
                raise self.fail(exp, f'an exponent outside 0..{MAX_EXPONENT}:', grammar=False)
            base = self.visit(node.left)
            if base.degree() * exp.value > MAX_DEGREE:
                raise self.fail(node, f'degree {base.degree() * exp.value} > {MAX_DEGREE} in',
                                grammar=False)
            # Repeated multiplication with the size checks at every step (exponent <= 16).
            result = Polynomial.constant(self.variables, 1)
            for _ in range(exp.value):
                if len(result.terms) * len(base.terms) > _MAX_PRODUCT:
                    raise self.fail(node, 'too large an expansion in', grammar=False)
                result = self.check_size(node, result * base)
            return result
        left = self.visit(node.left)
        right = self.visit(node.right)
        if isinstance(op, ast.Add):
            return left + right
        if isinstance(op, ast.Sub):
            return left - right
        if isinstance(op, ast.Mult):
            if left.degree() + right.degree() > MAX_DEGREE:
                raise self.fail(node, f'degree {left.degree() + right.degree()} > '
                                      f'{MAX_DEGREE} in', grammar=False)
            if len(left.terms) * len(right.terms) > _MAX_PRODUCT:
                raise self.fail(node, 'too large an expansion in', grammar=False)
            return self.check_size(node, left * right)
        if isinstance(op, ast.Div):
            if not right.is_constant():
                raise self.fail(node.right, 'division by the non-constant')
            if right.is_zero():
                raise self.fail(node.right, 'division by zero:', grammar=False)
            return left * (1 / right.constant_term())
        raise self.fail(node, f'the operator {_OPERATOR_TEXT.get(type(op), "?")!r} in')


def parse_expression(text: str, variables: Iterable[str], where: str = 'expression') -> Polynomial:
    r"""Parse a polynomial expression without evaluating any code.

    Parameters
    ----------
    text : str
        E.g. ``'-2*x + d*x**2 - x**3 - 2*e'``.
    variables : iterable of str
        The names the expression may use; they become the polynomial's variables.
    where : str
        Prefix of error messages (file and key), e.g. ``'example1.yaml: polynomial.f[0]'``.

    Returns
    -------
    Polynomial
        Exact expansion of ``text``.

    Raises
    ------
    ExpressionError
        For anything outside the grammar: calls (``sin(x)``), unknown names, attribute
        access, division by a non-constant, exponents that are not integer literals in
        ``0..MAX_EXPONENT``, results above ``MAX_DEGREE`` or ``MAX_TERMS``, syntax errors.
    """
    variables = tuple(variables)
    if not isinstance(text, str):
        raise ExpressionError(f'{where}: expected an expression string, found {text!r}')
    if len(text) > MAX_TEXT:
        raise ExpressionError(f'{where}: expression longer than {MAX_TEXT} characters')
    if not text.strip():
        raise ExpressionError(f'{where}: empty expression')
    try:
        tree = ast.parse(text.strip(), mode='eval')
    except SyntaxError as exc:
        raise ExpressionError(f'{where} {text!r}: not an expression ({exc.msg})') from None
    except (ValueError, RecursionError, MemoryError) as exc:
        raise ExpressionError(f'{where} {text!r}: cannot be parsed ({exc})') from None
    parser = _Parser(text.strip(), variables, where)
    try:
        return parser.visit(tree.body)
    except RecursionError:
        raise ExpressionError(f'{where} {text!r}: too deeply nested') from None


# -- the model section -------------------------------------------------------------------
@dataclass(frozen=True)
class PolynomialLoop:
    r"""A polynomial networked loop :math:`\dot x = f(x, e, d)`, :math:`\dot e = g(x, e, d)`.

    Attributes
    ----------
    states : tuple of str
        Names of :math:`x`.
    errors : tuple of str
        Names of the network-induced error :math:`e`.
    parameters : Mapping
        Uncertain constant name :math:`\to` exact box ``(lo, hi)``.
    f, g : tuple of Polynomial
        One per state / error, over the variables :attr:`variables`.
    V_degree : int
        Largest degree of the storage function :math:`V(x)` of eq. ``eq_V_bound``.
    f_text, g_text : tuple of str
        The expressions as written in the model file.
    source : str
        Name of the model file, for messages.
    """

    states: tuple[str, ...]
    errors: tuple[str, ...]
    parameters: Mapping[str, tuple[Fraction, Fraction]]
    f: tuple[Polynomial, ...]
    g: tuple[Polynomial, ...]
    V_degree: int
    f_text: tuple[str, ...] = ()
    g_text: tuple[str, ...] = ()
    source: str = ''

    @property
    def variables(self) -> tuple[str, ...]:
        """All variable names: states, then errors, then parameters."""
        return (*self.states, *self.errors, *self.parameters)

    def parameter_midpoint(self) -> dict[str, Fraction]:
        """The centre of the parameter box."""
        return {n: (lo + hi) / 2 for n, (lo, hi) in self.parameters.items()}

    def error_jacobian(self) -> tuple[tuple[Fraction, ...], ...]:
        r"""Return :math:`G = \partial g / \partial e` at :math:`x = 0, e = 0`.

        If it depends on the parameters, it is taken at the centre of their box. Any constant
        :math:`G` gives a valid bound ``eq_h`` (with :math:`L_k` and :math:`H_k` built from the
        same :math:`G`); the derivative at the origin is merely the natural, usually best, one.
        """
        zero = {n: 0 for n in (*self.states, *self.errors)}
        zero.update(self.parameter_midpoint())
        return tuple(tuple(gi.diff(e).evaluate(zero) for e in self.errors) for gi in self.g)

    def jacobian_depends_on_parameters(self) -> bool:
        """Whether :math:`\\partial g/\\partial e` at the origin varies with the parameters."""
        zero = {n: 0 for n in (*self.states, *self.errors)}
        return any(not gi.diff(e).substitute(zero).is_constant()
                   for gi in self.g for e in self.errors)

    def canonical(self) -> dict[str, Any]:
        """Return a canonical form for digests: expanded polynomials, exact boxes.

        Two sections that describe the same loop with differently written but equal
        expressions give the same form.
        """
        return {'states': list(self.states), 'errors': list(self.errors),
                'parameters': {n: [str(lo), str(hi)] for n, (lo, hi) in
                               sorted(self.parameters.items())},
                'f': [p.text() for p in self.f], 'g': [p.text() for p in self.g],
                'V_degree': self.V_degree}

    def as_dict(self) -> dict[str, Any]:
        """Return the JSON form (expressions as written, boxes as floats)."""
        return {'states': list(self.states), 'errors': list(self.errors),
                'parameters': {n: [float(lo), float(hi)] for n, (lo, hi) in
                               self.parameters.items()},
                'f': list(self.f_text), 'g': list(self.g_text), 'V_degree': self.V_degree}


_SECTION_KEYS = ('states', 'errors', 'parameters', 'f', 'g', 'V_degree')


def _names(section: Mapping[str, Any], key: str, where: str) -> tuple[str, ...]:
    if key not in section:
        raise ModelError(f'{where}.{key} is missing (a list of names)')
    value = section[key]
    if isinstance(value, str):
        value = [value]
    if not isinstance(value, list) or not value:
        raise ModelError(f'{where}.{key} must be a non-empty list of names, found {value!r}')
    for name in value:
        if not isinstance(name, str) or not name.isidentifier() or keyword.iskeyword(name):
            raise ModelError(f'{where}.{key}: {name!r} is not a valid name (letters, digits, '
                             '_; not starting with a digit; not a Python keyword)')
    return tuple(value)


def _box_end(value: Any, what: str) -> Fraction:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ModelError(f'{what} must be a number, found {value!r}')
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ModelError(f'{what} must be finite, found {value!r}')
        return Fraction(repr(value))
    return Fraction(value)


def _expressions(section: Mapping[str, Any], key: str, count: int, owner: str,
                 variables: tuple[str, ...], where: str) -> tuple[tuple[str, ...],
                                                                  tuple[Polynomial, ...]]:
    if key not in section:
        raise ModelError(f'{where}.{key} is missing (one expression per {owner})')
    value = section[key]
    if isinstance(value, str) and count == 1:
        value = [value]
    if not isinstance(value, list):
        raise ModelError(f'{where}.{key} must be a list of expression strings, found {value!r}')
    if len(value) != count:
        raise ModelError(f'{where}.{key} has {len(value)} expression(s) but there are {count} '
                         f'{owner}(s): one expression per {owner}')
    texts: list[str] = []
    polys: list[Polynomial] = []
    for i, item in enumerate(value):
        if isinstance(item, (int, float)) and not isinstance(item, bool):
            item = repr(item)
        if not isinstance(item, str):
            raise ModelError(f'{where}.{key}[{i}] must be an expression string, found {item!r}')
        texts.append(item)
        polys.append(parse_expression(item, variables, f'{where}.{key}[{i}]'))
    return tuple(texts), tuple(polys)


def parse_polynomial_section(section: dict, source: str) -> PolynomialLoop:
    r"""Read and validate the ``polynomial:`` mapping of a model file.

    Parameters
    ----------
    section : dict
        The mapping, as :func:`yaml.safe_load` gives it::

            states: [x]
            errors: [e]
            parameters: {d: [-1, 1]}
            f: ['-2*x + d*x**2 - x**3 - 2*e']
            g: ['2*x - d*x**2 + x**3 + 2*e']
            V_degree: 4

        ``parameters`` is optional (no uncertain constants); ``V_degree`` defaults to 2.
    source : str
        Names the model file in messages.

    Returns
    -------
    PolynomialLoop

    Raises
    ------
    ModelError
        For a missing or malformed key, duplicate names, a bad parameter box, a ``V_degree``
        that is not even in ``2..MAX_V_DEGREE``, or an origin that is not an equilibrium
        (:math:`f(0, 0, d) \ne 0` or :math:`g(0, 0, d) \ne 0` for some :math:`d` in the box).
    ExpressionError
        For an expression outside the grammar (see :func:`parse_expression`).
    """
    where = f'{source}: polynomial'
    if not isinstance(section, dict):
        raise ModelError(f'{where} must be a mapping with keys {", ".join(_SECTION_KEYS)}, '
                         f'found {type(section).__name__}')
    unknown = sorted(str(k) for k in section if k not in _SECTION_KEYS)
    if unknown:
        raise ModelError(f'{where}: unknown key(s) {", ".join(unknown)} (expected '
                         f'{", ".join(_SECTION_KEYS)})')
    states = _names(section, 'states', where)
    errors = _names(section, 'errors', where)

    raw_params = section.get('parameters') or {}
    if not isinstance(raw_params, dict):
        raise ModelError(f'{where}.parameters must be a mapping name: [lo, hi], found '
                         f'{raw_params!r}')
    parameters: dict[str, tuple[Fraction, Fraction]] = {}
    for name, box in raw_params.items():
        if not isinstance(name, str) or not name.isidentifier() or keyword.iskeyword(name):
            raise ModelError(f'{where}.parameters: {name!r} is not a valid name')
        what = f'{where}.parameters.{name}'
        if not isinstance(box, list) or len(box) != 2:
            raise ModelError(f'{what} must be a box [lo, hi], found {box!r}')
        lo = _box_end(box[0], f'{what} lower end')
        hi = _box_end(box[1], f'{what} upper end')
        if lo > hi:
            raise ModelError(f'{what}: lower end {box[0]!r} exceeds upper end {box[1]!r}')
        parameters[name] = (lo, hi)

    seen: dict[str, str] = {}
    for kind, names in (('states', states), ('errors', errors), ('parameters', parameters)):
        for name in names:
            if name in seen:
                raise ModelError(f'{where}: name {name!r} is declared twice (in {seen[name]} '
                                 f'and {kind}); names must be unique')
            seen[name] = kind

    v_degree = section.get('V_degree', 2)
    if isinstance(v_degree, bool) or not isinstance(v_degree, int):
        raise ModelError(f'{where}.V_degree must be an integer, found {v_degree!r}')
    if v_degree < 2 or v_degree % 2 or v_degree > MAX_V_DEGREE:
        raise ModelError(f'{where}.V_degree must be even, between 2 and {MAX_V_DEGREE}, found '
                         f'{v_degree} (V is a polynomial of even degree: odd degrees cannot be '
                         'positive definite, larger ones make the SOS program too big)')

    variables = (*states, *errors, *parameters)
    f_text, f = _expressions(section, 'f', len(states), 'state', variables, where)
    g_text, g = _expressions(section, 'g', len(errors), 'error', variables, where)

    # The origin must be an equilibrium for every parameter in the box: f(0, 0, d) must
    # vanish as a polynomial in the free parameters (a degenerate box fixes its parameter).
    at_origin: dict[str, Fraction | int] = {n: 0 for n in (*states, *errors)}
    at_origin.update({n: lo for n, (lo, hi) in parameters.items() if lo == hi})
    for key, texts, polys in (('f', f_text, f), ('g', g_text, g)):
        for i, (text, poly) in enumerate(zip(texts, polys, strict=True)):
            rest = poly.substitute(at_origin)
            if not rest.is_zero():
                raise ModelError(
                    f'{where}.{key}[{i}] {text!r} is {rest.text()} at {", ".join(states)} = 0 '
                    f'and {", ".join(errors)} = 0: the origin must be an equilibrium for all '
                    'parameter values')
    return PolynomialLoop(states, errors, types.MappingProxyType(parameters), f, g, v_degree,
                          f_text, g_text, source)
