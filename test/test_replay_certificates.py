"""One verdict from every certificate (issue 18, NOTES 1.8), through ``mati replay``.

Example 2 under round robin (``config/loops_demo_rr.yaml``): the monitor holds the discrete
certificates (each with its h_min) and the paper's (no h_min). Bags of PointStamped messages
alternating the two nodes, with planned stamps, so every figure is known:

- 1000 messages 10 ms apart: below the first discrete h_min (16.2 ms), above the second
  (1.01 ms): covered, OK, exit 0, ``covered_by`` names the covering certificates; 0.5 ms
  apart: covered by the paper's certificate alone;
- stretches of 0.5 ms and of 0.9 s intervals: each stretch is covered by some certificate,
  but no certificate covers a segment that holds both: violations, exit 1;
- a first interval of 0.95 s (above every certificate's MATI), then 50 ms: the violation is
  found although the second topic had not spoken before it (issue 18 item 4).
"""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from geometry_msgs.msg import PointStamped
from rclpy.serialization import serialize_message

from mati_monitor.bag import BagWriter
from mati_monitor.cli.main import main
from mati_monitor.units import NS_PER_S

CONFIG = Path(__file__).resolve().parents[1] / 'config'

MS = 1_000_000
BASE = 1_765_000_000 * NS_PER_S
TOPICS = ('/ncs/x1', '/ncs/x2')


@pytest.fixture(scope='module')
def rr_config(tmp_path_factory):
    """The shipped RR loop config, certified once for the module (a shared cache)."""
    root = tmp_path_factory.mktemp('rr')
    for name in ('loops_demo_rr.yaml', 'example2_rr.yaml'):
        shutil.copy(CONFIG / name, root / name)
    return root


@pytest.fixture
def replay(rr_config, monkeypatch, capsys):
    monkeypatch.setenv('MATI_CACHE_DIR', str(rr_config / 'cache'))

    def run(bag):
        code = main(['replay', str(bag), '--config', str(rr_config / 'loops_demo_rr.yaml'),
                     '--json'])
        out, err = capsys.readouterr()
        return code, json.loads(out), err
    return run


def _bag(path, steps_ns):
    stamps = BASE + np.concatenate(([0], np.cumsum(np.array(steps_ns, dtype=np.int64))))
    with BagWriter(path, fsync=False) as writer:
        for number, stamp in enumerate(stamps.tolist()):
            msg = PointStamped()
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp, NS_PER_S)
            writer.add_message(TOPICS[number % 2], 'geometry_msgs/msg/PointStamped',
                               serialize_message(msg), stamp + MS, stamp)
    return path


def test_a_safe_100_hz_loop_is_covered(tmp_path, replay):
    # Issue 18 item 1: the box of h_min 16.2 ms does not cover 10 ms; the one of h_min 1/1024
    # of the limit (1.01 ms) does, and so does the paper's (no h_min): covered, OK.
    code, doc, _ = replay(_bag(tmp_path / 'rr100.mcap', [10 * MS] * 999))
    (loop,) = doc['loops']
    assert code == 0 and doc['verdict']['ok'], doc['verdict']
    assert loop['violations'] == [] and loop['short_intervals'] == 0
    certs = loop['certificates']
    for cert in certs:
        assert set(cert) >= {'method', 'mati_s', 'h_min_s', 'mad_s', 'protocol', 'merges',
                             'covered', 'left_at_stamp'}
        assert cert['protocol'] == 'RR'
    wide, fine, paper = certs
    assert wide['h_min_s'] > 0.010 > fine['h_min_s'] > 0.001 and paper['h_min_s'] is None
    assert not wide['covered'] and wide['left_at_stamp'] == (BASE + 10 * MS) / NS_PER_S
    assert fine['covered'] and paper['covered'] and paper['merges'] and not fine['merges']
    assert wide['mati_s'] > fine['mati_s'] > paper['mati_s']
    # covered_by names them best first; the verdict line names the best.
    assert loop['covered_by'] == [fine['label'], paper['label']]
    assert fine['label'].startswith('discrete h_min=0.00101') and 'tau=0.878' in fine['label']
    assert doc['verdict']['line'].endswith(f'covered: example2 by {fine["label"]}')


def test_a_faster_loop_is_covered_by_the_paper_certificate(tmp_path, replay):
    # 0.5 ms intervals: below every discrete h_min, inside the paper's certificate.
    code, doc, _ = replay(_bag(tmp_path / 'fast.mcap', [MS // 2] * 999))
    (loop,) = doc['loops']
    assert code == 0 and loop['violations'] == []
    assert len(loop['covered_by']) == 1 and loop['covered_by'][0].startswith('paper tau=')


def test_stretches_no_single_certificate_covers_are_violations(tmp_path, replay):
    steps = []
    for _ in range(5):
        steps += [MS // 2] * 20 + [900 * MS] * 4
    code, doc, _ = replay(_bag(tmp_path / 'alt.mcap', steps))
    (loop,) = doc['loops']
    assert code == 1 and not doc['verdict']['ok']
    kinds = [item['kind'] for item in loop['violations']]
    # The first 0.9 s after the fast stretch leaves the paper's certificate (its MATI is
    # below 0.9 s), the first 0.5 ms after the slow stretch every discrete one (h_min).
    assert kinds == ['interval'] + ['short', 'interval'] * 4
    paper_mati = next(cert['mati_s'] for cert in loop['certificates']
                      if cert['method'] == 'hertneck2021')
    assert loop['violations'][0]['interval_ns'] == 900 * MS
    assert loop['violations'][0]['mati_s'] == paper_mati
    short = loop['violations'][1]
    assert short['interval_ns'] == MS // 2 and short['limit_s'] > 0.0005
    assert loop['short_intervals'] == 4


def test_a_silence_right_after_the_first_message_is_found(tmp_path, replay):
    code, doc, _ = replay(_bag(tmp_path / 'first.mcap', [950 * MS] + [50 * MS] * 1998))
    (loop,) = doc['loops']
    assert code == 1
    assert all(cert['mati_s'] < 0.95 for cert in loop['certificates'])
    assert loop['transmissions'] == 2000 and loop['max_interval_s'] == 0.95
    (item,) = loop['violations']
    assert item['kind'] == 'interval' and item['interval_ns'] == 950 * MS
    assert item['stamp_ns'] == BASE + 950 * MS and item['prev_stamp_ns'] == BASE
