"""The second certificate for linear loops: the exact discretisation (NOTES 1.7).

- ``_problem``: :class:`DiscreteProblem` (the loop's maps), :func:`certify_discrete` (the
  search over h_max), :func:`constant_interval_limit`;
- ``_graphs``: the protocol automata (RR cycle, RR with merges, persistent N counters);
- ``_families``: the matrix families (one condition per edge) and their between-grid-point
  bounds;
- ``_result``: :class:`DiscretePoint` (one per MAD, h_min, merges) and :class:`DiscreteResult`;
- ``_proof``: corners, one SDP, recheck, refinement (a proof over the continuum);
- ``_expm_bounds``: bounds of the matrix exponential the proof uses;
- ``_store``: the cache, rechecked on load.

Importing it loads scipy.linalg; :mod:`mati_monitor.certify` loads it on first use.
"""

from mati_monitor.certify.discrete._expm_bounds import single_blas_thread
from mati_monitor.certify.discrete._families import Cell
from mati_monitor.certify.discrete._graphs import (
    Edge,
    Graph,
    cycle_graph,
    persistent_graph,
    rr_merge_graph,
    simple_cycles,
)
from mati_monitor.certify.discrete._problem import (
    H_MIN_FRACTION,
    H_MIN_FRACTIONS,
    MAX_EDGES,
    SEARCH_MAX_TRIALS,
    SEARCH_REL_TOL,
    DiscreteNotSupportedError,
    DiscretePoint,
    DiscreteProblem,
    DiscreteResult,
    certify_discrete,
    constant_interval_limit,
    networked_signal_map,
)
from mati_monitor.certify.discrete._proof import Proof, covers, prove_family, recheck
from mati_monitor.certify.discrete._store import (
    FORMAT,
    DiscreteInputs,
    discrete_cache_path,
    inputs_for,
    load_or_certify_discrete,
    recheck_result,
    result_from_json,
    result_to_json,
)

__all__ = ['DiscreteNotSupportedError', 'DiscretePoint', 'DiscreteResult', 'DiscreteProblem',
           'certify_discrete', 'constant_interval_limit', 'networked_signal_map',
           'H_MIN_FRACTION', 'H_MIN_FRACTIONS', 'MAX_EDGES', 'Edge', 'Graph', 'cycle_graph',
           'rr_merge_graph', 'persistent_graph', 'simple_cycles', 'SEARCH_REL_TOL',
           'SEARCH_MAX_TRIALS', 'Cell', 'Proof',
           'prove_family', 'recheck', 'covers', 'single_blas_thread', 'DiscreteInputs',
           'inputs_for', 'load_or_certify_discrete', 'discrete_cache_path', 'result_to_json',
           'result_from_json', 'recheck_result', 'FORMAT']
