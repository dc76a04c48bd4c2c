"""``mati certify`` as a user runs it: outputs, files and every bad input."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from mati_monitor.cli.main import main
from mati_monitor.errors import EXIT_USAGE


def run_cli(*args):
    """Run ``mati`` in a subprocess, as a user would (console script semantics)."""
    return subprocess.run([sys.executable, '-m', 'mati_monitor.cli', *map(str, args)],
                          capture_output=True, text=True, timeout=300)


def test_table_output(config_dir, capsys):
    assert main(['certify', str(config_dir / 'example2_tod.yaml'), '--delta', '0.2']) == 0
    out = capsys.readouterr().out
    assert 'tau baseline' in out and 'tau improved' in out
    row = next(line for line in out.splitlines() if line.strip().startswith('0.2 '))
    fields = row.split()
    # The paper rounds 0.13369.. to nearest (0.1337); the table rounds MATIs down, so it
    # prints 0.1336 or 0.1337 depending on the digits the paper did not print.
    assert fields[1] in ('0.1336', '0.1337')
    assert float(fields[2]) == pytest.approx(0.2785, rel=5e-3)
    assert 'exact' in fields


def test_json_is_the_only_stdout(config_dir):
    proc = run_cli('certify', config_dir / 'example2_tod.yaml', '--delta', '0.5', '0.1',
                   '--json')
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    assert doc['model'] == 'example2'
    assert doc['protocol'] == {'name': 'TOD', 'nodes': 2, 'lambda': pytest.approx(0.5 ** 0.5),
                               'M_W': 1.0, 'alpha_W': 1.0}
    assert [r['delta'] for r in doc['results']] == [0.5, 0.1]
    first = doc['results'][0]
    assert set(first) >= {'delta', 'baseline', 'improved', 'verified', 'solves', 'seconds'}
    assert set(first['baseline']) >= {'mati', 'gamma', 'L', 'k'}
    assert first['baseline']['k'] == 0.0
    assert first['improved']['mati'] == pytest.approx(0.2141, rel=5e-3)
    assert first['verified'] == 'exact'


def test_save_plot_and_cache(config_dir, tmp_path, capsys):
    cert, plot = tmp_path / 'out' / 'c.json', tmp_path / 'tau.png'
    args = ['certify', str(config_dir / 'example2_tod.yaml'), '--delta', '0.1',
            '--save', str(cert), '--plot', str(plot)]
    assert main(args) == 0
    saved = json.loads(cert.read_text())
    assert saved['format'] == 'mati_monitor/certificate'
    assert saved['results'][0]['improved']['certificate']['P']
    assert {'cvxpy', 'numpy', 'mati_monitor'} <= set(saved['versions'])
    assert plot.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    capsys.readouterr()
    assert main(['certify', str(config_dir / 'example2_tod.yaml'), '--delta', '0.1']) == 0
    assert 'loaded from the cache and checked again' in capsys.readouterr().out


def test_grid_search_option(config_dir, capsys):
    assert main(['certify', str(config_dir / 'example2_tod.yaml'), '--delta', '0.2',
                 '--search', 'grid', '--step', '0.05', '--json']) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc['results'][0]['solves'] == 20
    assert doc['search'] == {'method': 'grid', 'step': 0.05, 'max_solves': 60}


BAD_FILES = {
    'syntax': ('plant:\n  A: [[1, 2]\n', r'YAML syntax error at line 3'),
    'unsafe': ("plant: !!python/object/apply:os.system ['touch {tmp}/mati_hacked']\n",
               'unsafe or unknown YAML tag'),
    'ragged': ('plant: {A: [[-1, 0], [1]], B: [[1], [0]]}\ncontroller: {D: [[-1, 0]]}\n'
               'network: {nodes: 1, protocol: TOD}\ncertify: {delta: 0.1}\n', 'ragged'),
    'nan': ('plant: {A: [[.nan]], B: [[1]]}\ncontroller: {D: [[-1]]}\n'
            'network: {nodes: 1, protocol: TOD}\ncertify: {delta: 0.1}\n', 'finite'),
    'text': ('plant: {A: [[x]], B: [[1]]}\ncontroller: {D: [[-1]]}\n'
             'network: {nodes: 1, protocol: TOD}\ncertify: {delta: 0.1}\n', 'numbers'),
    'shape': ('plant: {A: [[-1]], B: [[1]], C: [[1, 0]]}\ncontroller: {D: [[-1]]}\n'
              'network: {nodes: 1, protocol: TOD}\ncertify: {delta: 0.1}\n',
              r'plant\.C: expected shape \(1, 1\) but found \(1, 2\)'),
    'partition': ('plant: {A: [[-1]], B: [[1]]}\ncontroller: {D: [[-1]]}\n'
                  'network: {nodes: [[0], [1]], protocol: TOD}\ncertify: {delta: 0.1}\n',
                  'not a partition'),
    'protocol': ('plant: {A: [[-1]], B: [[1]]}\ncontroller: {D: [[-1]]}\n'
                 'network: {nodes: 1, protocol: ALOHA}\ncertify: {delta: 0.1}\n',
                 'unknown protocol'),
    'delta': ('plant: {A: [[-1]], B: [[1]]}\ncontroller: {D: [[-1]]}\n'
              'network: {nodes: 1, protocol: TOD}\ncertify: {delta: 0}\n', 'delta must be'),
    'unstable': ('plant: {A: [[1]], B: [[1]]}\ncontroller: {D: [[-0.5]]}\n'
                 'network: {nodes: 1, protocol: TOD}\ncertify: {delta: 0.1}\n',
                 'not stable without the network'),
}


@pytest.mark.parametrize('name', sorted(BAD_FILES))
def test_bad_model_files(tmp_path, name):
    text, match = BAD_FILES[name]
    path = tmp_path / f'{name}.yaml'
    path.write_text(text.replace('{tmp}', str(tmp_path)))
    proc = run_cli('certify', path)
    assert proc.returncode == EXIT_USAGE
    assert proc.stdout == ''
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and 'Traceback' not in proc.stderr
    assert lines[0].startswith('mati certify: error: ')
    import re
    assert re.search(match, lines[0]), lines[0]
    assert not (tmp_path / 'mati_hacked').exists()


def test_missing_file_and_bad_options(tmp_path, config_dir):
    proc = run_cli('certify', tmp_path / 'missing.yaml')
    assert proc.returncode == EXIT_USAGE and 'model file not found' in proc.stderr
    for bad in (['--delta', '-1'], ['--delta', 'abc'], ['--step', '0'], ['--search', 'x']):
        proc = run_cli('certify', config_dir / 'example2_tod.yaml', *bad)
        assert proc.returncode == EXIT_USAGE, bad
        assert 'error:' in proc.stderr and 'Traceback' not in proc.stderr


def test_infeasible_lmi(config_dir):
    # delta = 1e5 asks for a decay no solver can certify: a clear error, exit 2.
    proc = run_cli('certify', config_dir / 'example2_tod.yaml', '--delta', '1e5', '--no-cache')
    assert proc.returncode == EXIT_USAGE
    assert 'no MATI can be certified for delta=100000' in proc.stderr
    assert 'Traceback' not in proc.stderr


def test_bad_plot_path_is_refused_before_the_work(config_dir, tmp_path):
    blocker = tmp_path / 'file'
    blocker.write_text('not a directory')
    for bad, match in ((blocker / 'tau.png', 'is not a directory'),
                       (tmp_path, 'is a directory'),
                       (tmp_path / 'tau.bogus', 'unknown image type')):
        proc = run_cli('certify', config_dir / 'example2_tod.yaml', '--plot', bad)
        assert proc.returncode == EXIT_USAGE, proc.stderr
        assert match in proc.stderr and 'Traceback' not in proc.stderr
        assert proc.stdout == ''


def test_step_and_save_errors(config_dir, tmp_path):
    proc = run_cli('certify', config_dir / 'example2_tod.yaml', '--step', '1e-13')
    assert proc.returncode == EXIT_USAGE and 'the step must be in [1e-6, 0.5]' in proc.stderr
    blocker = tmp_path / 'file'
    blocker.write_text('x')
    proc = run_cli('certify', config_dir / 'example2_tod.yaml', '--delta', '0.2',
                   '--save', blocker / 'c.json')
    assert proc.returncode == EXIT_USAGE, proc.stderr
    assert 'cannot write certificate' in proc.stderr and 'Traceback' not in proc.stderr


# -- issue 10 §2, §5: what the table claims ----------------------------------------------------
def _shipped_models():
    from mati_monitor.errors import ModelError
    from mati_monitor.yamlfile import read_yaml
    root = Path(__file__).resolve().parent.parent / 'config'
    return sorted(p for p in root.glob('*.yaml')
                  if isinstance(doc := read_yaml(p, 'model', ModelError), dict)
                  and 'certify' in doc)


def test_the_shipped_models_are_found():
    names = {p.name for p in _shipped_models()}
    assert {'example1.yaml', 'example2_tod.yaml', 'example2_rr.yaml'} <= names
    assert 'loops_example2.yaml' not in names and 'params.yaml' not in names


#: Shipped models whose discrete certificate takes longer than 10 s (batch reactor RR: ~50 s).
SLOW_MODELS = {'batch_reactor_rr', 'batch_reactor_sd'}


def _table_rows(out):
    """The delta rows (by delta) and the discrete rows (in order) of a certify table, as dicts
    keyed by column."""
    lines = out.splitlines()
    paper, discrete = {}, []
    for j, line in enumerate(lines):
        if line.split()[:1] == ['delta']:
            cols = [c.strip() for c in line.strip().split('  ') if c.strip()]
            for row in lines[j + 1:]:
                fields = row.split()
                if not fields or not fields[0].replace('.', '').isdigit():
                    break
                # 'improvement' is printed as 'NN %' (two fields) or '-'.
                if '%' in fields:
                    at = fields.index('%')
                    fields[at - 1:at + 1] = [fields[at - 1]]
                paper[float(fields[0])] = dict(zip(cols, fields, strict=True))
        if line.split()[:2] == ['MAD', 'tau']:
            cols = ['MAD', 'tau discrete', 'h_min', 'merges', 'verified', 'grid', 'seconds']
            for row in lines[j + 1:]:
                fields = row.split()
                if len(fields) != len(cols):
                    break
                discrete.append(dict(zip(cols, fields, strict=True)))  # in the points' order
    return paper, discrete


@pytest.mark.parametrize('path', [pytest.param(p, marks=pytest.mark.slow)
                                  if p.stem in SLOW_MODELS else p
                                  for p in _shipped_models()], ids=lambda p: p.stem)
def test_printed_values_never_exceed_the_certified_ones(path, capsys):
    """Every MATI in the table <= its JSON value (gamma, L, h_min >=; improvement <=)."""
    # The discrete search's ladder only (no bisection): the rounding claim holds for any value
    # proven, and the batch reactor's full search would cost the suite a minute.
    # The batch reactor: one h_min (its default second one, 64 us, costs the suite a minute).
    extra = ['--h-min', '0.00103'] if path.stem == 'batch_reactor_rr' else []
    assert main(['certify', str(path), '--max-trials', '0', *extra]) == 0
    out = capsys.readouterr().out
    assert main(['certify', str(path), '--max-trials', '0', '--json', *extra]) == 0  # cache
    doc = json.loads(capsys.readouterr().out)
    rows, discrete_rows = _table_rows(out)
    assert len(rows) == len(doc['results'])
    for result in doc['results']:
        fields = rows[result['delta']]
        base, improved = result['baseline'], result['improved']
        if fields['tau baseline'] != 'none':
            assert float(fields['tau baseline']) <= base['mati']
        assert float(fields['tau improved']) <= improved['mati']
        assert float(fields['gamma']) >= improved['gamma']
        assert float(fields['L']) >= improved['L']
        if result['improvement'] is not None:
            assert int(fields['improvement']) <= 100 * result['improvement']
        if 'discrete' in doc:
            top = max(p['mati'] for p in doc['discrete']['points'])
            assert float(fields['discrete']) <= top
            assert fields['best'] == ('discrete' if result['best']['method'] == 'discrete'
                                      else 'paper')
        else:
            assert 'discrete' not in fields and 'best' not in fields
    points = doc.get('discrete', {}).get('points', [])
    assert len(discrete_rows) == len(points)
    for row, point in zip(discrete_rows, points, strict=True):
        assert float(row['MAD']) <= point['mad']
        assert float(row['tau discrete']) <= point['mati']
        assert float(row['h_min']) >= point['h_min']
        assert row['merges'] == ('yes' if point['merges'] else 'no')


@pytest.mark.parametrize('value, down, up', [(0.477571, '0.4775', '0.4776'),
                                            (0.0535558, '0.05355', '0.05356'),
                                            (0.2, '0.2', '0.2001'), (2.0, '2', '2'),
                                            (123456.7, '123400', '123500')])
def test_directed_formatting(value, down, up):
    from mati_monitor.cli._certify import format_down, format_up
    assert format_down(value) == down and format_up(value) == up
    assert float(format_down(value)) <= value <= float(format_up(value))


def test_improvement_says_100_percent_only_when_it_is():
    from mati_monitor.certify._certificate import Certificate, DeltaResult
    from mati_monitor.certify._point import KPoint
    from mati_monitor.cli._certify import format_table

    def table(base, improved):
        r = DeltaResult(0.1, KPoint(0.0, base, 1.0, 1.0, 'optimal', 'exact'),
                        KPoint(0.9, improved, 1.0, 0.1, 'optimal', 'exact'), 1, 0.0)
        cert = Certificate(model_name='m', model_digest='0' * 64, kind='linear', model={},
                           protocol={'name': 'RR', 'nodes': 2, 'lambda': 0.7071, 'M_W': 1.414,
                                     'alpha_W': 1.0},
                           search={'method': 'adaptive', 'step': 1e-3, 'max_solves': 60},
                           results=(r,), failures=(), solver='CLARABEL', versions={},
                           stability='UGES')
        return format_table(cert)

    assert '99 %' in table(0.1071, 0.2141) and '100 %' not in table(0.1071, 0.2141)
    assert '100 %' in table(0.1, 0.2)


def test_tod_is_assumed_not_observed(config_dir, capsys):
    assert main(['certify', str(config_dir / 'example2_tod.yaml'), '--delta', '0.1']) == 0
    assert 'protocol TOD: assumed, not observable by a passive monitor' in \
        capsys.readouterr().out
    assert main(['certify', str(config_dir / 'example2_tod.yaml'), '--delta', '0.1',
                 '--json']) == 0
    assert json.loads(capsys.readouterr().out)['protocol_checked'] is False
    assert main(['certify', str(config_dir / 'example2_rr.yaml'), '--delta', '0.1']) == 0
    assert 'not observable' not in capsys.readouterr().out
    assert main(['certify', str(config_dir / 'example2_rr.yaml'), '--delta', '0.1',
                 '--json']) == 0
    assert json.loads(capsys.readouterr().out)['protocol_checked'] is True


def _persistent_model(tmp_path, n):
    text = (Path(__file__).resolve().parent.parent / 'config' / 'example2_rr.yaml').read_text()
    path = tmp_path / f'example2_p{n}.yaml'
    path.write_text(text.replace('protocol: RR', f'protocol: {{persistent: {n}}}')
                    .replace('name: example2_rr', f'name: example2_p{n}'))
    return path


def test_persistent_protocol(tmp_path, config_dir, capsys, monkeypatch):
    """Example 2: persistent 2 certifies RR's MATI; persistent 3 is certified exactly."""
    # Both computed here, alike (a certificate cached by another test may come from a search
    # over other deltas, equal to ~1e-10 only).
    monkeypatch.setenv('MATI_CACHE_DIR', str(tmp_path / 'own_cache'))
    args = ['--delta', '0.1', '--json']
    assert main(['certify', str(config_dir / 'example2_rr.yaml'), *args]) == 0
    rr = json.loads(capsys.readouterr().out)
    assert main(['certify', str(_persistent_model(tmp_path, 2)), *args]) == 0
    p2 = json.loads(capsys.readouterr().out)
    assert p2['protocol']['name'] == 'persistent' and p2['protocol']['N'] == 2
    assert p2['protocol_checked'] is True
    assert p2['results'][0]['improved']['mati'] == rr['results'][0]['improved']['mati']
    assert p2['results'][0]['baseline']['mati'] == rr['results'][0]['baseline']['mati']
    assert main(['certify', str(_persistent_model(tmp_path, 3)), *args]) == 0
    p3 = json.loads(capsys.readouterr().out)
    assert p3['protocol']['N'] == 3 and p3['results'][0]['verified'] == 'exact'
    # NOTES 1.6 (k grid 0.001): 0.04803 / 0.09649
    assert p3['results'][0]['baseline']['mati'] == pytest.approx(0.04803, abs=1e-5)
    assert p3['results'][0]['improved']['mati'] == pytest.approx(0.09649, abs=2e-5)
    assert main(['certify', str(_persistent_model(tmp_path, 3)), '--delta', '0.1']) == 0
    assert 'protocol persistent N=3, 2 node(s)' in capsys.readouterr().out
