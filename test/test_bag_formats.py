"""rosbag2 sqlite3, ROS 1 and Humble ``.db3`` bags: the verdict of the MCAP bag, one-line errors.

The same planned messages (real CDR from rclpy, real ROS 1 bytes from rosbags) are written in
each format (:mod:`bag_formats`); ``mati replay --json`` must give the same loops, to the
nanosecond of every interval and violation, as for the MCAP bag.
"""

import json
import shutil
import sqlite3

import numpy as np
import pytest
from bag_formats import FORMATS, humble_metadata, write_format, write_humble_db3

from mati_monitor.bag import open_bag
from mati_monitor.bag._rosbags_reader import ROS1, SQLITE3, bag_format, ros1_header_stamps_at
from mati_monitor.cli.main import main
from mati_monitor.units import NS_PER_S

MS = 1_000_000
BASE = 1_765_000_000 * NS_PER_S + 123_456_789
MATI = 100 * MS
LATENCY = 2 * MS
TOPICS = ('/t/x1', '/t/x2')
# Violations of 150 ms, MATI + 1 ns and 250 ms; near misses; a last silence to the end.
STEPS = ([30 * MS] * 10 + [150 * MS] + [30 * MS] * 3 + [MATI] + [30 * MS] * 2 + [MATI + 1]
         + [30 * MS] * 4 + [80 * MS] + [250 * MS] + [30 * MS] * 5)


def _plan(steps=STEPS):
    stamps = BASE + np.concatenate(([0], np.cumsum(steps, dtype=np.int64)))
    messages = [(TOPICS[i % 2], int(stamp)) for i, stamp in enumerate(stamps)]
    return messages, [stamp + LATENCY for _, stamp in messages]


def _config(tmp_path, stamp=None, name='loops.yaml'):
    source = '' if stamp is None else f', stamp: {stamp}'
    chans = ''.join(f'      - {{topic: {topic}, node: {number}{source}}}\n'
                    for number, topic in enumerate(TOPICS))
    path = tmp_path / name
    path.write_text(f'loops:\n  - name: lp\n    mati: {MATI / NS_PER_S!r}\n'
                    f'    warn_ratio: 0.8\n    channels:\n{chans}')
    return path


def _replay(capsys, *args):
    code = main(['replay', *map(str, args), '--json'])
    out, err = capsys.readouterr()
    return code, (json.loads(out) if out else None), err


def _one_line_error(capsys, *args) -> str:
    code = main(['replay', *map(str, args)])
    out, err = capsys.readouterr()
    assert code == 2, (out, err)
    assert 'Traceback' not in err and len(err.strip().splitlines()) == 1, err
    return err


@pytest.fixture
def bags(tmp_path):
    """The same messages in every format."""
    messages, logs = _plan()
    return {kind: write_format(kind, tmp_path / kind / 'run', messages, logs)
            for kind in FORMATS}, messages


@pytest.mark.parametrize('kind', ['sqlite3', 'ros1', 'humble'])
def test_same_verdict_intervals_and_violations_as_mcap(kind, bags, tmp_path, capsys):
    paths, messages = bags
    config = _config(tmp_path)
    code, mcap, _ = _replay(capsys, paths['mcap'], '--config', config)
    code_other, other, err = _replay(capsys, paths[kind], '--config', config)
    assert code == code_other == 1, err
    assert other['loops'] == mcap['loops']
    assert other['verdict'] == mcap['verdict']
    loop = other['loops'][0]
    # The planned violations, exactly (and the stamps read from this format's bytes).
    assert [item['interval_ns'] for item in loop['violations']] == \
        [150 * MS, MATI + 1, 250 * MS]
    assert loop['messages'] == len(messages) and loop['malformed'] == 0
    assert loop['max_delay_s'] == pytest.approx(LATENCY / NS_PER_S)


@pytest.mark.parametrize('kind', ['sqlite3', 'ros1', 'humble'])
def test_arrivals_and_end_equal_the_mcap_reader(kind, bags):
    paths, _ = bags
    with open_bag(paths['mcap']) as mcap, open_bag(paths[kind]) as other:
        assert other.topics == mcap.topics
        assert other.end_time_ns() == mcap.end_time_ns()
        for source in ('header', 'receive'):
            want = mcap.arrivals(TOPICS, source)
            got = other.arrivals(TOPICS, source)
            assert got.topics == want.topics and got.malformed == want.malformed
            for name in ('topic_index', 'log_time_ns', 'stamp_ns'):
                np.testing.assert_array_equal(getattr(got, name), getattr(want, name))
        for topic in TOPICS:
            assert other.topic_info(topic).message_count == \
                mcap.topic_info(topic).message_count


def test_formats_are_told_apart_by_name_and_metadata(bags):
    paths, _ = bags
    assert [bag_format(paths[kind]) for kind in FORMATS] == ['mcap', SQLITE3, ROS1, SQLITE3]
    assert bag_format(paths['sqlite3'] / 'sqlite3.db3') == SQLITE3
    # Definitions: the Jazzy database and the ROS 1 connection carry them, Humble none.
    with open_bag(paths['sqlite3']) as bag:
        assert bag.topic_info('/t/x2').definition.startswith('std_msgs/Header header')
    with open_bag(paths['ros1']) as bag:
        assert bag.topic_info('/t/x2').definition.startswith('std_msgs/Header header')
    with open_bag(paths['humble']) as bag:
        assert bag.topic_info('/t/x2').definition == ''


def test_ros1_stamp_layout_seq_then_sec_nsec():
    # uint32 seq, uint32 sec, uint32 nsec: the stamp is bytes 4..12, no encapsulation.
    data = (7).to_bytes(4, 'little') + (5).to_bytes(4, 'little') + (9).to_bytes(4, 'little')
    buffer = np.frombuffer(data + data[:8], dtype=np.uint8)
    stamps, valid = ros1_header_stamps_at(buffer, np.array([0, 12]), np.array([12, 8]))
    assert stamps.tolist() == [5 * NS_PER_S + 9, 0] and valid.tolist() == [True, False]


def test_humble_split_series_reads_as_one_stream(tmp_path, capsys):
    messages, logs = _plan()
    cut = len(messages) // 2
    directory = tmp_path / 'humble_run'
    write_humble_db3(directory / 'humble_run_0.db3', messages[:cut], logs[:cut])
    write_humble_db3(directory / 'humble_run_1.db3', messages[cut:], logs[cut:])
    counts = {topic: sum(1 for t, _ in messages if t == topic) for topic in TOPICS}
    humble_metadata(directory, ['humble_run_0.db3', 'humble_run_1.db3'], counts)
    mcap = write_format('mcap', tmp_path / 'whole', messages, logs)
    config = _config(tmp_path)
    _, whole, _ = _replay(capsys, mcap, '--config', config)
    code, split, err = _replay(capsys, directory, '--config', config)
    assert code == 1, err
    assert split['loops'] == whole['loops']
    # Without metadata.yaml (a recorder killed before writing it): the files in order.
    (directory / 'metadata.yaml').unlink()
    _, bare, _ = _replay(capsys, directory, '--config', config)
    assert bare['loops'] == whole['loops']


def test_bad_sqlite3_bags_are_one_line_exit_2(tmp_path, capsys):
    messages, logs = _plan()
    config = _config(tmp_path)
    directory = tmp_path / 'run'
    write_humble_db3(directory / 'run_0.db3', messages, logs)
    counts = {topic: 1 for topic in TOPICS}
    # A split series with a file missing.
    humble_metadata(directory, ['run_0.db3', 'run_1.db3'], counts)
    assert 'lists missing file run_1.db3' in _one_line_error(capsys, directory, '--config',
                                                             config)
    # Every file of the series missing: still named as such, not as another storage.
    only = tmp_path / 'only_metadata'
    only.mkdir()
    humble_metadata(only, ['only_0.db3'], counts)
    assert 'lists missing file only_0.db3' in _one_line_error(capsys, only, '--config', config)
    # An empty metadata.yaml.
    (directory / 'metadata.yaml').write_text('')
    assert 'not a rosbag2 metadata file (it is empty)' in _one_line_error(
        capsys, directory, '--config', config)
    (directory / 'metadata.yaml').unlink()
    # A truncated database (cut in the middle of its pages).
    whole = directory / 'run_0.db3'
    cut = tmp_path / 'cut.db3'
    data = whole.read_bytes()
    cut.write_bytes(data[:len(data) // 2])
    err = _one_line_error(capsys, cut, '--config', config)
    assert str(cut) in err
    # Not a database at all.
    junk = tmp_path / 'junk.db3'
    junk.write_bytes(b'not sqlite' * 10)
    assert 'not an SQLite database' in _one_line_error(capsys, junk, '--config', config)
    # A database another process holds locked (a recorder still writing).
    locked = tmp_path / 'locked.db3'
    shutil.copy(whole, locked)
    holder = sqlite3.connect(locked, isolation_level=None)
    try:
        holder.execute('PRAGMA locking_mode=EXCLUSIVE')
        holder.execute('BEGIN EXCLUSIVE')
        holder.execute('DELETE FROM messages WHERE id = 1')
        err = _one_line_error(capsys, locked, '--config', config)
        assert str(locked) in err and ('locked' in err or 'being written' in err)
    finally:
        holder.execute('ROLLBACK')
        holder.close()


def test_ros1_bag_damaged_is_one_line_exit_2(bags, tmp_path, capsys):
    paths, _ = bags
    data = paths['ros1'].read_bytes()
    cut = tmp_path / 'cut.bag'
    cut.write_bytes(data[:len(data) // 2])
    err = _one_line_error(capsys, cut, '--config', _config(tmp_path))
    assert str(cut) in err


def test_unknown_type_without_definition_needs_an_explicit_stamp(tmp_path, capsys):
    # A Humble bag of a type that is not installed: nothing says whether it has a header.
    messages, logs = _plan()
    types = {'/t/x1': 'std_msgs/msg/Header', '/t/x2': 'my_robot_msgs/msg/StampedPoint'}
    bag = write_humble_db3(tmp_path / 'custom.db3', messages, logs, types=types)
    err = _one_line_error(capsys, bag, '--config', _config(tmp_path))
    assert 'my_robot_msgs/msg/StampedPoint' in err and 'cannot be known' in err
    assert 'stamp: header' in err and 'stamp: receive' in err
    # The channels say stamp: header themselves: the stamps are read, as for MCAP.
    mcap = write_format('mcap', tmp_path / 'same', messages, logs)
    _, want, _ = _replay(capsys, mcap, '--config', _config(tmp_path))
    explicit = _config(tmp_path, stamp='header', name='explicit.yaml')
    code, got, err = _replay(capsys, bag, '--config', explicit)
    assert code == 1, err
    assert got['loops'] == want['loops']
    # --stamp header says it too; stamp: receive needs no header at all.
    _, by_flag, _ = _replay(capsys, bag, '--config', _config(tmp_path), '--stamp', 'header')
    assert by_flag['loops'] == want['loops']
    code, by_receive, err = _replay(capsys, bag, '--config', _config(tmp_path),
                                    '--stamp', 'receive')
    assert code == 1, err
    assert [item['interval_ns'] for item in by_receive['loops'][0]['violations']] == \
        [150 * MS, MATI + 1, 250 * MS]


def test_fleet_over_mixed_formats_gives_one_report(tmp_path, capsys):
    import xml.etree.ElementTree as ET

    from mati_monitor.units import format_si

    messages, logs = _plan()
    root = tmp_path / 'fleet'
    bags = {kind: write_format(kind, root / kind / 'run', messages, logs) for kind in FORMATS}
    config = _config(tmp_path)
    out_json, out_junit, report = tmp_path / 'f.json', tmp_path / 'f.xml', tmp_path / 'report'
    code = main(['fleet', str(root), '--config', str(config), '--jobs', '1', '--json',
                 str(out_json), '--junit', str(out_junit), '--report', str(report)])
    _, err = capsys.readouterr()
    assert code == 1, err
    doc = json.loads(out_json.read_text())
    assert sorted(item['bag'] for item in doc['bags']) == sorted(map(str, bags.values()))
    assert all(item['error'] is None for item in doc['bags'])
    # Each bag is what mati replay --json says of it, and all say what the MCAP bag says.
    _, mcap, _ = _replay(capsys, bags['mcap'], '--config', config)
    for item in doc['bags']:
        assert item['loops'] == mcap['loops'], item['bag']
    suites = ET.parse(out_junit).getroot().findall('testsuite')
    assert sorted(suite.get('name') for suite in suites) == sorted(map(str, bags.values()))
    assert all(suite.find('testcase/failure') is not None for suite in suites)
    page = (report / 'index.html').read_text()
    assert all(str(path) in page for path in bags.values())
    # The progress line reads naturally for a handful of small bags.
    final = [line for line in err.splitlines() if line.startswith('mati fleet: 4/4 bag(s)')]
    assert len(final) == 1, err
    total = len(messages) * len(FORMATS)
    assert f'{format_si(total)} message(s) (' in final[0] and 'msgs/s)' in final[0]
    assert '0.00 M' not in err


def test_format_si_prefixes():
    from mati_monitor.units import format_si

    assert [format_si(value, 'msgs/s') for value in (0, 7, 850, 12_345, 1_520_000)] == \
        ['0 msgs/s', '7 msgs/s', '850 msgs/s', '12.3 k msgs/s', '1.52 M msgs/s']
    assert format_si(999.6) == '1 k' and format_si(0.25) == '0.25'
