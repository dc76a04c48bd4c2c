"""Full ``ros2msg`` definitions as rosbag2 writes them, decodable by mcap_ros2."""

import sys
from pathlib import Path

import pytest
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from mcap.records import Schema
from mcap_ros2.decoder import DecoderFactory
from rclpy.serialization import serialize_message
from sensor_msgs.msg import Imu
from std_msgs.msg import Header

from mati_monitor.bag._msgdefs import (
    definition_text,
    dependencies,
    normalize_type,
    root_definition,
    search_prefixes,
)
from mati_monitor.errors import ConfigError

SEP = '=' * 80
SHARE = Path(sys.prefix) / 'share'


def _msg(pkg: str, name: str) -> str:
    return (SHARE / pkg / 'msg' / f'{name}.msg').read_text()


def _sections(text: str) -> list[str]:
    return [line[len('MSG: '):] for line in text.splitlines() if line.startswith('MSG: ')]


def test_header_definition_is_exactly_what_rosbag2_writes():
    expected = (_msg('std_msgs', 'Header') + f'\n{SEP}\nMSG: builtin_interfaces/Time\n'
                + _msg('builtin_interfaces', 'Time'))
    assert definition_text('std_msgs/msg/Header') == expected
    assert definition_text('std_msgs/Header') == expected


def test_dependencies_sorted_depth_first_each_once():
    imu = definition_text('sensor_msgs/msg/Imu')
    assert imu.startswith(_msg('sensor_msgs', 'Imu'))
    # Sorted per file (std::set in rosbag2), recursion right after each dependency.
    assert _sections(imu) == ['geometry_msgs/Quaternion', 'geometry_msgs/Vector3',
                              'std_msgs/Header', 'builtin_interfaces/Time']
    diag = definition_text('diagnostic_msgs/msg/DiagnosticArray')
    assert _sections(diag) == ['diagnostic_msgs/DiagnosticStatus', 'diagnostic_msgs/KeyValue',
                               'std_msgs/Header', 'builtin_interfaces/Time']
    for text in (imu, diag):
        names = _sections(text)
        assert len(names) == len(set(names))
        assert text.count(SEP) == len(names)
    assert root_definition(imu) == _msg('sensor_msgs', 'Imu') + '\n'


def test_dependency_parser_handles_the_msg_grammar():
    text = '\n'.join([
        '# comment with Foo bar',
        'Header header',
        'int32[] ints',
        'float64[9] fixed',
        'string<=8 short_name',
        'string<=8[<=3] names',
        'wstring wide',
        'uint8 CONSTANT=3',
        'Point[<=10] points   # same package',
        'geometry_msgs/Pose[] poses',
        'geometry_msgs/msg/Twist twist',
        '  builtin_interfaces/Time  stamp',
    ])
    assert dependencies(text, 'my_pkg') == [
        'builtin_interfaces/Time', 'geometry_msgs/Pose', 'geometry_msgs/Twist',
        'my_pkg/Point', 'std_msgs/Header']


def test_type_names():
    assert normalize_type('a_pkg/Type') == 'a_pkg/msg/Type'
    assert normalize_type('a_pkg/msg/Type') == 'a_pkg/msg/Type'
    for bad in ('Type', 'a/b/c/d', 'a_pkg/srv/Type', '1pkg/Type', ''):
        with pytest.raises(ConfigError, match='pkg/msg/Type'):
            normalize_type(bad)


def test_unknown_type_is_a_config_error():
    with pytest.raises(ConfigError, match='unknown message type no_such_pkg/msg/Thing'):
        definition_text('no_such_pkg/msg/Thing')
    with pytest.raises(ConfigError, match='unknown message type std_msgs/msg/NoSuchType'):
        definition_text('std_msgs/msg/NoSuchType')


def test_ament_prefix_path_is_searched_first(tmp_path, monkeypatch):
    share = tmp_path / 'share' / 'my_pkg' / 'msg'
    share.mkdir(parents=True)
    (share / 'Stamped.msg').write_text('Header header\nPoint[] points\nstring<=5 tag\n')
    (share / 'Point.msg').write_text('float64 x\nfloat64 y\n')
    monkeypatch.setenv('AMENT_PREFIX_PATH', str(tmp_path))
    assert search_prefixes()[0] == tmp_path
    text = definition_text('my_pkg/msg/Stamped')
    assert _sections(text) == ['my_pkg/Point', 'std_msgs/Header', 'builtin_interfaces/Time']
    assert text.startswith('Header header\nPoint[] points\n')


def test_mcap_ros2_decodes_with_these_schemas():
    factory = DecoderFactory()
    header = Header(stamp=Time(sec=12, nanosec=34), frame_id='imu_link')
    cases = [
        ('std_msgs/msg/Header', header),
        ('sensor_msgs/msg/Imu', Imu(header=header, orientation_covariance=[1.0] * 9)),
        ('diagnostic_msgs/msg/DiagnosticArray', DiagnosticArray(header=header, status=[
            DiagnosticStatus(level=DiagnosticStatus.WARN, name='loop', message='late',
                             values=[KeyValue(key='interval_s', value='0.2')])])),
    ]
    for schema_id, (msg_type, msg) in enumerate(cases, start=1):
        schema = Schema(id=schema_id, name=msg_type, encoding='ros2msg',
                        data=definition_text(msg_type).encode())
        decoded = factory.decoder_for('cdr', schema)(serialize_message(msg))
        stamp = decoded.stamp if msg_type == 'std_msgs/msg/Header' else decoded.header.stamp
        assert (stamp.sec, stamp.nanosec) == (12, 34)
        if msg_type == 'sensor_msgs/msg/Imu':
            assert list(decoded.orientation_covariance) == [1.0] * 9
        if msg_type == 'diagnostic_msgs/msg/DiagnosticArray':
            status = decoded.status[0]
            assert (status.level, status.name, status.values[0].value) == (1, 'loop', '0.2')
