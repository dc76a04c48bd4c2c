"""Read ``header.stamp`` straight from serialized CDR messages, one or millions at a time.

For a message type whose first field is ``std_msgs/Header``, the serialized form (XCDR1, what
ROS 2 middlewares and rosbag2 use) starts with a 4-byte encapsulation header whose second byte
gives the byte order (``0x01`` little endian, ``0x00`` big endian), followed by the stamp:
``int32 sec`` and ``uint32 nanosec``. Reading these 8 bytes costs nothing next to
deserialising the message, which is what lets the monitor keep up with fast topics and lets
replay handle millions of messages per second.

A stamp is returned as ``sec * 10**9 + nanosec`` nanoseconds; a ``nanosec`` of ``10**9`` or
more (not normalised) is added as it is.
"""

import struct
from collections.abc import Iterable, Iterator, Sequence

import numpy as np

from mati_monitor.errors import MatiError

__all__ = [
    'MalformedMessageError', 'STAMP_BYTES', 'header_stamp_ns', 'header_stamps_ns',
    'header_stamps_at', 'starts_with_header', 'has_header', 'gather_u64_le', 'joined_buffers',
]

#: Bytes a message needs for its stamp to be read: encapsulation (4), sec (4), nanosec (4).
STAMP_BYTES = 12

_LE = struct.Struct('<iI')
_BE = struct.Struct('>iI')
_LE_INDEX = np.arange(4, 12, dtype=np.int64)
_BE_INDEX = np.array([7, 6, 5, 4, 11, 10, 9, 8], dtype=np.int64)
# Below this many positions, gathering the eight bytes of each value is faster.
_WORD_GATHER_MIN = 1024
_HEADER_TYPES = frozenset({'std_msgs/Header', 'std_msgs/msg/Header', 'Header'})


class MalformedMessageError(MatiError, ValueError):
    """A serialized message is too short or has an encapsulation other than plain CDR."""


def header_stamp_ns(data: bytes | bytearray | memoryview) -> int:
    """Return ``header.stamp`` of one serialized message in nanoseconds.

    Parameters
    ----------
    data : bytes-like
        The CDR bytes of a message whose first field is ``std_msgs/Header``.

    Raises
    ------
    MalformedMessageError
        If ``data`` is shorter than 12 bytes or its encapsulation is not CDR (``00 00`` or
        ``00 01``).
    """
    if len(data) < STAMP_BYTES:
        raise MalformedMessageError(
            f'message of {len(data)} bytes is too short for a header stamp '
            f'(needs {STAMP_BYTES})')
    if data[0] != 0 or data[1] > 1:
        raise MalformedMessageError(
            f'message has encapsulation 0x{data[0]:02x}{data[1]:02x}, expected plain CDR '
            '(0x0000 or 0x0001)')
    sec, nanosec = (_LE if data[1] else _BE).unpack_from(data, 4)
    return sec * 1_000_000_000 + nanosec


def _byte_gather_u64(buffer: np.ndarray, positions: np.ndarray) -> np.ndarray:
    return buffer[positions[:, None] + np.arange(8)].view('<u8').reshape(-1)


def gather_u64_le(buffer: np.ndarray, positions: np.ndarray) -> np.ndarray:
    """Return the little-endian ``uint64`` at each (unaligned) byte position of a buffer.

    Each value is put together from the two aligned 8-byte words it straddles (two gathers
    and shifts instead of eight byte gathers); positions within 8 bytes of either end of the
    aligned part fall back to byte gathers. The caller guarantees ``position + 8 <=
    buffer.size``.

    Parameters
    ----------
    buffer : numpy.ndarray of uint8
        1-D, contiguous.
    positions : numpy.ndarray of int64
        Byte offsets.

    Returns
    -------
    numpy.ndarray of uint64
    """
    positions = np.asarray(positions, dtype=np.int64).reshape(-1)
    if positions.size < _WORD_GATHER_MIN:
        return _byte_gather_u64(buffer, positions)
    skip = -buffer.__array_interface__['data'][0] % 8  # bytes before the first aligned word
    words = buffer[skip:skip + (buffer.size - skip) // 8 * 8].view('<u8')
    relative = positions - skip
    if int(relative.min()) < 0 or (int(relative.max()) >> 3) + 1 >= words.size:
        inside = (relative >= 0) & ((relative >> 3) + 1 < words.size)
        out = np.empty(positions.size, dtype=np.uint64)
        out[inside] = gather_u64_le(buffer, positions[inside])
        out[~inside] = _byte_gather_u64(buffer, positions[~inside])
        return out
    index = relative >> 3
    shift = (relative & 7).astype(np.uint64) << np.uint64(3)
    # A shift by 64 gives 0 in numpy, so an aligned position takes the first word only.
    return (words[index] >> shift) | (words[index + 1] << (np.uint64(64) - shift))


def header_stamps_at(
    buffer: np.ndarray, offsets: np.ndarray, lengths: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Return header stamps of messages stored at ``offsets`` inside one byte buffer.

    This is the vectorised core: no per-message Python work. It is what
    :class:`mati_monitor.bag.Bag` uses on decompressed chunks and on memory-mapped files.

    Parameters
    ----------
    buffer : numpy.ndarray of uint8
        The bytes holding the messages (1-D).
    offsets : numpy.ndarray of int
        Start of each message in ``buffer``.
    lengths : numpy.ndarray of int
        Length of each message in bytes.

    Returns
    -------
    stamps : numpy.ndarray of int64
        ``sec * 10**9 + nanosec`` per message, 0 where the message is not valid.
    valid : numpy.ndarray of bool
        False where the message is shorter than 12 bytes, runs past the end of ``buffer``
        or has an encapsulation other than plain CDR.
    """
    buffer = np.asarray(buffer, dtype=np.uint8).reshape(-1)
    offsets = np.asarray(offsets, dtype=np.int64).reshape(-1)
    lengths = np.asarray(lengths, dtype=np.int64).reshape(-1)
    count = offsets.size
    if buffer.size < STAMP_BYTES:
        return np.zeros(count, dtype=np.int64), np.zeros(count, dtype=bool)
    valid = ((lengths >= STAMP_BYTES) & (offsets >= 0)
             & (offsets + np.maximum(lengths, STAMP_BYTES) <= buffer.size))
    safe = np.where(valid, offsets, 0)
    kind = buffer[safe].astype(np.int64) << 8 | buffer[safe + 1]
    valid &= kind <= 1
    if valid.all() and (kind == 1).all():
        # Little endian, the usual case: sec and nanosec are one 8-byte word at offset 4.
        word = gather_u64_le(buffer, safe + 4)
        sec = (word & np.uint64(0xFFFFFFFF)).astype(np.uint32).view(np.int32).astype(np.int64)
        return sec * 1_000_000_000 + (word >> np.uint64(32)).astype(np.int64), valid
    # Gather sec and nanosec as little-endian words: big-endian messages get their bytes
    # reversed within each word by the index pattern, so one view decodes both orders.
    pattern = np.where((kind == 1)[:, None], _LE_INDEX, _BE_INDEX)
    words = buffer[safe[:, None] + pattern].view('<u4')
    sec = words[:, 0].view('<i4').astype(np.int64)
    nanosec = words[:, 1].astype(np.int64)
    stamps = sec * 1_000_000_000 + nanosec
    stamps[~valid] = 0
    return stamps, valid


def header_stamps_ns(buffers: Sequence[bytes]) -> tuple[np.ndarray, np.ndarray]:
    """Return header stamps of many serialized messages.

    Parameters
    ----------
    buffers : sequence of bytes
        Serialized messages whose first field is ``std_msgs/Header``.

    Returns
    -------
    stamps : numpy.ndarray of int64
        Stamp per message in nanoseconds (0 where not valid).
    valid : numpy.ndarray of bool
        Whether :func:`header_stamp_ns` would have accepted the message.
    """
    return header_stamps_at(*joined_buffers(buffers))


def joined_buffers(buffers: Sequence[bytes]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Many messages as one byte array with each message's offset and length (the input of
    :func:`header_stamps_at` and its ROS 1 twin)."""
    count = len(buffers)
    lengths = np.fromiter(map(len, buffers), dtype=np.int64, count=count)
    offsets = np.zeros(count, dtype=np.int64)
    if count:
        np.cumsum(lengths[:-1], out=offsets[1:])
    joined = np.frombuffer(b''.join(buffers), dtype=np.uint8)
    return joined, offsets, lengths


def starts_with_header(msg_type: str, field_types: Iterable[str]) -> bool:
    """Tell whether :func:`header_stamp_ns` applies to a message type: the one rule.

    It applies to ``std_msgs/msg/Header`` itself and to a type whose first serialized field
    is of type ``std_msgs/Header``, whatever that field is named: the type alone fixes where
    the stamp sits (right after the 4-byte CDR encapsulation). An array of headers does not
    count. The node (from its message class) and replay (from a bag's schema, through
    :func:`has_header`) both decide by this function, so they agree about every type.

    Parameters
    ----------
    msg_type : str
        ``pkg/msg/Type`` or ``pkg/Type``.
    field_types : iterable of str
        The types of the message's serialized fields in order (constants excluded), as a
        ``.msg`` file spells them or as ``get_fields_and_field_types().values()`` of a rosidl
        Python class gives them; only the first is looked at.

    Raises
    ------
    ConfigError
        If the type name is malformed.
    """
    from mati_monitor.bag._msgdefs import normalize_type

    if normalize_type(msg_type) == 'std_msgs/msg/Header':
        return True  # a bare Header: its stamp sits where a Header field's would
    first = next(iter(field_types), None)
    return first in _HEADER_TYPES


def _field_types(definition: str) -> Iterator[str]:
    """Yield the types of the serialized fields of a ``.msg`` text, in order."""
    for raw in definition.splitlines():
        line = raw.split('#', 1)[0].strip()
        if not line:
            continue
        parts = line.split(None, 1)
        if len(parts) == 2 and '=' in parts[1]:
            continue  # a constant, not serialized
        yield parts[0]


def has_header(msg_type: str, definition: str | None = None) -> bool:
    """Tell whether the first field of a message type is a ``std_msgs/Header``.

    :func:`starts_with_header` applied to the fields of the type's definition (the root
    type's, not those of the types it depends on).

    Parameters
    ----------
    msg_type : str
        ``pkg/msg/Type``.
    definition : str, optional
        The type's ``ros2msg`` definition, e.g. a bag's schema; looked up in the installed
        ``.msg`` files when omitted.

    Raises
    ------
    ConfigError
        If the type name is malformed, or ``definition`` is omitted and the type is not
        installed.
    """
    # Imported here so that reading stamps never touches the file system.
    from mati_monitor.bag._msgdefs import definition_text, normalize_type, root_definition

    if normalize_type(msg_type) == 'std_msgs/msg/Header':
        fields: Iterable[str] = ()  # the name decides; no definition is looked up
    else:
        fields = _field_types(root_definition(
            definition if definition is not None else definition_text(msg_type)))
    return starts_with_header(msg_type, fields)
