"""The ``offered_qos_profiles`` channel metadata rosbag2 writes, without ROS.

rosbag2 (Jazzy, bag format version 9) stores, for each channel, the QoS profiles of the
topic's publishers as the YAML of ``serialize_rclcpp_qos_vector`` with policies as strings;
``ros2 bag play`` offers them when it replays the topic. :func:`qos_profiles_yaml` is the one
place that writes this YAML: the recorder's default (:func:`offered_qos_yaml`) and the node,
which converts the profiles of ``get_publishers_info_by_topic`` to :class:`OfferedQos`, both
go through it.
"""

from collections.abc import Iterable
from dataclasses import dataclass

from mati_monitor.errors import ConfigError

__all__ = ['INFINITE_NS', 'OfferedQos', 'qos_profiles_yaml', 'offered_qos_yaml']

#: ``RMW_DURATION_INFINITE`` in nanoseconds (what rosbag2 writes for an infinite duration).
INFINITE_NS = 9_223_372_036_854_775_807
_NS_PER_S = 1_000_000_000


@dataclass(frozen=True)
class OfferedQos:
    """One publisher's QoS profile with its policies as the lower-case names rosbag2 writes.

    Durations are integer nanoseconds; history and depth read ``unknown`` and 0 for profiles
    from DDS discovery, which does not carry them.
    """

    history: str = 'keep_last'
    depth: int = 10
    reliability: str = 'reliable'
    durability: str = 'volatile'
    deadline_ns: int = INFINITE_NS
    lifespan_ns: int = INFINITE_NS
    liveliness: str = 'automatic'
    liveliness_lease_duration_ns: int = INFINITE_NS
    avoid_ros_namespace_conventions: bool = False


def _duration(value_ns: int) -> str:
    sec, nsec = divmod(int(value_ns), _NS_PER_S)
    return f'\n    sec: {sec}\n    nsec: {nsec}'


def qos_profiles_yaml(profiles: Iterable[OfferedQos]) -> str:
    """Return the ``offered_qos_profiles`` YAML of some publishers: one list entry each."""
    return '\n'.join(
        f'- history: {qos.history}\n  depth: {int(qos.depth)}\n'
        f'  reliability: {qos.reliability}\n'
        f'  durability: {qos.durability}\n'
        f'  deadline:{_duration(qos.deadline_ns)}\n  lifespan:{_duration(qos.lifespan_ns)}\n'
        f'  liveliness: {qos.liveliness}\n'
        f'  liveliness_lease_duration:{_duration(qos.liveliness_lease_duration_ns)}\n'
        f'  avoid_ros_namespace_conventions: '
        f'{str(bool(qos.avoid_ros_namespace_conventions)).lower()}'
        for qos in profiles)


def offered_qos_yaml(
    *, reliability: str = 'reliable', durability: str = 'volatile', depth: int = 10,
) -> str:
    """Return the ``offered_qos_profiles`` channel metadata rosbag2 (Jazzy) writes.

    One publisher offering ``keep_last(depth)``, the given reliability and durability,
    infinite deadline, lifespan and lease, automatic liveliness: the YAML of rosbag2's
    ``serialize_rclcpp_qos_vector`` with policies as strings (bag format version 9).
    ``ros2 bag play`` offers this profile when replaying the topic.

    Raises
    ------
    ConfigError
        For a reliability or durability rosbag2 would not offer.
    """
    if reliability not in ('reliable', 'best_effort'):
        raise ConfigError(f'reliability {reliability!r} is not reliable or best_effort')
    if durability not in ('volatile', 'transient_local'):
        raise ConfigError(f'durability {durability!r} is not volatile or transient_local')
    return qos_profiles_yaml([OfferedQos(depth=int(depth), reliability=reliability,
                                         durability=durability)])
