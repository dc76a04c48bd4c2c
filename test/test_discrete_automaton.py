"""Discrete certificates on protocol automata (issue 18): persistent N, RR with merges.

Reference values: NOTES 1.8 (states of the counter automaton; the 3-node merges
counterexample). Oracles computed here from the loop's matrices alone: the spectral radius of
the period map of admissible periodic schedules (enumerated by brute force, not by the
package's graph code), and simulations of xi_{k+1} = J_S expm(Abar h_k) xi_k with random,
constant and greedy-adversarial admissible schedules.
"""

import itertools
from pathlib import Path

import numpy as np
import pytest
import yaml
from scipy.linalg import expm

from mati_monitor.certify._model import load_model, parse_model, with_protocol
from mati_monitor.certify._point import Verified
from mati_monitor.certify._protocol import persistent
from mati_monitor.certify.discrete import (
    DiscreteInputs,
    DiscreteProblem,
    certify_discrete,
    constant_interval_limit,
    persistent_graph,
    recheck_result,
    result_to_json,
    rr_merge_graph,
    single_blas_thread,
)

CONFIG = Path(__file__).resolve().parent.parent / 'config'
#: h_min of the cheap certificates here (about 1/64 of Example 2's persistent-3 limit).
H_MIN = 0.011


@pytest.fixture(autouse=True)
def _one_blas_thread():
    with single_blas_thread():
        yield


def _example2(n=None):
    model = load_model(CONFIG / 'example2_rr.yaml')
    return model if n is None else with_protocol(model, persistent(n, 2))


def _three_nodes():
    """Example 2 with a first-order controller (u = x_c, x_c' = -10 x_c - 10 K y) and y1, y2, u
    networked as three RR nodes (the loop of NOTES 1.8's merges counterexample)."""
    doc = yaml.safe_load((CONFIG / 'example2_rr.yaml').read_text())
    doc['name'] = 'example2_rr3'
    doc['controller'] = {'A': [[-10.0]], 'B': [[2.0, -5.0]], 'C': [[1.0]], 'D': [[0.0, 0.0]]}
    doc['network'] = {'networked': 'both', 'nodes': [[0], [1], [2]], 'protocol': 'RR'}
    return parse_model(doc, 'example2_rr3')


def _ncs(model):
    ncs = model.loop
    abar = np.block([[ncs.A, ncs.E], [ncs.C, ncs.F]])
    return abar, ncs.n_x


def _reset(n, n_x, nodes, sent):
    out = np.eye(n)
    for node in sent:
        for i in nodes[node]:
            out[n_x + i, n_x + i] = 0.0
    return out


def _admissible_words(n, nodes, max_len):
    """Periodic words (tuples of node sets) whose infinite repetition is N-persistent."""
    words = []
    for length in range(1, max_len + 1):
        for word in itertools.product(range(nodes), repeat=length):
            twice = word * (n + 1)
            canonical = min(word[i:] + word[:i] for i in range(length))
            if canonical != word or any(word == word[:d] * (length // d)
                                        for d in range(1, length) if length % d == 0):
                continue    # one per rotation class, no repetition of a shorter word
            if all(set(twice[i:i + n]) == set(range(nodes)) for i in range(len(twice) - n)):
                words.append(tuple((s,) for s in word))
    return words


def _rho(model, word, h):
    abar, n_x = _ncs(model)
    flow = expm(abar * h)
    mat = np.eye(abar.shape[0])
    for sent in word:
        mat = _reset(abar.shape[0], n_x, model.nodes, sent) @ flow @ mat
    return max(abs(np.linalg.eigvals(mat)))


def _word_limit(model, word, top=2.0, step=1e-2):
    """First constant interval with spectral radius >= 1 (scan, then bisection to 1e-6)."""
    h = step
    while h < top:
        if _rho(model, word, h) >= 1.0:
            lo, hi = h - step, h
            while hi - lo > 1e-6:
                mid = 0.5 * (lo + hi)
                lo, hi = (lo, mid) if _rho(model, word, mid) >= 1.0 else (mid, hi)
            return hi
        h += step
    return None


@pytest.fixture(scope='module')
def p3():
    """Example 2 under {persistent: 3}: single-sender and merges points (ladder only)."""
    with single_blas_thread():
        model = _example2(3)
        return model, certify_discrete(model, h_min_s=(H_MIN,), max_trials=0)


def test_counter_automaton_states_and_edges():
    # NOTES 1.8: N = 3, l = 2: 4 states; N = 4: 6.
    assert len(persistent_graph(3, 2).states) == 4
    assert len(persistent_graph(4, 2).states) == 6
    for n in (3, 4):
        graph = persistent_graph(n, 2)
        for e in graph.edges:
            c, nxt = graph.states[e.cur], graph.states[e.nxt]
            assert len(e.nodes) == 1 and max(c) <= n - 1 and max(nxt) <= n - 1
            # A node at N - 1 must be the next sender.
            assert all(i in e.nodes for i, ci in enumerate(c) if ci == n - 1)
    merged = persistent_graph(3, 2, merges=True)
    assert (0, 0) in merged.states and any(len(e.nodes) == 2 for e in merged.edges)
    rr = rr_merge_graph((2, 0, 1))
    assert [(e.cur, e.nodes, e.nxt) for e in rr.edges[:3]] == [(0, (2,), 1), (1, (0,), 2),
                                                              (2, (1,), 0)]
    assert (0, (0, 2), 2) in [(e.cur, e.nodes, e.nxt) for e in rr.edges]


def test_persistent_2_is_round_robin():
    # Two nodes, N = 2: the counter automaton is the RR cycle up to the labels of the states.
    rr, p2 = _example2(), _example2(2)
    assert constant_interval_limit(p2) == pytest.approx(constant_interval_limit(rr), rel=1e-12)
    a = certify_discrete(rr, h_min_s=0.0162, merges=(False,), max_trials=1).points[0]
    b = certify_discrete(p2, h_min_s=0.0162, merges=(False,), max_trials=1).points[0]
    assert a.protocol == 'RR' and b.protocol == 'persistent' and not a.merges and not b.merges
    assert b.mati_s == pytest.approx(a.mati_s, rel=1e-9) and a.mati_s > 0.9


def test_persistent_3_points_and_their_upper_bound(p3):
    model, result = p3
    single, merged = result.points
    assert (single.merges, merged.merges) == (False, True)
    assert single.protocol == merged.protocol == 'persistent' and result.persistence == 3
    assert single.verified is Verified.NUMERIC and merged.verified is Verified.NUMERIC
    assert single.as_dict()['merges'] is False and single.as_dict()['h_min'] == H_MIN
    # Every admissible periodic schedule (single senders, period <= 8) at its own
    # constant-interval limit bounds both points; the search's bound is the smallest of them.
    words = _admissible_words(3, 2, 8)
    limits = [_word_limit(model, w) for w in words]
    worst = min(limits)
    assert result.limit_s <= worst + 1e-3
    for point in result.points:
        assert point.mati_s < worst
        for w in words:
            assert _rho(model, w, point.mati_s) < 1.0
    # Just outside: the worst schedule grows.
    assert _rho(model, words[limits.index(worst)], 1.01 * worst) > 1.0


def test_persistent_4_target_below_every_periodic_limit():
    # Ladder only (max_trials 0): the point is the bound, the full search finds 0.4946 s.
    model = _example2(4)
    result = certify_discrete(model, h_min_s=(0.0084,), merges=(False,), max_trials=0)
    (point,) = result.points
    words = _admissible_words(4, 2, 8)
    worst = min(_word_limit(model, w) for w in words)
    assert 0.46 <= point.mati_s < worst and result.limit_s <= worst + 1e-3


def test_three_node_rr_merges(tmp_path):
    model = _three_nodes()
    # NOTES 1.8: {node 0 after 0.4 s, nodes {1, 2} together after 0.4 s} grows (+0.014/s).
    rate = np.log(_rho(model, ((0,), (1, 2)), 0.4)) / 0.8
    assert rate == pytest.approx(0.014, abs=0.002)
    assert _rho(model, ((0,), (1,), (2,)), 0.4) < 1.0
    merge_limit = constant_interval_limit(model, merges=True)
    assert merge_limit < 0.4 < constant_interval_limit(model)
    result = certify_discrete(model, h_min_s=0.01, merges=(True,), max_trials=0)
    (point,) = result.points
    assert point.merges and point.verified is Verified.NUMERIC and 0.0 < point.mati_s < 0.4
    assert point.mati_s < merge_limit == result.merge_limit_s
    # A merges proof at 0.4 s must fail (the schedule above is admissible).
    proof, _ = DiscreteProblem(model, merges=True).prove(0.4, 0.0, 0.01)
    assert not proof.ok
    # The monitor with the single-sender and the merges certificate (issue 18 item 2).
    (single,) = certify_discrete(model, h_min_s=0.01, merges=(False,), max_trials=0).points
    assert not single.merges and point.mati_s < single.mati_s < 0.4
    _monitor_the_merged_schedule(single, point)


def _monitor_the_merged_schedule(single, merged):
    from mati_monitor.certify import certified_ns
    from mati_monitor.monitor import ChannelSpec, Hypotheses, LoopMonitor, MonitorSettings

    certs = (Hypotheses('single', certified_ns(single.mati_s), 10_000_000, False),
             Hypotheses('merges', certified_ns(merged.mati_s), 10_000_000, True))
    chans = [ChannelSpec(f'/n{i}', i) for i in range(3)]

    def run(step_s, pattern, count=40):
        mon = LoopMonitor('rr3', chans, MonitorSettings(
            mati_ns=certs[0].mati_ns, certificates=certs, rr_order=(0, 1, 2),
            start_when_all_channels=False))
        events, stamp = [], 10**18
        for k in range(count):
            for node in pattern[k % len(pattern)]:
                events += mon.observe(stamp, node, stamp)
            stamp += round(step_s * 1e9)
        events += mon.flush()
        return mon.status(mon.newest_ns), [e.kind for e in events
                                           if type(e).__name__ == 'Violation']

    merged_schedule, round_robin = ((0,), (1, 2)), ((0,), (1,), (2,))
    # NOTES 1.8's schedule at 0.4 s: above every certificate, a violation at each interval.
    status, kinds = run(0.4, merged_schedule)
    assert status.violations == 39 and set(kinds) == {'interval'}
    # Between the two MATIs: single senders are covered by the single-sender certificate;
    # with merges the intervals drop the merges certificate and the merge leaves the other.
    between = 0.5 * (single.mati_s + merged.mati_s)
    status, kinds = run(between, round_robin)
    assert status.violations == 0 and status.covered_by == ('single',)
    status, kinds = run(between, merged_schedule)
    assert status.violations > 0 and 'merge' in kinds and status.merge_violations > 0
    # Below the merges certificate's MATI the merged schedule is covered.
    status, kinds = run(0.9 * merged.mati_s, merged_schedule)
    assert status.violations == 0 and status.covered_by == ('merges',)


def _simulate(model, steps, rng, choose, xi0=None):
    abar, n_x = _ncs(model)
    n = abar.shape[0]
    xi = rng.standard_normal(n) if xi0 is None else xi0
    start = np.linalg.norm(xi)
    state = None
    for k in range(steps):
        sent, h, state = choose(k, state, xi)
        xi = _reset(n, n_x, model.nodes, sent) @ expm(abar * h) @ xi
    return np.linalg.norm(xi) / start


def _persistent_choices(n, nodes, merges):
    sets = [tuple(s) for size in range(1, nodes + 1) for s in
            itertools.combinations(range(nodes), size) if merges or size == 1]

    def allowed(c):
        return [s for s in sets if all(i in s for i, ci in enumerate(c) if ci >= n - 1)]

    def step(c, s):
        return tuple(0 if i in s else ci + 1 for i, ci in enumerate(c))
    return allowed, step


def _decays_inside(model, point, rng):
    """Random, greedy-adversarial and constant admissible schedules inside the point."""
    abar, n_x = _ncs(model)
    allowed, step = _persistent_choices(3, 2, point.merges)
    lo, hi = point.h_min_s, point.mati_s

    def random_choice(k, c, xi):
        c = (0, 1) if c is None else c
        s = allowed(c)[rng.integers(len(allowed(c)))]
        return s, rng.uniform(lo, hi), step(c, s)

    def greedy(k, c, xi):
        # The admissible (set, interval) that grows |xi| most this step.
        c = (0, 1) if c is None else c
        best = max(((s, h) for s in allowed(c) for h in (lo, 0.5 * (lo + hi), hi)),
                   key=lambda sh: np.linalg.norm(_reset(abar.shape[0], n_x, model.nodes, sh[0])
                                                 @ expm(abar * sh[1]) @ xi))
        return best[0], best[1], step(c, best[0])
    for _ in range(3):
        assert _simulate(model, 300, rng, random_choice) < 1e-3
    # Greedy picks short intervals (slow per step), so fewer decades per step than random.
    assert _simulate(model, 300, rng, greedy) < 0.5
    # Constant intervals at tau, RR order: decays.
    assert _simulate(model, 300, rng, lambda k, c, xi: ((k % 2,), hi, None)) < 1e-2


def test_simulation_persistent_3_inside_and_outside(p3):
    model, result = p3
    rng = np.random.default_rng(18)
    for point in result.points:
        _decays_inside(model, point, rng)
    # Just outside the worst periodic schedule's limit: growth.
    words = _admissible_words(3, 2, 6)
    limits = [_word_limit(model, w) for w in words]
    word = words[limits.index(min(limits))]
    h_out = 1.03 * min(limits)
    grow = _simulate(model, 60 * len(word), rng,
                     lambda k, c, xi: (word[k % len(word)], h_out, None),
                     xi0=np.ones(_ncs(model)[0].shape[0]))
    assert grow > 1.0


def test_cache_rechecks_on_the_points_own_graph(p3):
    model, result = p3
    inputs = DiscreteInputs((H_MIN,), (0.0,), None, 0)
    data = result_to_json(model, inputs, result)
    assert recheck_result(model, inputs, data) is not None
    # A single-sender certificate relabelled as covering merges fails (other graph).
    forged = result_to_json(model, inputs, result)
    forged['points'][0]['merges'] = True
    assert recheck_result(model, inputs, forged) is None
    other = result_to_json(model, inputs, result)
    other['points'][1]['protocol'] = 'RR'
    assert recheck_result(model, inputs, other) is None
    # Another merges choice is another key.
    assert DiscreteInputs((H_MIN,), (0.0,), None, 0, (False,)).as_dict() != inputs.as_dict()
