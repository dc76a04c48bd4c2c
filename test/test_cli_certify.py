"""``mati certify`` as a user runs it: outputs, files and every bad input."""

import json
import subprocess
import sys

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
    assert float(fields[1]) == pytest.approx(0.1337, abs=1e-4)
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
