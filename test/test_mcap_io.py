"""MCAP writing and reading: round trips through mcap/mcap_ros2 and rosbags, recovery."""

import os
import signal
import struct
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rclpy.serialization import serialize_message
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as RosbagsWriter
from rosbags.typesys import Stores, get_typestore
from sensor_msgs.msg import Imu
from std_msgs.msg import Header

from mati_monitor.bag import (
    LIBRARY,
    BagWriter,
    SplitWriter,
    offered_qos_yaml,
    open_bag,
    recover,
)
from mati_monitor.bag._cdr import header_stamp_ns
from mati_monitor.errors import (
    BagError,
    BagNotFoundError,
    ConfigError,
    MalformedRecordError,
    TopicNotFoundError,
    TruncatedBagError,
    UnreadableBagError,
    UnsupportedBagError,
)

BASE_NS = 1_765_000_000_000_000_000
LAYOUTS = [
    pytest.param({}, id='default-chunked'),
    pytest.param({'chunk_size': 4096, 'compression': 'zstd'}, id='zstd'),
    pytest.param({'chunk_size': 4096, 'compression': 'lz4'}, id='lz4'),
    pytest.param({'chunk_size': None}, id='unchunked'),
]


def _header(stamp_ns: int, frame: str = 'base_link') -> Header:
    sec, nanosec = divmod(stamp_ns, 10**9)
    return Header(stamp=Time(sec=sec, nanosec=nanosec), frame_id=frame)


def _sample(count: int = 300) -> list[tuple[str, str, bytes, int, int]]:
    """Interleaved real messages of four types: (topic, type, data, log_ns, pub_ns)."""
    out = []
    for i in range(count):
        stamp = BASE_NS + i * 10_000_000
        header = _header(stamp, 'f' * (i % 4))
        out.append(('/header', 'std_msgs/msg/Header', serialize_message(header),
                    stamp + 1000, stamp + 500))
        if i % 2 == 0:
            imu = Imu(header=header, linear_acceleration_covariance=[float(i)] * 9)
            out.append(('/imu', 'sensor_msgs/msg/Imu', serialize_message(imu),
                        stamp + 2000, stamp + 600))
        if i % 3 == 0:
            pose = PoseStamped(header=header)
            pose.pose.position.x = float(i)
            out.append(('/pose', 'geometry_msgs/msg/PoseStamped', serialize_message(pose),
                        stamp + 3000, stamp + 700))
        if i % 10 == 0:
            diag = DiagnosticArray(header=header, status=[DiagnosticStatus(
                level=DiagnosticStatus.WARN, name='mati: arm', message=f'late {i}',
                values=[KeyValue(key='interval_s', value=str(i / 100))])])
            out.append(('/mati_status', 'diagnostic_msgs/msg/DiagnosticArray',
                        serialize_message(diag), stamp + 4000, stamp + 4000))
    return out


def _write(path: Path, messages, **options) -> Path:
    with BagWriter(path, **options) as writer:
        for item in messages:
            writer.add_message(*item)
        writer.add_metadata('mati_violation', {'loop': 'arm', 'interval_s': 0.25})
    return path


def _stamp_of(decoded) -> int:
    stamp = decoded.stamp if hasattr(decoded, 'stamp') else decoded.header.stamp
    return stamp.sec * 10**9 + stamp.nanosec


@pytest.mark.parametrize('options', LAYOUTS)
def test_round_trip_with_mcap_ros2(tmp_path, options):
    messages = _sample()
    path = _write(tmp_path / 'bag.mcap', messages, **options)
    with open(path, 'rb') as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        header = reader.get_header()
        assert (header.profile, header.library) == ('ros2', LIBRARY)
        summary = reader.get_summary()
        schemas = {s.id: s for s in summary.schemas.values()}
        for channel in summary.channels.values():
            assert channel.message_encoding == 'cdr'
            assert schemas[channel.schema_id].encoding == 'ros2msg'
            qos = yaml.safe_load(channel.metadata['offered_qos_profiles'])
            assert qos[0]['reliability'] == 'reliable'
            assert qos[0]['durability'] == 'volatile'
            assert qos[0]['history'] == 'keep_last'
            assert qos[0]['deadline'] == {'sec': 9223372036, 'nsec': 854775807}
        assert sorted(s.name for s in schemas.values()) == [
            'diagnostic_msgs/msg/DiagnosticArray', 'geometry_msgs/msg/PoseStamped',
            'sensor_msgs/msg/Imu', 'std_msgs/msg/Header']
        got = list(reader.iter_decoded_messages(log_time_order=False))
        metadata = [(m.name, m.metadata) for m in reader.iter_metadata()]
    assert len(got) == len(messages)
    for (schema, channel, message, decoded), item in zip(got, messages, strict=True):
        topic, msg_type, data, log_ns, pub_ns = item
        assert (channel.topic, schema.name) == (topic, msg_type)
        assert bytes(message.data) == data
        assert (message.log_time, message.publish_time) == (log_ns, pub_ns)
        assert _stamp_of(decoded) == header_stamp_ns(data)
        if topic == '/pose':
            assert decoded.pose.position.x == pytest.approx((log_ns - 3000 - BASE_NS) / 1e7)
        if topic == '/mati_status':
            assert decoded.status[0].level == 1
            assert decoded.status[0].values[0].key == 'interval_s'
    assert metadata == [('mati_violation', {'loop': 'arm', 'interval_s': '0.25'})]


@pytest.mark.parametrize('options', LAYOUTS)
def test_round_trip_with_rosbags(tmp_path, options):
    messages = _sample(120)
    path = _write(tmp_path / 'bag.mcap', messages, **options)
    with AnyReader([path]) as reader:
        counts = {c.topic: (c.msgtype, c.msgcount) for c in reader.connections}
        assert counts == {
            '/header': ('std_msgs/msg/Header', 120), '/imu': ('sensor_msgs/msg/Imu', 60),
            '/pose': ('geometry_msgs/msg/PoseStamped', 40),
            '/mati_status': ('diagnostic_msgs/msg/DiagnosticArray', 12)}
        qos = reader.connections[0].ext.offered_qos_profiles[0]
        assert (qos.reliability.name, qos.durability.name) == ('RELIABLE', 'VOLATILE')
        got = [(c.topic, t, raw, reader.deserialize(raw, c.msgtype))
               for c, t, raw in reader.messages()]
    expected = sorted(messages, key=lambda m: m[3])
    assert [(t, log, bytes(raw)) for t, log, raw, _ in got] == [
        (m[0], m[3], m[2]) for m in expected]
    for _, _, raw, msg in got:
        assert _stamp_of(msg) == header_stamp_ns(bytes(raw))


@pytest.mark.parametrize('options', LAYOUTS)
def test_bag_reads_back_identically(tmp_path, options):
    messages = _sample()
    path = _write(tmp_path / 'bag.mcap', messages, **options)
    with open_bag(path) as bag:
        assert bag.topics == {
            '/header': 'std_msgs/msg/Header', '/imu': 'sensor_msgs/msg/Imu',
            '/pose': 'geometry_msgs/msg/PoseStamped',
            '/mati_status': 'diagnostic_msgs/msg/DiagnosticArray'}
        assert bag.topic_info('/imu').message_count == 150
        raw = list(bag.messages())
        assert [(m.topic, m.data, m.log_time_ns, m.publish_time_ns) for m in raw] == [
            (t, d, log, pub) for t, _, d, log, pub in messages]
        only_pose = list(bag.messages(['/pose']))
        assert len(only_pose) == 100 and {m.topic for m in only_pose} == {'/pose'}
        stamps = bag.stamps()
        receive = bag.stamps(['/imu', '/header'], stamp='receive')
        assert bag.metadata('mati_violation') == [
            ('mati_violation', {'loop': 'arm', 'interval_s': '0.25'})]
    for topic in bag.topics:
        scalar = [header_stamp_ns(d) for t, _, d, _, _ in messages if t == topic]
        assert stamps[topic].dtype == np.int64
        assert stamps[topic].tolist() == scalar
    assert receive['/imu'].tolist() == [m[3] for m in messages if m[0] == '/imu']
    assert list(receive) == ['/imu', '/header']


def test_stamps_follow_receive_order_and_read_big_endian(tmp_path):
    be = [b'\x00\x00\x00\x00' + struct.pack('>iII', 100 + i, 7, 2) + b'a\x00' for i in range(5)]
    log_times = [50, 10, 40, 20, 30]  # written out of receive order
    with BagWriter(tmp_path / 'be.mcap') as writer:
        for data, log_ns in zip(be, log_times, strict=True):
            writer.add_message('/be', 'std_msgs/msg/Header', data, log_ns, log_ns)
    with open_bag(tmp_path / 'be.mcap') as bag:
        stamps = bag.stamps()['/be']
        receive = bag.stamps(stamp='receive')['/be']
    by_receive = sorted(zip(log_times, be, strict=True))
    assert receive.tolist() == [10, 20, 30, 40, 50]
    assert stamps.tolist() == [header_stamp_ns(d) for _, d in by_receive]
    assert stamps.tolist()[0] == 101 * 10**9 + 7


def test_many_messages_vectorised_equals_scalar(tmp_path):
    # Long runs of equal sizes (the fast path) broken by odd ones, on two channels.
    messages = []
    for i in range(20_000):
        frame = 'base' if i % 997 else 'base_link_long'
        topic = '/a' if (i // 5000) % 2 == 0 or i % 7 else '/b'
        stamp = BASE_NS + i * 1_000_000
        messages.append((topic, 'std_msgs/msg/Header',
                         serialize_message(_header(stamp, frame)), stamp, stamp))
    for options in ({}, {'chunk_size': None}):
        path = _write(tmp_path / f'many_{len(options)}.mcap', messages, **options)
        with open_bag(path) as bag:
            stamps = bag.stamps()
        for topic in ('/a', '/b'):
            assert stamps[topic].tolist() == [
                header_stamp_ns(m[2]) for m in messages if m[0] == topic]


def test_malformed_and_headerless_topics(tmp_path):
    good = serialize_message(_header(BASE_NS))
    with BagWriter(tmp_path / 'bad.mcap') as writer:
        writer.add_message('/h', 'std_msgs/msg/Header', good, 1, 1)
        writer.add_message('/h', 'std_msgs/msg/Header', b'\x00\x01\x00', 2, 2)
        writer.add_message('/h', 'std_msgs/msg/Header', good, 3, 3)
        writer.add_message('/s', 'std_msgs/msg/String', b'\x00\x01\x00\x00\x01\x00\x00\x00\x00',
                           4, 4)
    with open_bag(tmp_path / 'bad.mcap') as bag:
        with pytest.raises(MalformedRecordError, match='malformed messages .*1 on /h'):
            bag.stamps(['/h'])
        assert bag.stamps(['/h'], on_malformed='drop')['/h'].tolist() == [BASE_NS, BASE_NS]
        with pytest.raises(UnsupportedBagError, match='/s .*does not start with a std_msgs/'):
            bag.stamps(['/s'])
        assert bag.stamps(['/s'], stamp='receive')['/s'].tolist() == [4]
        with pytest.raises(TopicNotFoundError, match='no topic /missing'):
            bag.stamps(['/missing'])
        with pytest.raises(ConfigError, match='stamp'):
            bag.stamps(['/h'], stamp='source')


def test_reading_errors_are_one_line_bag_errors(tmp_path):
    cases = {}
    cases['missing'] = tmp_path / 'nope.mcap'
    (tmp_path / 'empty.mcap').write_bytes(b'')
    cases['empty'] = tmp_path / 'empty.mcap'
    (tmp_path / 'text.mcap').write_text('hello world, this is not MCAP at all' * 3)
    cases['text'] = tmp_path / 'text.mcap'
    good = _write(tmp_path / 'good.mcap', _sample(50))
    data = good.read_bytes()
    (tmp_path / 'cut.mcap').write_bytes(data[:len(data) // 2])
    cases['cut'] = tmp_path / 'cut.mcap'
    corrupt = bytearray(data)
    # Break the length of the first record after the header record.
    header_len = struct.unpack_from('<Q', corrupt, 9)[0]
    struct.pack_into('<Q', corrupt, 8 + 9 + header_len + 1, 2**40)
    (tmp_path / 'corrupt.mcap').write_bytes(bytes(corrupt))
    cases['corrupt'] = tmp_path / 'corrupt.mcap'
    damaged = bytearray(data)
    damaged[len(data) // 3:len(data) // 3 + 40] = b'\xff' * 40  # inside a chunk's messages
    (tmp_path / 'damaged.mcap').write_bytes(bytes(damaged))
    cases['damaged'] = tmp_path / 'damaged.mcap'
    (tmp_path / 'emptydir').mkdir()
    cases['emptydir'] = tmp_path / 'emptydir'
    messages, kinds = {}, {}
    for name, path in cases.items():
        with pytest.raises(BagError) as error:
            with open_bag(path) as bag:
                bag.stamps()
        text = str(error.value)
        assert '\n' not in text and str(path) in text, (name, text)
        messages[name] = text
        kinds[name] = type(error.value)
    assert kinds == {'missing': BagNotFoundError, 'empty': UnreadableBagError,
                     'text': UnreadableBagError, 'cut': TruncatedBagError,
                     'corrupt': MalformedRecordError, 'damaged': MalformedRecordError,
                     'emptydir': BagNotFoundError}
    assert 'no such file' in messages['missing']
    assert 'not an MCAP file' in messages['text']
    assert 'recover' in messages['cut']
    assert 'corrupt or truncated record' in messages['corrupt']
    assert 'fails its CRC' in messages['damaged']


def test_rosbag2_directory_written_by_rosbags(tmp_path):
    store = get_typestore(Stores.ROS2_JAZZY)
    msg_type = 'sensor_msgs/msg/Imu'
    bag_dir = tmp_path / 'rosbag2_dir'
    data = [serialize_message(Imu(header=_header(BASE_NS + i * 5_000_000)))
            for i in range(100)]
    with RosbagsWriter(bag_dir, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        connection = writer.add_connection('/imu', msg_type, typestore=store)
        for i, raw in enumerate(data):
            writer.write(connection, BASE_NS + i * 5_000_000 + 1000, raw)
    assert (bag_dir / 'metadata.yaml').is_file()
    with open_bag(bag_dir) as bag:
        assert bag.topics == {'/imu': msg_type}
        assert bag.stamps()['/imu'].tolist() == [BASE_NS + i * 5_000_000 for i in range(100)]
        assert [m.data for m in bag.messages()] == data
    with AnyReader([bag_dir]) as reader:
        assert [bytes(raw) for _, _, raw in reader.messages()] == data


def test_directory_of_split_files(tmp_path):
    messages = [m for m in _sample(400) if m[0] == '/header']
    finished = []
    with SplitWriter(tmp_path / 'split', 'run', 4096, on_finish=finished.append) as split:
        for topic, msg_type, data, log_ns, pub_ns in messages:
            split.add_message(topic, msg_type, data, log_ns, pub_ns)
        split.add_metadata('note', {'k': 'v'})
    files = sorted((tmp_path / 'split').iterdir())
    assert len(files) >= 5
    assert all(p.suffix == '.mcap' for p in files)  # no .part left
    assert finished == split.finished_files
    assert [p.name for p in finished] == [f'run_{n}.mcap' for n in range(len(finished))]
    # A file ends at the first message past 4096 bytes, plus its summary (schema repeated).
    assert all(4096 <= p.stat().st_size < 4096 + 3072 for p in finished[:-1])
    os.rename(finished[1], tmp_path / 'split' / 'run_10.mcap')  # natural order: 2 before 10
    finished.append(finished.pop(1).with_name('run_10.mcap'))
    with open_bag(tmp_path / 'split') as bag:
        assert bag.files == tuple(finished)
        assert bag.stamps()['/header'].tolist() == [header_stamp_ns(m[2]) for m in messages]
        assert bag.metadata() == [('note', {'k': 'v'})]
    with AnyReader(finished[:3]) as reader:
        assert sum(1 for _ in reader.messages()) > 0


@pytest.mark.parametrize('compression', ['none', 'zstd'])
def test_bytes_written_counts_the_open_chunk_uncompressed(tmp_path, compression):
    # What a split compares with max_bytes: the file so far plus the chunk still in memory,
    # whose uncompressed size the chunk record states once it is written.
    path = tmp_path / 'size.mcap'
    writer = BagWriter(path, chunk_size=1 << 20, compression=compression,
                       flush_interval_s=1000.0)
    messages = [m for m in _sample(200) if m[0] == '/header']
    for topic, msg_type, data, log_ns, pub_ns in messages[:60]:
        writer.add_message(topic, msg_type, data, log_ns, pub_ns)
    writer.add_metadata('between', {'k': 'v'})  # written at once, beside the open chunk
    for topic, msg_type, data, log_ns, pub_ns in messages[60:]:
        writer.add_message(topic, msg_type, data, log_ns, pub_ns)
    counted = writer.bytes_written
    writer.flush()
    on_disk = writer.temp_path.stat().st_size
    assert writer.bytes_written == on_disk
    writer.finish()
    with open(path, 'rb') as stream:
        (chunk,) = make_reader(stream).get_summary().chunk_indexes
    assert counted == chunk.chunk_start_offset + chunk.uncompressed_size
    assert on_disk > chunk.chunk_start_offset + chunk.chunk_length  # the message indexes


def test_temporary_name_then_rename(tmp_path):
    path = tmp_path / 'event.mcap'
    writer = BagWriter(path)
    writer.add_message('/h', 'std_msgs/msg/Header', serialize_message(_header(5)), 1, 1)
    writer.flush()
    assert not path.exists()
    assert writer.temp_path == tmp_path / 'event.mcap.part' and writer.temp_path.exists()
    assert writer.finish() == path
    assert writer.finish() == path  # idempotent
    assert path.exists() and not writer.temp_path.exists()
    with pytest.raises(BagError, match='already finished'):
        writer.add_message('/h', 'std_msgs/msg/Header', b'', 2, 2)
    with pytest.raises(ConfigError, match='unknown message type'):
        with BagWriter(tmp_path / 'x.mcap') as bad:
            bad.add_message('/u', 'no_pkg/msg/Nothing', b'\x00\x01\x00\x00', 1, 1)
    with BagWriter(tmp_path / 'raw.mcap', allow_unknown_types=True) as lenient:
        lenient.add_message('/u', 'no_pkg/msg/Nothing', b'\x00\x01\x00\x00', 1, 1)
    with open_bag(tmp_path / 'raw.mcap') as bag:
        assert bag.topics == {'/u': ''}
        assert [m.data for m in bag.messages()] == [b'\x00\x01\x00\x00']
        with pytest.raises(BagError) as error:
            bag.stamps(['/u'])
        assert '()' not in str(error.value)
        assert 'topic /u was recorded without a schema, so its type is unknown' in str(
            error.value)
        assert bag.stamps(['/u'], stamp='receive')['/u'].tolist() == [1]
    assert 'reliability: best_effort' in offered_qos_yaml(reliability='best_effort')


_KILLED_WRITER = textwrap.dedent("""
    import struct, sys, time
    from mati_monitor.bag import BagWriter

    def header(i):
        return b'\\x00\\x01\\x00\\x00' + struct.pack('<iII', i, 0, 5) + b'base\\x00'

    writer = BagWriter(sys.argv[1], flush_interval_s=0.02)
    i = 0
    while True:
        writer.add_message('/h', 'std_msgs/msg/Header', header(i), i + 1, i + 1)
        if i == 2000:
            writer.flush()
            print('ready', flush=True)
        if i > 2000:
            time.sleep(0.0002)
        i += 1
""")


def test_recover_after_sigkill(tmp_path):
    final = tmp_path / 'killed.mcap'
    proc = subprocess.Popen([sys.executable, '-c', _KILLED_WRITER, str(final)],
                            stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == 'ready'
        time.sleep(0.3)
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
    assert proc.returncode == -signal.SIGKILL
    part = tmp_path / 'killed.mcap.part'
    assert part.exists() and not final.exists()
    with pytest.raises(TruncatedBagError, match='no footer'):
        open_bag(part)
    result = recover(part)
    assert result.path == final
    assert result.messages > 2000
    with open_bag(final) as bag:
        stamps = bag.stamps()['/h']
    assert stamps.tolist() == [i * 10**9 for i in range(result.messages)]
    with open(final, 'rb') as stream:
        count = sum(1 for _ in make_reader(stream).iter_messages())
    assert count == result.messages
    with AnyReader([final]) as reader:
        assert reader.message_count == result.messages


@pytest.mark.parametrize('options', LAYOUTS)
def test_recover_every_truncation_keeps_a_prefix(tmp_path, options):
    messages = [m for m in _sample(200) if m[0] in ('/header', '/imu')]
    path = _write(tmp_path / 'full.mcap', messages, flush_interval_s=1e-6, **options)
    data = path.read_bytes()
    previous = -1
    for cut in range(200, len(data), max(1, len(data) // 40)):
        cut_path = tmp_path / f'cut_{cut}.mcap.part'
        cut_path.write_bytes(data[:cut])
        try:
            result = recover(cut_path, tmp_path / f'cut_{cut}.mcap')
        except BagError as exc:  # only before the first message is complete
            assert 'no message could be recovered' in str(exc) and previous <= 0
            assert not (tmp_path / f'cut_{cut}.mcap').exists()
            continue
        assert result.messages >= previous  # longer input never recovers fewer messages
        previous = result.messages
        with open_bag(result.path) as bag:
            got = [(m.topic, m.data) for m in bag.messages()]
        assert got == [(m[0], m[2]) for m in messages[:result.messages]]
    whole = recover(path, tmp_path / 'again.mcap')
    assert whole.messages == len(messages) and whole.lost_bytes == 0
    with open_bag(whole.path) as bag:
        assert bag.metadata() == [('mati_violation', {'loop': 'arm', 'interval_s': '0.25'})]


def test_recover_rejects_non_mcap(tmp_path):
    (tmp_path / 'junk.mcap').write_bytes(b'not an mcap file at all')
    with pytest.raises(BagError, match='not an MCAP file'):
        recover(tmp_path / 'junk.mcap')
    with pytest.raises(BagError, match='no such file'):
        recover(tmp_path / 'absent.mcap')


def _recover_cli(capsys, *args):
    from mati_monitor.cli.main import main

    code = main(['recover', *map(str, args)])
    out, err = capsys.readouterr()
    return code, out, err


def test_recover_refuses_bad_outputs_in_one_line_and_leaves_nothing(tmp_path, capsys):
    source = _write(tmp_path / 'full.mcap', _sample(20))
    existing = tmp_path / 'taken.mcap'
    existing.write_bytes(b'keep me')
    (tmp_path / 'existing_dir').mkdir()
    cases = {tmp_path / 'nonexistent' / 'dir' / 'x.mcap': 'directory',
             tmp_path / 'existing_dir': 'is a directory',
             existing: 'exists; it is not overwritten',
             source: 'is the input',
             tmp_path / 'taken.mcap' / 'x.mcap': 'does not exist'}
    before = sorted(p.name for p in tmp_path.rglob('*'))
    for target, reason in cases.items():
        code, out, err = _recover_cli(capsys, source, '-o', target)
        assert code == 2 and out == '', target
        assert err.startswith('mati recover: error: ') and err.count('\n') == 1, err
        assert reason in err and 'Traceback' not in err, err
    assert sorted(p.name for p in tmp_path.rglob('*')) == before
    assert existing.read_bytes() == b'keep me'


def test_recover_never_overwrites_by_default(tmp_path):
    source = _write(tmp_path / 'full.mcap', _sample(20))
    first, second = recover(source), recover(source)
    assert (first.path.name, second.path.name) == ('full_recovered.mcap',
                                                   'full_recovered_1.mcap')
    part = tmp_path / 'x.mcap.part'
    part.write_bytes(source.read_bytes())
    (tmp_path / 'x.mcap').write_bytes(b'an older file')
    assert recover(part).path.name == 'x_recovered.mcap'
    assert (tmp_path / 'x.mcap').read_bytes() == b'an older file'


def test_recover_cleans_up_its_temporary_files_on_a_write_failure(tmp_path, monkeypatch):
    import errno

    from mati_monitor.bag import _writer as writer

    tmp_path = tmp_path / 'out'     # a directory of its own (the fixture's cache is beside it)
    tmp_path.mkdir()
    source = _write(tmp_path / 'full.mcap', _sample(20))

    def full_disk(self):
        raise OSError(errno.ENOSPC, 'No space left on device')

    monkeypatch.setattr(writer.BagWriter, 'finish', full_disk)
    with pytest.raises(BagError, match='No space left on device') as error:
        recover(source, tmp_path / 'out.mcap')
    assert '\n' not in str(error.value)
    assert [p.name for p in tmp_path.iterdir()] == ['full.mcap']


def test_recover_empty_recording_and_nothing_recoverable(tmp_path, capsys):
    writer = BagWriter(tmp_path / 'empty.mcap')
    writer.abandon()  # killed before its first message: magic and header only
    part = tmp_path / 'empty.mcap.part'
    code, out, err = _recover_cli(capsys, part)
    assert code == 0 and 'recovered 0 message(s) into' in out
    assert err == (f'mati recover: warning: {part} holds no message; '
                   f'{tmp_path / "empty.mcap"} is an empty recording\n')
    with open_bag(tmp_path / 'empty.mcap') as bag:
        assert bag.topics == {}
    # Data was there but no message survived: an error, and no output.
    cut = tmp_path / 'cut.mcap.part'
    data = _write(tmp_path / 'full.mcap', _sample(50), chunk_size=None).read_bytes()
    first_message = data.index(b'\x05')  # an opcode byte could occur earlier; cut before it
    cut.write_bytes(data[:first_message + 20])
    code, out, err = _recover_cli(capsys, cut)
    assert code == 2 and out == ''
    assert err == f'mati recover: error: no message could be recovered from {cut}\n'
    assert not (tmp_path / 'cut.mcap').exists()
    assert not [p for p in tmp_path.iterdir() if 'recovering' in p.name]


def test_recover_skips_a_damaged_chunk_and_keeps_the_later_ones(tmp_path, capsys):
    messages = _sample(300)
    path = _write(tmp_path / 'full.mcap', messages, chunk_size=2048)
    with open(path, 'rb') as stream:
        chunks = sorted(make_reader(stream).get_summary().chunk_indexes,
                        key=lambda c: c.chunk_start_offset)
    assert len(chunks) > 10
    victim = chunks[len(chunks) // 2]  # messages only (the first chunks hold the schemas)
    data = bytearray(path.read_bytes())
    middle = victim.chunk_start_offset + victim.chunk_length // 2
    data[middle:middle + 16] = b'\xee' * 16
    footer = data.rindex(b'\x0f')  # no summary, no footer: as left by a killed writer
    damaged = tmp_path / 'damaged.mcap.part'
    damaged.write_bytes(bytes(data[:chunks[-1].chunk_start_offset + chunks[-1].chunk_length]))
    assert footer > chunks[-1].chunk_start_offset
    result = recover(damaged)
    assert result.damaged_chunks == 1 and result.lost_bytes == 0
    expected = [m for m in messages
                if not victim.message_start_time <= m[3] <= victim.message_end_time]
    assert 0 < result.messages == len(expected) < len(messages)
    with open_bag(result.path) as bag:
        assert [(m.topic, m.data) for m in bag.messages()] == [(m[0], m[2]) for m in expected]
    result.path.unlink()
    code, out, _ = _recover_cli(capsys, damaged)
    first, second = out.splitlines()
    assert code == 0 and first.endswith(', 1 damaged chunk(s) skipped')
    # The recovered .part is renamed, so that the node stops listing it at start.
    assert second.startswith(f'{damaged} renamed to {damaged.name}.recovered')
    assert not damaged.exists()


def test_qos_for_gives_each_channel_its_publishers_profile(tmp_path):
    offered = offered_qos_yaml(reliability='best_effort', depth=5)

    def qos_for(topic):
        if topic == '/broken':
            raise RuntimeError('graph lookup failed')
        return offered if topic == '/known' else None

    data = serialize_message(_header(BASE_NS))
    with SplitWriter(tmp_path, 'run', 10**6, qos_for=qos_for) as split:
        for topic in ('/known', '/unknown', '/broken'):
            split.add_message(topic, 'std_msgs/msg/Header', data, BASE_NS, BASE_NS)
    with open_bag(tmp_path / 'run_0.mcap') as bag:
        qos = {topic: bag.topic_info(topic).metadata['offered_qos_profiles']
               for topic in bag.topics}
    assert qos == {'/known': offered, '/unknown': offered_qos_yaml(),
                   '/broken': offered_qos_yaml()}


def test_finish_cut_short_after_the_footer_completes_on_the_next_call(tmp_path, monkeypatch):
    path = tmp_path / 'cut.mcap'
    writer = BagWriter(path, fsync=True)
    messages = _sample(20)
    for item in messages:
        writer.add_message(*item)
    real_fsync, calls = os.fsync, []

    def interrupted(fd):
        calls.append(fd)
        if len(calls) == 1:
            raise KeyboardInterrupt   # Ctrl-C while the finished file is synced
        real_fsync(fd)

    monkeypatch.setattr(os, 'fsync', interrupted)
    with pytest.raises(KeyboardInterrupt):
        writer.finish()
    assert writer.finished and writer.temp_path.exists() and not path.exists()
    assert writer.finish() == path               # resumed: synced, renamed
    assert len(calls) == 2 and path.exists() and not writer.temp_path.exists()
    assert writer.finish() == path               # and idempotent
    with open(path, 'rb') as stream:
        assert make_reader(stream).get_summary().statistics.message_count == len(messages)


def test_finish_cut_short_in_the_summary_leaves_a_recoverable_part(tmp_path):
    path = tmp_path / 'cut.mcap'
    writer = BagWriter(path)
    messages = _sample(20)
    for item in messages:
        writer.add_message(*item)
    writer.flush()

    def interrupted():
        raise KeyboardInterrupt

    writer._writer.finish = interrupted
    with pytest.raises(KeyboardInterrupt):
        writer.finish()
    with pytest.raises(BagError, match='interrupted while the summary was written; mati '
                                       'recover restores the file'):
        writer.finish()
    assert writer.temp_path.exists() and not path.exists()
    assert recover(writer.temp_path).messages == len(messages)

