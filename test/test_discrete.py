"""The discrete certificate (issue 11): targets, limits, tampering, and simulations from outside.

Reference values: the constant-interval limits and targets of issue 11 / NOTES 1.7. The
simulations integrate the real hybrid loop (plant and controller with zero-order hold and the
network's held values, scipy expm of that system), not the certificate's own matrices.
"""

from pathlib import Path

import numpy as np
import pytest
from scipy.linalg import expm

from mati_monitor.certify._model import load_model, with_protocol
from mati_monitor.certify._point import Verified
from mati_monitor.certify._protocol import make_protocol
from mati_monitor.certify._protocol import persistent as persistent_protocol
from mati_monitor.certify.discrete._expm_bounds import single_blas_thread
from mati_monitor.certify.discrete._problem import (
    DiscreteNotSupportedError,
    DiscreteProblem,
    certify_discrete,
    constant_interval_limit,
)
from mati_monitor.certify.discrete._proof import recheck

CONFIG = Path(__file__).resolve().parent.parent / 'config'

#: Constant-interval limits of issue 11, given there to 4 digits and rounded *up* for Example 2
#: (the limit is 1.802356, see test_example2_limit_independent), hence the 1.5e-4 tolerance.
LIMITS = {'batch_reactor_rr': 0.0658, 'example2_sd': 1.8025, 'example2_sd_inputs': 1.8025,
          'batch_reactor_sd': 0.1316}


@pytest.fixture(autouse=True)
def _one_blas_thread():
    # Thousands of small expm calls: BLAS threads only cost on the shared machine.
    with single_blas_thread():
        yield


def _model(name):
    return load_model(CONFIG / f'{name}.yaml')


# -- the hybrid loop, simulated from plant and controller ---------------------------------

def _hybrid(model):
    """Return (flow generator on z = (x_p, x_c, held), sample matrix, held size)."""
    pl = model.plant
    ap, bp, cp_, ac, bc, cc, dc = (pl[k] for k in ('Ap', 'Bp', 'Cp', 'Ac', 'Bc', 'Cc', 'Dc'))
    n_p, n_c, n_u, n_y = ap.shape[0], ac.shape[0], bp.shape[1], cp_.shape[0]
    if model.networked == 'outputs':
        n_h = n_y
        n = n_p + n_c + n_h
        gen = np.zeros((n, n))
        gen[:n_p, :n_p] = ap
        gen[:n_p, n_p:n_p + n_c] = bp @ cc
        gen[:n_p, n_p + n_c:] = bp @ dc
        gen[n_p:n_p + n_c, n_p + n_c:] = bc
        sample = np.hstack([cp_, np.zeros((n_y, n_c + n_h))])      # y = C_p x_p
    else:
        n_h = n_u
        n = n_p + n_c + n_h
        gen = np.zeros((n, n))
        gen[:n_p, :n_p] = ap
        gen[:n_p, n_p + n_c:] = bp
        gen[n_p:n_p + n_c, :n_p] = bc @ cp_
        gen[n_p:n_p + n_c, n_p:n_p + n_c] = ac
        sample = np.hstack([dc @ cp_, cc, np.zeros((n_u, n_h))])   # u = C_c x_c + D_c y
    return gen, sample, n_h


def _simulate(model, intervals, delays=None, nodes=None, rng_state=0):
    """Return the norms of (x_p, x_c) at the transmission instants."""
    gen, sample, n_h = _hybrid(model)
    n = gen.shape[0]
    rng = np.random.default_rng(rng_state)
    z = np.zeros(n)
    z[:n - n_h] = rng.standard_normal(n - n_h)
    z[n - n_h:] = sample[:, :] @ z                      # held value starts at the true one
    norms = [np.linalg.norm(z[:n - n_h])]
    for k, h in enumerate(intervals):
        d = 0.0 if delays is None else delays[k]
        new = sample @ z                                 # sampled at t_k
        z = expm(gen * d) @ z                            # old held value for d
        if nodes is None:
            z[n - n_h:] = new
        else:
            for i in model.nodes[nodes[k]]:
                z[n - n_h + i] = new[i]
        z = expm(gen * (h - d)) @ z
        norms.append(np.linalg.norm(z[:n - n_h]))
    return np.array(norms)


def _greedy(model, candidates, steps, nodes=None):
    """An adversary: each interval (from ``candidates``, the long ones: a short interval only
    slows the decay per step, not per second) maximises the next state's norm."""
    gen, sample, n_h = _hybrid(model)
    n = gen.shape[0]
    flows = [expm(gen * h) for h in candidates]
    z = np.zeros(n)
    z[:n - n_h] = np.ones(n - n_h)
    z[n - n_h:] = sample @ z
    norms = [np.linalg.norm(z[:n - n_h])]
    for k in range(steps):
        new = sample @ z
        z = z.copy()
        if nodes is None:
            z[n - n_h:] = new
        else:
            for i in model.nodes[nodes[k % len(nodes)]]:
                z[n - n_h + i] = new[i]
        options = [f @ z for f in flows]
        z = max(options, key=lambda v: np.linalg.norm(v[:n - n_h]))
        norms.append(np.linalg.norm(z[:n - n_h]))
    return np.array(norms)


def _decays(norms, factor):
    return norms.max() < 1e3 * norms[0] and norms[-1] < factor * norms[0]


# -- limits and targets ----------------------------------------------------------------------

@pytest.mark.parametrize('name', sorted(LIMITS))
def test_constant_interval_limits(name):
    assert constant_interval_limit(_model(name)) == pytest.approx(LIMITS[name], abs=1.5e-4)


def test_example2_limit_independent():
    # Zero-order-hold discretisation of the plant, x+ = (A_d - B_d K) x, and a root finder.
    from scipy.optimize import brentq
    a_p = np.array([[-0.8, 0.2], [-0.4, 0.6]])
    b_p = np.array([[-1.0], [2.0]])
    gain = np.array([[-0.2, 0.5]])

    def excess(h):
        block = np.zeros((3, 3))
        block[:2, :2], block[:2, 2:] = a_p, b_p
        flow = expm(block * h)
        return max(abs(np.linalg.eigvals(flow[:2, :2] - flow[:2, 2:] @ gain))) - 1.0
    exact = brentq(excess, 1.7, 1.9, xtol=1e-13)
    assert constant_interval_limit(_model('example2_sd')) == pytest.approx(exact, rel=1e-9)
    assert constant_interval_limit(_model('example2_sd_inputs')) == pytest.approx(exact,
                                                                                  rel=1e-9)


@pytest.fixture(scope='module')
def example2_sd():
    return certify_discrete(_model('example2_sd'))


def test_example2_sampled_data_target(example2_sd):
    point = example2_sd.points[0]
    assert point.verified is Verified.NUMERIC
    assert 1.75 <= point.mati_s < example2_sd.limit_s
    assert example2_sd.limit_s < LIMITS['example2_sd']
    assert example2_sd.as_dict() == {'h_min': 0.0, 'points': [
        {'mad': 0.0, 'mati': point.mati_s, 'verified': 'numeric', 'h_min': 0.0,
         'protocol': 'sampled-data', 'merges': True}]}


def test_example2_inputs_target():
    point = certify_discrete(_model('example2_sd_inputs')).points[0]
    assert point.verified is Verified.NUMERIC
    assert 1.75 <= point.mati_s < constant_interval_limit(_model('example2_sd_inputs'))


def test_above_the_limit_is_not_proven():
    model = _model('example2_sd')
    prob = DiscreteProblem(model)
    limit = constant_interval_limit(model)
    proof, _ = prob.prove(1.002 * limit)
    assert not proof.ok


def test_recheck_catches_a_tampered_p(example2_sd):
    model = _model('example2_sd')
    prob = DiscreteProblem(model)
    point = example2_sd.points[0]
    assert prob.recheck(point)
    fam = prob.family(0.0, point.mati_s * prob.omega)
    cert = point.certificate
    from mati_monitor.certify.discrete._families import Cell
    cells = [Cell(int(c[0]), *c[1:]) for c in cert['cells']]
    p = np.array(cert['P'][0])
    assert recheck(fam, [p], cells)[0]
    tampered = p.copy()
    tampered[0, 1] += 0.05 * np.abs(p).max()
    tampered[1, 0] = tampered[0, 1]
    assert not recheck(fam, [tampered], cells)[0]
    assert not recheck(fam, [-p], cells)[0]
    # a range the cells do not cover is not rechecked as proven
    short = {**cert, 'cells': cert['cells'][:-1]}
    assert not prob.recheck(type(point)(**{**point.__dict__, 'certificate': short}))


def test_lifted_delay_free_agrees_with_sampled(example2_sd):
    # MAD 0 on the lifted state (x, y_hat) is the same sampled loop: within 1 % of the
    # delay-free value (issue 11), with its h_min.
    prob = DiscreteProblem(_model('example2_sd'))
    mati = example2_sd.points[0].mati_s
    proof, _ = prob.prove(0.99 * mati, 0.0, mati / 64, lifted=True)
    assert proof.ok


@pytest.mark.slow
def test_example2_delay_target():
    prob = DiscreteProblem(_model('example2_sd'))
    proof, _ = prob.prove(1.0, 0.2, 1.8025 / 64)
    assert proof.ok


@pytest.mark.slow
def test_batch_reactor_sampled_data_target():
    point = certify_discrete(_model('batch_reactor_sd')).points[0]
    assert point.verified is Verified.NUMERIC
    assert 0.1262 <= point.mati_s < constant_interval_limit(_model('batch_reactor_sd'))


@pytest.mark.slow
def test_batch_reactor_rr_target():
    model = _model('batch_reactor_rr')
    prob = DiscreteProblem(model)
    proof, _ = prob.prove(0.055, 0.0, 0.001)
    assert proof.ok and 0.055 < constant_interval_limit(model)


def test_batch_reactor_rr_above_the_limit_is_not_proven():
    model = _model('batch_reactor_rr')
    proof, _ = DiscreteProblem(model).prove(1.002 * constant_interval_limit(model), 0.0, 0.001)
    assert not proof.ok


def test_unsupported_protocols_refuse():
    # TOD (test_discrete_tod) and persistent N (test_discrete_automaton) are supported; a
    # custom protocol is not (its constants say nothing about its schedules).
    custom = with_protocol(_model('example2_rr'),
                           make_protocol({'lambda': 0.5, 'M_W': 1.5, 'alpha_W': 1.0}, 2))
    with pytest.raises(DiscreteNotSupportedError, match='custom is not supported'):
        DiscreteProblem(custom)
    assert DiscreteProblem(with_protocol(_model('example2_rr'),
                                         persistent_protocol(3, 2))).protocol == 'persistent'
    with pytest.raises(DiscreteNotSupportedError, match='linear'):
        DiscreteProblem(_model('example1'))
    with pytest.raises(DiscreteNotSupportedError, match='round robin with delays is certified '
                                                        'for single senders only'):
        DiscreteProblem(_model('example2_rr'), merges=True).family(0.1, 1.0)


# -- simulations of the real loop --------------------------------------------------------

def test_simulation_example2_sampled_data(example2_sd):
    model = _model('example2_sd')
    mati = example2_sd.points[0].mati_s
    rng = np.random.default_rng(1)
    assert _decays(_simulate(model, rng.uniform(1e-3, mati, 400)), 1e-4)
    assert _decays(_simulate(model, np.full(400, mati)), 1e-2)
    assert _decays(_greedy(model, np.linspace(0.5 * mati, mati, 25), 400), 1e-2)
    limit = constant_interval_limit(model)
    grows = _simulate(model, np.full(1500, 1.02 * limit))
    assert grows[-1] > 1e2 * grows[0]


def test_simulation_example2_inputs():
    model = _model('example2_sd_inputs')
    rng = np.random.default_rng(2)
    assert _decays(_simulate(model, rng.uniform(1e-3, 1.75, 400)), 1e-4)
    limit = constant_interval_limit(model)
    grows = _simulate(model, np.full(1500, 1.02 * limit))
    assert grows[-1] > 1e2 * grows[0]


def test_simulation_example2_delays():
    model = _model('example2_sd')
    rng = np.random.default_rng(3)
    h = rng.uniform(1.8025 / 64, 1.0, 400)
    d = np.minimum(h, 0.2) * rng.uniform(0.0, 1.0, 400)
    assert _decays(_simulate(model, h, d), 1e-3)
    worst = _simulate(model, np.full(400, 1.0), np.full(400, 0.2))
    assert _decays(worst, 1e-2)


@pytest.mark.slow
def test_simulation_batch_reactor_rr():
    model = _model('batch_reactor_rr')
    rng = np.random.default_rng(4)
    steps = 3000
    order = [k % 2 for k in range(steps)]
    assert _decays(_simulate(model, rng.uniform(0.001, 0.055, steps), nodes=order), 1e-3)
    assert _decays(_greedy(model, np.linspace(0.0275, 0.055, 12), steps, nodes=[0, 1]), 1e-2)
    limit = constant_interval_limit(model)
    grows = _simulate(model, np.full(steps, 1.02 * limit), nodes=order)
    assert grows[-1] > 1e2 * grows[0]


@pytest.mark.slow
def test_simulation_batch_reactor_sd():
    model = _model('batch_reactor_sd')
    rng = np.random.default_rng(5)
    assert _decays(_simulate(model, rng.uniform(1e-4, 0.1262, 2000)), 1e-3)
    limit = constant_interval_limit(model)
    grows = _simulate(model, np.full(3000, 1.02 * limit))
    assert grows[-1] > 1e2 * grows[0]
