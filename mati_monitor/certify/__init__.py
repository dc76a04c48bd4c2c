"""Certification of the MATI: models, protocols, the bound, back ends, certificates.

- :mod:`~mati_monitor.certify.model`, :mod:`~mati_monitor.certify.polynomial_loop`,
  :mod:`~mati_monitor.certify.protocol`: what is certified (model files, loops, protocols);
- :mod:`~mati_monitor.certify.polynomial`: exact polynomials and the expression parser;
- :mod:`~mati_monitor.certify.bound`: the MATI bound of eq. ``eq_bound``;
- :mod:`~mati_monitor.certify.point`: :class:`KPoint` and :class:`Verified`;
- :mod:`~mati_monitor.certify.backend`: the back-end interface and :func:`backend_for`;
- :mod:`~mati_monitor.certify.lmi` (linear) and :mod:`~mati_monitor.certify.sos` with
  ``sos_basis``, ``sos_exact``, ``sos_grid`` (polynomial): the back ends;
- :mod:`~mati_monitor.certify.exact`: exact rational arithmetic both back ends share;
- :mod:`~mati_monitor.certify.search`: the search over k;
- :mod:`~mati_monitor.certify.engine`, :mod:`~mati_monitor.certify.certificate`: certify,
  recheck and cache certificates;
- :mod:`~mati_monitor.certify.discrete` (with ``discrete_families``, ``discrete_proof``,
  ``expm_bounds``): the second certificate for linear loops (issue 11);
  :mod:`~mati_monitor.certify.discrete_store` caches and rechecks it and picks the best of the
  two; :mod:`~mati_monitor.certify.methods`: ``certify.method``, ``h_min``, ``mad``.

:class:`LmiProgram` and :class:`SosProgram` are loaded on first use (they import cvxpy), so
that the node and replay, which only read cached certificates, start without it.
"""

from typing import Any

from mati_monitor.certify.backend import Backend, backend_for
from mati_monitor.certify.bound import mati_bound
from mati_monitor.certify.certificate import Certificate, DeltaResult
from mati_monitor.certify.engine import certify, load_or_certify, recheck, require
from mati_monitor.certify.methods import CertifyMethod, with_certify_inputs
from mati_monitor.certify.model import LinearNCS, Model, load_model, parse_model, with_protocol
from mati_monitor.certify.point import KPoint, Verified
from mati_monitor.certify.polynomial import Polynomial
from mati_monitor.certify.polynomial_loop import PolynomialLoop
from mati_monitor.certify.protocol import Protocol, is_checked, make_protocol, persistent
from mati_monitor.certify.search import SearchResult, search_k

__all__ = ['Backend', 'backend_for', 'mati_bound', 'Certificate', 'DeltaResult', 'certify',
           'load_or_certify', 'recheck', 'require', 'LinearNCS', 'Model', 'load_model',
           'parse_model', 'KPoint', 'Verified', 'Polynomial', 'PolynomialLoop', 'Protocol',
           'make_protocol', 'persistent', 'is_checked', 'with_protocol', 'SearchResult',
           'search_k', 'LmiProgram', 'SosProgram', 'CertifyMethod', 'with_certify_inputs',
           'certify_discrete', 'DiscreteResult', 'load_or_certify_discrete', 'best_of']

_LAZY = {'LmiProgram': 'mati_monitor.certify.lmi', 'SosProgram': 'mati_monitor.certify.sos',
         'certify_discrete': 'mati_monitor.certify.discrete',
         'DiscreteResult': 'mati_monitor.certify.discrete',
         'load_or_certify_discrete': 'mati_monitor.certify.discrete_store',
         'best_of': 'mati_monitor.certify.discrete_store'}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f'module {__name__!r} has no attribute {name!r}')
