"""Bags without ROS: header stamps from CDR bytes, message definitions, MCAP writing, reading,
recovery and evidence files.

Modules: :mod:`~mati_monitor.bag.cdr` (stamps from raw bytes, the one ``has_header`` rule),
:mod:`~mati_monitor.bag.msgdefs` (``.msg`` texts as rosbag2 stores them),
:mod:`~mati_monitor.bag.qos` (``offered_qos_profiles`` metadata),
:mod:`~mati_monitor.bag.records` (MCAP record layouts and the record walk),
:mod:`~mati_monitor.bag.mapped` (one memory-mapped file), :mod:`~mati_monitor.bag.reader`,
:mod:`~mati_monitor.bag.writer`, :mod:`~mati_monitor.bag.salvage`,
:mod:`~mati_monitor.bag.evidence` (evidence file names, violation records, disk budget) and
:mod:`~mati_monitor.bag.recorder` (the evidence recorder of one loop).
"""

from mati_monitor.bag.cdr import (
    STAMP_BYTES,
    MalformedMessageError,
    has_header,
    header_stamp_ns,
    header_stamps_at,
    header_stamps_ns,
    starts_with_header,
)
from mati_monitor.bag.evidence import (
    EVENT_METADATA,
    STATUS_TOPIC,
    STATUS_TYPE,
    VIOLATION_KEYS,
    VIOLATION_METADATA,
    event_file_name,
    prune_logs,
)
from mati_monitor.bag.msgdefs import ROS2MSG, definition_text, normalize_type, root_definition
from mati_monitor.bag.qos import OfferedQos, offered_qos_yaml, qos_profiles_yaml
from mati_monitor.bag.reader import Arrivals, Bag, RawMessage, TopicInfo, open_bag
from mati_monitor.bag.recorder import RECORD_MODES, EventRecorder
from mati_monitor.bag.records import (
    LIBRARY,
    MESSAGE_ENCODING,
    PART_SUFFIX,
    PROFILE,
    SCHEMA_ENCODING,
    Opcode,
)
from mati_monitor.bag.salvage import RecoverResult, recover
from mati_monitor.bag.writer import BagWriter, SplitWriter

__all__ = [
    # cdr
    'STAMP_BYTES', 'MalformedMessageError', 'header_stamp_ns', 'header_stamps_ns',
    'header_stamps_at', 'starts_with_header', 'has_header',
    # msgdefs
    'ROS2MSG', 'definition_text', 'normalize_type', 'root_definition',
    # qos
    'OfferedQos', 'qos_profiles_yaml', 'offered_qos_yaml',
    # records
    'Opcode', 'PROFILE', 'MESSAGE_ENCODING', 'SCHEMA_ENCODING', 'LIBRARY', 'PART_SUFFIX',
    # reader, writer, recover
    'RawMessage', 'TopicInfo', 'Arrivals', 'Bag', 'open_bag', 'BagWriter', 'SplitWriter',
    'RecoverResult', 'recover',
    # evidence, recorder
    'STATUS_TOPIC', 'STATUS_TYPE', 'VIOLATION_METADATA', 'EVENT_METADATA', 'VIOLATION_KEYS',
    'event_file_name', 'prune_logs', 'RECORD_MODES', 'EventRecorder',
]
