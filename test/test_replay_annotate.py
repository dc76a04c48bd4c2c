"""``mati replay --annotate``: read back with the official ``mcap`` reader and ``mcap_ros2``.

The annotation MCAP must carry the replay's verdict on the bag's time axis: its events are the
violations and warnings of ``mati replay --json``, its last status and interval message the
final numbers, its statuses 10 Hz of bag time; the topics of the shipped Foxglove layout are in
it; ``--annotate-with-input`` copies the loop's messages; a signal finishes the file.
"""

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from bag_formats import write_format
from diagnostic_msgs.msg import DiagnosticArray
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rclpy.serialization import deserialize_message

from mati_monitor.bag import open_bag
from mati_monitor.cli.main import main
from mati_monitor.diagnostics import INTERVAL_LAYOUT
from mati_monitor.replay._annotate import TICK_NS
from mati_monitor.units import NS_PER_S

CONFIG = Path(__file__).resolve().parents[1] / 'config'

MS = 1_000_000
BASE = 1_765_000_000 * NS_PER_S + 123_456_789
LOOP = 'example2'   # the loop the shipped layout names
TOPICS = ('/t/x1', '/t/x2')
# Two violations, near misses, then the loop stops while /t/other goes on: a final silence.
STEPS = [30 * MS] * 10 + [150 * MS] + [30 * MS] * 5 + [85 * MS] + [30 * MS] * 3 + \
    [250 * MS] + [30 * MS] * 4 + [90 * MS] + [30 * MS] * 3


def _bag(tmp_path, kind='mcap'):
    stamps = BASE + np.concatenate(([0], np.cumsum(STEPS, dtype=np.int64)))
    messages = [(TOPICS[i % 2], int(stamp)) for i, stamp in enumerate(stamps)]
    # The other topic goes on 600 ms after the loop's last message.
    messages += [('/t/other', int(stamps[-1]) + step * 100 * MS) for step in range(1, 7)]
    logs = [stamp + 2 * MS for _, stamp in messages]
    return write_format(kind, tmp_path / kind / 'run', messages, logs), len(stamps)


def _config(tmp_path):
    path = tmp_path / 'loops.yaml'
    path.write_text(f'loops:\n  - name: {LOOP}\n    mati: 0.1\n    warn_ratio: 0.8\n'
                    '    channels:\n      - {topic: /t/x1, node: 0}\n'
                    '      - {topic: /t/x2, node: 1}\n')
    return path


def _read(path):
    """Per topic, ``(log_time, decoded, raw bytes)`` in file order, and the schema names."""
    out, schemas = {}, {}
    with open(path, 'rb') as handle:
        reader = make_reader(handle, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        for channel in summary.channels.values():
            out.setdefault(channel.topic, [])
            schemas[channel.topic] = summary.schemas[channel.schema_id].name
        for _schema, channel, message, decoded in reader.iter_decoded_messages(
                topics=[topic for topic in schemas
                        if not topic.startswith('/t/')]):
            out[channel.topic].append((message.log_time, decoded, message.data))
    return out, schemas


@pytest.mark.parametrize('kind', ['mcap', 'sqlite3', 'ros1'])
def test_annotation_matches_the_replay_json(tmp_path, capsys, kind):
    bag, count = _bag(tmp_path, kind)
    out = tmp_path / 'verdict.mcap'
    code = main(['replay', str(bag), '--config', str(_config(tmp_path)), '--json',
                 '--annotate', str(out)])
    stdout, err = capsys.readouterr()
    assert code == 1, err
    loop = json.loads(stdout)['loops'][0]
    assert f'annotation written to {out}' in err
    assert out.is_file() and not (tmp_path / 'verdict.mcap.part').exists()
    topics, schemas = _read(out)
    status_topic, interval, events = '/mati_status', f'/mati_status/{LOOP}/interval', \
        f'/mati_status/{LOOP}/events'
    assert schemas == {status_topic: 'diagnostic_msgs/msg/DiagnosticArray',
                       interval: 'std_msgs/msg/Float64MultiArray',
                       events: 'diagnostic_msgs/msg/DiagnosticStatus'}
    # One event per violation (the final silence included) and per warning, as in the JSON.
    facts = [{value.key: value.value for value in msg.values} for _, msg, _ in topics[events]]
    violations = [item for item in facts if item['event'] == 'violation']
    assert [(item['kind'], int(item['stamp_ns']), int(item['interval_ns']))
            for item in violations] == \
        [(item['kind'], item['stamp_ns'], item['interval_ns']) for item in loop['violations']]
    assert [item['kind'] for item in loop['violations']] == ['interval', 'interval', 'silence']
    assert len(facts) - len(violations) == loop['warnings'] > 0
    for log_time, msg, _ in topics[events]:
        assert msg.hardware_id == LOOP and log_time == int(
            next(v.value for v in msg.values if v.key == 'stamp_ns'))
        assert msg.level == (2 if msg.values[0].value == 'violation' else 1)
    # The last interval message and status are the replay's final numbers.
    last = topics[interval][-1][1]
    assert last.layout.dim[0].label == ','.join(INTERVAL_LAYOUT)
    numbers = dict(zip(INTERVAL_LAYOUT, last.data, strict=True))
    assert numbers['max_interval_s'] == loop['max_interval_s']
    assert numbers['p99_interval_s'] == loop['p99_interval_s']
    assert numbers['mati_s'] == loop['mati_ns'] / NS_PER_S
    assert numbers['violations'] == loop['violation_count']
    assert numbers['warnings'] == loop['warnings']
    assert numbers['level'] == 2   # ERROR, latched by the silence at the end
    final = topics[status_topic][-1]
    status = final[1].status[0]
    values = {value.key: value.value for value in status.values}
    assert status.name == f'mati_monitor: {LOOP}' and status.level == 2
    assert int(values['transmissions']) == loop['transmissions']
    assert loop['messages'] == count
    assert int(values['violations']) == loop['violation_count']
    assert int(values['warnings']) == loop['warnings']
    # The same bytes decode with the real ROS message class.
    ros = deserialize_message(final[2], DiagnosticArray)
    assert [kv.value for kv in ros.status[0].values] == [kv.value for kv in status.values]
    # On the bag's time axis: 10 Hz of bag time, the last at the end of the bag.
    times = [log_time for log_time, _, _ in topics[status_topic]]
    with open_bag(bag) as source:
        assert times[-1] == source.end_time_ns()
    assert set(np.diff(times[:-1]).tolist()) == {TICK_NS}
    assert times[0] == BASE + 2 * MS   # the first message's receive time
    assert [t for t, _, _ in topics[interval]] == times


def _layout_topics():
    layout = json.loads((CONFIG / 'mati_status.foxglove.json').read_text())
    topics = set()
    for panel in layout['configById'].values():
        if 'topicToRender' in panel:
            topics.add(panel['topicToRender'])
        for path in panel.get('paths', []):
            topics.add(re.match(r'^(/[^.{]+)', path['value']).group(1))
    return topics


@pytest.mark.parametrize('kind', ['mcap', 'sqlite3', 'ros1'])
def test_layout_topics_exist_and_input_is_copied(tmp_path, capsys, kind):
    bag, count = _bag(tmp_path, kind)
    out = tmp_path / 'with_input.mcap'
    code = main(['replay', str(bag), '--config', str(_config(tmp_path)),
                 '--annotate', str(out), '--annotate-with-input'])
    capsys.readouterr()
    assert code == 1
    topics, schemas = _read(out)
    layout = _layout_topics()
    assert layout == {'/mati_status', f'/mati_status/{LOOP}/interval'}
    assert layout <= set(topics)
    with open(out, 'rb') as handle:
        stats = make_reader(handle).get_summary()
        counts = {stats.channels[cid].topic: n
                  for cid, n in stats.statistics.channel_message_counts.items()}
    # The loop's own topics, not the others.
    assert counts['/t/x1'] + counts['/t/x2'] == count and '/t/other' not in counts
    # As stored, with the schema: CDR with ros2msg, ROS 1 with its own ros1msg definition.
    with open(out, 'rb') as handle:
        summary = make_reader(handle).get_summary()
    channel = next(c for c in summary.channels.values() if c.topic == '/t/x2')
    schema = summary.schemas[channel.schema_id]
    if kind == 'ros1':
        assert (channel.message_encoding, schema.encoding, schema.name) == \
            ('ros1', 'ros1msg', 'geometry_msgs/PointStamped')
        assert schema.data.decode().startswith('std_msgs/Header header')
    else:
        assert (channel.message_encoding, schema.encoding, schema.name) == \
            ('cdr', 'ros2msg', 'geometry_msgs/msg/PointStamped')
        with open(out, 'rb') as handle:
            decoded = [msg for _, _, _, msg in make_reader(
                handle, decoder_factories=[DecoderFactory()]).iter_decoded_messages(
                    topics=['/t/x2'])]
        assert len(decoded) == counts['/t/x2'] and decoded[0].point.x == 1.5


def test_bad_annotate_target_is_one_line_exit_2(tmp_path, capsys):
    bag, _ = _bag(tmp_path)
    for extra, text in ((['--annotate', str(tmp_path / 'x.txt')], 'must end in .mcap'),
                        (['--annotate-with-input'], 'needs --annotate'),
                        (['--annotate', str(tmp_path / 'no' / 'x.mcap')], 'no directory')):
        assert main(['replay', str(bag), '--config', str(_config(tmp_path)), *extra]) == 2
        err = capsys.readouterr().err
        assert text in err and len(err.strip().splitlines()) == 1


@pytest.mark.slow
@pytest.mark.parametrize('signum', [signal.SIGTERM, signal.SIGHUP, signal.SIGINT])
def test_signal_while_writing_finishes_the_file(tmp_path, signum):
    # A long bag (one message per 0.2 s for 8 h of bag time: 144 000 statuses to write).
    stamps = BASE + np.arange(0, 8 * 3600 * NS_PER_S, 200 * MS, dtype=np.int64)
    messages = [(TOPICS[i % 2], int(stamp)) for i, stamp in enumerate(stamps[::50])]
    logs = [stamp + 2 * MS for _, stamp in messages]
    bag = write_format('mcap', tmp_path / 'long', messages, logs)
    config = tmp_path / 'slow.yaml'
    config.write_text(f'loops:\n  - name: {LOOP}\n    mati: 20.0\n    channels:\n'
                      '      - {topic: /t/x1, node: 0}\n      - {topic: /t/x2, node: 1}\n')
    out = tmp_path / 'cut.mcap'
    part = tmp_path / 'cut.mcap.part'
    proc = subprocess.Popen([sys.executable, '-m', 'mati_monitor.cli', 'replay', str(bag),
                             '--config', str(config), '--annotate', str(out)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, 'PYTHONUNBUFFERED': '1'})
    try:
        while not part.exists() and proc.poll() is None:
            time.sleep(0.01)
        assert proc.poll() is None, 'finished before the signal: make the bag longer'
        time.sleep(0.2)
        proc.send_signal(signum)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err
    assert 'Traceback' not in err
    assert out.is_file() and not part.exists()
    topics, _ = _read(out)       # a complete MCAP (the official reader needs its footer)
    assert 0 < len(topics['/mati_status']) < len(stamps)
