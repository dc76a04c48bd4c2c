"""Bags without ROS: header stamps from CDR bytes, message definitions, MCAP writing, reading,
recovery and evidence files.

Modules: :mod:`~mati_monitor.bag._cdr` (stamps from raw bytes, the one ``has_header`` rule),
:mod:`~mati_monitor.bag._msgdefs` (``.msg`` texts as rosbag2 stores them),
:mod:`~mati_monitor.bag._qos` (``offered_qos_profiles`` metadata),
:mod:`~mati_monitor.bag._records` (MCAP record layouts and the record walk),
:mod:`~mati_monitor.bag._mapped` (one memory-mapped file), :mod:`~mati_monitor.bag._reader`,
:mod:`~mati_monitor.bag._writer`, :mod:`~mati_monitor.bag._salvage`,
:mod:`~mati_monitor.bag._evidence` (evidence file names, violation records, disk budget) and
:mod:`~mati_monitor.bag._recorder` (the evidence recorder of one loop).
"""

from mati_monitor.bag._cdr import (
    STAMP_BYTES,
    MalformedMessageError,
    has_header,
    header_stamp_ns,
    header_stamps_at,
    header_stamps_ns,
    starts_with_header,
)
from mati_monitor.bag._evidence import (
    EVENT_METADATA,
    STATUS_TOPIC,
    STATUS_TYPE,
    VIOLATION_KEYS,
    VIOLATION_METADATA,
    event_file_name,
    prune_logs,
)
from mati_monitor.bag._msgdefs import ROS2MSG, definition_text, normalize_type, root_definition
from mati_monitor.bag._open import open_bag
from mati_monitor.bag._qos import OfferedQos, offered_qos_yaml, qos_profiles_yaml
from mati_monitor.bag._reader import Arrivals, Bag, RawMessage, TopicInfo
from mati_monitor.bag._recorder import RECORD_MODES, EventRecorder
from mati_monitor.bag._records import (
    LIBRARY,
    MESSAGE_ENCODING,
    PART_SUFFIX,
    PROFILE,
    SCHEMA_ENCODING,
    Opcode,
)
from mati_monitor.bag._salvage import RecoverResult, recover
from mati_monitor.bag._writer import BagWriter, SplitWriter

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
