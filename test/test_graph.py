"""The node's graph helpers (mati_monitor.ros._graph), in-process: no node, no rclpy.init."""

import pytest
import yaml

from mati_monitor.bag._cdr import has_header as bag_has_header
from mati_monitor.bag._cdr import header_stamp_ns
from mati_monitor.bag._msgdefs import search_prefixes
from mati_monitor.errors import ConfigError
from mati_monitor.ros._graph import full_type_name, has_header, message_class, offered_qos_yaml


def _installed_types() -> list[str]:
    types = set()
    for prefix in search_prefixes():
        for path in (prefix / 'share').glob('*/msg/*.msg'):
            types.add(f'{path.parent.parent.name}/msg/{path.stem}')
    return sorted(types)


def _first_header(msg):
    """The Header the stamp is read from: the message itself or its first field."""
    if type(msg).__name__ == 'Header':
        return msg
    return getattr(msg, next(iter(msg.get_fields_and_field_types())))


def test_node_and_replay_share_one_header_rule_and_it_finds_the_stamp():
    # The node used to demand a first field *named* header, replay only its type: for every
    # installed type both now give one answer, and where it is yes the stamp really is
    # where header_stamp_ns reads it.
    from rclpy.serialization import serialize_message

    types = _installed_types()
    assert len(types) > 50, types
    with_header = 0
    for msg_type in types:
        answer = has_header(msg_type)
        assert answer == bag_has_header(msg_type), msg_type
        if not answer:
            continue
        msg = message_class(msg_type)()
        header = _first_header(msg)
        header.stamp.sec, header.stamp.nanosec = 1234, 5678
        assert header_stamp_ns(serialize_message(msg)) == 1234 * 10**9 + 5678, msg_type
        with_header += 1
    assert with_header >= 20
    assert has_header('std_msgs/Header') and has_header('geometry_msgs/PointStamped')
    assert not has_header('std_msgs/msg/String')


def test_has_header_of_a_type_without_definition_is_a_config_error():
    with pytest.raises(ConfigError):
        has_header('no_such_pkg/msg/Nothing')


@pytest.mark.parametrize('msg_type, expected', [
    ('std_msgs/Header', 'std_msgs/msg/Header'),
    ('std_msgs/msg/Header', 'std_msgs/msg/Header'),
])
def test_full_type_name(msg_type, expected):
    assert full_type_name(msg_type) == expected


@pytest.mark.parametrize('msg_type, match', [
    ('std_msgs/msg/Nope', 'unknown message type'),
    ('no_such_pkg/Thing', 'unknown message type'),
    ('std_msgs/srv/Header', 'not of the form pkg/msg/Type'),
    ('Header', 'not of the form pkg/msg/Type'),
])
def test_message_class_refuses_with_one_line(msg_type, match):
    with pytest.raises(ConfigError, match=match):
        message_class(msg_type)


def test_offered_qos_of_discovered_publishers():
    from rclpy.duration import Duration
    from rclpy.qos import (
        DurabilityPolicy,
        HistoryPolicy,
        LivelinessPolicy,
        QoSProfile,
        ReliabilityPolicy,
    )

    # As get_publishers_info_by_topic reports them: history and depth unknown.
    discovered = QoSProfile(history=HistoryPolicy.UNKNOWN, depth=0,
                            reliability=ReliabilityPolicy.BEST_EFFORT,
                            durability=DurabilityPolicy.TRANSIENT_LOCAL,
                            deadline=Duration(seconds=1, nanoseconds=5),
                            liveliness=LivelinessPolicy.MANUAL_BY_TOPIC)
    entries = yaml.safe_load(offered_qos_yaml([discovered, QoSProfile(depth=7)]))
    assert entries[0] == {
        'history': 'unknown', 'depth': 0, 'reliability': 'best_effort',
        'durability': 'transient_local', 'deadline': {'sec': 1, 'nsec': 5},
        'lifespan': {'sec': 0, 'nsec': 0}, 'liveliness': 'manual_by_topic',
        'liveliness_lease_duration': {'sec': 0, 'nsec': 0},
        'avoid_ros_namespace_conventions': False}
    assert entries[1]['history'] == 'keep_last' and entries[1]['depth'] == 7
    assert entries[1]['reliability'] == 'reliable'
    assert offered_qos_yaml([]) == ''


def test_pick_type_takes_the_one_usable_type_of_the_graph():
    from mati_monitor.ros._graph import pick_type

    # A stray publisher of a headerless type beside a correct one: the correct one is taken.
    assert pick_type(('geometry_msgs/msg/PointStamped', 'std_msgs/msg/Float64'), True) == \
        ('geometry_msgs/msg/PointStamped', None)
    msg_type, reason = pick_type(('std_msgs/msg/Float64',), True)
    assert msg_type is None and 'std_msgs/msg/Float64 without a header' in reason
    # With stamp: receive any installed type serves; two of them: the user must choose.
    msg_type, reason = pick_type(('std_msgs/msg/Float64', 'std_msgs/msg/String'), False)
    assert msg_type is None and 'several types' in reason and 'give the type' in reason
    msg_type, reason = pick_type(('nosuch_msgs/msg/Thing',), False)
    assert msg_type is None and 'unknown message type' in reason


def test_slowest_deadline_ignores_publishers_that_offer_none():
    from rclpy.duration import Duration
    from rclpy.qos import QoSProfile

    from mati_monitor.ros._graph import slowest_deadline_ns

    none = QoSProfile(depth=1)
    infinite = QoSProfile(depth=1, deadline=Duration(nanoseconds=2**63 - 1))
    half = QoSProfile(depth=1, deadline=Duration(seconds=0.5))
    tenth = QoSProfile(depth=1, deadline=Duration(seconds=0.1))
    assert slowest_deadline_ns([none, infinite]) is None
    assert slowest_deadline_ns([none, tenth, half, infinite]) == 500_000_000
    assert slowest_deadline_ns([]) is None
