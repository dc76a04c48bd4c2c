"""``mati replay`` (issues 10, 12, 13): the end of the bag, live records, the verdict line and
exit codes, delays, persistence, ``--loop`` and absent loops, damaged rosbag2 metadata.

Bags are written as in :mod:`test_replay` (real CDR bytes, planned stamps), so every figure
is known exactly.
"""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from test_replay import (
    BASE,
    LATENCY,
    MATI,
    MS,
    TOPICS,
    TYPES,
    _cdr,
    _config,
    _json,
    _plan,
    _replay,
    _write,
)

from mati_monitor.bag import BagWriter, EventRecorder
from mati_monitor.cli.main import build_parser, main
from mati_monitor.monitor import Violation
from mati_monitor.units import NS_PER_S, format_down

REPO = Path(__file__).resolve().parent.parent


def _with_status(path, messages, status_until_ns, log_of=None):
    """The loop's messages plus a /mati_status-like topic every 100 ms up to
    ``status_until_ns``: a recording that goes on after the loop fell silent."""
    rows = [(stamp + LATENCY if log_of is None else log_of[n], topic, stamp)
            for n, (topic, stamp) in enumerate(messages)]
    status = messages[0][1]
    while status <= status_until_ns:
        rows.append((status, '/status', status))
        status += 100 * MS
    rows.sort()
    with BagWriter(path, fsync=False) as writer:
        for log, topic, stamp in rows:
            kind = TYPES.get(topic, 'std_msgs/msg/Header')
            writer.add_message(topic, kind, _cdr(topic, stamp), log, stamp)
    return path


# ---------------------------------------------------------------- the end of the bag (A)

def test_a_bag_ending_in_silence_is_a_violation_as_in_the_node(tmp_path, capsys):
    messages = _plan([30 * MS] * 20)
    last = messages[-1][1]
    # The recording goes on 0.5 s after the loop's last message (5 MATI).
    bag = _with_status(tmp_path / 'silent.mcap', messages, last + 500 * MS)
    config = _config(tmp_path)
    code, doc, err = _json(capsys, bag, '--config', config)
    assert code == 1 and err == ''
    loop = doc['loops'][0]
    (item,) = loop['violations']
    end = last + 500 * MS
    assert item == {'stamp_s': (last + MATI) / NS_PER_S, 'interval_s': (end - last) / NS_PER_S,
                    'topic': None, 'kind': 'silence', 'stamp_ns': last + MATI,
                    'interval_ns': end - last, 'prev_stamp_ns': last,
                    'prev_topic': messages[-1][0], 'mati_s': MATI / NS_PER_S, 'limit_s': None}
    assert loop['end_of_bag'] == 'silence' and loop['end_of_bag_s'] == end / NS_PER_S
    assert doc['verdict']['exit_code'] == 1 and not doc['verdict']['ok']
    code, out, _ = _replay(capsys, bag, '--config', config)
    assert code == 1 and '(silence to the end of the bag)' in out and '>=0.5 ' in out
    assert out.splitlines()[-1] == 'verdict: VIOLATED: 1 violation(s) of the MATI in 1 of 1 ' \
                                   'loop(s)'
    # --end-of-bag ignore: the final silence is not checked.
    code, out, _ = _replay(capsys, bag, '--config', config, '--end-of-bag', 'ignore')
    assert code == 0 and out.splitlines()[-1] == 'verdict: OK: no violation of the MATI in 1 ' \
                                                 'loop(s)'
    # A recording that ends within the MATI of the last message has no final silence.
    short = _with_status(tmp_path / 'short.mcap', messages, last + MATI)
    assert main(['replay', str(short), '--config', str(config)]) == 0
    result = _cli(bag, '--config', config, '--end-of-bag', 'never')
    assert result.returncode == 2 and result.stderr.count('\n') == 1
    assert "invalid choice: 'never'" in result.stderr


def test_evidence_of_a_silence_is_confirmed_and_a_difference_explained(tmp_path, capsys):
    # The node's evidence file of a final silence: its record, the messages before it and
    # the node's /mati_status after it (the recorder keeps writing for post_trigger).
    recorder = EventRecorder('lp', tmp_path / 'logs', pre_trigger_ns=500 * MS,
                             post_trigger_ns=400 * MS, status_topic='/mati_status')
    messages = _plan([30 * MS] * 30)
    for topic, stamp in messages:
        recorder.add(topic, TYPES[topic], _cdr(topic, stamp), stamp + LATENCY, stamp)
    prev_topic, last = messages[-1]
    deadline = last + MATI + 1
    silence = Violation('silence', 'lp', last + MATI, last, deadline - last, MATI, None,
                        prev_topic)
    recorder.trigger(silence.as_dict(), deadline)
    for number in range(6):
        when = deadline + number * 100 * MS
        recorder.add_status(b'\x00\x01\x00\x00' + bytes(8), when)
        recorder.poll(when)
    (evidence,) = recorder.close()
    config = _config(tmp_path)
    code, doc, _ = _json(capsys, evidence, '--config', config)
    loop = doc['loops'][0]
    assert code == 1 and [item['kind'] for item in loop['violations']] == ['silence']
    assert loop['live'] == {'recorded': 1, 'confirmed': 1, 'before_bag': 0, 'end_ignored': 0,
                            'unexplained': 0, 'replay_only': 0, 'agrees': True}
    code, out, _ = _replay(capsys, evidence, '--config', config)
    assert 'the bags record 1 violation(s) reported live, all found by replay' in out
    # Not checking the end: the record is not confirmed, and the verdict line says why (the
    # old report printed "violations 0: OK" and exited 0 here).
    code, out, _ = _replay(capsys, evidence, '--config', config, '--end-of-bag', 'ignore')
    assert code == 1
    assert out.splitlines()[-1] == (
        'verdict: NOT OK: no violation of the MATI found in 1 loop(s); loop lp: the bags '
        'record 1 violation(s) reported live: 0 found by replay, 1 final silence(s) not '
        'checked with --end-of-bag ignore')


def test_a_live_record_before_the_bag_is_explained(tmp_path, capsys):
    # A record whose gap starts before the bag's first message (a pre-trigger window that
    # did not reach back): replay cannot check it and says so.
    path = tmp_path / 'cut.mcap'
    messages = _plan([30 * MS] * 20)
    with BagWriter(path, fsync=False) as writer:
        for topic, stamp in messages:
            writer.add_message(topic, TYPES[topic], _cdr(topic, stamp), stamp + LATENCY, stamp)
        writer.add_metadata('mati_violation', {
            'loop': 'lp', 'kind': 'interval', 'interval_s': '0.2', 'mati_s': '0.1',
            'stamp_ns': str(BASE), 'prev_stamp_ns': str(BASE - 200 * MS), 'channel': TOPICS[0],
            'prev_channel': TOPICS[1]})
    code, out, _ = _replay(capsys, path, '--config', _config(tmp_path))
    assert code == 1
    assert out.splitlines()[-1].endswith(
        'loop lp: the bags record 1 violation(s) reported live: 0 found by replay, 1 '
        'start(s) before the first message in the bags')


# ---------------------------------------------------------------- verdict and exit codes (A)

def test_order_errors_are_on_the_verdict_line_and_not_ok(tmp_path, capsys):
    # Round robin [0, 1] (checked with a fixed MATI when rr_order is given): node 0 sends
    # twice in a row once. No interval exceeds the MATI.
    nodes = [0, 1, 0, 1, 0, 1, 1, 0, 1, 0, 1, 0]  # node 1 twice in a row: one order error
    bag = _write(tmp_path / 'rr.mcap', [(TOPICS[node], BASE + n * 30 * MS)
                                        for n, node in enumerate(nodes)])
    config = _config(tmp_path, extra='    rr_order: [0, 1]\n')
    code, out, _ = _replay(capsys, bag, '--config', config)
    assert code == 1
    assert out.splitlines()[-1] == ('verdict: NOT OK: no violation of the MATI found in 1 '
                                    'loop(s); assumptions broken: 1 RR order error(s)')
    code, doc, _ = _json(capsys, bag, '--config', config)
    assert doc['loops'][0]['order_errors'] == 1 and doc['loops'][0]['violations'] == []
    assert doc['verdict']['assumptions'] == {'order_errors': 1}


def test_the_exit_code_table_is_in_the_help():
    parser = build_parser()
    sub = next(action for action in parser._actions if action.dest == 'command')
    raw = sub.choices['replay'].format_help()
    assert 'exit codes:\n  0  OK: no violation of the MATI' in raw  # a table, as written
    text = ' '.join(raw.split())
    assert '1 NOT OK: a violation of the MATI (an interval, or a silence to the end of the ' \
           'bag); or an assumption of the certificate broken: an RR order or persistence ' \
           'error' in text
    assert '2 bad input:' in text
    assert '--end-of-bag {silence,ignore}' in text and '--loop NAME' in text
    doc = ' '.join((REPO / 'docs' / 'replay.md').read_text(encoding='utf-8').split())
    assert '| 1 | NOT OK:' in doc and '--end-of-bag' in doc  # moved there from the README


# ---------------------------------------------------------------- delays (B)

def test_header_stamps_lagging_the_log_time_by_5_ms(tmp_path, capsys):
    messages = _plan([30 * MS] * 50)
    bag = _write(tmp_path / 'late.mcap', messages,
                 log_of=[stamp + 5 * MS for _, stamp in messages])
    code, doc, _ = _json(capsys, bag, '--config', _config(tmp_path))
    loop = doc['loops'][0]
    assert code == 0
    assert abs(loop['max_delay_s'] - 0.005) < 1e-6
    assert abs(loop['p99_delay_s'] - 0.005) < 0.005 * 0.01 + 1e-6  # the sketch: 1 %
    assert all(abs(chan['max_delay_s'] - 0.005) < 1e-6 for chan in loop['channels'])
    code, out, _ = _replay(capsys, bag, '--config', _config(tmp_path))
    assert 'delay (log time - header stamp) max 0.005 s, p99 0.005' in out
    # With stamp: receive there is no delay to measure: null, not 0.
    _, doc, _ = _json(capsys, bag, '--config', _config(tmp_path, stamp='receive'))
    assert doc['loops'][0]['max_delay_s'] is None and doc['loops'][0]['p99_delay_s'] is None
    # max_delay_s in the loop config: a delay above it is a broken assumption.
    limited = _config(tmp_path, extra='    max_delay_s: 0.004\n', name='limited.yaml')
    code, doc, _ = _json(capsys, bag, '--config', limited)
    assert code == 1 and doc['loops'][0]['delay_warnings'] >= 1
    assert set(doc['verdict']['assumptions']) == {'delay_warnings'}


# ---------------------------------------------------------------- persistence (B)

@pytest.fixture(scope='module')
def persistent_config(tmp_path_factory):
    """Example 2 with protocol {persistent: 2}, certified once for the module."""
    root = tmp_path_factory.mktemp('persistent')
    text = (REPO / 'config' / 'example2_tod.yaml').read_text(encoding='utf-8')
    (root / 'model.yaml').write_text(
        text.replace('protocol: TOD', 'protocol: {persistent: 2}')
        .replace('delta: [2, 1, 0.5, 0.2, 0.1]', 'delta: [0.1]'), encoding='utf-8')
    config = root / 'loops.yaml'
    config.write_text('loops:\n  - name: lp\n    model: model.yaml\n    channels:\n'
                      f'      - {{topic: {TOPICS[0]}, node: 0}}\n'
                      f'      - {{topic: {TOPICS[1]}, node: 1}}\n', encoding='utf-8')
    return config


def test_a_node_that_skips_its_turn(persistent_config, tmp_path, capsys, monkeypatch):
    monkeypatch.setenv('MATI_CACHE_DIR', str(persistent_config.parent / 'cache'))
    # Nodes 0 1 0 1 0 0 0 1 0 1 ...: node 1 is silent for three transmissions once.
    nodes = [0, 1, 0, 1, 0, 0, 0, 1] + [0, 1] * 6
    messages = [(TOPICS[node], BASE + n * 30 * MS) for n, node in enumerate(nodes)]
    bag = _write(tmp_path / 'skip.mcap', messages)
    code, doc, _ = _json(capsys, bag, '--config', persistent_config)
    loop = doc['loops'][0]
    assert code == 1 and loop['violations'] == []
    assert loop['persistence_errors'] == 1 and loop['observed_N'] == 4
    assert loop['protocol_checked'] is True and loop['persistent_N'] == 2
    # The certified MATI for 4-persistence, from the plan's cache of N = 2 .. 5.
    assert 0 < loop['mati_observed_s'] < loop['mati_s']
    assert doc['verdict']['assumptions'] == {'persistence_errors': 1}
    code, out, _ = _replay(capsys, bag, '--config', persistent_config)
    assert code == 1
    shown = format_down(loop['mati_observed_s'], 6)  # printed rounded down
    assert float(shown) <= loop['mati_observed_s']
    assert f'schedule: observed_N 4 (certified MATI for it {shown} s); ' \
           'the certificate assumes persistence 2' in out
    assert '1 persistence error(s)' in out
    assert out.splitlines()[-1] == ('verdict: NOT OK: no violation of the MATI found in 1 '
                                    'loop(s); assumptions broken: 1 persistence error(s)')


# ---------------------------------------------------------------- --loop, absent loops (E)

def _two_loop_config(tmp_path):
    path = tmp_path / 'two.yaml'
    path.write_text('loops:\n'
                    '  - name: lp\n    mati: 0.1\n    channels:\n'
                    f'      - {{topic: {TOPICS[0]}, node: 0}}\n'
                    f'      - {{topic: {TOPICS[1]}, node: 1}}\n'
                    '  - name: other\n    mati: 0.1\n    channels:\n'
                    '      - {topic: /o/a, node: 0}\n', encoding='utf-8')
    return path


def test_loops_absent_from_the_bag_are_skipped_with_a_note(tmp_path, capsys):
    bag = _write(tmp_path / 'lp.mcap', _plan([30 * MS] * 10))
    config = _two_loop_config(tmp_path)
    code, out, err = _replay(capsys, bag, '--config', config)
    assert code == 0 and 'loop lp:' in out and 'loop other' not in out
    assert err == (f'mati replay: note: loop other skipped: none of its topics (/o/a) is in '
                   f'{bag}\n')
    code, doc, _ = _json(capsys, bag, '--config', config)
    assert [loop['name'] for loop in doc['loops']] == ['lp']
    assert doc['skipped'] == [f'loop other skipped: none of its topics (/o/a) is in {bag}']
    # --loop: only the named loops; one named but absent is an error.
    code, out, err = _replay(capsys, bag, '--config', config, '--loop', 'lp')
    assert code == 0 and err == ''
    code, out, err = _replay(capsys, bag, '--config', config, '--loop', 'other')
    assert code == 2 and out == '' and 'no topic /o/a of loop other' in err
    assert err.count('\n') == 1
    code, _, err = _replay(capsys, bag, '--config', config, '--loop', 'nope')
    assert code == 2 and err == (f'mati replay: error: {config}: no loop nope (the loops are '
                                 'lp, other)\n')
    # A loop with only some of its topics in the bag is an error, as before; and a bag with
    # no loop's topics is one.
    code, _, err = _replay(capsys, bag, '--config', _config(tmp_path, topics=(TOPICS[0], '/t/x3'),
                                                           name='part.yaml'))
    assert code == 2 and 'no topic /t/x3 of loop lp' in err
    other = _write(tmp_path / 'other.mcap', [('/o/b', BASE), ('/o/b', BASE + MS)])
    code, _, err = _replay(capsys, other, '--config', config)
    assert code == 2 and 'no topic of any loop of the config' in err


# ---------------------------------------------------------------- rosbag2 metadata (E)

def _cli(*args):
    return subprocess.run([sys.executable, '-m', 'mati_monitor.cli', 'replay',
                           *map(str, args)], capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize('metadata, expected', [
    ('', 'not a rosbag2 metadata file (it is empty); remove it to read the directory as its '
         '.mcap files'),
    ('rosbag2_bagfile_information: [\n  version: 9\n', 'YAML syntax error at line'),
    ('something: else\n', 'not a rosbag2 metadata file (it has no rosbag2_bagfile_information '
                          'mapping)'),
    ('rosbag2_bagfile_information:\n  relative_file_paths: 3\n',
     'relative_file_paths must be a list of file names'),
])
def test_a_damaged_rosbag2_metadata_file_is_one_line(tmp_path, metadata, expected):
    bag_dir = tmp_path / 'bag'
    bag_dir.mkdir()
    _write(bag_dir / 'bag_0.mcap', _plan([30 * MS] * 10))
    (bag_dir / 'metadata.yaml').write_text(metadata, encoding='utf-8')
    result = _cli(bag_dir, '--config', _config(tmp_path))
    assert result.returncode == 2 and result.stdout == ''
    assert result.stderr.count('\n') == 1 and 'Traceback' not in result.stderr
    assert 'NoneType' not in result.stderr and expected in result.stderr, result.stderr
    assert str(bag_dir / 'metadata.yaml') in result.stderr
    # Without the damaged file the directory is read as its .mcap files.
    (bag_dir / 'metadata.yaml').unlink()
    assert _cli(bag_dir, '--config', _config(tmp_path)).returncode == 0


def test_plot_path_is_in_the_json(tmp_path, capsys):
    bag = _write(tmp_path / 'run.mcap', _plan([30 * MS] * 10))
    target = tmp_path / 'out' / 'p.png'
    code, doc, _ = _json(capsys, bag, '--config', _config(tmp_path), '--plot', target)
    assert code == 0 and doc['plot'] == str(target.resolve()) and target.is_file()
    _, doc, _ = _json(capsys, bag, '--config', _config(tmp_path))
    assert doc['plot'] is None
    shutil.rmtree(tmp_path / 'out')
    assert json.dumps(doc, allow_nan=False)
