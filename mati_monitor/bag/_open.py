"""Opening a bag of any format: the in-house MCAP reader, or rosbags for the others.

Kept apart from both readers so that neither imports the other (``_rosbags_reader`` builds
the records of ``_reader``).
"""

import os

from mati_monitor.bag._reader import Bag
from mati_monitor.bag._rosbags_reader import MCAP, RosbagsBag, bag_format

__all__ = ['open_bag']


def open_bag(path: str | os.PathLike, *, validate_crc: bool = True) -> Bag:
    """Open a ``.mcap`` file or a rosbag2 directory (``metadata.yaml`` plus ``.mcap`` files).

    A directory without ``metadata.yaml`` is read as its ``.mcap`` files in natural order.
    With ``validate_crc`` chunks that carry a CRC are checked when read (about 20 % of the
    read time; rosbag2 writes chunks without CRC by default). A rosbag2 sqlite3 bag (``.db3``
    file or directory) and a ROS 1 ``.bag`` file open as a
    :class:`~mati_monitor.bag._rosbags_reader.RosbagsBag`, which has the same interface.

    Raises
    ------
    BagError
        If the path is missing, not MCAP, truncated (use
        :func:`~mati_monitor.bag.recover`) or corrupt.
    """
    kind = bag_format(path)
    if kind != MCAP:
        return RosbagsBag(path, kind)
    return Bag(path, validate_crc=validate_crc)
