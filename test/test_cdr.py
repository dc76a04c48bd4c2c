"""Header stamps read from raw CDR bytes, checked against real rclpy serialization."""

import struct

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PointStamped, PoseStamped
from hypothesis import given, settings
from hypothesis import strategies as st
from rclpy import serialization
from sensor_msgs.msg import Imu
from std_msgs.msg import Header, String

from mati_monitor.bag import _cdr as cdr
from mati_monitor.bag._cdr import (
    MalformedMessageError,
    gather_u64_le,
    has_header,
    header_stamp_ns,
    header_stamps_at,
    header_stamps_ns,
    starts_with_header,
)
from mati_monitor.errors import ConfigError, MatiError, UnsupportedBagError

STAMPS = [(0, 0), (1, 999_999_999), (1_765_000_000, 123_456_789), (-2, 300_000_000),
          (2**31 - 1, 999_999_999), (-2**31, 0)]


def _header(sec: int, nanosec: int, frame: str = 'base_link') -> Header:
    return Header(stamp=Time(sec=sec, nanosec=nanosec), frame_id=frame)


def _big_endian(sec: int, nanosec: int, frame: bytes = b'map') -> bytes:
    """std_msgs/Header in big-endian CDR (what a big-endian host would send)."""
    return (b'\x00\x00\x00\x00' + struct.pack('>iII', sec, nanosec, len(frame) + 1) + frame
            + b'\x00')


@pytest.mark.parametrize(('sec', 'nanosec'), STAMPS)
def test_header_stamp_of_real_messages(sec, nanosec):
    expected = sec * 10**9 + nanosec
    header = _header(sec, nanosec)
    messages = [
        header,
        Imu(header=header),
        PoseStamped(header=header),
        DiagnosticArray(header=header, status=[DiagnosticStatus(
            name='x', values=[KeyValue(key='k', value='v')])]),
    ]
    for msg in messages:
        data = serialization.serialize_message(msg)
        assert data[1] == 1  # this host writes little endian
        assert header_stamp_ns(data) == expected


@pytest.mark.parametrize(('sec', 'nanosec'), STAMPS)
def test_big_endian_stamp(sec, nanosec):
    assert header_stamp_ns(_big_endian(sec, nanosec)) == sec * 10**9 + nanosec
    stamps, valid = header_stamps_ns([_big_endian(sec, nanosec)])
    assert valid.tolist() == [True]
    assert stamps.tolist() == [sec * 10**9 + nanosec]


def test_malformed_messages_raise_one_error_type():
    with pytest.raises(MalformedMessageError, match='too short'):
        header_stamp_ns(b'\x00\x01\x00\x00\x01\x00\x00\x00')
    with pytest.raises(MalformedMessageError, match='encapsulation 0x0003'):
        header_stamp_ns(b'\x00\x03\x00\x00' + bytes(8))
    with pytest.raises(MalformedMessageError, match='encapsulation 0x0100'):
        header_stamp_ns(b'\x01\x00\x00\x00' + bytes(8))
    error = pytest.raises(MalformedMessageError, header_stamp_ns, b'')
    assert isinstance(error.value, MatiError)
    assert isinstance(error.value, ValueError)


def test_vectorised_matches_scalar_on_real_messages():
    buffers = [serialization.serialize_message(_header(i * 7919 - 50_000, (i * 104_729) % 10**9,
                                                       'f' * (i % 5)))
               for i in range(2000)]
    buffers += [_big_endian(i, i * 3) for i in range(50)]
    stamps, valid = header_stamps_ns(buffers)
    assert stamps.dtype == np.int64
    assert valid.all()
    assert stamps.tolist() == [header_stamp_ns(b) for b in buffers]


def test_vectorised_marks_invalid_messages():
    good = serialization.serialize_message(_header(5, 6))
    buffers = [good, b'', b'\x00\x01', b'\x00\x02' + good[2:], good[:11], good[:12], good]
    stamps, valid = header_stamps_ns(buffers)
    assert valid.tolist() == [True, False, False, False, False, True, True]
    assert stamps.tolist() == [5_000_000_006, 0, 0, 0, 0, 5_000_000_006, 5_000_000_006]
    empty_stamps, empty_valid = header_stamps_ns([])
    assert empty_stamps.size == 0 and empty_valid.size == 0


def test_stamps_at_offsets_inside_one_buffer():
    parts = [b'xyz', serialization.serialize_message(_header(1, 2)), b'q',
             _big_endian(3, 4)]
    joined = np.frombuffer(b''.join(parts), dtype=np.uint8)
    offsets = np.array([3, 3 + len(parts[1]) + 1, joined.size - 5])
    lengths = np.array([len(parts[1]), len(parts[3]), 20])  # the last one runs past the end
    stamps, valid = header_stamps_at(joined, offsets, lengths)
    assert valid.tolist() == [True, True, False]
    assert stamps[:2].tolist() == [1_000_000_002, 3_000_000_004]


@settings(max_examples=200, deadline=None)
@given(st.lists(st.one_of(
    st.binary(max_size=40),
    st.tuples(st.integers(-2**31, 2**31 - 1), st.integers(0, 2**32 - 1), st.booleans(),
              st.binary(max_size=12)).map(
        lambda t: (b'\x00\x01\x00\x00' + struct.pack('<iI', t[0], t[1]) if t[2]
                   else b'\x00\x00\x00\x00' + struct.pack('>iI', t[0], t[1])) + t[3])),
    max_size=30))
def test_vectorised_equals_scalar_property(buffers):
    stamps, valid = header_stamps_ns(buffers)
    for data, stamp, ok in zip(buffers, stamps.tolist(), valid.tolist(), strict=True):
        try:
            expected = header_stamp_ns(data)
        except MalformedMessageError:
            assert not ok
        else:
            assert ok and stamp == expected


def test_gather_u64_le_at_every_alignment_and_both_ends():
    rng = np.random.default_rng(11)
    raw = rng.integers(0, 256, 4099, dtype=np.uint8)
    for start in range(9):  # buffers starting at every alignment
        buffer = raw[start:]
        positions = np.concatenate([np.arange(buffer.size - 7),
                                    rng.integers(0, buffer.size - 7, 500)])
        expected = [struct.unpack_from('<Q', buffer.tobytes(), p)[0] for p in positions]
        assert gather_u64_le(buffer, positions).tolist() == expected


def test_many_little_endian_stamps_take_the_word_path_exactly():
    # More than 64 messages, all little endian: one 8-byte read per stamp, at odd offsets.
    messages = [serialization.serialize_message(_header(sec, 999_999_999 - sec % 10**9,
                                                        'f' * (sec % 7)))
                for sec in range(-300, 2**31 - 1, 2**31 // 500)]
    stamps, valid = header_stamps_ns(messages)
    assert valid.all() and len(messages) > 64
    assert stamps.tolist() == [header_stamp_ns(data) for data in messages]


@pytest.mark.parametrize(('msg_type', 'expected'), [
    ('std_msgs/msg/Header', True),
    ('sensor_msgs/msg/Imu', True),
    ('geometry_msgs/msg/PoseStamped', True),
    ('diagnostic_msgs/msg/DiagnosticArray', True),
    ('sensor_msgs/msg/JointState', True),
    ('std_msgs/msg/String', False),
    ('geometry_msgs/msg/Pose', False),
    ('builtin_interfaces/msg/Time', False),
])
def test_has_header_of_installed_types(msg_type, expected):
    assert has_header(msg_type) is expected


def test_has_header_from_a_definition_text():
    with_constants = '# comment first\nuint8 MODE_A=1\nuint8 MODE_B = 2\n\nHeader header\nint8 x\n'
    assert has_header('my_pkg/msg/Stamped', with_constants)
    assert has_header('my_pkg/msg/Other', 'std_msgs/Header h  # another name\nint8 x\n')
    assert not has_header('my_pkg/msg/Late', 'int8 x\nstd_msgs/Header header\n')
    assert not has_header('my_pkg/msg/Arr', 'std_msgs/Header[] headers\n')
    assert not has_header('my_pkg/msg/Empty', '# nothing\n')
    full = ('int8 x\n\n' + '=' * 80 + '\nMSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\n')
    assert not has_header('my_pkg/msg/Dep', full)  # only the root counts


def test_has_header_unknown_type():
    with pytest.raises(ConfigError, match='unknown message type'):
        has_header('no_such_pkg/msg/Nothing')
    # A given definition needs no installed type.
    assert not has_header('no_such_pkg/msg/Nothing', 'int32 a\n')


def test_starts_with_header_looks_at_the_first_field_type_only():
    assert starts_with_header('std_msgs/msg/Header', [])
    assert starts_with_header('std_msgs/Header', ['builtin_interfaces/Time', 'string'])
    assert starts_with_header('a/msg/B', ['std_msgs/Header', 'int8'])
    assert starts_with_header('a/msg/B', iter(['std_msgs/msg/Header']))
    assert not starts_with_header('a/msg/B', ['int8', 'std_msgs/Header'])
    assert not starts_with_header('a/msg/B', ['sequence<std_msgs/Header>'])
    assert not starts_with_header('a/msg/B', [])
    with pytest.raises(ConfigError, match='not of the form'):
        starts_with_header('B', ['std_msgs/Header'])


def test_node_and_replay_decide_header_stamps_by_one_rule(tmp_path, monkeypatch):
    """The node (``ros.graph.has_header``, from the installed definition) and replay (from the
    bag's schema) both come to :func:`starts_with_header`, and agree: a Header first field
    named ``header``, one named otherwise, a bare Header and a type without one."""
    from mati_monitor.bag import BagWriter, open_bag
    from mati_monitor.ros import _graph as graph

    share = tmp_path / 'prefix' / 'share' / 'mati_test_msgs' / 'msg'
    share.mkdir(parents=True)
    (share / 'Tagged.msg').write_text('uint8 KIND=1\nstd_msgs/Header source  # not "header"\n'
                                      'int8 x\n')
    monkeypatch.setenv('AMENT_PREFIX_PATH', str(tmp_path / 'prefix'))
    stamp = serialization.serialize_message(_header(5, 6))
    cases = {  # type: (expected, a message of it)
        'geometry_msgs/msg/PointStamped': (True, serialization.serialize_message(
            PointStamped(header=_header(5, 6)))),
        'mati_test_msgs/msg/Tagged': (True, stamp + b'\x07'),
        'std_msgs/msg/Header': (True, stamp),
        'std_msgs/msg/String': (False, serialization.serialize_message(String(data='x'))),
    }
    asked = []
    rule = cdr.starts_with_header

    def spy(msg_type, field_types):
        decision = rule(msg_type, field_types)
        asked.append((msg_type, decision))
        return decision

    monkeypatch.setattr(cdr, 'starts_with_header', spy)
    path = tmp_path / 'rule.mcap'
    with BagWriter(path) as writer:
        for number, (msg_type, (_, data)) in enumerate(cases.items()):
            writer.add_message(f'/t{number}', msg_type, data, 10**9, 10**9)
    node_side = {}
    for msg_type, (expected, _) in cases.items():
        asked.clear()
        node_side[msg_type] = graph.has_header(msg_type)
        assert asked == [(msg_type, expected)]
    # Replay reads the schema stored in the bag: the .msg file is not needed any more.
    monkeypatch.delenv('AMENT_PREFIX_PATH')
    with pytest.raises(ConfigError):
        graph.has_header('mati_test_msgs/msg/Tagged')
    with open_bag(path) as bag:
        for number, (msg_type, (expected, _)) in enumerate(cases.items()):
            asked.clear()
            topic = f'/t{number}'
            if expected:
                assert bag.stamps([topic])[topic].tolist() == [5 * 10**9 + 6]
            else:
                with pytest.raises(UnsupportedBagError, match='does not start with a std_msgs'):
                    bag.stamps([topic])
            assert asked == [(msg_type, expected)]
            assert node_side[msg_type] is expected
