"""Protocol constants: persistent N (issue 10 §1, NOTES §1.6), names, rounding of lambda.

The W inequalities of the persistent-N derivation (docs/theory.md, "Persistent N") are checked in
exact rational arithmetic on random valid schedules, so no tolerance enters.
"""

import math
import random
from fractions import Fraction

import pytest

from mati_monitor.certify._model import parse_model, with_protocol
from mati_monitor.certify._protocol import is_checked, lambda_upper, make_protocol, persistent
from mati_monitor.errors import ModelError


def _w2(n, counts, e):
    """W^2 = sum_i (N - c_i) |e_i|^2 of NOTES §1.6."""
    return sum((n - c) * sum(v * v for v in ei) for c, ei in zip(counts, e, strict=True))


def _random_e(rng, dims):
    return [[Fraction(rng.randint(-50, 50), rng.randint(1, 9)) for _ in range(d)] for d in dims]


def _norm2(vectors):
    return sum(v * v for ei in vectors for v in ei)


@pytest.mark.parametrize('seed', range(4))
def test_w_inequalities_on_random_valid_schedules(seed):
    rng = random.Random(seed)
    checked = 0
    for _ in range(150):
        nodes = rng.randint(1, 5)
        n = rng.randint(max(nodes, 1), nodes + 3)
        dims = [rng.randint(1, 2) for _ in range(nodes)]
        counts = [rng.randint(0, n - 1) for _ in range(nodes)]
        for _ in range(20):
            assert all(0 <= c <= n - 1 for c in counts)
            e, g = _random_e(rng, dims), _random_e(rng, dims)
            w2 = _w2(n, counts, e)
            # |e| <= W <= sqrt(N) |e|  (alpha_W = 1)
            assert _norm2(e) <= w2 <= n * _norm2(e)
            # |<dW/de, g>| <= sqrt(N) |g|: with dW/de = D^2 e / W, square both sides.
            inner = sum((n - c) * sum(a * b for a, b in zip(ei, gi, strict=True))
                        for c, ei, gi in zip(counts, e, g, strict=True))
            assert inner * inner <= n * _norm2(g) * w2
            # A transmission: every node at c = N - 1 must send; any others may join
            # (simultaneous messages are one transmission of the union).
            senders = {i for i, c in enumerate(counts) if c == n - 1}
            senders |= {i for i in range(nodes) if rng.random() < 0.3}
            if not senders:
                senders = {rng.randrange(nodes)}
            e_after = [[Fraction(0)] * d if i in senders else ei
                       for i, (d, ei) in enumerate(zip(dims, e, strict=True))]
            counts = [0 if i in senders else c + 1 for i, c in enumerate(counts)]
            # W+ <= lambda W with lambda^2 = (N - 1) / N, and the rounded-up double too.
            w2_after = _w2(n, counts, e_after)
            assert w2_after * n <= (n - 1) * w2
            assert w2_after <= Fraction(lambda_upper(n)) ** 2 * w2
            checked += 1
    assert checked == 150 * 20


def test_a_node_silent_for_n_transmissions_breaks_the_lower_bound():
    # Why persistence is needed: at c_i = N the weight N - c_i is 0, so W >= |e| fails.
    n, counts, e = 3, [3, 0], [[Fraction(1)], [Fraction(0)]]
    assert _w2(n, counts, e) < _norm2(e)


@pytest.mark.parametrize('n, nodes', [(2, 2), (3, 2), (5, 3), (7, 7)])
def test_persistent_constants(n, nodes):
    p = make_protocol({'persistent': n}, nodes)
    assert p.name == 'persistent' and p.N == n and p.nodes == nodes
    assert Fraction(p.lam) ** 2 >= Fraction(n - 1, n)
    assert p.M_W == math.sqrt(n) and p.M_W2_exact == n and p.alpha_W == 1.0
    assert p.as_dict() == {'name': 'persistent', 'nodes': nodes, 'lambda': p.lam,
                           'M_W': p.M_W, 'alpha_W': 1.0, 'N': n}
    assert p.checked


def test_rr_is_persistent_with_n_equal_to_the_nodes():
    for nodes in range(2, 8):
        rr, p = make_protocol('RR', nodes), persistent(nodes, nodes)
        assert (rr.lam, rr.M_W, rr.alpha_W) == (p.lam, p.M_W, p.alpha_W)
        assert 'N' not in rr.as_dict()


@pytest.mark.parametrize('spec, message', [
    ({'persistent': 1}, r'persistent N must be an integer >= the number of nodes \(2\)'),
    ({'persistent': 2.5}, 'persistent N must be an integer'),
    ({'persistent': True}, 'persistent N must be an integer'),
    ({'persistent': 3, 'lambda': 0.5}, 'takes no other key'),
    ('persistent', 'unknown protocol'),
])
def test_persistent_errors(spec, message):
    with pytest.raises(ModelError, match=message):
        make_protocol(spec, 2)


def test_names_are_case_insensitive():
    # Documented leniency (docs/certify.md, model file): rr, Rr, round-robin, tod, sd are accepted.
    assert make_protocol('rr', 2).name == 'RR'
    assert make_protocol('round_robin', 3).name == 'RR'
    assert make_protocol('tod', 2).name == 'TOD'
    assert make_protocol('SD', 1).name == 'sampled-data'


def test_which_protocols_a_monitor_can_check():
    assert not make_protocol('TOD', 2).checked and not is_checked('TOD')
    assert make_protocol('RR', 2).checked and make_protocol('sampled-data', 1).checked
    custom = make_protocol({'lambda': 0.5, 'M_W': 1.0, 'alpha_W': 1.0}, 2)
    assert not custom.checked


def test_lambda_is_never_below_its_true_value():
    for nodes in range(1, 60):
        for name in ('TOD', 'RR'):
            if nodes == 1 and name == 'RR':
                continue
            lam = make_protocol(name, nodes).lam
            assert Fraction(lam) ** 2 >= Fraction(nodes - 1, nodes)


def test_with_protocol_gives_the_variant_its_own_digest():
    doc = {'ncs': {'A': [[-1]], 'E': [[1, 1]], 'C': [[0], [0]], 'F': [[0, 0], [0, 0]]},
           'network': {'nodes': 2, 'protocol': 'RR'}, 'certify': {'delta': 0.1}}
    model = parse_model(doc)
    variant = with_protocol(model, persistent(3, 2))
    assert variant.protocol.N == 3 and variant.loop is model.loop
    assert variant.digest != model.digest
    doc['network']['protocol'] = {'persistent': 3}
    assert parse_model(doc).digest == variant.digest
    with pytest.raises(ValueError):
        with_protocol(model, persistent(3, 3))
