"""The discrete certificate for TOD (issue 18): target, recheck, cache, and the loop simulated.

Reference values: NOTES 1.8 (planning computation, grid 30: about 0.523 s at h_min 16.2 ms;
the paper's method 0.2817 s) and the issue's aim of a verified MATI >= 0.47 s. The simulations
run the real hybrid loop (plant and controller with the network's held values,
:func:`test_discrete._hybrid`), with the node whose held value is furthest from its signal
sending, not the certificate's own matrices.
"""

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from scipy.linalg import expm
from test_discrete import _decays, _hybrid

from mati_monitor.certify._methods import CertifyMethod, discrete_support, with_certify_inputs
from mati_monitor.certify._model import load_model, with_protocol
from mati_monitor.certify._protocol import make_protocol
from mati_monitor.certify.discrete import (
    DiscreteNotSupportedError,
    DiscreteProblem,
    certify_discrete,
    constant_interval_limit,
    discrete_cache_path,
    inputs_for,
    load_or_certify_discrete,
    recheck,
    single_blas_thread,
)
from mati_monitor.certify.discrete._tod import tod_witness
from mati_monitor.errors import ModelError

CONFIG = Path(__file__).resolve().parent.parent / 'config'
#: Issue 18's aim for Example 2 under TOD, and the planning value (a grid of 30 corners, not
#: a proof: a proof over the continuum cannot pass it).
TARGET_S = 0.47
PLANNING_S = 0.523


@pytest.fixture(autouse=True)
def _one_blas_thread():
    with single_blas_thread():
        yield


@pytest.fixture(scope='module')
def tod_model():
    return load_model(CONFIG / 'example2_tod.yaml')


@pytest.fixture(scope='module')
def tod_result(tod_model):
    with single_blas_thread():
        return certify_discrete(tod_model)


def _simulate_tod(model, intervals=None, chooser=None, steps=None, seed=0):
    """Return the norms of the loop's state at the transmissions; the node with the largest
    |held - signal| sends. ``chooser(z, flows)`` picks the next state (the adversary)."""
    gen, sample, n_h = _hybrid(model)
    n = gen.shape[0]
    rows = [np.array(node) for node in model.nodes]
    rng = np.random.default_rng(seed)
    z = np.zeros(n)
    z[:n - n_h] = rng.standard_normal(n - n_h)
    z[n - n_h:] = sample @ z
    norms = [np.linalg.norm(z)]
    steps = len(intervals) if steps is None else steps
    for k in range(steps):
        if intervals is not None:
            z = expm(gen * intervals[k]) @ z
        else:
            z = chooser(z)
        err = z[n - n_h:] - sample @ z
        sender = int(np.argmax([np.linalg.norm(err[r]) for r in rows]))
        z[n - n_h + rows[sender]] = (sample @ z)[rows[sender]]
        norms.append(np.linalg.norm(z))
    return np.array(norms)


# -- the value ---------------------------------------------------------------------------

def test_example2_tod_target(tod_model, tod_result):
    point = tod_result.points[0]
    rr_limit = constant_interval_limit(with_protocol(tod_model, make_protocol('RR', 2)))
    assert tod_result.protocol == 'TOD' and tod_result.rr_order is None
    # The default h_min is the RR one of the same loop: 1.035 s / 64 = 16.2 ms.
    assert point.h_min_s == pytest.approx(rr_limit / 64, rel=1e-12)
    assert point.h_min_s == pytest.approx(0.0162, abs=1e-4)
    # Proven 0.5047 s (1 % bisection tolerance); never above the planning value.
    assert str(point.verified) == 'numeric'
    assert TARGET_S <= point.mati_s < PLANNING_S
    assert point.mati_s == pytest.approx(0.5047, abs=0.01)
    # The search's upper bound is a real one: TOD at that constant interval does not decay.
    assert tod_result.limit_s == pytest.approx(2.1934, abs=1e-3)
    problem = DiscreteProblem(tod_model)
    assert tod_witness(problem.abar, problem.n_x, tod_model.nodes,
                       tod_result.limit_s * problem.omega)
    grows = _simulate_tod(tod_model, np.full(400, 1.1 * tod_result.limit_s))
    assert grows[-1] > 1e2 * grows[0]


# -- the recheck -------------------------------------------------------------------------

def test_recheck_rejects_a_tampered_p_or_mu(tod_model, tod_result):
    point = tod_result.points[0]
    problem = DiscreteProblem(tod_model)
    assert problem.recheck(point)
    cert = point.certificate
    fam = problem.family(0.0, point.mati_s * problem.omega)
    from mati_monitor.certify.discrete import Cell
    cells = [Cell(int(c[0]), *c[1:]) for c in cert['cells']]
    p, mu = np.array(cert['P'][0]), list(cert['mu'])
    assert len(mu) == 2 and min(mu) > 0.0
    assert recheck(fam, [p], cells, mu)[0]

    def tampered(**changes):
        return replace(point, certificate=cert | changes)
    bad_p = p.copy()
    bad_p[0, 0] *= 0.9
    assert not problem.recheck(tampered(P=[bad_p.tolist()]))
    assert not recheck(fam, [bad_p], cells, mu)[0]
    for bad_mu in ([-1e-9, mu[1]], [mu[0], -mu[1]], [0.0, 0.0], [mu[0], float('nan')],
                   mu[:1], mu + [1.0]):
        assert not problem.recheck(tampered(mu=bad_mu)), bad_mu
        assert not recheck(fam, [p], cells, bad_mu)[0], bad_mu
    no_mu = dict(cert)
    del no_mu['mu']
    assert not problem.recheck(replace(point, certificate=no_mu))
    # A claim beyond the proven range is not covered by the stored cells.
    assert not problem.recheck(replace(point, mati_s=1.01 * point.mati_s))
    assert not problem.recheck(replace(point, h_min_s=0.5 * point.h_min_s))


def test_condition_holds_on_the_tod_region(tod_model, tod_result):
    # From the definitions, not the family: V(xi+) < V(xi) for random xi and h in the range,
    # with the sender chosen by TOD on eta = expm(Abar h) xi.
    point = tod_result.points[0]
    ncs = tod_model.loop
    abar = np.block([[ncs.A, ncs.E], [ncs.C, ncs.F]])
    p = np.array(point.certificate['P'][0])
    rng = np.random.default_rng(3)
    n_x = ncs.n_x
    worst = -np.inf
    for h in rng.uniform(point.h_min_s, point.mati_s, 200):
        flow = expm(abar * h)
        for xi in rng.standard_normal((20, abar.shape[0])):
            eta = flow @ xi
            eta[n_x + int(np.argmax(np.abs(eta[n_x:])))] = 0.0
            worst = max(worst, (eta @ p @ eta) / (xi @ p @ xi))
    assert worst < 1.0


# -- the cache and the method's inputs -------------------------------------------------

def test_cache_recheck_and_protocol_in_the_key(tod_model, tmp_path):
    model = with_certify_inputs(tod_model, 'discrete', max_trials=0)
    inputs = inputs_for(model)
    first, origin = load_or_certify_discrete(model, inputs, directory=tmp_path)
    assert origin == 'computed' and first.protocol == 'TOD' and first.points[0].mati_s > 0.2
    again, origin = load_or_certify_discrete(model, inputs, directory=tmp_path)
    assert origin == 'cache' and again.points[0].mati_s == first.points[0].mati_s
    path = discrete_cache_path(model, inputs, tmp_path)
    rr = with_protocol(model, make_protocol('RR', 2))
    assert discrete_cache_path(rr, inputs_for(rr), tmp_path) != path
    data = json.loads(path.read_text())
    data['points'][0]['certificate']['mu'][0] *= -1.0
    path.write_text(json.dumps(data))
    _, origin = load_or_certify_discrete(model, inputs, directory=tmp_path)
    assert origin == 'computed'


def test_tod_is_certified_under_best_too_and_refuses_delays(tod_model):
    # Issue 18: the monitor judges every certificate, so best computes TOD's discrete one.
    assert discrete_support(tod_model) is None
    assert discrete_support(tod_model, CertifyMethod.DISCRETE) is None
    with pytest.raises(ModelError, match='sampled-data and round-robin loops only'):
        with_certify_inputs(tod_model, 'discrete', mad_s=(0.1,))
    with pytest.raises(DiscreteNotSupportedError, match='sampled data and round robin only'):
        DiscreteProblem(tod_model).family(0.1, 1.0)


def test_plan_monitors_it_with_method_discrete(tmp_path):
    # With method discrete the plan monitors the TOD certificate: its MATI and its h_min
    # (TOD itself stays assumed). max_trials 0: the ladder's first proof suffices here.
    from test_discrete_integration import _loop, _model_copy

    from mati_monitor.plan import monitor_for, plan_loop
    logs = []
    path = _model_copy(tmp_path, 'example2_tod', ['method: discrete', 'max_trials: 0'])
    plan = plan_loop(_loop(path), log=logs.append)
    assert plan.method == 'discrete' and plan.mati_s > 0.2 and plan.mad_s is None
    assert monitor_for(plan).settings.h_min_ns == 16_173_128
    assert any('protocol TOD: assumed' in line for line in logs)


# -- the loop, simulated -----------------------------------------------------------------

def test_simulation_example2_tod(tod_model, tod_result):
    point = tod_result.points[0]
    h_min, tau = point.h_min_s, point.mati_s
    rng = np.random.default_rng(4)
    assert _decays(_simulate_tod(tod_model, rng.uniform(h_min, tau, 600), seed=1), 1e-3)
    assert _decays(_simulate_tod(tod_model, np.full(600, tau), seed=2), 1e-3)
    assert _decays(_simulate_tod(tod_model, np.full(3000, h_min), seed=3), 1e-3)
    # The adversary picks, among 25 intervals of [h_min, tau], the one that maximises the
    # norm of the state before the transmission (mostly the short ones: they slow the decay
    # per step, so the factor asked for is smaller).
    gen, _, _ = _hybrid(tod_model)
    flows = [expm(gen * h) for h in np.linspace(h_min, tau, 25)]

    def greedy(z):
        return max((f @ z for f in flows), key=np.linalg.norm)
    norms = _simulate_tod(tod_model, chooser=greedy, steps=600, seed=5)
    assert _decays(norms, 0.05) and np.all(np.diff(norms[100:]) < 0.0)
