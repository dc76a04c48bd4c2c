"""LoopPlan (plan.py): the fields the node and replay read (CONTRACT, issue 10)."""

import time
from pathlib import Path

import pytest

from mati_monitor.certify import load_model, load_or_certify, require
from mati_monitor.loops import parse_loops
from mati_monitor.plan import PERSISTENCE_SPAN, mati_for_observed_n, plan_loop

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
    path.write_text(text.replace('protocol: RR', f'protocol: {{persistent: {n}}}'))
    return path


def test_tod_plan_says_the_protocol_is_not_checked_and_grades_by_persistence():
    logs = []
    plan = plan_loop(_loop('example2_tod.yaml', max_delay_s=0.005, stamp_tolerance_s=0.2),
                     log=logs.append)
    assert plan.protocol == 'TOD' and plan.protocol_checked is False
    assert plan.persistent_n is None and plan.h_min_s is None and plan.mad_s is None
    assert plan.max_delay_s == 0.005 and plan.stamp_tolerance_s == 0.2
    assert [n for n, _ in plan.mati_by_n] == list(range(2, 3 + PERSISTENCE_SPAN))
    by_n = dict(plan.mati_by_n)
    # NOTES 1.6 (delta = 0.1): N = 2 is RR's 0.19959, N = 3 0.09649, N = 4 0.05949.
    assert by_n[2] == pytest.approx(0.19959, abs=2e-5)
    assert by_n[3] == pytest.approx(0.09649, abs=2e-5)
    assert by_n[4] == pytest.approx(0.05949, abs=2e-5)
    assert by_n[2] > by_n[3] > by_n[4] > by_n[5] > 0
    assert any('protocol TOD: assumed, not observable by a passive monitor' in line
               for line in logs)
    assert mati_for_observed_n(plan, 3) == by_n[3]
    assert mati_for_observed_n(plan, 1) == by_n[2]      # 1-persistent is 2-persistent
    assert mati_for_observed_n(plan, 2 + PERSISTENCE_SPAN + 1) is None
    assert mati_for_observed_n(plan, None) is None


def test_rr_and_persistent_plans(tmp_path):
    rr = plan_loop(_loop('example2_rr.yaml'))
    assert rr.protocol_checked is True and rr.persistent_n is None
    # mati_by_n is the paper's method; RR is persistent N = l, so N = 2 is its RR value.
    paper, _ = load_or_certify(load_model(CONFIG / 'example2_rr.yaml'), (0.1,))
    assert dict(rr.mati_by_n)[2] == require(paper, 0.1).improved.mati_s
    p3 = plan_loop(_loop(_persistent_model(tmp_path, 3)))
    assert p3.protocol == 'persistent' and p3.persistent_n == 3 and p3.protocol_checked
    assert dict(p3.mati_by_n)[3] == p3.mati_s
    assert dict(p3.mati_by_n) == pytest.approx(dict(rr.mati_by_n), rel=1e-9)


def test_the_persistence_certificates_are_cached():
    loop = _loop('example2_tod.yaml')
    start = time.perf_counter()
    first = plan_loop(loop)
    computed = time.perf_counter() - start
    start = time.perf_counter()
    again = plan_loop(loop)
    cached = time.perf_counter() - start
    assert again.origin == 'cache' and again.mati_by_n == first.mati_by_n
    assert cached < computed


def test_fixed_and_single_node_plans_have_no_persistence_table():
    fixed = plan_loop(_loop(None, mati=0.05, max_delay_s=0.01))
    assert fixed.mati_by_n == () and fixed.protocol_checked is False
    assert fixed.max_delay_s == 0.01 and mati_for_observed_n(fixed, 2) is None
    sd = parse_loops({'loops': [{'name': 'sd', 'model': 'example2_sd.yaml', 'delta': 0.1,
                                 'channels': [{'topic': '/x', 'node': 0}]}]}, base=CONFIG)[0]
    plan = plan_loop(sd)
    assert plan.mati_by_n == () and plan.protocol_checked is True
