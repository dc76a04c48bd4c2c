"""Round robin with delays (discrete certificate): the lifted model, recheck, simulations.

The simulations integrate the real hybrid loop (plant and controller with zero-order hold and
the network's held values, scipy expm of that system), not the certificate's matrices: node
o_i transmits at t_k and its held value takes the value sampled at t_k only d_k later.
"""

from pathlib import Path

import numpy as np
import pytest
from scipy.linalg import expm

from mati_monitor.certify._methods import with_certify_inputs
from mati_monitor.certify._model import load_model
from mati_monitor.certify._point import Verified
from mati_monitor.certify.discrete._expm_bounds import single_blas_thread
from mati_monitor.certify.discrete._problem import (
    SEARCH_REL_TOL,
    DiscreteNotSupportedError,
    DiscretePoint,
    DiscreteProblem,
    DiscreteResult,
    certify_discrete,
    constant_interval_limit,
)
from mati_monitor.certify.discrete._proof import recheck
from mati_monitor.certify.discrete._rr_delay import RoundRobinDelayFamily
from mati_monitor.certify.discrete._store import (
    DiscreteInputs,
    discrete_cache_path,
    recheck_result,
    result_to_json,
)

CONFIG = Path(__file__).resolve().parent.parent / 'config'
#: The MAD and interval range proven once for the tests below (seconds).
MAD = 0.1
H_MAX = 0.6


@pytest.fixture(autouse=True)
def _one_blas_thread():
    with single_blas_thread():
        yield


@pytest.fixture(scope='module')
def model():
    return load_model(CONFIG / 'example2_rr.yaml')


@pytest.fixture(scope='module')
def rr_point(model):
    with single_blas_thread():
        return certify_discrete(model).points[0]


@pytest.fixture(scope='module')
def mad_proof(model, rr_point):
    prob = DiscreteProblem(model)
    with single_blas_thread():
        proof, fam = prob.prove(H_MAX, MAD, rr_point.h_min_s)
    assert proof.ok
    return prob, proof, fam


# -- the hybrid loop, simulated from plant and controller ---------------------------------

def _hybrid(model):
    """Return (flow generator on z = (x_p, x_c, held), sample matrix, held size)."""
    pl = model.plant
    ap, bp, cp_, ac, bc, cc, dc = (pl[k] for k in ('Ap', 'Bp', 'Cp', 'Ac', 'Bc', 'Cc', 'Dc'))
    assert model.networked == 'outputs'
    n_p, n_c, n_y = ap.shape[0], ac.shape[0], cp_.shape[0]
    n = n_p + n_c + n_y
    gen = np.zeros((n, n))
    gen[:n_p, :n_p] = ap
    gen[:n_p, n_p:n_p + n_c] = bp @ cc
    gen[:n_p, n_p + n_c:] = bp @ dc
    gen[n_p:n_p + n_c, n_p + n_c:] = bc
    sample = np.hstack([cp_, np.zeros((n_y, n_c + n_y))])         # y = C_p x_p
    return gen, sample, n_y


def _transmission(model, node, h, d):
    """The hybrid loop's map over one interval: ``node`` sends at 0, its value lands at d."""
    gen, sample, n_h = _hybrid(model)
    n = gen.shape[0]
    land = np.eye(n)
    new = np.zeros((n, n))
    for i in model.nodes[node]:
        land[n - n_h + i, n - n_h + i] = 0.0
        new[n - n_h + i, :] = sample[i]
    return expm(gen * (h - d)) @ (land @ expm(gen * d) + new)


def _run(model, steps, choose, rng_state=0):
    """Norms of (x_p, x_c) at the transmissions; ``choose(k, z)`` returns the next map."""
    gen, sample, n_h = _hybrid(model)
    n = gen.shape[0]
    rng = np.random.default_rng(rng_state)
    z = np.zeros(n)
    z[:n - n_h] = rng.standard_normal(n - n_h)
    z[n - n_h:] = sample @ z
    norms = [np.linalg.norm(z[:n - n_h])]
    for k in range(steps):
        z = choose(k, z) @ z
        norms.append(np.linalg.norm(z[:n - n_h]))
    return np.array(norms)


def _decays(norms, factor):
    return norms.max() < 1e3 * norms[0] and norms[-1] < factor * norms[0]


# -- the lifted model ----------------------------------------------------------------------

def test_lifted_maps_are_the_hybrid_loop(model, mad_proof):
    # The family's M_i(h, d) is the hybrid loop's interval map in the coordinates
    # (x, e = held - Y x): checked against the simulation's own construction.
    prob, _, fam = mad_proof
    gen, sample, n_h = _hybrid(model)
    n_x = gen.shape[0] - n_h
    to_e = np.eye(gen.shape[0])
    to_e[n_x:, :n_x] = -sample[:, :n_x]
    w = prob.omega
    for mode, node in enumerate(prob.rr_order):
        for h, d in ((0.3, 0.0), (0.3, 0.05), (0.6, 0.1), (0.08, 0.08)):
            piece, s = (0, d / h) if h < MAD else (1, d / MAD)
            lifted = fam.evaluate(mode, piece, h * w, s)
            direct = to_e @ _transmission(model, node, h, d) @ np.linalg.inv(to_e)
            assert np.abs(lifted - direct).max() < 1e-10


def test_mad_zero_reproduces_round_robin(model, rr_point):
    prob = DiscreteProblem(model)
    fam = prob.family(0.0, 2.0, lifted=True)
    assert isinstance(fam, RoundRobinDelayFamily)
    tau, h_min = rr_point.mati_s, rr_point.h_min_s
    # the lifted MAD-0 family proves RR's value, and neither proves it 1 % higher (the search's
    # tolerance): the two agree within it
    assert prob.prove(tau, 0.0, h_min, lifted=True)[0].ok
    above = (1.0 + SEARCH_REL_TOL) * tau
    assert not prob.prove(above, 0.0, h_min, lifted=True)[0].ok
    assert not prob.prove(above, 0.0, h_min)[0].ok


# -- the certificate with a delay ----------------------------------------------------------

def _point(prob, proof, h_min_s, mad_s=MAD):
    cert = {'P': [p.tolist() for p in proof.ps],
            'cells': [[c.piece, c.h0, c.h1, c.s0, c.s1] for c in proof.cells],
            'time_scale': prob.omega}
    return DiscretePoint(mad_s, H_MAX, h_min_s, Verified.NUMERIC, proof.lmis, proof.rounds,
                         proof.seconds, proof.status, cert, protocol='RR', merges=False)


def test_a_delay_lowers_the_mati(model, rr_point, mad_proof):
    prob, proof, fam = mad_proof
    assert isinstance(fam, RoundRobinDelayFamily) and fam.d_max == MAD * prob.omega
    assert {c.piece for c in proof.cells} == {0, 1}
    # the delay-free tau is out of reach with MAD 0.1 (the SDP is infeasible there)
    assert not prob.prove(rr_point.mati_s, MAD, rr_point.h_min_s)[0].ok
    assert H_MAX < rr_point.mati_s


def test_recheck_and_store(model, rr_point, mad_proof):
    prob, proof, fam = mad_proof
    point = _point(prob, proof, rr_point.h_min_s)
    assert prob.recheck(point)
    p0 = proof.ps[0]
    tampered = p0.copy()
    tampered[0, 2] += 0.05 * np.abs(p0).max()
    tampered[2, 0] = tampered[0, 2]
    assert not recheck(fam, [tampered, proof.ps[1]], proof.cells)[0]
    assert not recheck(fam, [proof.ps[1], proof.ps[0]], proof.cells)[0]    # P_i swapped
    cert = point.certificate
    bad = {**cert, 'P': [tampered.tolist(), cert['P'][1]]}
    assert not prob.recheck(DiscretePoint(**{**point.__dict__, 'certificate': bad}))
    # a MAD the cells were not proven for, or cells that miss a piece, are not rechecked
    assert not prob.recheck(DiscretePoint(**{**point.__dict__, 'mad_s': 2 * MAD}))
    short = {**cert, 'cells': [c for c in cert['cells'] if c[0] == 1]}
    assert not prob.recheck(DiscretePoint(**{**point.__dict__, 'certificate': short}))
    # stored and loaded: rechecked; the MAD list is part of the cache key
    delayed = with_certify_inputs(model, mad_s=(MAD,), h_min_s=rr_point.h_min_s)
    inputs = DiscreteInputs((rr_point.h_min_s,), (MAD,))
    result = DiscreteResult('RR', prob.rr_order, None, (point,))
    assert recheck_result(delayed, inputs, result_to_json(delayed, inputs, result)) is not None
    free = DiscreteInputs((rr_point.h_min_s,), (0.0,))
    assert discrete_cache_path(delayed, inputs) != discrete_cache_path(delayed, free)


def test_tod_still_refuses_a_delay():
    tod = DiscreteProblem(load_model(CONFIG / 'example2_tod.yaml'))
    with pytest.raises(DiscreteNotSupportedError, match='sampled data and round robin only'):
        tod.family(0.1, 1.0)


# -- simulations of the real loop --------------------------------------------------------

def test_simulation_random_intervals_and_delays(model, rr_point, mad_proof):
    order = mad_proof[0].rr_order
    rng = np.random.default_rng(7)
    steps = 600
    h = rng.uniform(rr_point.h_min_s, H_MAX, steps)
    d = np.minimum(h, MAD) * rng.uniform(0.0, 1.0, steps)
    maps = {}

    def choose(k, z):
        key = (order[k % len(order)], h[k], d[k])
        if key not in maps:
            maps[key] = _transmission(model, *key)
        return maps[key]
    assert _decays(_run(model, steps, choose), 1e-3)


def test_simulation_greedy_adversary(model, mad_proof):
    # Each step the adversary picks (h, d) on a grid of the certified region (the long
    # intervals: a short one only slows the decay per step) maximising the next state's norm.
    order = mad_proof[0].rr_order
    grid = [(h, d) for h in np.linspace(0.5 * H_MAX, H_MAX, 7)
            for d in np.linspace(0.0, MAD, 4)]
    maps = {node: [_transmission(model, node, h, d) for h, d in grid] for node in order}
    n_h = _hybrid(model)[2]

    def choose(k, z):
        options = maps[order[k % len(order)]]
        return max(options, key=lambda m: np.linalg.norm((m @ z)[:-n_h]))
    assert _decays(_run(model, 400, choose, rng_state=1), 1e-2)


def test_simulation_grows_above_the_constant_interval_limit(model, mad_proof):
    order = mad_proof[0].rr_order
    limit = constant_interval_limit(model)
    maps = [_transmission(model, node, 1.02 * limit, 0.0) for node in order]
    grows = _run(model, 1500, lambda k, z: maps[k % len(order)])
    assert grows[-1] > 1e2 * grows[0]
