r"""The ``polynomial:`` model section: a polynomial networked loop with uncertain constants.

A polynomial loop (paper, Section 3, eq. ``eq_NCS1``-``eq_NCS2``) is
:math:`\dot x = f(x, e, d)`, :math:`\dot e = g(x, e, d)` with polynomial :math:`f, g` and
uncertain constants :math:`d` in a box, as in the paper's Example 1
(:math:`f = -2x + d x^2 - x^3 - 2e`, :math:`g = -f`, :math:`|d| \le 1`). The expressions
are parsed by :func:`mati_monitor.certify.parse_expression` (a whitelist, never
evaluated).
"""

import keyword
import math
import types
from collections.abc import Mapping
from dataclasses import dataclass
from fractions import Fraction
from typing import Any

from mati_monitor.certify._polynomial import Polynomial, parse_expression
from mati_monitor.errors import ModelError

__all__ = ['PolynomialLoop', 'parse_polynomial_section', 'MAX_V_DEGREE']

#: Largest degree of the storage function V: the Gram matrices grow fast with it.
MAX_V_DEGREE = 8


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

    def record(self) -> dict[str, Any]:
        """The loop as recorded in a certificate: its canonical form."""
        return {'polynomial': self.canonical()}

    def as_dict(self) -> dict[str, Any]:
        """Return the JSON form (expressions as written, boxes as floats)."""
        return {'states': list(self.states), 'errors': list(self.errors),
                'parameters': {n: [float(lo), float(hi)] for n, (lo, hi) in
                               self.parameters.items()},
                'f': list(self.f_text), 'g': list(self.g_text), 'V_degree': self.V_degree}


_SECTION_KEYS = ('states', 'errors', 'parameters', 'f', 'g', 'y', 'V_degree')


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


def _g_from_y(section: Mapping[str, Any], states: tuple[str, ...], errors: tuple[str, ...],
              variables: tuple[str, ...], f: tuple[Polynomial, ...], where: str,
              ) -> tuple[tuple[str, ...], tuple[Polynomial, ...]]:
    r"""``g = -(dy/dx) f`` from the ``y:`` key; checked against ``g:`` when both are given."""
    _, y = _expressions(section, 'y', len(errors), 'error', variables, where)
    for i, yi in enumerate(y):
        used = [e for e in errors if yi.depends_on(e)]
        if used:
            raise ModelError(f'{where}.y[{i}] depends on the error {used[0]}: y are the '
                             'networked signals as functions of the states (and parameters)')
    derived = tuple(-sum((yi.diff(x) * fx for x, fx in zip(states, f, strict=True)),
                         Polynomial.constant(variables, 0)) for yi in y)
    if 'g' not in section:
        return tuple(p.text() for p in derived), derived
    g_text, g = _expressions(section, 'g', len(errors), 'error', variables, where)
    for i, (text, gi, di) in enumerate(zip(g_text, g, derived, strict=True)):
        if gi != di:
            raise ModelError(f'{where}.g[{i}] {text!r} is not -(dy/dx) f = {di.text()} (the '
                             'error dynamics under zero-order hold): g - (-(dy/dx) f) = '
                             f'{(gi - di).text()}')
    return g_text, g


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
        ``y`` (optional) gives the networked signals as polynomials of the states and
        parameters, one per error (Example 1: ``y: [x]``). Then, under zero-order hold
        (:math:`e = \hat y - y` with :math:`\hat y` held), :math:`g = -(\partial y/\partial x)
        f` is derived (paper eq. ``eq_def_fg``); ``g`` may be omitted, and when it is given it
        must equal that polynomial.
    source : str
        Names the model file in messages.

    Returns
    -------
    PolynomialLoop

    Raises
    ------
    ModelError
        For a missing or malformed key, duplicate names, a bad parameter box, a ``V_degree``
        that is not even in ``2..MAX_V_DEGREE``, a ``g`` that differs from the one ``y``
        gives (the message names the difference), or an origin that is not an equilibrium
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
    if 'y' in section:
        g_text, g = _g_from_y(section, states, errors, variables, f, where)
    else:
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
