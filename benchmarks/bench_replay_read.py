"""Time reading header stamps from a 1 M message bag: raw bytes vs decoding every message.

Usage::

    python benchmarks/bench_replay_read.py [--messages N] [--baseline N] [--dir /tmp/...]

Writes a bag of ``std_msgs/msg/Header`` messages with :class:`mati_monitor.mcap_io.BagWriter`
(once per layout, kept for reruns), then times :meth:`mati_monitor.mcap_io.Bag.stamps` on the
whole bag and, as the baseline, ``mcap`` + ``mcap_ros2`` decoding of the first ``--baseline``
messages, extrapolated to the whole bag (decoding all of them takes minutes). Not a test.
"""

import argparse
import struct
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from mati_monitor.mcap_io import BagWriter, open_bag

TOPIC = '/bench/header'
MSG_TYPE = 'std_msgs/msg/Header'
PERIOD_NS = 1_000_000


def _message(index: int, frame: bytes) -> bytes:
    """CDR of std_msgs/Header (little endian) with stamp ``index`` ms, as rclpy writes it."""
    stamp = 1_700_000_000_000_000_000 + index * PERIOD_NS
    sec, nanosec = divmod(stamp, 1_000_000_000)
    return (b'\x00\x01\x00\x00' + struct.pack('<iII', sec, nanosec, len(frame) + 1)
            + frame + b'\x00')


def _check_encoding() -> None:
    """Make sure the hand-built bytes are what rclpy serializes (when rclpy is there)."""
    try:
        from builtin_interfaces.msg import Time
        from rclpy.serialization import serialize_message
        from std_msgs.msg import Header
    except ImportError:
        return
    stamp = 1_700_000_000_000_000_000 + 7 * PERIOD_NS
    msg = Header(stamp=Time(sec=stamp // 10**9, nanosec=stamp % 10**9), frame_id='base_link')
    if serialize_message(msg) != _message(7, b'base_link'):
        sys.exit('hand-built CDR differs from rclpy.serialization: fix _message()')


def make_bag(path: Path, count: int, chunk_size: int | None, compression: str) -> float:
    """Write ``count`` messages; return the seconds it took (0 if the bag already exists)."""
    if path.exists():
        return 0.0
    frames = [b'base_link', b'map', b'odom']
    start = time.perf_counter()
    with BagWriter(path, chunk_size=chunk_size, compression=compression, fsync=False) as bag:
        for index in range(count):
            # Mostly one frame, now and then another: message sizes vary a little.
            frame = frames[0] if index % 1000 else frames[(index // 1000) % 3]
            stamp = 1_700_000_000_000_000_000 + index * PERIOD_NS
            bag.add_message(TOPIC, MSG_TYPE, _message(index, frame), stamp + 250_000, stamp)
    return time.perf_counter() - start


def time_stamps(path: Path, count: int) -> tuple[float, np.ndarray]:
    """Best of three: open the bag and read all header stamps."""
    best = float('inf')
    stamps = np.zeros(0, dtype=np.int64)
    for _ in range(3):
        start = time.perf_counter()
        with open_bag(path) as bag:
            stamps = bag.stamps([TOPIC])[TOPIC]
        best = min(best, time.perf_counter() - start)
    if stamps.size != count:
        sys.exit(f'read {stamps.size} stamps, expected {count}')
    expected = 1_700_000_000_000_000_000 + np.arange(count, dtype=np.int64) * PERIOD_NS
    if not np.array_equal(stamps, expected):
        sys.exit('stamps differ from what was written')
    return best, stamps


def time_decoding(path: Path, limit: int) -> tuple[float, int]:
    """Decode the first ``limit`` messages with mcap_ros2; return (seconds, messages)."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    start = time.perf_counter()
    done = 0
    with open(path, 'rb') as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        for _, _, _, msg in reader.iter_decoded_messages(topics=[TOPIC]):
            _ = msg.header if hasattr(msg, 'header') else msg.stamp
            done += 1
            if done >= limit:
                break
    return time.perf_counter() - start, done


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark and print messages per second."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--messages', type=int, default=1_000_000)
    parser.add_argument('--baseline', type=int, default=50_000,
                        help='messages decoded for the mcap_ros2 baseline (extrapolated)')
    parser.add_argument('--dir', type=Path, default=Path(tempfile.gettempdir()))
    args = parser.parse_args(argv)
    _check_encoding()
    layouts = [('chunked 64 KiB, uncompressed (BagWriter default)', 64 * 1024, 'none'),
               ('chunked 1 MiB, zstd', 1024 * 1024, 'zstd'),
               ('unchunked', None, 'none')]
    print(f'{args.messages} std_msgs/msg/Header messages, files under {args.dir}')
    for label, chunk_size, compression in layouts:
        name = f'mati_bench_{args.messages}_{chunk_size or 0}_{compression}.mcap'
        path = args.dir / name
        written = make_bag(path, args.messages, chunk_size, compression)
        size_mb = path.stat().st_size / 1e6
        fast, _ = time_stamps(path, args.messages)
        slow, decoded = time_decoding(path, min(args.baseline, args.messages))
        slow_rate = decoded / slow
        fast_rate = args.messages / fast
        print(f'\n[{label}] {path.name}: {size_mb:.1f} MB'
              + (f', written in {written:.1f} s ({args.messages / written:,.0f} msgs/s)'
                 if written else ' (reused)'))
        print(f'  Bag.stamps (raw CDR, vectorised): {fast:.3f} s for {args.messages:,} '
              f'-> {fast_rate:,.0f} msgs/s')
        print(f'  mcap_ros2 decode: {slow:.3f} s for the first {decoded:,} messages '
              f'-> {slow_rate:,.0f} msgs/s; extrapolated to {args.messages:,}: '
              f'{args.messages / slow_rate:.1f} s')
        print(f'  speed-up: {fast_rate / slow_rate:,.0f}x')
    return 0


if __name__ == '__main__':
    sys.exit(main())
