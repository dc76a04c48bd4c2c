"""Certification of the MATI: models, protocols, the bound, back ends, certificates.

The face of the package (code outside ``certify/`` imports only from here):

- what is certified: model files (``_model``), polynomial loops and expressions
  (``_polynomial_loop``, ``_polynomial``), protocols (``_protocol``);
- the paper's method: the bound of eq. ``eq_bound`` (``_bound``), the back-end interface
  (``_backend``, with the solver call in ``_solver``), the LMI (``_lmi``) and SOS
  (:mod:`mati_monitor.certify.sos`) back ends, the search over k (``_search``), the engine
  and its certificate files (``_engine``, ``_certificate``);
- the exact discretisation: :mod:`mati_monitor.certify.discrete`;
- which certificates a loop is monitored against: :func:`certify_loop` (``_select``).

:class:`LmiProgram`, :class:`SosProgram` and the discrete method are loaded on first use
(they import cvxpy and scipy.linalg), so that the node and replay, which only read cached
certificates, start without them.
"""

from typing import Any

from mati_monitor.certify._backend import Backend, backend_for
from mati_monitor.certify._bound import mati_bound
from mati_monitor.certify._certificate import (
    Certificate,
    DeltaResult,
    cache_dir,
    versions,
    weakest_verification,
)
from mati_monitor.certify._display import discrete_lines
from mati_monitor.certify._engine import (
    DEFAULT_MAX_SOLVES,
    DEFAULT_STEP,
    cache_path,
    certify,
    load_or_certify,
    recheck,
    require,
)
from mati_monitor.certify._methods import (
    DEFAULT_MAX_TRIALS,
    CertifyMethod,
    discrete_support,
    with_certify_inputs,
)
from mati_monitor.certify._model import (
    LinearNCS,
    Model,
    load_model,
    ncs_from_plant_controller,
    parse_model,
    with_protocol,
)
from mati_monitor.certify._point import KPoint, Verified
from mati_monitor.certify._polynomial import Polynomial, parse_expression
from mati_monitor.certify._polynomial_loop import PolynomialLoop
from mati_monitor.certify._protocol import (
    Protocol,
    ProtocolName,
    is_checked,
    make_protocol,
    persistent,
)
from mati_monitor.certify._search import SearchResult, search_k
from mati_monitor.certify._select import (
    DISCRETE,
    PAPER,
    PERSISTENCE_SPAN,
    Best,
    Bound,
    Method,
    Selection,
    best_of,
    best_point,
    bounds_of,
    certified_ns,
    certify_loop,
    persistence_bounds,
    wanted,
)

__all__ = ['Backend', 'backend_for', 'mati_bound', 'Certificate', 'DeltaResult', 'cache_dir',
           'versions', 'weakest_verification', 'discrete_lines', 'certify', 'load_or_certify',
           'recheck', 'require', 'cache_path', 'DEFAULT_STEP', 'DEFAULT_MAX_SOLVES',
           'CertifyMethod', 'DEFAULT_MAX_TRIALS', 'discrete_support', 'with_certify_inputs',
           'LinearNCS', 'Model', 'load_model', 'parse_model', 'ncs_from_plant_controller',
           'with_protocol', 'KPoint', 'Verified', 'Polynomial', 'parse_expression',
           'PolynomialLoop', 'Protocol', 'ProtocolName', 'make_protocol', 'persistent',
           'is_checked', 'SearchResult', 'search_k', 'Method', 'Bound', 'Best', 'Selection',
           'certify_loop', 'bounds_of', 'best_of', 'best_point', 'wanted', 'certified_ns',
           'persistence_bounds', 'PERSISTENCE_SPAN', 'PAPER', 'DISCRETE',
           # loaded on first use
           'LmiProgram', 'SosProgram', 'certify_discrete', 'DiscreteResult', 'DiscretePoint',
           'load_or_certify_discrete', 'constant_interval_limit', 'inputs_for',
           'SEARCH_MAX_TRIALS']

_DISCRETE = 'mati_monitor.certify.discrete'
_LAZY = {'LmiProgram': 'mati_monitor.certify._lmi', 'SosProgram': 'mati_monitor.certify.sos',
         **{name: _DISCRETE for name in ('certify_discrete', 'DiscreteResult', 'DiscretePoint',
                                         'load_or_certify_discrete', 'constant_interval_limit',
                                         'inputs_for', 'SEARCH_MAX_TRIALS')}}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f'module {__name__!r} has no attribute {name!r}')
