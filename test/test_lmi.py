"""The LMI certificate (eq_lmi): the paper's Table 1, the checks, and the k search."""

import dataclasses
import math
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest

from mati_monitor.certify._bound import mati_bound
from mati_monitor.certify._engine import certify, recheck
from mati_monitor.certify._lmi import LmiProgram, check_numeric, lmi_matrix, prove_exact
from mati_monitor.certify._model import load_model

CONFIG = Path(__file__).resolve().parent.parent / 'config'

# Table tab_lin of Hertneck & Allgoewer (2021): delta, tau baseline (k = 0), tau Corollary 1.
TABLE_1 = [(2.0, 0.044, 0.0536), (1.0, 0.0743, 0.1071), (0.5, 0.1071, 0.2141),
           (0.2, 0.1337, 0.2785), (0.1, 0.1399, 0.2817)]


def _rounding(printed: float) -> float:
    """Half a unit in the last printed digit of a Table 1 entry."""
    decimals = len(repr(printed).split('.')[1])
    return 0.5 * 10.0 ** (-decimals)


@pytest.fixture(scope='module', params=['example2_tod.yaml', 'example2_ncs.yaml'])
def table(request):
    from pathlib import Path
    model = load_model(Path(__file__).resolve().parents[1] / 'config' / request.param)
    return model, certify(model)


@pytest.mark.parametrize('row', TABLE_1, ids=[f'delta={r[0]}' for r in TABLE_1])
def test_table_1(table, row):
    model, cert = table
    delta, tau_base, tau_improved = row
    result = cert.result_for(delta)
    assert result is not None
    assert abs(result.baseline.mati_s - tau_base) <= _rounding(tau_base) + 1e-12
    assert result.improved.mati_s == pytest.approx(tau_improved, rel=5e-3)
    assert result.baseline.k == 0.0
    assert result.verified == 'exact'
    assert result.solves <= 60


def test_improved_at_paper_k_for_large_delta(table):
    # For delta = 2, 1, 0.5 the paper's optimum is at the end of the grid, k = 0.999.
    _, cert = table
    for delta in (2.0, 1.0, 0.5):
        assert cert.result_for(delta).improved.k == pytest.approx(0.999)


@pytest.fixture(scope='module')
def example2():
    from pathlib import Path
    model = load_model(Path(__file__).resolve().parents[1] / 'config' / 'example2_tod.yaml')
    return model, LmiProgram(model.loop, model.protocol)


def test_solution_satisfies_lmi_with_margin(example2):
    model, program = example2
    point = program.solve(0.5, 0.2)
    assert point.verified == 'numeric'
    P = np.array(point.certificate['P'])
    lam = lmi_matrix(model.loop, model.protocol, P, point.gamma ** 2, 0.5, 0.2)
    assert np.linalg.eigvalsh(lam)[-1] < 0
    assert np.linalg.eigvalsh(P)[0] > 0
    # The checked gamma is the solver's, inflated by a tiny relative amount only.
    assert point.gamma ** 2 >= point.certificate['gamma2_solver']
    assert point.gamma ** 2 <= point.certificate['gamma2_solver'] * (1 + 1e-3)


def test_perturbed_P_is_rejected(example2):
    model, program = example2
    point = program.solve(0.5, 0.2)
    P = np.array(point.certificate['P'])
    gamma2 = point.certificate['gamma2']
    assert check_numeric(model.loop, model.protocol, P, gamma2, 0.5, 0.2) is not None
    for bad in (0.5 * P, P + np.diag([0.0, 0.3]), -P, P + np.array([[0, 5.0], [5.0, 0]])):
        assert check_numeric(model.loop, model.protocol, bad, gamma2, 0.5, 0.2) is None
        forged = dataclasses.replace(point, certificate=dict(point.certificate, P=bad.tolist()))
        # A proof that fails is never left 'numeric' (issue 10 §5): the point fails.
        proved = prove_exact(model.loop, model.protocol, forged, 0.2)
        assert proved.verified == 'failed' and proved.mati_s == 0.0 and not proved.ok
    # A gamma below the optimum cannot be certified either.
    assert check_numeric(model.loop, model.protocol, P, 0.9 * gamma2, 0.5, 0.2) is None
    assert prove_exact(model.loop, model.protocol, point, 0.2).verified == 'exact'


def test_recheck_rejects_a_tampered_certificate(example2):
    model, _ = example2
    cert = certify(model, [0.2])
    assert recheck(model, cert).results[0].improved.verified == 'exact'
    result = cert.results[0]
    P = np.array(result.improved.certificate['P']) * 0.5
    bad_point = dataclasses.replace(result.improved,
                                    certificate=dict(result.improved.certificate,
                                                     P=P.tolist()))
    tampered = dataclasses.replace(cert, results=(dataclasses.replace(result,
                                                                      improved=bad_point),))
    again = recheck(model, tampered).results[0].improved
    assert again.verified == 'failed' and again.mati_s == 0.0 and not again.ok


def _in_time_unit(model, speed):
    """The same loop with every rate times ``speed`` (time measured in units 1/speed)."""
    from fractions import Fraction

    from mati_monitor.certify._model import LinearNCS
    ncs, factor = model.loop, Fraction(repr(speed))
    exact = {key: value * factor for key, value in ncs.exact.items()}
    scaled = LinearNCS(ncs.A * speed, ncs.E * speed, ncs.C * speed, ncs.F * speed, exact)
    return dataclasses.replace(model, loop=scaled)


@pytest.mark.parametrize('speed', [1e-3, 3.0, 100.0, 1e4])
def test_certified_mati_does_not_depend_on_the_time_unit(example2, speed):
    # tau is a time: the loop sped up by `speed` (and delta with it, a rate) must give
    # tau / speed, baseline included, not a MATI eaten by a fixed solver margin.
    model, program = example2
    reference = certify(model, [0.1, 2.0], backend=program)
    fast = certify(_in_time_unit(model, speed), [0.1 * speed, 2.0 * speed])
    assert not fast.failures
    for ref, res in zip(reference.results, fast.results, strict=True):
        assert res.verified == 'exact'
        assert res.baseline.mati_s * speed == pytest.approx(ref.baseline.mati_s, rel=1e-4)
        assert res.improved.mati_s * speed == pytest.approx(ref.improved.mati_s, rel=1e-4)


def test_adaptive_reaches_grid_within_0_1_percent(example2):
    model, program = example2
    grid = certify(model, method='grid', backend=program)
    adaptive = certify(model, method='adaptive', backend=program)
    for g, a in zip(grid.results, adaptive.results, strict=True):
        assert a.solves <= 60 < g.solves
        assert a.improved.mati_s >= g.improved.mati_s * (1 - 1e-3)
        assert g.improved.mati_s == pytest.approx(a.improved.mati_s, rel=1e-3)


def test_certificate_json_round_trip(tmp_path, example2):
    model, _ = example2
    cert = certify(model, [0.1])
    path = cert.save(tmp_path / 'cert.json')
    from mati_monitor.certify._certificate import Certificate
    loaded = Certificate.load(path)
    assert loaded.model_digest == model.digest
    assert loaded.results[0].improved.mati_s == cert.results[0].improved.mati_s
    rechecked = recheck(model, loaded)
    assert rechecked.results[0].improved.mati_s == pytest.approx(
        cert.results[0].improved.mati_s, rel=1e-12)
    assert not list(tmp_path.glob('*.part'))


def test_cached_header_comes_from_the_model(example2):
    model, _ = example2
    cert = certify(model, [0.2])
    forged = dataclasses.replace(cert, model_name='other', kind='polynomial',
                                 protocol=dict(cert.protocol, name='sampled-data', **{
                                     'lambda': 0.0}))
    again = recheck(model, forged)
    assert again.model_name == 'example2' and again.kind == 'linear'
    assert again.protocol == model.protocol.as_dict()


def test_damaged_cache_is_a_cache_miss(example2, tmp_path):
    import json

    from mati_monitor.certify._engine import cache_path, load_or_certify
    model, _ = example2
    cert, origin = load_or_certify(model, (0.2,), directory=tmp_path)
    assert origin == 'computed'
    path = cache_path(model, 'adaptive', 1e-3, tmp_path)
    for damage in ({'P': [[1.0]]}, {'k': float('nan')}, None):
        data = json.loads(path.read_text())
        if damage is None:
            data['results'][0]['improved'] = None
        else:
            data['results'][0]['improved']['certificate'].update(damage) \
                if 'P' in damage else data['results'][0]['improved'].update(damage)
        path.write_text(json.dumps(data))
        again, origin = load_or_certify(model, (0.2,), directory=tmp_path)
        assert origin == 'computed'
        assert again.results[0].improved.mati_s == pytest.approx(
            cert.results[0].improved.mati_s, rel=1e-9)


def test_F_zero_is_proved_exactly():
    from mati_monitor.certify._model import parse_model
    doc = {'ncs': {'A': [[-1.0, 0.0], [0.0, -2.0]], 'E': [[0.5], [0.2]], 'C': [[1.0, 0.5]],
                   'F': [[0.0]]},
           'network': {'nodes': 1, 'protocol': 'sampled-data'}, 'certify': {'delta': 0.1}}
    model = parse_model(doc, 'f0.yaml')
    result = certify(model).results[0]
    assert result.improved.L == 0.0 and result.verified == 'exact'


# -- issue 10 §5: an exact proof that fails is never reported ---------------------------------
@pytest.mark.parametrize('forge', ['L_halved', 'gamma2_times_0.9'])
def test_failed_exact_proof_is_failed_not_numeric(forge):
    """Example 2 at k = 0.5, delta = 0.5: the old code kept these numeric (tau 0.14859)."""
    model = load_model(CONFIG / 'example2_tod.yaml')
    prog = LmiProgram(model.loop, model.protocol)
    point = prog.solve(0.5, 0.5)
    assert point.verified == 'numeric' and prog.prove(point, 0.5).verified == 'exact'
    if forge == 'L_halved':
        forged = dataclasses.replace(point, L=point.L / 2,
                                     mati_s=mati_bound(point.gamma, point.L / 2,
                                                       model.protocol.lam))
    else:
        g2 = 0.9 * point.certificate['gamma2']
        forged = dataclasses.replace(point, gamma=math.sqrt(g2),
                                     certificate=dict(point.certificate, gamma2=g2),
                                     mati_s=mati_bound(math.sqrt(g2), point.L,
                                                       model.protocol.lam))
    assert forged.mati_s > point.mati_s
    proved = prog.prove(forged, 0.5)
    assert proved.verified == 'failed' and proved.mati_s == 0.0
    # and a stored certificate claiming 'exact' with these values fails its recheck
    stored = dataclasses.replace(forged, verified='exact')
    assert prog.recheck(stored, 0.5).verified == 'failed'


def test_engine_never_reports_a_point_whose_proof_failed(monkeypatch):
    """When the best k's proof fails, the engine reports the next proved k, or no MATI."""
    from mati_monitor.certify import _engine as engine
    model = load_model(CONFIG / 'example2_tod.yaml')
    backend = LmiProgram(model.loop, model.protocol)
    proved_ks = []
    real_prove = backend.prove

    def prove_fails_for_the_best(point, delta):
        proved_ks.append(point.k)
        if len(proved_ks) == 1:      # the best point: its proof fails
            return dataclasses.replace(point, verified='failed', mati_s=0.0)
        return real_prove(point, delta)

    monkeypatch.setattr(backend, 'prove', prove_fails_for_the_best)
    cert = engine.certify(model, (0.5,), backend=backend)
    (result,) = cert.results
    assert result.improved.verified == 'exact' and result.improved.k != proved_ks[0]
    monkeypatch.setattr(backend, 'prove',
                        lambda p, d: dataclasses.replace(p, verified='failed', mati_s=0.0))
    cert = engine.certify(model, (0.5,), backend=backend)
    assert not cert.results and 'no exact proof held' in cert.failures[0][1]


def test_gamma_and_L_round_up():
    model = load_model(CONFIG / 'example2_tod.yaml')
    prog = LmiProgram(model.loop, model.protocol)
    point = prog.solve(0.9, 0.1)
    assert Fraction(point.gamma) ** 2 >= Fraction(point.certificate['gamma2'])
    norm = float(np.linalg.norm(0.1 * model.loop.F, 2))
    assert point.L > norm
