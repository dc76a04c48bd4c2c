"""``mati replay``: exact verdicts on generated bags, errors, output forms, node agreement.

Bags are written with :class:`~mati_monitor.bag.BagWriter` (or rosbags, for a rosbag2
directory) from real CDR bytes of ``rclpy.serialization.serialize_message`` (no rclpy.init),
with planned stamps, so that every interval, and with it every verdict, is known exactly.
"""

import json
import os
import subprocess
import sys
import time

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PointStamped
from rclpy.serialization import serialize_message
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as RosbagsWriter
from rosbags.typesys import Stores, get_typestore
from std_msgs.msg import Header, String

from mati_monitor.bag import VIOLATION_METADATA, BagWriter, EventRecorder
from mati_monitor.cli.main import main
from mati_monitor.loops import load_loops
from mati_monitor.monitor import Violation
from mati_monitor.replay import TABLE_VIOLATIONS, json_safe, replay_bags, report_json
from mati_monitor.units import NS_PER_S

MS = 1_000_000
BASE = 1_765_000_000 * NS_PER_S + 123_456_789
MATI = 100 * MS
WARN = 80 * MS
TOPICS = ('/t/x1', '/t/x2')
TYPES = {'/t/x1': 'std_msgs/msg/Header', '/t/x2': 'geometry_msgs/msg/PointStamped'}
LATENCY = 2 * MS


def _time(stamp_ns: int) -> Time:
    sec, nanosec = divmod(stamp_ns, NS_PER_S)
    return Time(sec=sec, nanosec=nanosec)


def _cdr(topic: str, stamp_ns: int) -> bytes:
    if TYPES.get(topic, 'std_msgs/msg/Header') == 'std_msgs/msg/Header':
        return serialize_message(Header(stamp=_time(stamp_ns), frame_id='base_link'))
    msg = PointStamped()
    msg.header.stamp = _time(stamp_ns)
    msg.point.x = 1.5
    return serialize_message(msg)


def _plan(steps_ns) -> list[tuple[str, int]]:
    """(topic, stamp) per message: stamps from the steps, topics alternating."""
    stamps = BASE + np.concatenate(([0], np.cumsum(steps_ns, dtype=np.int64)))
    return [(TOPICS[i % 2], int(stamp)) for i, stamp in enumerate(stamps)]


def _write(path, messages, log_of=None, **options):
    """Write (topic, stamp) messages; the log time is stamp + LATENCY unless given."""
    options.setdefault('fsync', False)
    with BagWriter(path, **options) as writer:
        for number, (topic, stamp) in enumerate(messages):
            log = stamp + LATENCY if log_of is None else log_of[number]
            writer.add_message(topic, TYPES.get(topic, 'std_msgs/msg/Header'),
                               _cdr(topic, stamp), log, stamp)
    return path


def _config(tmp_path, mati_s=MATI / NS_PER_S, stamp=None, topics=TOPICS, extra='',
            name='loops.yaml'):
    source = '' if stamp is None else f', stamp: {stamp}'
    chans = ''.join(f'      - {{topic: {topic}, node: {number}{source}}}\n'
                    for number, topic in enumerate(topics))
    path = tmp_path / name
    path.write_text(f'loops:\n  - name: lp\n    mati: {mati_s!r}\n    warn_ratio: 0.8\n'
                    f'{extra}    channels:\n{chans}')
    return path


def _replay(capsys, *args):
    code = main(['replay', *map(str, args)])
    out, err = capsys.readouterr()
    return code, out, err


def _json(capsys, *args):
    code, out, err = _replay(capsys, *args, '--json')
    return code, json.loads(out), err


def _started(messages, topics=TOPICS):
    """The messages the monitor (node and replay) measures: all of them, from the first
    message of any topic on (issue 18: waiting for the other topics drops nothing)."""
    return [message for message in messages if message[0] in topics]


def _expected(messages):
    """Violations, warnings and intervals of a plan whose stamps increase."""
    violations, warnings, intervals = [], 0, []
    messages = _started(messages)
    for (prev_topic, prev), (topic, stamp) in zip(messages, messages[1:], strict=False):
        interval = stamp - prev
        intervals.append(interval)
        if interval > MATI:
            violations.append({'stamp_ns': stamp, 'interval_ns': interval, 'topic': topic,
                               'prev_topic': prev_topic, 'prev_stamp_ns': prev})
        elif interval >= WARN:
            warnings += 1
    return violations, warnings, np.array(intervals)


# Regular 30 ms, warnings at 90 ms, exactly MATI and exactly the warn threshold, violations
# at 150 ms, MATI + 1 ns and 250 ms; 79.999999 ms is neither.
STEPS = ([30 * MS] * 10 + [90 * MS] + [30 * MS] * 5 + [150 * MS] + [30 * MS] * 3 + [MATI]
         + [30 * MS] * 2 + [MATI + 1] + [30 * MS] * 4 + [WARN] + [WARN - 1] + [250 * MS]
         + [30 * MS] * 5)


# ---------------------------------------------------------------- verdicts

def test_replay_finds_exactly_the_planned_violations(tmp_path, capsys):
    messages = _plan(STEPS)
    bag = _write(tmp_path / 'run.mcap', messages)
    config = _config(tmp_path)
    violations, warnings, intervals = _expected(messages)
    assert len(violations) == 3 and warnings == 3  # the plan is what the test says

    code, doc, err = _json(capsys, bag, '--config', config)
    assert code == 1 and err == ''
    (loop,) = doc['loops']
    assert loop['name'] == 'lp' and loop['mati_s'] == MATI / NS_PER_S
    # Measuring starts at the second message, which completes the set of topics.
    assert loop['transmissions'] == len(messages) and loop['messages'] == len(messages)
    assert loop['warnings'] == warnings
    assert loop['max_interval_s'] == 250 * MS / NS_PER_S
    p99 = float(np.quantile(intervals, 0.99))
    assert loop['p99_interval_s'] == pytest.approx(p99 / NS_PER_S, rel=0.01)  # sketch: 1 %
    got = [{key: item[key] for key in ('stamp_ns', 'interval_ns', 'topic', 'prev_topic',
                                       'prev_stamp_ns')} for item in loop['violations']]
    assert got == violations
    for item in loop['violations']:
        assert item['stamp_s'] == item['stamp_ns'] / NS_PER_S
        assert item['interval_s'] == item['interval_ns'] / NS_PER_S
    assert [item['interval_ns'] for item in loop['violations']] == [150 * MS, MATI + 1,
                                                                    250 * MS]
    assert doc['violations'] == 3

    code, out, err = _replay(capsys, bag, '--config', config)
    assert code == 1 and err == ''
    assert 'loop lp: MATI 0.1 s (fixed in the config' in out
    assert f'messages {len(messages)}, transmissions {len(messages)}' in out
    assert 'warnings 3 (3 near miss(es) >= 0.08 s = 0.8 x MATI)' in out
    assert 'violations 3 (3 interval): VIOLATED' in out
    for item in violations:
        seconds, rest = divmod(item['stamp_ns'], NS_PER_S)
        row = [line for line in out.splitlines() if f'{seconds}.{rest:09d}' in line]
        assert len(row) == 1, out
        assert item['topic'] in row[0] and item['prev_topic'] in row[0]
        exact = f'{item["interval_ns"] / NS_PER_S:.9f}'.rstrip('0')
        assert f' {exact} ' in row[0]  # to the nanosecond: 0.100000001 is not the MATI
    assert out.rstrip().endswith('verdict: VIOLATED: 3 violation(s) of the MATI in 1 of 1 '
                                 'loop(s)')


def test_clean_bag_exits_0(tmp_path, capsys):
    messages = _plan([30 * MS] * 200 + [WARN] + [30 * MS] * 10)
    bag = _write(tmp_path / 'ok.mcap', messages)
    code, doc, _ = _json(capsys, bag, '--config', _config(tmp_path))
    assert code == 0
    (loop,) = doc['loops']
    assert loop['violations'] == [] and loop['warnings'] == 1
    assert loop['transmissions'] == 212 and loop['max_interval_s'] == WARN / NS_PER_S
    code, out, _ = _replay(capsys, bag, '--config', _config(tmp_path))
    assert code == 0 and 'violations 0' in out
    assert out.rstrip().endswith('verdict: OK: no violation of the MATI in 1 loop(s)')


def test_relative_config_topics_are_the_root_namespace_topics(tmp_path, capsys):
    # A bag names its topics fully; `t/x1` in the config is /t/x1, as for a node in the
    # root namespace.
    messages = _plan([30 * MS] * 20 + [2 * MATI] + [30 * MS] * 5)
    bag = _write(tmp_path / 'rel.mcap', messages)
    code, doc, _ = _json(capsys, bag, '--config', _config(tmp_path, topics=('t/x1', 't/x2')))
    (loop,) = doc['loops']
    assert code == 1 and loop['transmissions'] == 27 and len(loop['violations']) == 1
    assert loop['violations'][0]['topic'] in TOPICS
    assert [chan['topic'] for chan in loop['channels']] == list(TOPICS)
    # `x` and `/x` are one topic: refused, not counted twice.
    assert main(['replay', str(bag), '--config',
                 str(_config(tmp_path, topics=('t/x1', '/t/x1'), name='twice.yaml'))]) == 2
    assert 'are both the topic /t/x1' in capsys.readouterr().err


def test_json_structure(tmp_path, capsys):
    bag = _write(tmp_path / 'run.mcap', _plan(STEPS))
    _, doc, _ = _json(capsys, bag, '--config', _config(tmp_path))
    assert set(doc) >= {'loops'}
    (loop,) = doc['loops']
    required = {'name': str, 'mati_s': float, 'transmissions': int, 'max_interval_s': float,
                'p99_interval_s': float, 'warnings': int, 'violations': list}
    for key, kind in required.items():
        assert isinstance(loop[key], kind), key
    for item in loop['violations']:
        assert isinstance(item['stamp_s'], float) and isinstance(item['interval_s'], float)
        assert isinstance(item['topic'], str)
    # An empty bag for the loop: the statistics are null, not NaN (which is not JSON).
    empty = tmp_path / 'empty.mcap'
    with BagWriter(empty, fsync=False) as writer:
        writer.add_message('/t/x1', 'std_msgs/msg/Header', _cdr('/t/x1', BASE), BASE, BASE)
    config = _config(tmp_path, topics=('/t/x1',))
    out = json.dumps(json_safe(report_json(replay_bags([empty], load_loops(config)),
                                           [empty])), allow_nan=False)
    loop = json.loads(out)['loops'][0]
    assert loop['transmissions'] == 1 and loop['max_interval_s'] is None
    code, out, err = _replay(capsys, empty, '--config', config, '--json')
    assert code == 2 and out == ''  # nothing was checked: not a pass
    assert 'loop lp: no interval could be checked: 1 transmissions' in err


def test_many_violations_are_cut_in_the_table_not_in_json(tmp_path, capsys):
    steps = [30 * MS, 120 * MS] * 35
    bag = _write(tmp_path / 'bad.mcap', _plan(steps))
    config = _config(tmp_path)
    code, out, _ = _replay(capsys, bag, '--config', config)
    assert code == 1
    assert 'violations 35 (35 interval): VIOLATED' in out
    assert f'... and {35 - TABLE_VIOLATIONS} more' in out
    assert sum(1 for line in out.splitlines() if '/t/x' in line and ' 1.200' in line) == \
        TABLE_VIOLATIONS
    _, doc, _ = _json(capsys, bag, '--config', config)
    assert len(doc['loops'][0]['violations']) == 35


def test_shared_stamps_duplicates_and_late_messages(tmp_path, capsys):
    # One transmission carried by both topics counts once; a repeat on one topic is a
    # duplicate; an older stamp arriving later is late. Receive order decides, as live.
    rows = [('/t/x1', BASE), ('/t/x2', BASE), ('/t/x1', BASE + 50 * MS),
            ('/t/x1', BASE + 50 * MS), ('/t/x2', BASE + 40 * MS), ('/t/x2', BASE + 200 * MS)]
    # Received in this order, each soon after the newest stamp (within the stamp tolerance).
    logs = [BASE + offset * MS for offset in (1, 2, 51, 52, 53, 201)]
    bag = _write(tmp_path / 'mixed.mcap', rows, log_of=logs)
    _, doc, _ = _json(capsys, bag, '--config', _config(tmp_path))
    loop = doc['loops'][0]
    assert (loop['messages'], loop['transmissions'], loop['duplicates'], loop['late']) == \
        (6, 3, 1, 1)
    assert [item['interval_ns'] for item in loop['violations']] == [150 * MS]
    assert [chan['messages'] for chan in loop['channels']] == [3, 3]


def test_bags_are_concatenated_in_order(tmp_path, capsys):
    messages = _plan(STEPS)
    cut = 17  # the 150 ms violation closes at message 17: its gap spans the two files
    first = _write(tmp_path / 'a.mcap', messages[:cut])
    second = _write(tmp_path / 'b.mcap', messages[cut:])
    whole = _write(tmp_path / 'whole.mcap', messages)
    config = _config(tmp_path)
    _, joined, _ = _json(capsys, first, second, '--config', config)
    _, single, _ = _json(capsys, whole, '--config', config)
    assert joined['loops'] == single['loops']
    assert joined['bags'] == [str(first), str(second)]


def test_rosbag2_directory(tmp_path, capsys):
    messages = _plan(STEPS)
    store = get_typestore(Stores.ROS2_JAZZY)
    bag_dir = tmp_path / 'rosbag2_run'
    with RosbagsWriter(bag_dir, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        connections = {topic: writer.add_connection(topic, TYPES[topic], typestore=store)
                       for topic in TOPICS}
        for topic, stamp in messages:
            writer.write(connections[topic], stamp + LATENCY, _cdr(topic, stamp))
    assert (bag_dir / 'metadata.yaml').is_file() and list(bag_dir.glob('*.mcap'))
    config = _config(tmp_path)
    code, from_dir, _ = _json(capsys, bag_dir, '--config', config)
    _, from_file, _ = _json(capsys, _write(tmp_path / 'run.mcap', messages), '--config', config)
    assert code == 1
    assert from_dir['loops'] == from_file['loops']
    assert [item['interval_ns'] for item in from_dir['loops'][0]['violations']] == \
        [150 * MS, MATI + 1, 250 * MS]


def test_stamp_receive_uses_the_log_time(tmp_path, capsys):
    # Header stamps are regular; delivery stalled once for 300 ms.
    messages = _plan([30 * MS] * 40)
    logs = [stamp + LATENCY + (300 * MS if number >= 20 else 0)
            for number, (_, stamp) in enumerate(messages)]
    bag = _write(tmp_path / 'stall.mcap', messages, log_of=logs)
    # The stamps of the stalled messages lag their receive time by 0.302 s: beyond the
    # default stamp tolerance (the MATI) they would be stale stamps; 1 s admits them.
    tolerant = _config(tmp_path, extra='    stamp_tolerance_s: 1.0\n', name='tolerant.yaml')
    by_header = _json(capsys, bag, '--config', tolerant, '--end-of-bag', 'ignore')
    by_receive = _json(capsys, bag, '--config', _config(tmp_path), '--stamp', 'receive')
    by_config = _json(capsys, bag, '--config', _config(tmp_path, stamp='receive'))
    assert by_header[0] == 0 and by_header[1]['loops'][0]['violations'] == []
    assert by_header[1]['loops'][0]['stamp'] == 'header'
    assert abs(by_header[1]['loops'][0]['max_delay_s'] - 0.302) < 1e-6
    assert by_receive[1]['loops'][0]['max_delay_s'] is None  # stamp: receive: no delay
    # The newest stamp is 0.302 s old when the bag ends: the node's watchdog (on the receive
    # clock) reports that as a silence, and so does replay by default.
    code, doc, _ = _json(capsys, bag, '--config', tolerant)
    (item,) = doc['loops'][0]['violations']
    assert code == 1 and item['kind'] == 'silence' and item['topic'] is None
    assert item['prev_stamp_ns'] == messages[-1][1] and item['interval_ns'] == logs[-1] - \
        messages[-1][1] == 302 * MS
    # With the default tolerance the 21 stalled messages are stale stamps: not used, and
    # not OK (the stamp clock assumption did not hold for them).
    strict = _json(capsys, bag, '--config', _config(tmp_path))
    assert strict[0] == 1 and strict[1]['loops'][0]['stale_stamps'] == 21
    assert strict[1]['verdict']['assumptions'] == {'stale_stamps': 21}
    assert by_receive[0] == 1 and by_config[0] == 1
    (item,) = by_receive[1]['loops'][0]['violations']
    assert item['stamp_ns'] == logs[20] and item['interval_ns'] == logs[20] - logs[19]
    assert item['interval_ns'] == 330 * MS and item['topic'] == TOPICS[0]
    assert by_config[1]['loops'] == by_receive[1]['loops']
    # --stamp header overrides a config that says receive.
    again = _json(capsys, bag, '--config', _config(tmp_path, stamp='receive',
                                                   extra='    stamp_tolerance_s: 1.0\n'),
                  '--stamp', 'header', '--end-of-bag', 'ignore')
    assert again[0] == 0


def test_headerless_type_needs_the_receive_stamp(tmp_path, capsys):
    bag = tmp_path / 'text.mcap'
    with BagWriter(bag, fsync=False) as writer:
        for number in range(10):
            log = BASE + number * 30 * MS + (200 * MS if number >= 5 else 0)
            writer.add_message('/chatter', 'std_msgs/msg/String',
                               serialize_message(String(data=f'hello {number}')), log, log)
    config = _config(tmp_path, topics=('/chatter',))
    code, out, err = _replay(capsys, bag, '--config', config)
    assert code == 2 and out == ''
    assert err.count('\n') == 1 and 'does not start with a std_msgs/Header' in err
    code, doc, _ = _json(capsys, bag, '--config', config, '--stamp', 'receive')
    assert code == 1 and doc['loops'][0]['violations'][0]['interval_ns'] == 230 * MS


def test_plots_leave_the_callers_matplotlib_backend_alone(tmp_path):
    # A library must not call matplotlib.use: the caller's backend (here svg) stays selected.
    code = ('import matplotlib; matplotlib.use("svg"); from pathlib import Path; '
            'from mati_monitor.plots import check_plot_path, plot_replay; '
            f'target = Path({str(tmp_path / "empty.png")!r}); check_plot_path(target); '
            'plot_replay([], target); '
            'print(matplotlib.get_backend(), target.read_bytes()[:4] == b"\\x89PNG")')
    env = {key: value for key, value in os.environ.items() if key != 'MPLBACKEND'}
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         check=True, timeout=120, env=env)
    assert out.stdout.split() == ['svg', 'True']


def test_plot_is_written_under_a_temporary_name(tmp_path, capsys):
    bag = _write(tmp_path / 'run.mcap', _plan(STEPS))
    target = tmp_path / 'plots' / 'replay.png'
    code, out, _ = _replay(capsys, bag, '--config', _config(tmp_path), '--plot', target)
    assert code == 1 and f'plot written to {target}' in out
    assert target.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    assert target.stat().st_size > 10_000
    assert sorted(p.name for p in target.parent.iterdir()) == ['replay.png']
    code, _, err = _replay(capsys, bag, '--config', _config(tmp_path), '--plot',
                           tmp_path / 'x.nope')
    assert code == 2 and 'unknown image type' in err


def test_unusable_plot_path_is_refused_before_the_work(tmp_path, capsys, monkeypatch):
    import mati_monitor.cli._replay as replay_module

    bag = _write(tmp_path / 'run.mcap', _plan(STEPS))
    blocker = tmp_path / 'a_file'
    blocker.write_text('not a directory')
    (tmp_path / 'a_dir').mkdir()

    def no_replay(*args, **kwargs):
        raise AssertionError('the bags were read before the plot path was checked')

    monkeypatch.setattr(replay_module, 'replay_bags', no_replay)
    config = _config(tmp_path)
    before = sorted(p.name for p in tmp_path.rglob('*'))
    for target, reason in ((blocker / 'x.png', f'{blocker} is not a directory'),
                           (blocker / 'sub' / 'x.png', f'{blocker} is not a directory'),
                           (tmp_path / 'a_dir', 'is a directory')):
        code, out, err = _replay(capsys, bag, '--config', config, '--plot', target)
        assert code == 2 and out == '' and err.count('\n') == 1, err
        assert err.startswith(f'mati replay: error: --plot {target}: ') and reason in err
    assert sorted(p.name for p in tmp_path.rglob('*')) == before


def test_replay_reads_the_recorders_evidence_files(tmp_path, capsys):
    # An event file as the node writes it: raw messages around a violation, its metadata.
    recorder = EventRecorder('lp', tmp_path / 'logs', pre_trigger_ns=500 * MS,
                             post_trigger_ns=300 * MS)
    messages = _plan([30 * MS] * 30 + [180 * MS] + [30 * MS] * 30)
    for number, (topic, stamp) in enumerate(messages):
        recorder.add(topic, TYPES[topic], _cdr(topic, stamp), stamp + LATENCY, stamp)
        if number == 31:
            prev_topic, prev = messages[30]
            event = Violation('interval', 'lp', stamp, prev, stamp - prev, MATI, topic,
                              prev_topic)
            recorder.trigger(event.as_dict(), stamp + LATENCY)
        recorder.poll(stamp + LATENCY)
    (evidence,) = recorder.close()
    code, doc, _ = _json(capsys, evidence, '--config', _config(tmp_path))
    assert code == 1
    loop = doc['loops'][0]
    assert loop['recorded_violations'] == 1
    (item,) = loop['violations']
    assert item['stamp_ns'] == messages[31][1] and item['interval_ns'] == 180 * MS
    assert 0 < loop['messages'] < len(messages)  # only the window around the violation


# ---------------------------------------------------------------- errors

def _cli(*args) -> subprocess.CompletedProcess:
    """The real console entry point in a child process: exit code and exact stderr."""
    return subprocess.run([sys.executable, '-m', 'mati_monitor.cli', 'replay',
                           *map(str, args)], capture_output=True, text=True, timeout=120)


def test_missing_topic_is_one_line_exit_2(tmp_path):
    bag = _write(tmp_path / 'run.mcap', _plan(STEPS))
    config = _config(tmp_path, topics=('/t/x1', '/t/x3'))
    result = _cli(bag, '--config', config)
    assert result.returncode == 2 and result.stdout == ''
    assert result.stderr.count('\n') == 1 and 'Traceback' not in result.stderr
    assert result.stderr.startswith('mati replay: error: ')
    assert 'no topic /t/x3 of loop lp' in result.stderr and '/t/x1, /t/x2' in result.stderr


def test_corrupt_and_missing_bags_exit_2(tmp_path):
    good = _write(tmp_path / 'good.mcap', _plan([30 * MS] * 3000), chunk_size=4096)
    data = good.read_bytes()
    cases = {'missing': tmp_path / 'nope.mcap'}
    cases['truncated'] = tmp_path / 'cut.mcap'
    cases['truncated'].write_bytes(data[:len(data) // 2])
    damaged = bytearray(data)
    damaged[len(data) // 3:len(data) // 3 + 64] = b'\xff' * 64
    cases['damaged'] = tmp_path / 'damaged.mcap'
    cases['damaged'].write_bytes(bytes(damaged))
    cases['text'] = tmp_path / 'text.mcap'
    cases['text'].write_text('not an mcap file at all\n' * 10)
    cases['emptydir'] = tmp_path / 'emptydir'
    cases['emptydir'].mkdir()
    config = _config(tmp_path)
    for name, path in cases.items():
        result = _cli(path, '--config', config)
        assert result.returncode == 2, (name, result.stderr)
        assert result.stderr.count('\n') == 1 and 'Traceback' not in result.stderr, name
        assert result.stderr.startswith('mati replay: error: ') and str(path) in result.stderr
    result = _cli(good, '--config', tmp_path / 'none.yaml')
    assert result.returncode == 2 and 'loop config file not found' in result.stderr


def test_damaged_bytes_anywhere_never_raise_a_traceback(tmp_path):
    # Flip bytes at many places of a file (headers, chunk records, summary, footer): replay
    # either succeeds or fails with a BagError, never with another exception.
    from mati_monitor.errors import BagError, MatiError

    messages = _plan([30 * MS] * 300)
    good = _write(tmp_path / 'good.mcap', messages, chunk_size=2048)
    data = good.read_bytes()
    config = _config(tmp_path)
    from mati_monitor.loops import load_loops
    loops = load_loops(config)
    outcomes = {'ok': 0, 'error': 0}
    rng = np.random.default_rng(3)
    for position in np.linspace(0, len(data) - 1, 120).astype(int).tolist():
        broken = bytearray(data)
        broken[position:position + 4] = rng.integers(0, 256, 4, dtype=np.uint8).tobytes()
        path = tmp_path / 'broken.mcap'
        path.write_bytes(bytes(broken))
        try:
            replay_bags([path], loops)
            outcomes['ok'] += 1
        except BagError as exc:
            assert '\n' not in str(exc)
            outcomes['error'] += 1
        except MatiError as exc:  # e.g. the damaged bytes made a malformed config? never
            pytest.fail(f'byte {position}: unexpected {type(exc).__name__}: {exc}')
    assert outcomes['error'] > 10


def _write_raw(path, items):
    """Write (topic, data, log time) messages as they are, malformed ones too."""
    with BagWriter(path, fsync=False) as writer:
        for topic, data, log in items:
            writer.add_message(topic, TYPES[topic], data, log, log)
    return path


def test_a_bag_where_nothing_could_be_checked_is_an_error(tmp_path):
    config = _config(tmp_path)
    stamps = [stamp for _, stamp in _plan([30 * MS] * 39)]
    # Every message malformed: empty or shorter than a header.
    bad = [(TOPICS[n % 2], b'' if n % 2 else b'\x00\x01\x00\x00\x01', stamp)
           for n, stamp in enumerate(stamps)]
    result = _cli(_write_raw(tmp_path / 'bad.mcap', bad), '--config', config)
    assert result.returncode == 2 and result.stdout == ''
    assert result.stderr == ('mati replay: error: loop lp: no interval could be checked: '
                             '0 transmissions (40 malformed, 0 zero stamps) in the bag(s)\n')
    # Every stamp zero.
    zero = [(topic, _cdr(topic, 0), stamp + LATENCY) for topic, stamp in _plan([30 * MS] * 9)]
    result = _cli(_write_raw(tmp_path / 'zero.mcap', zero), '--config', config)
    assert result.returncode == 2 and result.stdout == ''
    assert result.stderr == ('mati replay: error: loop lp: no interval could be checked: '
                             '0 transmissions (0 malformed, 10 zero stamps) in the bag(s)\n')
    # Three messages give one interval (measuring starts at the second, which completes the
    # set of topics): checked, and a pass.
    two = _write(tmp_path / 'two.mcap', _plan([30 * MS] * 2))
    result = _cli(two, '--config', config)
    assert result.returncode == 0 and result.stderr == ''


def test_mostly_malformed_messages_warn_but_still_run(tmp_path):
    config = _config(tmp_path)
    plan = _plan([30 * MS] * 20 + [150 * MS] + [30 * MS] * 9)
    good = [(topic, _cdr(topic, stamp), stamp + LATENCY) for topic, stamp in plan]
    # 31 good messages and 40 malformed ones between them: more than half malformed.
    items = good + [(TOPICS[n % 2], b'', plan[-1][1] + LATENCY + n) for n in range(40)]
    items.sort(key=lambda item: item[2])
    result = _cli(_write_raw(tmp_path / 'mixed.mcap', items), '--config', config)
    assert result.returncode == 1  # the violation among the good messages is found
    assert result.stderr == ('mati replay: warning: loop lp: 40 of 71 message(s) malformed '
                             '(no readable header stamp), skipped; the verdict covers the '
                             'rest only\n')
    assert 'violations 1 (1 interval): VIOLATED' in result.stdout
    # Fewer than half malformed: no warning.
    result = _cli(_write_raw(tmp_path / 'few.mcap', sorted(good + items[-5:],
                                                           key=lambda item: item[2])),
                  '--config', config)
    assert result.returncode == 1 and result.stderr == ''


def test_mixed_stamp_sources_in_one_loop_are_refused(tmp_path, capsys):
    bag = _write(tmp_path / 'run.mcap', _plan(STEPS))
    config = tmp_path / 'mixed.yaml'
    config.write_text('loops:\n  - name: lp\n    mati: 0.1\n    channels:\n'
                      '      - {topic: /t/x1, node: 0, stamp: header}\n'
                      '      - {topic: /t/x2, node: 1, stamp: receive}\n')
    code, _, err = _replay(capsys, bag, '--config', config)
    assert code == 2 and 'same stamp source' in err
    # Checked once, when the config is parsed: --stamp does not make a mixed loop valid.
    code, _, err = _replay(capsys, bag, '--config', config, '--stamp', 'header')
    assert code == 2 and 'same stamp source' in err


# ---------------------------------------------------------------- node and replay agree

@pytest.mark.ros
def test_node_and_replay_agree_on_the_same_stream(tmp_path, capsys):
    from ros_harness import Probe, loop_status, next_domain_id, start_node, stop_node, values

    mati_ns = 500 * MS
    config = _config(tmp_path, mati_s=0.5, extra='')
    config.write_text(config.read_text().replace(
        '{topic: /t/x1, node: 0}', '{topic: /t/x1, node: 0, type: std_msgs/msg/Header}')
        .replace('{topic: /t/x2, node: 1}',
                 '{topic: /t/x2, node: 1, type: geometry_msgs/msg/PointStamped}'))
    # Regular 100 ms; warnings at 0.81 and 0.82 MATI; violations of 1.6 and 2 MATI. The warn
    # intervals (exact in the stamps) stay 90 ms clear of the MATI, so a publish or delivery
    # delayed on a loaded machine cannot make them silences on the node's clock.
    steps = ([100 * MS] * 6 + [405 * MS] + [100 * MS] * 4 + [800 * MS] + [100 * MS] * 4
             + [410 * MS] + [100 * MS] * 3 + [1000 * MS] + [100 * MS] * 3 + [405 * MS]
             + [100 * MS] * 3)
    planned_violations = [step for step in steps if step > mati_ns]
    planned_warnings = [step for step in steps if 0.8 * mati_ns <= step <= mati_ns]
    log_dir = tmp_path / 'logs'
    domain = next_domain_id()
    proc = start_node(config, domain, tmp_path / 'cache', record='all', log_dir=str(log_dir),
                      status_period=0.1)
    probe = Probe(domain, TYPES)
    try:
        probe.wait_subscribed()
        time.sleep(0.5)
        start = time.time_ns() + 100 * MS
        stamps = [start + offset for offset in np.concatenate(([0], np.cumsum(steps)))]
        for number, stamp in enumerate(stamps):
            # Publish at the stamp's own wall time: the node's clock and the stamps agree.
            delay = (int(stamp) - time.time_ns()) / NS_PER_S
            if delay > 0:
                time.sleep(delay)
            probe.publish(TOPICS[number % 2], int(stamp))

        def counts(msg):
            status = loop_status(msg, 'lp')
            return None if status is None else values(status)

        # After the stream the loop is silent: the node reports that silence too. Wait for
        # it, and for one more periodic status, before stopping the node.
        arrival, _ = probe.wait_status(
            lambda m: counts(m) is not None
            and int(counts(m)['transmissions']) == len(stamps)
            and int(counts(m)['violations']) == len(planned_violations) + 1, timeout=15)
        probe.wait_status(lambda m: counts(m) is not None, after=arrival, timeout=5)
        out = stop_node(proc)
        assert proc.returncode == 0, out
        with probe._lock:
            final = [values(loop_status(msg, 'lp')) for _, msg in probe.statuses
                     if loop_status(msg, 'lp') is not None][-1]
    finally:
        probe.close()
        if proc.poll() is None:
            stop_node(proc)

    files = sorted((log_dir / 'lp').glob('*.mcap'))
    assert files and not list((log_dir / 'lp').glob('*.part'))
    code, doc, _ = _json(capsys, log_dir / 'lp', '--config', config)
    assert code == 1
    loop = doc['loops'][0]
    node = {key: final[key] for key in ('transmissions', 'violations', 'warnings',
                                        'max_interval_s', 'p99_interval_s', 'since_last_s')}
    # The node saw the planned stream (measuring from the first message: issue 18) ...
    assert int(node['transmissions']) == len(stamps)
    assert int(node['warnings']) == len(planned_warnings)
    assert float(node['since_last_s']) > 0.5  # ... and then the silence after it
    # ... and replay of what it recorded gives the same counts, the final silence included:
    # the recording (with the node's /mati_status) goes on past the last message's deadline.
    assert loop['transmissions'] == int(node['transmissions'])
    assert loop['warnings'] == int(node['warnings'])
    assert len(loop['violations']) == int(node['violations']) == len(planned_violations) + 1
    *inside, final_silence = loop['violations']
    assert final_silence['kind'] == 'silence' and final_silence['prev_stamp_ns'] == stamps[-1]
    assert final_silence['interval_ns'] > mati_ns
    # Same intervals in the same sketch: the statistics agree exactly, p99 included (the
    # status prints durations rounded up to the microsecond).
    assert loop['max_interval_s'] == float(node['max_interval_s']) == 1.0
    assert 0 <= float(node['p99_interval_s']) - loop['p99_interval_s'] < 1e-6
    assert [item['interval_ns'] for item in inside] == planned_violations
    assert [item['stamp_ns'] for item in inside] == \
        [int(stamps[number + 1]) for number, step in enumerate(steps) if step > mati_ns]
    # The node's own mati_violation records in the files: one per violation it reported,
    # the two in-stream gaps (found as silences by its clock) and the final silence; replay
    # finds each of them (matched by the stamp before the gap).
    assert loop['recorded_violations'] == int(node['violations'])
    assert loop['live'] == {'recorded': 3, 'confirmed': 3, 'before_bag': 0, 'end_ignored': 0,
                            'unexplained': 0, 'replay_only': 0, 'agrees': True}
    from mati_monitor.bag import open_bag
    with open_bag(log_dir / 'lp') as bag:
        records = [record for _, record in bag.metadata(VIOLATION_METADATA)]
    assert sorted(int(record['prev_stamp_ns']) for record in records) == sorted(
        item['prev_stamp_ns'] for item in loop['violations'])
    # With --end-of-bag ignore the final silence is not checked, and the verdict line says
    # why replay finds one violation fewer than the node recorded (and is not OK).
    code, out, _ = _replay(capsys, log_dir / 'lp', '--config', config, '--end-of-bag', 'ignore')
    assert code == 1
    assert ('loop lp: the bags record 3 violation(s) reported live: 2 found by replay, 1 final '
            'silence(s) not checked with --end-of-bag ignore') in out.splitlines()[-1]
