r"""Exact polynomials and a whitelist expression parser.

The polynomial loops of :mod:`mati_monitor.certify._polynomial_loop` are written as
expressions in model files, i.e. by users: they are parsed with :func:`ast.parse` and only
an explicit whitelist of node types is interpreted (numbers, declared names, unary ``+ -``,
binary ``+ - *``, ``/`` by a constant and ``**`` by a non-negative integer literal).
Nothing is ever evaluated by Python itself, and anything else raises
:class:`~mati_monitor.errors.ExpressionError` naming the string and the offending part.
Coefficients are exact :class:`fractions.Fraction`; a literal ``0.1`` is exactly 1/10.
"""

import ast
import math
import operator
import types
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from fractions import Fraction
from typing import Any

import numpy as np

from mati_monitor.errors import ExpressionError

__all__ = ['Polynomial', 'parse_expression', 'MAX_EXPONENT', 'MAX_DEGREE', 'MAX_TERMS',
           'MAX_TEXT']

#: Largest literal exponent accepted after ``**``.
MAX_EXPONENT = 16
#: Largest total degree of any (intermediate) polynomial of an expression.
MAX_DEGREE = 16
#: Largest number of terms of any (intermediate) polynomial of an expression.
MAX_TERMS = 5000
#: Longest expression string accepted.
MAX_TEXT = 10_000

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
