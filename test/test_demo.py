"""``mati demo``: the schedule, the table, and short runs of the whole loop over ROS 2.

The ROS runs start ``mati demo`` as a subprocess (loopback discovery, a test-unique
ROS_DOMAIN_ID and certificate cache) and check its summary against the files it wrote: the
network's schedule is the ground truth the monitor's verdicts must match.
"""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import CONFIG

from mati_monitor.bag import VIOLATION_METADATA, open_bag
from mati_monitor.certify._model import load_model
from mati_monitor.certify.discrete._problem import constant_interval_limit
from mati_monitor.demo._analysis import LoopView
from mati_monitor.demo._schedule import BAND_NS, ScheduleSettings, TransmissionSchedule
from mati_monitor.demo._supervise import _prepare_out, format_table
from mati_monitor.errors import ConfigError
from ros_harness import next_domain_id, node_env

MATI_NS = 281_705_899          # about Example 2's, TOD, delta 0.1 (Table 1: 0.2817 s)
PNG_MAGIC = b'\x89PNG\r\n\x1a\n'


# ---------------------------------------------------------------------- no ROS

def _schedule(seed=1, end_s=18.5, count=400, mati_ns=MATI_NS):
    settings = ScheduleSettings(mati_ns=mati_ns, seed=seed,
                                excursion_end_ns=round(end_s * 1e9))
    intervals = np.array(TransmissionSchedule(settings).intervals(count))
    return settings, intervals, np.concatenate([[0], np.cumsum(intervals)[:-1]])


def test_schedule_is_seeded_and_avoids_the_band():
    _, first, starts = _schedule(seed=1)
    _, again, _ = _schedule(seed=1)
    _, other, _ = _schedule(seed=2)
    assert np.array_equal(first, again) and not np.array_equal(first, other)
    assert np.all(np.abs(first - MATI_NS) > BAND_NS)
    over = first > MATI_NS
    assert 3 <= np.count_nonzero(over) <= 30
    # Safe intervals in 0.3..0.9 MATI, excursions in 1.1..1.5 MATI (rounded to the ns).
    assert np.all((first[~over] >= 0.3 * MATI_NS - 1) & (first[~over] <= 0.9 * MATI_NS + 1))
    assert np.all((first[over] >= 1.1 * MATI_NS - 1) & (first[over] <= 1.5 * MATI_NS + 1))
    # Excursions only inside the window: from the warm-up on, ending by its end.
    assert np.all(starts[over] >= 1e9) and np.all(starts[over] + first[over] <= 18.5e9)


def test_schedule_without_a_window_has_no_excursion():
    _, intervals, _ = _schedule(end_s=0.5, count=300)
    assert np.all(intervals < MATI_NS - BAND_NS)


@pytest.mark.parametrize('kwargs', [{'safe_ratio': (0.3, 0.995)},
                                    {'excursion_ratio': (1.005, 1.5)},
                                    {'excursion_probability': 1.5}])
def test_schedule_rejects_ranges_in_the_band(kwargs):
    with pytest.raises(ConfigError):
        ScheduleSettings(mati_ns=MATI_NS, **kwargs)


def test_table_shows_the_status():
    view = LoopView('ERROR', 'ERROR: interval 0.4 s > MATI 0.2817 s at 12.0 s',
                    {'mati_s': '0.2817', 'last_interval_s': '0.4', 'max_interval_s': '0.41',
                     'p99_interval_s': 'nan', 'transmissions': '57', 'warnings': '3',
                     'violations': '2'}, 0, 0.0)
    head, row, message = format_table(view, 'example2', 9.64, 20.0)
    assert head.split()[:3] == ['loop', 'level', 'MATI']
    assert row.split() == ['example2', 'ERROR', '0.2817', '0.4000', '0.4100', '-', '57', '3',
                           '2', '9.6/20']
    assert message.strip().startswith('ERROR: interval 0.4 s')
    assert format_table(None, 'example2', None, 20.0)[1].split()[1] == '-'


def test_analysis_counts_intervals_and_late_deliveries(tmp_path):
    from types import SimpleNamespace

    from mati_monitor.demo._analysis import analyse

    out = _prepare_out(tmp_path / 'demo')
    t0, ms = 1_000_000_000_000, 1_000_000
    # Intervals 200, 350 (> MATI), 250 (but published 40 ms late: after the deadline), 100,
    # 300 (> MATI, deadline after the monitor's last status: not yet judged).
    stamps = [t0, t0 + 200 * ms, t0 + 550 * ms, t0 + 800 * ms, t0 + 900 * ms, t0 + 1200 * ms]
    late = [ms, ms, ms, 40 * ms, ms, ms]
    rows = ['index,stamp_ns,node,interval_ns,phase,value,error,sample_age_ns,late_ns']
    rows += [f'{i},{t},{i % 2},,main,0.5,0.1,0,{d}' for i, (t, d) in
             enumerate(zip(stamps, late, strict=True))]
    (out / 'schedule.csv').write_text('\n'.join(rows) + '\n')
    (out / 'plant.csv').write_text('stamp_ns,x1,x2,u1,kick\n'
                                   f'{t0},1,-0.5,0,0\n{t0 + 500 * ms},0.6,-0.2,0.1,0\n')
    plan = SimpleNamespace(mati_ns=MATI_NS, mati_s=MATI_NS / 1e9, delta=0.1, k=0.89,
                           method='hertneck2021 k=0.89',
                           baseline_mati_s=0.1399, verified='exact', protocol_name='TOD',
                           config=SimpleNamespace(warn_ratio=0.8))
    final = LoopView('WARN', 'WARN', {'mati_s': repr(MATI_NS / 1e9), 'violations': '2',
                                      'transmissions': '4'}, t0 + 1100 * ms, 0.0)
    args = SimpleNamespace(protocol='TOD', seed=1, duration=8.0)
    result = analyse(out, plan, final, {'monitor': 0}, None, False, args)
    assert result.produced_violations == 1 and result.produced_violation_starts_ns == (
        t0 + 200 * ms,)
    assert result.late_deliveries == 1 and result.late_delivery_starts_ns == (t0 + 550 * ms,)
    assert result.expected_violations == 2 and result.match
    # Measuring starts at the first transmission (issue 18), as the monitor does: the
    # five stamped up to the last status, their four intervals closed by then (the status
    # counted 4 transmissions: the fifth's interval is not yet released).
    assert result.compared_transmissions == 5 and result.compared_intervals == 3
    assert result.interval_max_s == pytest.approx(0.35)
    assert result.max_abs_x == pytest.approx(np.hypot(1.0, 0.5))
    assert json.loads((out / 'summary.json').read_text())['expected_violations'] == 2
    assert (out / 'demo.png').read_bytes()[:8] == PNG_MAGIC


def test_out_dir_must_be_empty_or_an_earlier_demo(tmp_path):
    foreign = tmp_path / 'foreign'
    foreign.mkdir()
    (foreign / 'notes.txt').write_text('mine')
    with pytest.raises(ConfigError, match='not empty'):
        _prepare_out(foreign)
    assert (foreign / 'notes.txt').read_text() == 'mine'
    out = _prepare_out(tmp_path / 'demo')
    (out / 'demo.png').write_bytes(b'old')
    (out / 'evidence' / 'example2').mkdir()
    (out / 'evidence' / 'example2' / 'a.mcap').write_bytes(b'old')
    (out / 'keep.txt').write_text('user file')
    _prepare_out(out)
    assert not (out / 'demo.png').exists()
    assert not (out / 'evidence' / 'example2' / 'a.mcap').exists()
    assert (out / 'keep.txt').exists()


def test_loopback_env_drops_off_host_settings(monkeypatch):
    from mati_monitor.demo._supervise import _loopback_env

    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'SUBNET')
    monkeypatch.setenv('ROS_STATIC_PEERS', '192.0.2.7')
    monkeypatch.setenv('ROS_DISCOVERY_SERVER', '192.0.2.8:11811')
    assert _loopback_env() == ['ROS_STATIC_PEERS', 'ROS_DISCOVERY_SERVER']
    assert os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'
    assert 'ROS_STATIC_PEERS' not in os.environ and 'ROS_DISCOVERY_SERVER' not in os.environ


def test_help_does_not_import_rclpy():
    code = ('import sys; from mati_monitor.cli.main import build_parser; build_parser(); '
            "print('rclpy' in sys.modules)")
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         check=True, timeout=60)
    assert out.stdout.strip() == 'False'


def test_bad_duration_is_a_usage_error():
    out = subprocess.run([sys.executable, '-m', 'mati_monitor.cli', 'demo', '--duration', '1'],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2
    assert '--duration' in out.stderr and out.stderr.count('\n') == 1


# ---------------------------------------------------------------------- ROS runs

def _demo(tmp_path, *options):
    out = tmp_path / 'demo'
    env = node_env(next_domain_id(), tmp_path / 'cache')
    command = [sys.executable, '-m', 'mati_monitor.cli', 'demo', '--out', str(out),
               '--domain-id', env['ROS_DOMAIN_ID'], *options]
    return out, env, command


def _own_processes(cache_dir: Path) -> list[int]:
    """Live processes whose environment carries this test's certificate cache."""
    marker = f'MATI_CACHE_DIR={cache_dir}'.encode()
    found = []
    for entry in Path('/proc').iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            if marker in (entry / 'environ').read_bytes().split(b'\0'):
                found.append(int(entry.name))
        except OSError:
            continue
    return found


def _schedule_csv(path: Path):
    rows = path.read_text().splitlines()[1:]
    stamps = np.array([int(r.split(',')[1]) for r in rows], dtype=np.int64)
    phases = [r.split(',')[4] for r in rows]
    return stamps, phases


def _check_run(out: Path, summary: dict, mati_ns: int) -> None:
    """What every run must show: the verdicts match the schedule, evidence and plot exist."""
    assert summary['mati_ns'] == mati_ns
    # /mati_status shows the MATI rounded down to its 6 decimals: never above the certified one.
    assert 0 <= summary['mati_s'] - summary['monitor_mati_s'] < 1e-6
    stamps, phases = _schedule_csv(out / 'schedule.csv')
    intervals = np.diff(stamps)
    assert len(stamps) == summary['produced_transmissions']
    assert not np.any(np.abs(intervals - mati_ns) <= BAND_NS)
    # Excursions only in the main phase: none at the start nor at the end of the run.
    over = np.flatnonzero(intervals > mati_ns)
    assert all(phases[i] == 'main' for i in over)
    assert summary['produced_violations'] >= 1
    if not summary['interrupted']:  # the tail has no excursion: every one was compared
        assert summary['produced_violations'] == len(over)
    # Reported = produced (+ transmissions a busy machine published after their deadline,
    # which are silences > MATI in real time; normally none).
    assert summary['monitor_violations'] == summary['expected_violations'] == \
        summary['produced_violations'] + summary['late_deliveries']
    assert summary['late_deliveries'] <= 1
    assert summary['match'] is True
    assert summary['near_mati_intervals'] == 0
    # The monitor saw every transmission (one may be in flight at its last status).
    assert 0 <= summary['compared_transmissions'] - summary['monitor_transmissions'] <= 1
    # Measured durations are shown rounded up to the status's 6 decimals.
    assert 0 <= summary['monitor_max_interval_s'] - summary['interval_max_s'] < 1e-6 + 1e-12
    # Evidence: MCAP files whose violation records name exactly the produced gaps.
    files = [Path(p) for p in summary['evidence_files']]
    assert files and all(p.is_file() and p.suffix == '.mcap' for p in files)
    starts = []
    for path in files:
        with open_bag(path) as bag:
            assert '/ncs/x1' in bag.topics and '/mati_status' in bag.topics
            starts += [int(r['prev_stamp_ns']) for _, r in bag.metadata(VIOLATION_METADATA)]
    assert sorted(starts) == sorted(summary['produced_violation_starts_ns']
                                    + summary['late_delivery_starts_ns'])
    assert summary['evidence_match'] is True and summary['evidence_unexplained'] == 0
    assert summary['evidence_error'] is None
    # The closed loop stays bounded: the state never grows past twice its initial size
    # (the impulsive disturbances reset it to that size).
    assert summary['max_abs_x'] < 2.0 * summary['initial_abs_x']
    assert summary['initial_abs_x'] == pytest.approx(np.hypot(1.0, 0.5), rel=1e-6)
    png = out / 'demo.png'
    assert png.read_bytes()[:8] == PNG_MAGIC and png.stat().st_size > 20_000
    assert summary['exit_codes'] == {'monitor': 0, 'network': 0, 'controller': 0, 'plant': 0}


@pytest.mark.ros
def test_demo_tod_run_matches_the_schedule(tmp_path):
    out, env, command = _demo(tmp_path, '--duration', '8', '--seed', '1')
    # No wall-clock assertion (a loaded machine is slower, not wrong): the timeout only
    # guards against a hang.
    run = subprocess.run(command, env=env, capture_output=True, text=True, timeout=180)
    assert run.returncode == 0, run.stdout + run.stderr
    text = run.stdout
    # TOD's discrete certificate (S-procedure, issue 18) is the larger one: 0.5046 s
    # against the paper's 0.2817 s; the demo draws its schedule around it.
    assert 'certified MATI (example2_tod.yaml): 0.5046 s (discrete, h_min 0.01618 s' in text
    # Not a terminal: plain progress lines, not a redrawn table.
    progress = [line for line in text.splitlines() if line.startswith('[')]
    assert 2 <= len(progress) <= 8 and '\x1b[' not in text
    assert '=== mati demo summary ===' in text and 'MATCH' in text
    summary = json.loads((out / 'summary.json').read_text())
    assert summary['protocol'] == 'TOD' and summary['interrupted'] is False
    assert summary['method'] == 'discrete'
    assert summary['mati_s'] == pytest.approx(0.5046, abs=1e-4)
    _check_run(out, summary, summary['mati_ns'])
    assert f"{summary['monitor_violations']} reported: MATCH" in text
    assert _own_processes(tmp_path / 'cache') == []


@pytest.mark.ros
def test_demo_rr_stops_cleanly_on_ctrl_c(tmp_path):
    out, env, command = _demo(tmp_path, '--duration', '60', '--protocol', 'rr', '--seed', '1')
    proc = subprocess.Popen(command, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        # Interrupt once the monitor has reported a violation (plain lines every 2 s).
        for line in proc.stdout:
            if line.startswith('[') and ' 0 violations' not in line:
                break
        time.sleep(0.3)
        proc.send_signal(signal.SIGINT)
        rest, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, rest + err
    assert '=== mati demo summary ===' in rest and 'interrupted by Ctrl-C' in rest
    summary = json.loads((out / 'summary.json').read_text())
    assert summary['protocol'] == 'RR' and summary['interrupted'] is True
    # For round robin the exact discretisation (issue 11) certifies more than the paper's
    # method (0.1996 s): the demo monitors against it, below the loop's constant-interval
    # limit (a certificate above it would be wrong).
    assert summary['method'] == 'discrete'
    limit = constant_interval_limit(load_model(CONFIG / 'example2_rr.yaml'))
    assert 0.1996 < summary['mati_s'] < limit
    assert summary['monitor_order_errors'] == 0
    _check_run(out, summary, summary['mati_ns'])
    assert _own_processes(tmp_path / 'cache') == []
