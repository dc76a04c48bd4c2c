"""LoopPlan (plan.py): the fields the node and replay read (CONTRACT, issue 10)."""

from pathlib import Path

import pytest

from mati_monitor.certify import (
    PERSISTENCE_SPAN,
    certified_ns,
    load_model,
    load_or_certify,
    require,
)
from mati_monitor.loops import parse_loops
from mati_monitor.plan import monitor_for, plan_loop

CONFIG = Path(__file__).resolve().parent.parent / 'config'


def _loop(model, tmp_path=None, **extra):
    spec = {'name': 'ex2', 'delta': 0.1, 'channels': [{'topic': '/a', 'node': 0},
                                                      {'topic': '/b', 'node': 1}]}
    spec.update(extra)
    if model is not None:
        spec['model'] = str(model)
    else:
        del spec['delta']
    return parse_loops({'loops': [spec]}, base=CONFIG)[0]


def _persistent_model(tmp_path, n):
    text = (CONFIG / 'example2_rr.yaml').read_text()
    path = tmp_path / f'p{n}.yaml'
    # The discrete search's ladder only (max_trials 0): its first proof is the point here.
    path.write_text(text.replace('protocol: RR', f'protocol: {{persistent: {n}}}')
                    + '  max_trials: 0\n')
    return path


def test_tod_plan_says_the_protocol_is_not_checked_and_grades_by_persistence():
    logs = []
    plan = plan_loop(_loop('example2_tod.yaml', max_delay_s=0.005, stamp_tolerance_s=0.2),
                     log=logs.append)
    assert plan.protocol.name == 'TOD' and plan.protocol_checked is False
    # TOD's discrete certificate (S-procedure) is the best; the paper's is held beside it.
    assert plan.method == 'discrete' and plan.h_min_s > 0.0
    assert plan.persistent_n is None and plan.mad_s is None
    assert plan.certificates[-1].method == 'hertneck2021'
    assert plan.config.max_delay_ns == 5_000_000 and plan.config.stamp_tolerance_ns == 200_000_000
    assert [n for n, _ in plan.mati_by_n] == list(range(2, 3 + PERSISTENCE_SPAN))
    by_n = {n: mati_ns / 1e9 for n, mati_ns in plan.mati_by_n}
    # NOTES 1.6 (delta = 0.1): N = 2 is RR's 0.19959, N = 3 0.09649, N = 4 0.05949.
    assert by_n[2] == pytest.approx(0.19959, abs=2e-5)
    assert by_n[3] == pytest.approx(0.09649, abs=2e-5)
    assert by_n[4] == pytest.approx(0.05949, abs=2e-5)
    assert by_n[2] > by_n[3] > by_n[4] > by_n[5] > 0
    assert any('protocol TOD: assumed, not observable by a passive monitor' in line
               for line in logs)
    settings = monitor_for(plan).settings
    graded = dict(plan.mati_by_n)
    assert settings.mati_for_n(3) == graded[3]
    assert settings.mati_for_n(1) == graded[2]      # 1-persistent is 2-persistent
    assert settings.mati_for_n(2 + PERSISTENCE_SPAN + 1) is None
    assert settings.mati_for_n(None) is None


def test_rr_and_persistent_plans(tmp_path):
    rr = plan_loop(_loop('example2_rr.yaml'))
    assert rr.protocol_checked is True and rr.persistent_n is None
    # mati_by_n is the paper's method; RR is persistent N = l, so N = 2 is its RR value.
    paper, _ = load_or_certify(load_model(CONFIG / 'example2_rr.yaml'), (0.1,))
    assert dict(rr.mati_by_n)[2] == certified_ns(require(paper, 0.1).improved.mati_s)
    p3 = plan_loop(_loop(_persistent_model(tmp_path, 3)))
    assert p3.protocol.name == 'persistent' and p3.persistent_n == 3 and p3.protocol_checked
    # The discrete certificate on the counter automaton is the best (NOTES 1.8: about 0.65 s
    # against the paper's 0.0965 s); mati_by_n grades with the paper's method.
    assert p3.method == 'discrete' and p3.mati_s > 0.6
    paper_bound = next(b for b in p3.certificates if b.method == 'hertneck2021')
    assert dict(p3.mati_by_n)[3] == paper_bound.mati_ns
    assert dict(p3.mati_by_n) == pytest.approx(dict(rr.mati_by_n), rel=1e-9)


def test_the_persistence_certificates_are_cached(monkeypatch):
    loop = _loop('example2_tod.yaml')
    first = plan_loop(loop)

    def no_solve(*args, **kwargs):
        raise AssertionError('certified again: the cache was not used')

    # Every certificate of the second plan (the loop's and each N's) comes from the cache.
    monkeypatch.setattr('mati_monitor.certify._engine.certify', no_solve)
    again = plan_loop(loop)
    assert again.origin == 'cache' and again.mati_by_n == first.mati_by_n


def test_fixed_and_single_node_plans_have_no_persistence_table():
    fixed = plan_loop(_loop(None, mati=0.05, max_delay_s=0.01))
    assert fixed.mati_by_n == () and fixed.protocol_checked is False
    assert fixed.config.max_delay_ns == 10_000_000
    assert monitor_for(fixed).settings.mati_for_n(2) is None
    sd = parse_loops({'loops': [{'name': 'sd', 'model': 'example2_sd.yaml', 'delta': 0.1,
                                 'channels': [{'topic': '/x', 'node': 0}]}]}, base=CONFIG)[0]
    plan = plan_loop(sd)
    assert plan.mati_by_n == () and plan.protocol_checked is True
