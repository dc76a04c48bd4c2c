"""What the node asks of the ROS graph: message classes, header stamps, offered QoS.

The rules themselves are ROS-free and live in :mod:`mati_monitor.bag`, so that the node and
``mati replay`` decide alike: whether a type carries a header stamp is
:func:`mati_monitor.bag.has_header`, the ``offered_qos_profiles`` YAML is
:func:`mati_monitor.bag.qos_profiles_yaml`. This module only turns rclpy objects into their
arguments.
"""

import importlib

from mati_monitor.bag import OfferedQos, qos_profiles_yaml
from mati_monitor.bag import has_header as _type_has_header
from mati_monitor.errors import ConfigError

__all__ = ['message_class', 'full_type_name', 'has_header', 'offered_qos_yaml', 'check_type',
           'pick_type', 'slowest_deadline_ns']


def full_type_name(msg_type: str) -> str:
    """``pkg/msg/Type`` for ``pkg/Type`` or ``pkg/msg/Type`` (as recorded in evidence)."""
    return msg_type if msg_type.count('/') == 2 else msg_type.replace('/', '/msg/')


def message_class(msg_type: str):
    """Import the Python class of ``pkg/msg/Type``.

    Raises
    ------
    ConfigError
        When the package or type cannot be imported.
    """
    parts = msg_type.split('/')
    if len(parts) == 2:
        parts = [parts[0], 'msg', parts[1]]
    if len(parts) != 3 or parts[1] != 'msg':
        raise ConfigError(f'message type {msg_type!r} is not of the form pkg/msg/Type')
    try:
        module = importlib.import_module(f'{parts[0]}.msg')
        return getattr(module, parts[2])
    except (ImportError, AttributeError):
        raise ConfigError(f'unknown message type {msg_type!r}: is its package installed and '
                          'sourced?') from None


def has_header(msg_type: str) -> bool:
    """Whether the stamp of ``msg_type`` can be read from its header: the one rule of
    :func:`mati_monitor.bag.has_header`, from the type's installed definition.

    Raises
    ------
    ConfigError
        If the type's ``.msg`` definition is not installed.
    """
    return _type_has_header(full_type_name(msg_type))


def offered_qos_yaml(profiles) -> str:
    """The ``offered_qos_profiles`` channel metadata rosbag2 (Jazzy) writes for a topic.

    One YAML list entry per publisher, from the rclpy QoS profiles of
    ``get_publishers_info_by_topic``, written by :func:`mati_monitor.bag.qos_profiles_yaml`;
    history and depth are not part of DDS discovery, so they read ``unknown`` and 0, as in
    bags recorded by ``ros2 bag record``.
    """
    return qos_profiles_yaml(_offered(qos) for qos in profiles)


def _offered(qos) -> OfferedQos:
    return OfferedQos(
        history=qos.history.name.lower(), depth=int(qos.depth),
        reliability=qos.reliability.name.lower(), durability=qos.durability.name.lower(),
        deadline_ns=qos.deadline.nanoseconds, lifespan_ns=qos.lifespan.nanoseconds,
        liveliness=qos.liveliness.name.lower(),
        liveliness_lease_duration_ns=qos.liveliness_lease_duration.nanoseconds,
        avoid_ros_namespace_conventions=bool(qos.avoid_ros_namespace_conventions))


def check_type(msg_type: str, use_header: bool):
    """The message class of ``msg_type`` for a channel, checked.

    Raises
    ------
    ConfigError
        When the type cannot be imported, or ``use_header`` and it has no header stamp.
    """
    cls = message_class(msg_type)
    if use_header and not has_header(msg_type):
        raise ConfigError(f'type {full_type_name(msg_type)} without a header; use stamp: '
                          'receive')
    return cls


def pick_type(types, use_header: bool) -> tuple[str | None, str | None]:
    """Choose the type of a channel whose type comes from the graph.

    Parameters
    ----------
    types : sequence of str
        The types the graph lists for the topic (one per kind of publisher).
    use_header : bool
        Whether the channel stamps from the header.

    Returns
    -------
    (str or None, str or None)
        ``(type, None)`` when exactly one of ``types`` can be monitored (a stray publisher
        of another type then only is not seen: it cannot match a subscription of this type
        anyway); else ``(None, reason)``.
    """
    usable, reasons = [], []
    for msg_type in types:
        try:
            check_type(msg_type, use_header)
            usable.append(msg_type)
        except ConfigError as exc:
            reasons.append(' '.join(str(exc).split()))
    if len(usable) == 1:
        return usable[0], None
    if usable:
        return None, (f'carries several types {", ".join(usable)}: give the type in the loop '
                      'config')
    return None, '; '.join(reasons)


#: Deadlines at or above this are "none offered" (rmw's infinite is 2**63 - 1 ns).
_INFINITE_NS = 2**62


def slowest_deadline_ns(profiles) -> int | None:
    """The longest finite Deadline QoS (ns) among publishers' offered ``profiles``, or None."""
    deadlines = [qos.deadline.nanoseconds for qos in profiles]
    finite = [d for d in deadlines if 0 < d < _INFINITE_NS]
    return max(finite) if finite else None
