"""The discrete certificate wired in (issue 11): ``mati certify`` keys and methods, the cache
with its recheck, the plan's choice and what node and replay check from it (h_min, MAD).

Reference values: issue 11's table (paper's method, constant-interval limits) and the targets
of its "Done when"; the bags are written as in :mod:`test_replay` (planned stamps), so every
count is known exactly.
"""

import json
import math
import random
import subprocess
import sys
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest
from test_replay import BASE, MS, TYPES, _cdr, _json

from mati_monitor.bag import BagWriter
from mati_monitor.certify import discrete_lines, load_or_certify, require
from mati_monitor.certify._model import load_model
from mati_monitor.certify.discrete import (
    SEARCH_MAX_TRIALS,
    DiscreteProblem,
    certify_discrete,
    discrete_cache_path,
    inputs_for,
    load_or_certify_discrete,
)
from mati_monitor.cli import _certify as certify_cli
from mati_monitor.errors import CertificationError
from mati_monitor.loops import parse_loops
from mati_monitor.plan import monitor_for, plan_loop
from mati_monitor.units import NS_PER_S, ns_ceil, ns_floor

CONFIG = Path(__file__).resolve().parent.parent / 'config'


def run_cli(*args):
    """Run ``mati`` in a subprocess, as a user would (console script semantics)."""
    return subprocess.run([sys.executable, '-m', 'mati_monitor.cli', *map(str, args)],
                          capture_output=True, text=True, timeout=600)


def _certify_json(*args):
    proc = run_cli('certify', *args, '--json')
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)


def _model_copy(tmp_path, name, certify_extra):
    """A shipped model with more keys in its certify: section (same digest)."""
    text = (CONFIG / f'{name}.yaml').read_text()
    assert text.rstrip().splitlines()[-2:][0] == 'certify:'       # delta is the last key
    path = tmp_path / f'{name}.yaml'
    path.write_text(text.rstrip() + '\n' + ''.join(f'  {line}\n' for line in certify_extra))
    return path


# ---------------------------------------------------------------- mati certify --json

def test_certify_json_example2_sampled_data():
    doc = _certify_json(CONFIG / 'example2_sd.yaml')
    assert doc['method'] == 'best'
    discrete = doc['discrete']
    assert discrete['h_min'] == 0.0 and discrete['protocol'] == 'sampled-data'
    (point,) = discrete['points']
    assert point['mad'] == 0.0 and point['verified'] == 'numeric'
    # Issue 11: >= 1.75 s, and strictly below the constant-interval limit (1.8025 s).
    assert 1.75 <= point['mati'] < discrete['limit'] < 1.8025
    (result,) = doc['results']
    assert result['improved']['mati'] == pytest.approx(1.38, abs=1e-3)   # the paper's method
    assert result['best'] == {'mati': point['mati'], 'method': 'discrete', 'mad': 0.0,
                              'h_min': 0.0}


@pytest.mark.slow
def test_certify_json_batch_reactor_sampled_data():
    doc = _certify_json(CONFIG / 'batch_reactor_sd.yaml')
    (point,) = doc['discrete']['points']
    (result,) = doc['results']
    assert result['best']['mati'] >= 0.1262                       # issue 11: best >= 0.1262
    assert point['mati'] < 0.1316 and point['verified'] == 'numeric'
    assert result['best']['mati'] == max(point['mati'], result['improved']['mati'])


def test_method_selection(tmp_path):
    paper = _certify_json(CONFIG / 'example2_sd.yaml', '--method', 'paper')
    assert 'discrete' not in paper and paper['method'] == 'paper'
    (result,) = paper['results']
    assert result['best'] == {'mati': result['improved']['mati'], 'method': 'hertneck2021'}
    only = _certify_json(CONFIG / 'example2_sd.yaml', '--method', 'discrete')
    assert only['results'] == [] and only['method'] == 'discrete'
    assert only['best']['method'] == 'discrete'
    assert only['best']['mati'] == only['discrete']['points'][0]['mati']
    # The same from the model file; the flag overrides the file.
    path = _model_copy(tmp_path, 'example2_sd', ['method: paper'])
    assert 'discrete' not in _certify_json(path)
    assert _certify_json(path, '--method', 'best')['results'][0]['best']['method'] == \
        'discrete'
    proc = run_cli('certify', CONFIG / 'example2_sd.yaml', '--method', 'discrete')
    assert proc.returncode == 0 and 'tau improved' not in proc.stdout
    assert 'tau discrete' in proc.stdout and 'constant-interval limit' in proc.stdout


def test_polynomial_loops_have_no_discrete_key_tod_loops_have_one():
    doc = _certify_json(CONFIG / 'example1.yaml')
    assert 'discrete' not in doc
    assert all(r['best']['method'] == 'hertneck2021' for r in doc['results'])
    assert [c['method'] for c in doc['certificates']] == ['hertneck2021']
    # TOD: the S-procedure certificate (issue 18) beside the paper's, both held.
    doc = _certify_json(CONFIG / 'example2_tod.yaml', '--max-trials', '0')
    assert doc['discrete']['protocol'] == 'TOD'
    assert all(not p['merges'] for p in doc['discrete']['points'])
    assert {c['method'] for c in doc['certificates']} == {'discrete', 'hertneck2021'}


@pytest.mark.parametrize('args, message', [
    (('example2_tod.yaml', '--method', 'discrete', '--mad', '0.1'),
     'for linear sampled-data and round-robin loops only'),
    (('example1.yaml', '--method', 'discrete'), "polynomial loops keep the paper's method"),
    (('example2_sd.yaml', '--method', 'paper', '--mad', '0', '0.1'), 'needs the discrete'),
    (('example2_sd.yaml', '--mad', '-1'), 'expected a number >= 0'),
    (('example2_sd.yaml', '--h-min', '0'), 'expected a number > 0'),
])
def test_bad_method_inputs_are_one_line_errors(args, message):
    proc = run_cli('certify', CONFIG / args[0], *args[1:])
    assert proc.returncode == 2 and proc.stdout == ''
    assert len(proc.stderr.strip().splitlines()) == 1 and message in proc.stderr


@pytest.mark.parametrize('certify_extra, message', [
    (['method: fast'], 'certify.method must be best, paper or discrete'),
    (['h_min: -0.1'], 'certify.h_min must be a number > 0'),
    (['mad: [0, 0]'], 'certify.mad must list distinct delays'),
    (['mad: [0, x]'], 'certify.mad must be a number >= 0'),
])
def test_bad_certify_section(tmp_path, certify_extra, message):
    proc = run_cli('certify', _model_copy(tmp_path, 'example2_sd', certify_extra))
    assert proc.returncode == 2 and message in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


def test_trials_default_is_one_constant_and_a_model_key(tmp_path):
    assert certify_cli.DEFAULT_MAX_TRIALS == SEARCH_MAX_TRIALS == 12
    model = load_model(_model_copy(tmp_path, 'example2_rr', ['max_trials: 3']))
    assert model.max_trials == 3 and inputs_for(model).max_trials == 3
    assert inputs_for(model, max_trials=5).max_trials == 5
    assert load_model(CONFIG / 'example2_rr.yaml').max_trials == SEARCH_MAX_TRIALS


def test_the_search_is_limited_by_work_not_by_the_machine(tmp_path):
    # Two cold runs with a tiny limit, one of them while both cores are busy, prove the same
    # value (issue 18: a budget in seconds gave 0.06513 s idle and 0.064477 s loaded). The
    # limit is part of the cache key: another limit is another certificate.
    model = load_model(CONFIG / 'example2_rr.yaml')
    idle = certify_discrete(model, max_trials=1)
    burn = 'import time\nend = time.time() + 60\nwhile time.time() < end: pass\n'
    load = [subprocess.Popen([sys.executable, '-c', burn]) for _ in range(2)]
    try:
        busy = certify_discrete(model, max_trials=1)
    finally:
        for process in load:
            process.kill()
            process.wait()
    assert [p.mati_s for p in busy.points] == [p.mati_s for p in idle.points]
    assert [p.grid_points for p in busy.points] == [p.grid_points for p in idle.points]
    assert idle.points[0].mati_s > 0.0
    one = discrete_cache_path(model, inputs_for(model, max_trials=1), tmp_path)
    assert one != discrete_cache_path(model, inputs_for(model), tmp_path)
    assert inputs_for(model).as_dict()['max_trials'] == SEARCH_MAX_TRIALS
    with pytest.raises(CertificationError, match='max_trials must be an integer >= 0'):
        certify_discrete(model, max_trials=-1)


def test_the_time_budget_flag_says_what_replaced_it():
    run = run_cli('certify', CONFIG / 'example2_rr.yaml', '--time-budget', '5')
    assert run.returncode == 2
    assert 'was removed: the discrete search is limited by work, --max-trials N' in run.stderr
    assert 'Traceback' not in run.stderr


# ---------------------------------------------------------------- cache and recheck

def _tamper(path, change):
    data = json.loads(path.read_text())
    change(data)
    path.write_text(json.dumps(data))


def test_cache_round_trip_and_every_tampering_recomputes(tmp_path):
    model = load_model(CONFIG / 'example2_sd.yaml')
    first, origin = load_or_certify_discrete(model, directory=tmp_path)
    assert origin == 'computed'
    path = discrete_cache_path(model, inputs_for(model), tmp_path)
    assert path.exists()
    again, origin = load_or_certify_discrete(model, directory=tmp_path)
    assert origin == 'cache' and again.points[0].mati_s == first.points[0].mati_s
    assert again.points[0].certificate['P'] == first.points[0].certificate['P']

    def negate_p(data):
        data['points'][0]['certificate']['P'][0][0][0] *= -1.0

    def drop_a_cell(data):
        del data['points'][0]['certificate']['cells'][3]

    def larger_mati(data):
        data['points'][0]['mati'] = 1.8

    def garbage(data):
        data.clear()

    for change in (negate_p, drop_a_cell, larger_mati, garbage):
        _tamper(path, change)
        result, origin = load_or_certify_discrete(model, directory=tmp_path)
        assert origin == 'computed', change.__name__      # never the tampered value
        assert result.points[0].mati_s == first.points[0].mati_s
    path.write_text('{not json')
    assert load_or_certify_discrete(model, directory=tmp_path)[1] == 'computed'
    # Other inputs, another file.
    other = inputs_for(load_model(_model_copy(tmp_path, 'example2_sd', ['h_min: 0.01'])))
    assert discrete_cache_path(model, other, tmp_path) != path


def test_recheck_needs_the_whole_delay_region(tmp_path):
    model = load_model(_model_copy(tmp_path, 'example2_sd',
                                   ['mad: [0.2]', 'h_min: 0.05', 'max_trials: 0']))
    result, _ = load_or_certify_discrete(model, directory=tmp_path)
    (point,) = result.points
    assert point.mati_s >= 0.5 and point.h_min_s == 0.05
    problem = DiscreteProblem(model)
    assert problem.recheck(point)
    cells = point.certificate['cells']
    assert any(c[3] != c[4] for c in cells)          # 2-D cells (interval x delay share)
    for drop in (0, len(cells) // 2, len(cells) - 1):
        cert = dict(point.certificate, cells=cells[:drop] + cells[drop + 1:])
        assert not problem.recheck(type(point)(**{**point.__dict__, 'certificate': cert}))
    # A larger MAD than proven is not covered by the same cells.
    bigger = type(point)(**{**point.__dict__, 'mad_s': 0.3})
    assert not problem.recheck(bigger)


# ---------------------------------------------------------------- the plan

def _loop(model, channels=(('/a', 0), ('/b', 1)), **extra):
    spec = {'name': 'lp', 'model': str(model), 'delta': 0.1,
            'channels': [{'topic': t, 'node': n} for t, n in channels]} | extra
    return parse_loops({'loops': [spec]}, base=CONFIG)[0]


def test_plan_uses_the_best_certified_mati():
    logs = []
    plan = plan_loop(_loop(CONFIG / 'example2_rr.yaml'), log=logs.append)
    model = load_model(CONFIG / 'example2_rr.yaml')
    discrete, origin = load_or_certify_discrete(model)
    assert origin == 'cache'                          # the plan filled the cache
    # The default h_min list (1/64 and 1/1024 of the limit): one single-sender point each.
    point, small = discrete.points
    assert small.h_min_s < point.h_min_s and small.mati_s < point.mati_s
    assert not point.merges and not small.merges and point.protocol == 'RR'
    paper = require(load_or_certify(model, (0.1,))[0], 0.1).improved
    assert plan.method == 'discrete' and plan.certificates[0].mati_s == point.mati_s
    assert point.mati_s > paper.mati_s and plan.delta is None and plan.verified == 'numeric'
    # Floored to a whole ns exactly; every certificate is kept (the monitor holds all).
    assert plan.mati_ns == ns_floor(point.mati_s) and plan.mati_ns <= point.mati_s * NS_PER_S
    assert [b.method for b in plan.certificates] == ['discrete', 'discrete', 'hertneck2021']
    assert plan.certificates[2].mati_ns == ns_floor(paper.mati_s)
    assert [b.merges for b in plan.certificates] == [False, False, True]
    # h_min: never below the certified one once in ns; no MAD (delay-free certificate).
    assert plan.h_min_s >= point.h_min_s > 0 and plan.mad_s is None
    settings = monitor_for(plan).settings
    assert settings.h_min_ns == math.ceil(Fraction(point.h_min_s) * NS_PER_S)
    assert settings.mad_ns is None and settings.mati_ns == plan.mati_ns
    assert any('monitoring MATI' in line and 'from discrete, h_min' in line for line in logs)


def test_plan_method_paper_and_tod(tmp_path):
    paper = plan_loop(_loop(_model_copy(tmp_path, 'example2_rr', ['method: paper'])))
    assert paper.method.startswith('hertneck2021 k=') and paper.h_min_s is None
    assert paper.mati_s == pytest.approx(0.19959, abs=2e-5)       # NOTES 1.6, RR
    tod = plan_loop(_loop(CONFIG / 'example2_tod.yaml'))
    assert tod.method == 'discrete' and tod.h_min_s > 0.0
    assert tod.certificates[-1].method == 'hertneck2021'
    assert tod.certificates[-1].h_min_ns is None and not tod.protocol_checked


def test_plan_checks_the_mad_of_the_point_it_uses(tmp_path):
    # max_trials 0: the ladder's first proof (a smaller MATI, still proven) keeps it short.
    path = _model_copy(tmp_path, 'example2_sd', ['mad: [0.2]', 'h_min: 0.05', 'max_trials: 0'])
    model = load_model(path)
    # Fill the cache (the plan's inputs); the plan rechecks it.
    result, _ = load_or_certify_discrete(model)
    plan = plan_loop(_loop(path, channels=(('/x', 0),)))
    assert plan.origin == 'cache' and plan.method == 'discrete'
    assert plan.mati_ns == ns_floor(result.points[0].mati_s)
    # The double 0.05 is 0.05000000000000000277..: its ns ceiling is 50_000_001 (the proof is
    # for the double, so 50 ms exactly is not claimed); the double 0.2 is above 0.2 too and
    # its floor is 200 ms.
    assert plan.mad_s == 0.2 and plan.h_min_s == 0.050000001
    settings = monitor_for(plan).settings
    assert settings.mad_ns == 200 * MS and settings.h_min_ns == 50 * MS + 1


def test_h_min_rounds_up_and_mad_down_to_whole_ns():
    rng = random.Random(11)
    for value in [1e-9, 0.016173127303955127, 0.2, 0.1, 1.0 / 3.0] + \
            [rng.uniform(1e-6, 2.0) for _ in range(500)]:
        exact = Fraction(value) * NS_PER_S
        assert 0 <= ns_ceil(value) - exact < 1
        assert 0 <= exact - ns_floor(value) < 1


# ---------------------------------------------------------------- replay checks them

def _bag(path, messages, delays_ns=None):
    with BagWriter(path, fsync=False) as writer:
        for number, (topic, stamp) in enumerate(messages):
            delay = 2 * MS if delays_ns is None else delays_ns[number]
            writer.add_message(topic, TYPES.get(topic, 'std_msgs/msg/Header'),
                               _cdr(topic, stamp), stamp + delay, stamp)
    return path


def _loops_file(tmp_path, model, topics):
    chans = ''.join(f'      - {{topic: {t}, node: {n}}}\n' for n, t in enumerate(topics))
    path = tmp_path / 'loops.yaml'
    path.write_text(f'loops:\n  - name: lp\n    model: {model}\n    delta: 0.1\n'
                    f'    channels:\n{chans}')
    return path


def test_replay_judges_an_interval_below_h_min_against_every_certificate(tmp_path, capsys):
    topics = ('/t/x1', '/t/x2')
    config = _loops_file(tmp_path, CONFIG / 'example2_rr.yaml', topics)

    def replay(steps):
        stamps = BASE + np.concatenate(([0], np.cumsum(steps)))
        messages = [(topics[n % 2], int(s)) for n, s in enumerate(stamps)]  # RR order 0, 1
        return _json(capsys, _bag(tmp_path / 'run.mcap', messages), '--config', config)

    # 5 ms is below the 16.2 ms h_min but above the 1 ms one: covered, OK.
    code, doc, _ = replay([100 * MS] * 10 + [5 * MS] + [100 * MS] * 10)
    (loop,) = doc['loops']
    assert loop['method'] == 'discrete' and loop['violations'] == [] and code == 0
    assert loop['h_min_s'] is not None and 0.005 < loop['h_min_s'] < 0.1
    assert loop['mad_s'] is None and loop['short_intervals'] == 0
    # 0.5 ms after 0.3 s intervals (which only the discrete certificates cover): below every
    # discrete h_min, and the paper's certificate left the segment at the first 0.3 s.
    code, doc, _ = replay([300 * MS] * 10 + [MS // 2] + [300 * MS] * 10)
    (loop,) = doc['loops']
    assert code == 1 and [v['kind'] for v in loop['violations']] == ['short']
    assert loop['short_intervals'] == 1 and loop['order_errors'] == 0
    assert loop['violations'][0]['limit_s'] == min(
        c['h_min_s'] for c in loop['certificates'] if c['h_min_s'])
    # The same 0.5 ms among 0.1 s intervals: the paper's certificate covers it.
    code, doc, _ = replay([100 * MS] * 10 + [MS // 2] + [100 * MS] * 10)
    assert code == 0 and doc['loops'][0]['covered_by'][0].startswith('paper')


def test_replay_checks_delays_against_the_mad(tmp_path, capsys):
    path = _model_copy(tmp_path, 'example2_sd', ['mad: [0.2]', 'h_min: 0.05', 'max_trials: 0'])
    load_or_certify_discrete(load_model(path))    # fill the cache the replay then rechecks
    messages = [('/t/x1', BASE + n * 300 * MS) for n in range(12)]
    delays = [2 * MS] * 12
    delays[6] = 250 * MS                                           # > MAD 0.2 s
    config = _loops_file(tmp_path, path, ('/t/x1',))
    code, doc, _ = _json(capsys, _bag(tmp_path / 'late.mcap', messages, delays), '--config',
                         config)
    (loop,) = doc['loops']
    # d_k <= min(h_k, MAD) is the discrete certificate's hypothesis (the paper's, without a
    # MAD, assumes no delay): the 0.25 s delay leaves every certificate, a violation.
    assert loop['method'] == 'discrete' and loop['mad_s'] == 0.2
    (item,) = loop['violations']
    assert item['kind'] == 'delay' and item['interval_ns'] == 250 * MS
    assert item['limit_s'] == 0.2 and item['stamp_ns'] == BASE + 6 * 300 * MS
    assert loop['delay_violations'] == 1 and loop['delay_warnings'] == 0
    assert loop['short_intervals'] == 0
    assert loop['max_delay_s'] == pytest.approx(0.25)
    assert code == 1


def test_the_loop_rr_order_is_the_order_certified():
    model = load_model(CONFIG / 'example2_rr.yaml')
    assert inputs_for(model, (0, 1)).rr_order is None          # the default: one cache entry
    assert inputs_for(model, (1, 0)).rr_order == (1, 0)
    assert inputs_for(load_model(CONFIG / 'example2_sd.yaml'), (0,)).rr_order is None
    plan = plan_loop(_loop(CONFIG / 'example2_rr.yaml', rr_order=[1, 0]))
    result, origin = load_or_certify_discrete(model, inputs_for(model, (1, 0)))
    assert origin == 'cache' and result.rr_order == (1, 0)
    assert plan.method == 'discrete' and plan.mati_ns == ns_floor(result.points[0].mati_s)
    # Two nodes: the order (1, 0) is the same cycle as (0, 1), so the same limit.
    assert result.limit_s == pytest.approx(load_or_certify_discrete(model)[0].limit_s,
                                           rel=1e-9)


def test_the_footer_names_the_lyapunov_function_each_protocol_is_proven_with():
    # Round robin: one P per position in the order (periodic), sampled data: one common P.
    rr, _ = load_or_certify_discrete(load_model(CONFIG / 'example2_rr.yaml'))
    sd, _ = load_or_certify_discrete(load_model(CONFIG / 'example2_sd.yaml'))
    rr_footer, sd_footer = discrete_lines(rr)[-1], discrete_lines(sd)[-1]
    assert 'a periodic quadratic Lyapunov function' in rr_footer
    assert 'one P per position in the order' in rr_footer and 'common' not in rr_footer
    assert 'a common quadratic Lyapunov function' in sd_footer
