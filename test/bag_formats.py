"""Write the same messages as MCAP, rosbag2 sqlite3, ROS 1 and a Humble-style ``.db3``.

Each writer takes ``(topic, stamp_ns)`` messages and their log (receive) times; the header of
every message carries ``stamp_ns``. MCAP through this package's writer, rosbag2 sqlite3 and
ROS 1 through the ``rosbags`` writers (the sqlite3 bag with its ``message_definitions``), and
the Humble file through ``sqlite3`` directly: only the ``topics`` and ``messages`` tables that
rosbag2 wrote through Humble, no definitions, no schema version.
"""

import sqlite3
from pathlib import Path

from builtin_interfaces.msg import Time
from geometry_msgs.msg import PointStamped
from rclpy.serialization import serialize_message
from std_msgs.msg import Header

from mati_monitor.bag import BagWriter
from mati_monitor.units import NS_PER_S

FORMATS = ('mcap', 'sqlite3', 'ros1', 'humble')
TYPES = {'/t/x1': 'std_msgs/msg/Header', '/t/x2': 'geometry_msgs/msg/PointStamped',
         '/t/other': 'std_msgs/msg/Header'}

# The Humble rosbag2_storage_default_plugins schema (sqlite_storage.cpp, schema 2..3).
HUMBLE_SCHEMA = """
CREATE TABLE topics(id INTEGER PRIMARY KEY, name TEXT NOT NULL, type TEXT NOT NULL,
                    serialization_format TEXT NOT NULL, offered_qos_profiles TEXT NOT NULL);
CREATE TABLE messages(id INTEGER PRIMARY KEY, topic_id INTEGER NOT NULL,
                      timestamp INTEGER NOT NULL, data BLOB NOT NULL);
CREATE INDEX timestamp_idx ON messages (timestamp ASC);
"""


def _time(stamp_ns: int) -> Time:
    sec, nanosec = divmod(stamp_ns, NS_PER_S)
    return Time(sec=sec, nanosec=nanosec)


def cdr(msg_type: str, stamp_ns: int) -> bytes:
    """Real CDR bytes (rclpy) of a Header or PointStamped stamped ``stamp_ns``."""
    if msg_type == 'std_msgs/msg/Header':
        return serialize_message(Header(stamp=_time(stamp_ns), frame_id='base_link'))
    msg = PointStamped()
    msg.header.stamp = _time(stamp_ns)
    msg.point.x = 1.5
    return serialize_message(msg)


def _ros1(store, msg_type: str, stamp_ns: int, seq: int) -> bytes:
    time_cls = store.types['builtin_interfaces/msg/Time']
    header_cls = store.types['std_msgs/msg/Header']
    sec, nanosec = divmod(stamp_ns, NS_PER_S)
    header = header_cls(seq=seq, stamp=time_cls(sec=sec, nanosec=nanosec),
                        frame_id='base_link')
    if msg_type == 'std_msgs/msg/Header':
        return store.serialize_ros1(header, msg_type)
    point = store.types['geometry_msgs/msg/Point'](x=1.5, y=0.0, z=0.0)
    msg = store.types['geometry_msgs/msg/PointStamped'](header=header, point=point)
    return store.serialize_ros1(msg, msg_type)


def write_humble_db3(path: Path, messages, logs, types=None) -> Path:
    """A ``.db3`` file as Humble's rosbag2 writes it: ``topics`` and ``messages`` only."""
    types = types or TYPES
    path.parent.mkdir(parents=True, exist_ok=True)
    connection = sqlite3.connect(path)
    try:
        connection.executescript(HUMBLE_SCHEMA)
        ids = {}
        for topic, _ in messages:
            if topic not in ids:
                ids[topic] = len(ids) + 1
                connection.execute('INSERT INTO topics VALUES (?, ?, ?, ?, ?)',
                                   (ids[topic], topic, types[topic], 'cdr', ''))
        connection.executemany(
            'INSERT INTO messages (topic_id, timestamp, data) VALUES (?, ?, ?)',
            [(ids[topic], log, cdr(TYPES.get(topic, 'geometry_msgs/msg/PointStamped'), stamp))
             for (topic, stamp), log in zip(messages, logs, strict=True)])
        connection.commit()
    finally:
        connection.close()
    return path


def humble_metadata(directory: Path, files: list[str], counts: dict[str, int]) -> Path:
    """A version-5 ``metadata.yaml`` (Humble) naming ``files``, storage sqlite3."""
    topics = ''.join(
        f'    - topic_metadata:\n        name: {topic}\n        type: {TYPES[topic]}\n'
        f'        serialization_format: cdr\n        offered_qos_profiles: ""\n'
        f'      message_count: {count}\n' for topic, count in counts.items())
    names = ''.join(f'    - {name}\n' for name in files)
    path = directory / 'metadata.yaml'
    path.write_text(
        'rosbag2_bagfile_information:\n  version: 5\n  storage_identifier: sqlite3\n'
        f'  duration:\n    nanoseconds: 0\n  starting_time:\n    nanoseconds_since_epoch: 0\n'
        f'  message_count: {sum(counts.values())}\n  topics_with_message_count:\n{topics}'
        '  compression_format: ""\n  compression_mode: ""\n'
        f'  relative_file_paths:\n{names}  files: []\n')
    return path


def write_format(kind: str, path: Path, messages, logs) -> Path:
    """Write ``messages`` (topic, stamp) with log times ``logs`` as ``kind``; return the bag.

    ``path`` is the bag without suffix: ``.mcap``, a rosbag2 directory (sqlite3), ``.bag``
    or ``.db3`` is made of it.
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    if kind == 'mcap':
        target = path.with_suffix('.mcap')
        with BagWriter(target, fsync=False) as writer:
            for (topic, stamp), log in zip(messages, logs, strict=True):
                writer.add_message(topic, TYPES[topic], cdr(TYPES[topic], stamp), log, stamp)
        return target
    if kind == 'humble':
        return write_humble_db3(path.with_suffix('.db3'), messages, logs)
    from rosbags.typesys import Stores, get_typestore

    topics = list(dict.fromkeys(topic for topic, _ in messages))
    if kind == 'sqlite3':
        from rosbags.rosbag2 import StoragePlugin, Writer

        store = get_typestore(Stores.ROS2_JAZZY)
        with Writer(path, version=9, storage_plugin=StoragePlugin.SQLITE3) as writer:
            conns = {topic: writer.add_connection(topic, TYPES[topic], typestore=store)
                     for topic in topics}
            for (topic, stamp), log in zip(messages, logs, strict=True):
                writer.write(conns[topic], log, cdr(TYPES[topic], stamp))
        return path
    if kind == 'ros1':
        from rosbags.rosbag1 import Writer

        store = get_typestore(Stores.ROS1_NOETIC)
        target = path.with_suffix('.bag')
        with Writer(target) as writer:
            conns = {topic: writer.add_connection(topic, TYPES[topic], typestore=store)
                     for topic in topics}
            for seq, ((topic, stamp), log) in enumerate(zip(messages, logs, strict=True)):
                writer.write(conns[topic], log, _ros1(store, TYPES[topic], stamp, seq))
        return target
    raise ValueError(f'unknown format {kind!r}')
