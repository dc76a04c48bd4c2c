"""Model files: the ZOH derivation of (A, E, C, F) against a simulation, and bad input."""

import re

import numpy as np
import pytest
import yaml

from mati_monitor.certify._model import load_model, ncs_from_plant_controller, parse_model
from mati_monitor.errors import ModelError

RNG = np.random.default_rng(7)
PLANT = {'A': [[-1.0, 0.5], [0.2, -2.0]], 'B': [[1.0], [0.5]], 'C': [[1.0, 0.3], [0.0, 1.0]]}
CONTROLLER = {'A': [[-3.0]], 'B': [[0.5, -0.25]], 'C': [[1.5]], 'D': [[-0.4, 0.2]]}


def _simulate_rates(networked, x, hats, controller, h=1e-5):
    """Finite-difference x' and e' of the sampled loop with the networked values held."""
    Ap, Bp, Cp = (np.array(PLANT[k]) for k in 'ABC')
    Ac, Bc, Cc, Dc = (np.array(controller[k]) for k in 'ABCD')
    n_p = 2

    def signals(state):
        xp, xc = state[:n_p], state[n_p:]
        y = Cp @ xp
        y_hat = hats['y'] if networked in ('outputs', 'both') else y
        u = Cc @ xc + Dc @ y_hat
        u_hat = hats['u'] if networked in ('inputs', 'both') else u
        xdot = np.concatenate([Ap @ xp + Bp @ u_hat, Ac @ xc + Bc @ y_hat])
        parts = []
        if networked in ('outputs', 'both'):
            parts.append(hats['y'] - y)
        if networked in ('inputs', 'both'):
            parts.append(hats['u'] - u)
        return xdot, np.concatenate(parts)

    def rk4(state, dt):
        k1 = signals(state)[0]
        k2 = signals(state + dt / 2 * k1)[0]
        k3 = signals(state + dt / 2 * k2)[0]
        k4 = signals(state + dt * k3)[0]
        return state + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)

    xdot, e = signals(x)
    e_dot = (signals(rk4(x, h))[1] - signals(rk4(x, -h))[1]) / (2 * h)
    return xdot, e, e_dot


@pytest.mark.parametrize('networked', ['outputs', 'inputs', 'both'])
def test_derivation_matches_simulation(networked):
    # With both networked the controller must have no feedthrough (see the next test).
    controller = dict(CONTROLLER, D=[[0.0, 0.0]]) if networked == 'both' else CONTROLLER
    ncs, _ = ncs_from_plant_controller(PLANT, controller, networked)
    for _ in range(5):
        x = RNG.normal(size=3)
        hats = {'y': RNG.normal(size=2), 'u': RNG.normal(size=1)}
        xdot, e, e_dot = _simulate_rates(networked, x, hats, controller)
        np.testing.assert_allclose(ncs.A @ x + ncs.E @ e, xdot, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(ncs.C @ x + ncs.F @ e, e_dot, rtol=1e-6, atol=1e-7)


def test_example2_is_the_papers_ncs(config_dir):
    m = load_model(config_dir / 'example2_tod.yaml')
    Ap = np.array([[-4, 1], [-2, 3]]) / 5
    Bp = np.array([[-1.0], [2.0]])
    K = np.array([[-0.2, 0.5]])
    A = Ap - Bp @ K
    np.testing.assert_allclose(m.loop.A, A, atol=1e-15)
    np.testing.assert_allclose(m.loop.E, -Bp @ K, atol=1e-15)
    np.testing.assert_allclose(m.loop.C, -A, atol=1e-15)
    np.testing.assert_allclose(m.loop.F, Bp @ K, atol=1e-15)
    assert sorted(np.linalg.eigvals(A).real) == pytest.approx([-1.0, -0.4])
    assert m.nodes == ((0,), (1,)) and m.protocol.name == 'TOD'
    # Exact copies hold the decimals of the file: -0.8 + 0.2 * ... without rounding.
    assert str(m.loop.exact['A'][0, 1]) == '7/10'


def test_ncs_form_has_the_same_digest_content(config_dir):
    a = load_model(config_dir / 'example2_tod.yaml')
    b = load_model(config_dir / 'example2_ncs.yaml')
    for key in 'AECF':
        assert (a.loop.exact[key] == b.loop.exact[key]).all()


BASE = {'plant': {'A': [[-1.0]], 'B': [[1.0]]}, 'controller': {'D': [[-1.0]]},
        'network': {'nodes': 1, 'protocol': 'TOD'}, 'certify': {'delta': 0.1}}


def _with(path, value):
    import copy
    doc = copy.deepcopy(BASE)
    target = doc
    for key in path[:-1]:
        target = target[key]
    target[path[-1]] = value
    return doc


@pytest.mark.parametrize('doc, match', [
    (_with(('plant', 'A'), [[-1.0, 0.0], [1.0]]), r'plant\.A: ragged matrix'),
    (_with(('plant', 'A'), [['a']]), r'plant\.A: entries must be numbers'),
    (_with(('plant', 'A'), [[float('nan')]]), r'plant\.A: entries must be finite'),
    (_with(('plant', 'B'), [[1.0, 2.0], [3.0, 4.0]]), r'plant\.B: expected shape \(1, 2\)'),
    (_with(('controller', 'D'), [[1.0, 2.0]]), r'controller\.D: expected shape \(1, 1\) but '
                                               r'found \(1, 2\)'),
    (_with(('network', 'nodes'), [[0], [0]]), 'not a partition'),
    (_with(('network', 'nodes'), 2), 'one signal per node'),
    (_with(('network', 'protocol'), 'CSMA'), "unknown protocol 'CSMA'"),
    (_with(('network', 'protocol'), {'lambda': 1.5, 'M_W': 1, 'alpha_W': 1}),
     r'lambda must be a number in \[0, 1\)'),
    (_with(('network', 'networked'), 'sensors'), 'networked must be one of'),
    (_with(('certify', 'delta'), -0.1), 'delta must be a number > 0'),
    (_with(('certify', 'delta'), [0.1, 0]), 'delta must be a number > 0'),
    (_with(('controller', 'D'), [[1.5]]), 'not stable without the network'),
    (_with(('plant', 'X'), 1), r'unknown key\(s\) X'),
    ({'plant': BASE['plant'], 'network': BASE['network'], 'certify': BASE['certify']},
     'needs a controller'),
    ({'network': BASE['network'], 'certify': BASE['certify']}, 'give exactly one of'),
    ([1, 2], 'expected a mapping'),
])
def test_bad_models(doc, match):
    with pytest.raises(ModelError, match=match):
        parse_model(doc, 'bad.yaml')


def test_sampled_data_needs_one_node():
    doc = _with(('plant', 'A'), [[-1.0, 0.0], [0.0, -1.0]])
    doc['plant']['B'] = [[1.0], [0.0]]
    doc['controller']['D'] = [[-1.0, 0.0]]
    doc['network'] = {'nodes': [[0], [1]], 'protocol': 'sampled-data'}
    with pytest.raises(ModelError, match='sampled-data needs exactly one node'):
        parse_model(doc, 'bad.yaml')


def test_file_errors(tmp_path):
    with pytest.raises(ModelError, match='model file not found'):
        load_model(tmp_path / 'nope.yaml')
    bad = tmp_path / 'syntax.yaml'
    bad.write_text('plant:\n  A: [[1, 2]\n')
    with pytest.raises(ModelError, match=r'YAML syntax error at line \d+'):
        load_model(bad)
    unsafe = tmp_path / 'unsafe.yaml'
    unsafe.write_text("plant: !!python/object/apply:os.system ['echo hacked']\n")
    with pytest.raises(ModelError, match='unsafe or unknown YAML tag'):
        load_model(unsafe)


def test_yaml_reads_exponent_floats_and_refuses_duplicate_keys(tmp_path, config_dir):
    text = (config_dir / 'example2_tod.yaml').read_text()
    # YAML 1.1 would read 1e-1 as the string '1e-1'; it is the number 0.1 (YAML 1.2, JSON).
    exponent = tmp_path / 'exponent.yaml'
    exponent.write_text(text.split('certify:')[0] + 'certify:\n  delta: [2e0, 1E-1]\n')
    assert load_model(exponent).deltas == (2.0, 0.1)
    twice = tmp_path / 'twice.yaml'
    twice.write_text(text.split('certify:')[0] + 'certify:\n  delta: 0.1\n  delta: 0.2\n')
    with pytest.raises(ModelError, match=r"duplicate key 'delta' at line \d+, column 3$"):
        load_model(twice)


def test_both_networked_with_feedthrough_is_refused():
    # A y transmission would move u = C_c x_c + D_c y_hat: the protocol's reset fails.
    with pytest.raises(ModelError, match='networked: both needs a controller without '
                                         'feedthrough'):
        ncs_from_plant_controller(PLANT, CONTROLLER, 'both')
    dynamic = dict(CONTROLLER, D=[[0.0, 0.0]])
    ncs, _ = ncs_from_plant_controller(PLANT, dynamic, 'both')
    assert ncs.n_e == 3


@pytest.mark.parametrize('doc, match', [
    (_with(('plant', 'A'), [[-10 ** 400]]), 'entries must be finite numbers'),
    (_with(('certify', 'delta'), 10 ** 400), 'delta must be a number > 0'),
    (_with(('network', 'protocol'), {'lambda': 0.5, 'M_W': 10 ** 400, 'alpha_W': 1}),
     'M_W must be a finite number'),
    (_with(('network', 'protocol'), {'lambda': 0.5, 'M_W': 1, 'alpha_W': 2}),
     'alpha_W = 2 exceeds M_W = 1'),
    (_with(('network', 'protocol'), {'lambda': 0.5, 'M_W': 1, 'alpha_W': 1, 3: 4}),
     r'unknown key\(s\) in custom protocol: 3'),
])
def test_more_bad_models(doc, match):
    with pytest.raises(ModelError, match=match):
        parse_model(doc, 'bad.yaml')


def test_messages_stay_short_for_huge_values():
    nested = [[[[[list(range(10 ** 4))]]]]]
    with pytest.raises(ModelError) as info:
        parse_model(_with(('plant', 'A'), nested), 'bad.yaml')
    assert len(str(info.value)) < 300


# -- issue 12 "The model file" ------------------------------------------------------------------
def _sd_four_outputs(**network):
    return {'plant': {'A': [[-1, 0, 0, 0], [0, -2, 0, 0], [0, 0, -3, 0], [0, 0, 0, -4]],
                      'B': [[1], [0], [1], [0]], 'C': np.eye(4).tolist()},
            'controller': {'D': [[-0.1, 0, -0.1, 0]]},
            'network': dict({'networked': 'outputs', 'protocol': 'sampled-data'}, **network),
            'certify': {'delta': 0.1}}


@pytest.mark.parametrize('network', [{'nodes': 1}, {}, {'nodes': [[0, 1, 2, 3]]}],
                         ids=['nodes-1', 'omitted', 'partition'])
def test_sampled_data_is_one_node_with_every_signal(network):
    model = parse_model(_sd_four_outputs(**network), 'sd.yaml')
    assert model.nodes == ((0, 1, 2, 3),) and model.protocol.name == 'sampled-data'


def test_nodes_may_be_omitted_only_for_sampled_data():
    doc = _sd_four_outputs()
    doc['network']['protocol'] = 'TOD'
    with pytest.raises(ModelError, match='network.nodes is missing'):
        parse_model(doc, 'm.yaml')


@pytest.mark.parametrize('count', [1, 2, 3, 5, 9])
def test_a_suggested_partition_is_itself_valid(count):
    doc = _sd_four_outputs(nodes=count)
    doc['network']['protocol'] = 'TOD'
    with pytest.raises(ModelError, match='partition such as') as info:
        parse_model(doc, 'm.yaml')
    suggestion = re.search(r'partition such as (\[\[.*?\]\])', str(info.value)).group(1)
    doc['network']['nodes'] = yaml.safe_load(suggestion)
    model = parse_model(doc, 'm.yaml')
    assert len(model.nodes) == (count if count < 4 else 3)   # at most 4 signals


def test_unstable_loop_names_the_closed_loop_not_the_plant():
    doc = _with(('controller', 'D'), [[1.5]])
    with pytest.raises(ModelError, match=r'not stable without the network: the closed loop '
                                         r'\(e = 0: plant and controller connected directly\) '
                                         r'has the eigenvalue'):
        parse_model(doc, 'bad.yaml')


def test_flat_B_is_the_column_it_must_be():
    # Documented leniency (docs/certify.md): B: [0, 1, 0, 0] for 4 states is the 4 x 1 column.
    column = _sd_four_outputs(nodes=1)
    flat = _sd_four_outputs(nodes=1)
    flat['plant']['B'] = [1, 0, 1, 0]
    assert parse_model(flat, 'f.yaml').digest == parse_model(column, 'c.yaml').digest
