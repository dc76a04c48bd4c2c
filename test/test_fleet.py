"""``mati fleet``: per-bag verdicts, local and Ray engines, JSON, JUnit and the HTML report.

One set of generated bags with known gaps (plus a truncated and a garbage bag, a bag without
the loop's topics, a rosbag2 directory and a ``record: all`` split series) is checked once by
the local engine and once by Ray (inside a loopback-only network namespace, see
fleet_helpers), both as subprocesses whose every Python process counts, through a
``sitecustomize`` on PYTHONPATH, its calls of ``plan_loop``, ``load_or_certify`` and
``check_bag``: the certificate must be made once, on the driver, never per bag.
"""

import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
from fleet_helpers import (
    MS,
    expected_violations,
    header_cdr,
    mati_argv,
    netns_problem,
    run_mati_in_netns,
    write_bag,
    write_config,
)

from mati_monitor.cli.main import main
from mati_monitor.errors import BagError
from mati_monitor.fleet import discover_bags
from mati_monitor.fleet._outputs import write_atomic
from mati_monitor.units import NS_PER_S

REPO = Path(__file__).resolve().parents[1]
# Example 2 with TOD, the paper's method only: certified MATI about 0.28 s at delta 0.1 (its
# discrete certificate, 0.5046 s, would be above the planned gaps).
MODEL_SOURCE = REPO / 'config' / 'example2_tod.yaml'


def _paper_model(tmp: Path) -> Path:
    path = tmp / 'example2_tod.yaml'
    path.write_text(MODEL_SOURCE.read_text().rstrip() + '\n  method: paper\n')
    return path
REGULAR = 100 * MS
GAP = 500 * MS         # above the certified MATI
NEAR = 200 * MS        # below it (0.71 x)

# bag name -> stamp steps; every gap is well clear of the certified MATI (0.2 s < MATI < 0.5 s).
PLANS = {
    'clean.mcap': [REGULAR] * 120,
    'day1/one_gap.mcap': [REGULAR] * 40 + [GAP] + [REGULAR] * 40,
    'day1/deep/two_gaps.mcap': [REGULAR] * 10 + [GAP, NEAR, GAP + 300 * MS] + [REGULAR] * 10,
    'day2/near.mcap': [REGULAR] * 30 + [NEAR] * 3 + [REGULAR] * 30,
}
SPLIT = ('day2/rec', '20261214T000000_lp_all')   # series whose gap is across the file boundary
ROSBAG2 = 'day2/run_db'

_COUNTER = """
import os
_LOG = os.environ.get('FLEET_COUNT_LOG')
if _LOG:
    def _record(what):
        with open(_LOG, 'a') as stream:
            stream.write(f'{what} {os.getpid()}\\n')

    def _counted(what, function):
        def wrapper(*args, **kwargs):
            _record(what)
            return function(*args, **kwargs)
        return wrapper

    # Before plan, replay and the fleet engines import these names from their modules.
    import mati_monitor.certify as _certify
    import mati_monitor.certify._engine as _engine
    import mati_monitor.certify._select as _select   # certify_loop, which plan_loop calls
    _certify.load_or_certify = _engine.load_or_certify = _select.load_or_certify = _counted(
        'load_or_certify', _engine.load_or_certify)
    import mati_monitor.plan as _plan
    _plan.plan_loop = _counted('plan_loop', _plan.plan_loop)
    import mati_monitor.fleet._engines as _engines   # (imports fleet.task)
    _engines.check_bag = _counted('check_bag', _engines.check_bag)
"""


def _write_fleet(root: Path) -> dict[str, list[int]]:
    """Write the bag set; return bag name (as the fleet shows it) -> its steps."""
    shown = {}
    for name, steps in PLANS.items():
        write_bag(root / name, steps)
        shown[str(root / name)] = steps
    # A rosbag2 directory: one bag, however many files.
    db = root / ROSBAG2
    steps = [REGULAR] * 20 + [GAP] + [REGULAR] * 20
    write_bag(db / 'run_db_0.mcap', steps)
    (db / 'metadata.yaml').write_text(
        'rosbag2_bagfile_information:\n  version: 5\n  storage_identifier: mcap\n'
        '  relative_file_paths:\n    - run_db_0.mcap\n')
    shown[str(db)] = steps
    # The node's record: all split files of one recording: one bag, read in index order.
    folder, prefix = SPLIT
    first, second = [REGULAR] * 19, [REGULAR] * 20   # 20 messages: the topics alternate on
    write_bag(root / folder / f'{prefix}_0.mcap', first)
    start = 1_765_000_000 * NS_PER_S + 123_456_789 + sum(first) + GAP
    write_bag(root / folder / f'{prefix}_1.mcap', second, base_ns=start)
    shown[str(root / folder / f'{prefix}_*.mcap')] = first + [GAP] + second
    # Bad bags: truncated, not MCAP at all, without the loop's topics; and a .part to skip.
    data = (root / 'clean.mcap').read_bytes()
    (root / 'day1' / 'truncated.mcap').write_bytes(data[: len(data) // 2])
    (root / 'day2' / 'garbage.mcap').write_bytes(b'not an mcap file\n' * 100)
    write_bag(root / 'day2' / 'other_topics.mcap', [REGULAR] * 10, topics=('/a', '/b'))
    (root / 'day2' / 'unfinished.mcap.part').write_bytes(data[:100])
    return shown


BAD = ('day1/truncated.mcap', 'day2/garbage.mcap', 'day2/other_topics.mcap')


def _env(tmp: Path, log: Path) -> dict[str, str]:
    site = tmp / 'site'
    site.mkdir(exist_ok=True)
    (site / 'sitecustomize.py').write_text(_COUNTER)
    env = dict(os.environ)
    env['PYTHONPATH'] = os.pathsep.join(filter(None, [str(site), env.get('PYTHONPATH')]))
    env['FLEET_COUNT_LOG'] = str(log)
    env['MATI_CACHE_DIR'] = str(tmp / 'cache')
    env['MPLBACKEND'] = 'Agg'
    return env


def _counts(log: Path) -> dict[str, list[int]]:
    found: dict[str, list[int]] = {}
    for line in log.read_text().splitlines():
        what, pid = line.split()
        found.setdefault(what, []).append(int(pid))
    return found


@pytest.fixture(scope='module')
def fleet(tmp_path_factory):
    """The bag set, its config, and one local-engine run with --json, --junit, --report."""
    tmp = tmp_path_factory.mktemp('fleet')
    bags = tmp / 'bags'
    shown = _write_fleet(bags)
    config = write_config(tmp / 'loops.yaml', model=_paper_model(tmp), delta=0.1)
    log = tmp / 'local.log'
    out = tmp / 'local'
    proc = subprocess.run(
        [*mati_argv('fleet', bags, '--config', config, '--jobs', '2', '--json',
                    out / 'fleet.json', '--junit', out / 'junit.xml', '--report',
                    out / 'report')], capture_output=True, text=True, timeout=240,
        env=_env(tmp, log), cwd=tmp, check=False)
    return {'tmp': tmp, 'bags': bags, 'shown': shown, 'config': config, 'proc': proc,
            'log': log, 'out': out}


def _docs(path: Path) -> dict[str, dict]:
    return {doc['bag']: doc for doc in json.loads(path.read_text())['bags']}


# ---------------------------------------------------------------- the local engine


def test_local_engine_finds_exactly_the_planned_gaps(fleet):
    proc = fleet['proc']
    assert proc.returncode == 2, proc.stderr   # bad bags among the good: exit 2
    assert 'Traceback' not in proc.stderr
    docs = _docs(fleet['out'] / 'fleet.json')
    bags = fleet['bags']
    assert set(docs) == set(fleet['shown']) | {str(bags / name) for name in BAD}
    mati_ns = {loop['mati_ns'] for doc in docs.values() for loop in doc['loops']}
    (mati_ns,) = mati_ns   # one certificate for every bag
    assert NEAR < mati_ns < GAP
    for name, steps in fleet['shown'].items():
        doc = docs[name]
        assert doc['error'] is None, name
        (loop,) = doc['loops']
        assert loop['method'].startswith('hertneck2021') and loop['verified'] != 'fixed'
        got = [{key: item[key] for key in ('stamp_ns', 'prev_stamp_ns', 'interval_ns',
                                           'topic', 'prev_topic')}
               for item in loop['violations']]
        assert got == expected_violations(steps, mati_ns), name
        assert loop['max_interval_s'] == max(steps) / NS_PER_S
    assert len(docs[str(bags / 'day1/deep/two_gaps.mcap')]['loops'][0]['violations']) == 2
    assert docs[str(bags / 'clean.mcap')]['loops'][0]['violations'] == []
    # The split series is one bag: the gap across its file boundary is found.
    split = docs[str(bags / SPLIT[0] / f'{SPLIT[1]}_*.mcap')]
    assert len(split['files']) == 2 and len(split['loops'][0]['violations']) == 1
    for name in BAD:
        doc = docs[str(bags / name)]
        assert doc['loops'] == [] and doc['error'] and '\n' not in doc['error']
    assert 'no topic of any loop' in docs[str(bags / 'day2/other_topics.mcap')]['error']
    assert not any('unfinished' in name for name in docs)
    totals = json.loads((fleet['out'] / 'fleet.json').read_text())['totals']
    assert totals['bags'] == len(docs) and totals['errors'] == len(BAD)
    assert totals['violations'] == 5 and totals['bags_with_violations'] == 4


def test_each_bag_is_what_mati_replay_json_says_of_it(fleet, capsys, monkeypatch):
    monkeypatch.setenv('MATI_CACHE_DIR', str(fleet['tmp'] / 'cache'))   # the runs' cache
    docs = _docs(fleet['out'] / 'fleet.json')
    for name, doc in docs.items():
        if doc['error'] is not None:
            continue
        code = main(['replay', *doc['files'], '--config', str(fleet['config']), '--json'])
        replay = json.loads(capsys.readouterr().out)
        assert doc['loops'] == replay['loops'], name
        assert doc['verdict']['exit_code'] == code, name   # the bag's pass/fail as replay's


def test_certified_once_on_the_driver_never_per_bag(fleet):
    counts = _counts(fleet['log'])
    # The driver is the process that called plan_loop; the bags ran in other processes.
    (driver,) = set(counts['plan_loop'])
    assert len(counts['plan_loop']) == 1            # one loop, planned once
    # Certified (or read from the cache) there only: plan_loop may certify more than one
    # protocol for a loop (persistence), but never in a worker.
    assert counts['load_or_certify'] and set(counts['load_or_certify']) == {driver}
    assert len(counts['check_bag']) == len(_docs(fleet['out'] / 'fleet.json'))
    workers = set(counts['check_bag'])
    assert driver not in workers and 1 <= len(workers) <= 2


def test_table_is_sorted_worst_first(fleet):
    lines = fleet['proc'].stdout.splitlines()
    assert lines[0].split()[:3] == ['bag', 'loop', 'transmissions']
    rows = [line.split() for line in lines[1:lines.index('')]]
    docs = _docs(fleet['out'] / 'fleet.json')
    assert len(rows) == len(docs)
    # Bags that could not be checked first (loop '-'), then the largest interval / MATI.
    assert [row[1] for row in rows[:len(BAD)]] == ['-'] * len(BAD)
    assert {row[0] for row in rows[:len(BAD)]} == {str(fleet['bags'] / name) for name in BAD}
    ratios = [float(row[3]) for row in rows[len(BAD):]]
    assert ratios == sorted(ratios, reverse=True)
    worst = docs[rows[len(BAD)][0]]['loops'][0]
    assert rows[len(BAD)][0] == str(fleet['bags'] / 'day1/deep/two_gaps.mcap')
    assert ratios[0] == pytest.approx((GAP + 300 * MS) / worst['mati_ns'], abs=1e-3)
    # Persistence errors and delays: the replay JSON's keys when it has them, else '-'.
    for row in rows[len(BAD):]:
        (loop,) = docs[row[0]]['loops']
        persistence, delay = loop.get('persistence_errors'), loop.get('max_delay_s')
        assert row[5] == ('-' if persistence is None else str(persistence))
        assert row[7] == ('-' if delay is None else format(delay, '.6g'))
        assert row[6] == str(loop['order_errors']) and int(row[4]) == len(loop['violations'])
    assert 'verdict: 5 violation(s) of the MATI in 4 bag(s)' in fleet['proc'].stdout
    assert f'{len(rows)}/{len(rows)} bag(s)' in fleet['proc'].stderr   # progress line


def test_junit_has_the_elements_ci_systems_require(fleet):
    root = ET.parse(fleet['out'] / 'junit.xml').getroot()
    assert root.tag == 'testsuites'
    suites = root.findall('testsuite')
    docs = _docs(fleet['out'] / 'fleet.json')
    assert len(suites) == len(docs)
    totals = {'tests': 0, 'failures': 0, 'errors': 0}
    for suite in suites:
        for attribute in ('name', 'tests', 'failures', 'errors', 'time', 'timestamp',
                          'hostname', 'id', 'package'):
            assert suite.get(attribute) is not None, attribute
        # Ant's layout: properties first, then testcases, then system-out and system-err.
        tags = [child.tag for child in suite]
        assert tags[0] == 'properties' and tags[-2:] == ['system-out', 'system-err']
        cases = suite.findall('testcase')
        assert set(tags[1:-2]) == {'testcase'} and int(suite.get('tests')) == len(cases)
        failures = [case for case in cases if case.find('failure') is not None]
        errors = [case for case in cases if case.find('error') is not None]
        assert int(suite.get('failures')) == len(failures)
        assert int(suite.get('errors')) == len(errors)
        for case in cases:
            assert case.get('name') and case.get('classname') == suite.get('name')
            float(case.get('time'))
            for verdict in (case.find('failure'), case.find('error')):
                if verdict is not None:
                    assert verdict.get('message') and verdict.get('type')
        doc = docs[suite.get('name')]
        if doc['error'] is not None:
            assert [case.get('name') for case in errors] == ['read bag']
            assert errors[0].find('error').get('message') == doc['error']
        else:
            assert len(cases) == 1 and cases[0].get('name') == 'loop lp'
            assert (len(failures) == 1) == bool(doc['loops'][0]['violations'])
        for key in totals:
            totals[key] += int(suite.get(key))
    for key, value in totals.items():
        assert int(root.get(key)) == value
    assert totals == {'tests': len(docs), 'failures': 4, 'errors': len(BAD)}


def test_report_renders_offline_in_headless_chromium(fleet, tmp_path):
    report = fleet['out'] / 'report'
    page = (report / 'index.html').read_text()
    assert '://' not in page   # nothing fetched from anywhere
    images = sorted(path.name for path in report.glob('*.png'))
    assert 'fleet_histogram.png' in images and 'worst_1.png' in images
    assert not list(report.glob('.*part'))
    chromium = shutil.which('chromium')
    if chromium is None:
        pytest.skip('chromium is not installed (scripts/setup.sh installs it with apt-get)')
    shot = tmp_path / 'shot.png'
    profile = tempfile.mkdtemp(dir=tmp_path)
    subprocess.run([chromium, '--headless', '--no-sandbox', '--disable-gpu', '--disable-quic',
                    '--no-first-run', '--disable-background-networking',
                    '--disable-component-update', '--disable-sync',
                    f'--user-data-dir={profile}', f'--screenshot={shot}',
                    '--window-size=1200,900', (report / 'index.html').as_uri()],
                   capture_output=True, timeout=120, check=False)
    assert shot.is_file() and shot.stat().st_size > 20_000
    from PIL import Image

    with Image.open(shot) as image:
        assert image.size == (1200, 900)
        colors = image.convert('RGB').getcolors(maxcolors=1 << 20)
    assert colors is None or len(colors) > 50   # text and plots, not a blank page


# ---------------------------------------------------------------- Ray


def test_ray_engine_gives_the_same_verdicts_as_the_local_engine(fleet):
    pytest.importorskip('ray', reason="the fleet extra is not installed (pip install -e "
                        "'.[fleet]')")
    problem = netns_problem()
    if problem is not None:
        pytest.skip(f'a local Ray instance must run in a loopback-only namespace: {problem}')
    tmp = fleet['tmp']
    log = tmp / 'ray.log'
    out = tmp / 'ray.json'
    proc = run_mati_in_netns('fleet', fleet['bags'], '--config', fleet['config'], '--engine',
                             'ray', '--jobs', '2', '--json', out, env=_env(tmp, log))
    assert proc.returncode == fleet['proc'].returncode == 2, proc.stderr[-2000:]
    assert 'Traceback' not in proc.stderr
    local, ray = _docs(fleet['out'] / 'fleet.json'), _docs(out)
    assert set(ray) == set(local)
    for name, doc in local.items():
        assert ray[name]['error'] == doc['error'], name
        assert ray[name]['loops'] == doc['loops'], name
        assert ray[name]['verdict'] == doc['verdict'], name
    counts = _counts(log)
    (driver,) = set(counts['plan_loop'])
    assert set(counts['load_or_certify']) == {driver} and len(counts['plan_loop']) == 1
    assert len(counts['check_bag']) == len(local) and driver not in set(counts['check_bag'])
    assert proc.stdout.split('JSON written')[0] == fleet['proc'].stdout.split('JSON written')[0]


# ---------------------------------------------------------------- in-process checks


def test_exit_codes_without_bad_bags(tmp_path, capsys):
    config = write_config(tmp_path / 'loops.yaml', mati_s=0.3)
    clean = write_bag(tmp_path / 'ok' / 'a.mcap', [REGULAR] * 30)
    write_bag(tmp_path / 'ok' / 'b.mcap', [REGULAR] * 30)
    gap = write_bag(tmp_path / 'gap.mcap', [REGULAR] * 5 + [GAP] + [REGULAR] * 5)
    assert main(['fleet', str(clean.parent), '--config', str(config), '--jobs', '1']) == 0
    out = capsys.readouterr().out
    assert 'verdict: no violation of the MATI; 2 of 2 bag(s) checked' in out
    assert main(['fleet', str(clean.parent), str(gap), '--config', str(config)]) == 1
    out = capsys.readouterr().out
    assert out.splitlines()[1].startswith(str(gap))   # the worst bag first


def test_bad_options_are_one_line_exit_2(tmp_path, capsys):
    config = write_config(tmp_path / 'loops.yaml', mati_s=0.3)
    bag = write_bag(tmp_path / 'a.mcap', [REGULAR] * 5)
    with pytest.raises(SystemExit) as stop:
        main(['fleet', str(bag), '--config', str(config), '--jobs', '0'])
    assert stop.value.code == 2 and 'expected an integer >= 1' in capsys.readouterr().err
    for extra, message in ((['--address', 'auto'], '--address is for --engine ray'),
                           (['--json', str(tmp_path)], 'is a directory'),
                           (['--report', str(bag)], 'is not a directory')):
        assert main(['fleet', str(bag), '--config', str(config), *extra]) == 2
        err = capsys.readouterr().err
        assert message in err and len(err.strip().splitlines()) == 1 and 'Traceback' not in err
    assert main(['fleet', str(tmp_path / 'missing'), '--config', str(config)]) == 2
    assert 'no such file or directory' in capsys.readouterr().err


def test_histogram_bins_from_one_hold_exactly_the_violations(tmp_path):
    from mati_monitor.fleet import FleetBag, FleetContext, check_bag
    from mati_monitor.fleet._task import HIST_STEP
    from mati_monitor.loops import load_loops
    from mati_monitor.plan import plan_loop
    from mati_monitor.replay import replay_bags

    mati_ns = 300 * MS
    steps = [REGULAR] * 5 + [mati_ns, mati_ns + 1, REGULAR, 3 * mati_ns, 1] + [REGULAR] * 3
    bag = write_bag(tmp_path / 'a.mcap', steps)
    loops = load_loops(write_config(tmp_path / 'loops.yaml', mati_s=mati_ns / NS_PER_S))
    context = FleetContext(loops=loops, plans=tuple(plan_loop(loop) for loop in loops),
                           report=True)
    outcome = check_bag(0, FleetBag(str(bag), (str(bag),)), context)
    assert outcome.error is None
    first_above = round(1 / HIST_STEP)   # bins are (k step, (k + 1) step]
    violations = len(outcome.loops[0]['violations'])
    assert violations == 2 and sum(outcome.histogram[first_above:]) == violations
    (replayed,) = replay_bags([bag], loops, plans=context.plans)
    steps_seen = np.diff(replayed.timeline_ns)
    assert sum(outcome.histogram) == int((steps_seen > 0).sum()) >= len(steps) - 1
    (trace,) = outcome.traces
    assert float(trace.high.max()) == pytest.approx(3 * mati_ns / NS_PER_S)


def test_discovery_rules(tmp_path):
    write_bag(tmp_path / 'b.mcap', [REGULAR] * 3)
    write_bag(tmp_path / 'a' / 'x.mcap', [REGULAR] * 3)
    write_bag(tmp_path / 'a' / 'p_all_10.mcap', [REGULAR] * 3)
    write_bag(tmp_path / 'a' / 'p_all_2.mcap', [REGULAR] * 3)
    write_bag(tmp_path / 'db' / 'db_0.mcap', [REGULAR] * 3)
    (tmp_path / 'db' / 'metadata.yaml').write_text('rosbag2_bagfile_information: {}\n')
    (tmp_path / '.hidden').mkdir()
    write_bag(tmp_path / '.hidden' / 'h.mcap', [REGULAR] * 3)
    (tmp_path / 'c.mcap.part').write_bytes(b'')
    found = discover_bags([tmp_path, tmp_path / 'b.mcap'])
    names = [bag.name for bag in found]
    assert names == [str(tmp_path / 'b.mcap'), str(tmp_path / 'a' / 'x.mcap'),
                     str(tmp_path / 'a' / 'p_all_*.mcap'), str(tmp_path / 'db')]
    series = found[2]
    assert series.files == (str(tmp_path / 'a' / 'p_all_2.mcap'),
                            str(tmp_path / 'a' / 'p_all_10.mcap'))
    assert found[3].files == (str(tmp_path / 'db'),)
    (tmp_path / 'empty').mkdir()
    with pytest.raises(BagError, match='no .mcap, .db3 or .bag file or rosbag2 directory'):
        discover_bags([tmp_path / 'empty'])


def test_interrupted_write_leaves_no_file(tmp_path):
    tmp_path = tmp_path / 'out'     # a directory of its own (the fixture's cache is beside it)
    tmp_path.mkdir()
    target = tmp_path / 'out.json'

    def write(stream):
        stream.write('{"bags": [')
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        write_atomic(target, write, '--json')
    assert list(tmp_path.iterdir()) == []
    target.write_text('old')
    with pytest.raises(KeyboardInterrupt):
        write_atomic(target, write, '--json')
    assert target.read_text() == 'old' and list(tmp_path.iterdir()) == [target]


def test_generated_header_bytes_are_what_rclpy_serializes():
    from builtin_interfaces.msg import Time
    from rclpy.serialization import serialize_message
    from std_msgs.msg import Header

    stamp = 1_765_000_000 * NS_PER_S + 123_456_789
    expected = serialize_message(Header(stamp=Time(sec=1_765_000_000, nanosec=123_456_789),
                                        frame_id='base_link'))
    assert header_cdr(stamp) == expected


def _children(pid: int) -> list[int]:
    try:
        return [int(child) for child in
                Path(f'/proc/{pid}/task/{pid}/children').read_text().split()]
    except OSError:
        return []


def test_sigterm_during_a_run_leaves_no_output_file(tmp_path):
    bags = tmp_path / 'bags'
    first = write_bag(bags / 'b0.mcap', [REGULAR] * 20_000)
    for number in range(1, 40):
        shutil.copy(first, bags / f'b{number}.mcap')
    config = write_config(tmp_path / 'loops.yaml', mati_s=0.3)
    out = tmp_path / 'out'
    out.mkdir()
    proc = subprocess.Popen(mati_argv('fleet', bags, '--config', config, '--jobs', '1',
                                      '--json', out / 'fleet.json', '--junit',
                                      out / 'junit.xml'),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, 'MATI_CACHE_DIR': str(tmp_path / 'cache')})
    # SIGTERM once the pool exists (the driver's handler is installed before it starts).
    deadline = time.monotonic() + 60
    while not _children(proc.pid) and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(0.5)
    assert proc.poll() is None, 'the run ended before the signal: make it longer'
    proc.terminate()
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 143, err
    assert 'terminated' in err and 'Traceback' not in err
    assert list(out.iterdir()) == []


if __name__ == '__main__':
    sys.exit(pytest.main([__file__, '-q']))
