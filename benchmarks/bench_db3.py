"""Time reading a rosbag2 sqlite3 (``.db3``) bag of a million messages with rosbags.

Usage::

    python benchmarks/bench_db3.py [--messages N] [--repeat N] [--dir DIR] [--jazzy]

Writes (not timed) a ``.db3`` file as Humble's rosbag2 writes it (``topics`` and ``messages``
tables, no definitions; ``--jazzy`` writes a rosbag2 directory with ``rosbags``' writer
instead, definitions included) of ``std_msgs/msg/Header`` messages on two topics, one every
millisecond, every 10 007th interval above the MATI (2 ms). Then times, best of ``--repeat``:

- reading: ``open_bag(...).arrivals(topics, 'header')`` (rosbags' row iteration, header stamps
  from the raw CDR bytes, merge order), in messages per second;
- the whole ``mati replay BAG --config LOOPS.yaml --json`` pipeline in this process, whose
  violations are checked against the plan.

Not a test. The MCAP reader's figures are ``benchmarks/bench_replay.py``.
"""

import argparse
import contextlib
import io
import json
import sqlite3
import struct
import tempfile
import time
from pathlib import Path

import numpy as np

from mati_monitor.bag import open_bag
from mati_monitor.cli.main import main as mati_main

TOPICS = ('/bench/x1', '/bench/x2')
MSG_TYPE = 'std_msgs/msg/Header'
BASE_NS = 1_700_000_000_000_000_000
PERIOD_NS = 1_000_000
MATI_S = 0.002
VIOLATION_EVERY = 10_007
LATENCY_NS = 250_000


def _cdr(stamp_ns: int) -> bytes:
    sec, nanosec = divmod(stamp_ns, 1_000_000_000)
    frame = b'base_link'
    return b'\x00\x01\x00\x00' + struct.pack('<iII', sec, nanosec, len(frame) + 1) + frame + \
        b'\x00'


def _plan(count: int) -> tuple[np.ndarray, int]:
    steps = np.full(count - 1, PERIOD_NS, dtype=np.int64)
    steps[VIOLATION_EVERY - 1::VIOLATION_EVERY] = 2_500_000
    stamps = BASE_NS + np.concatenate(([0], np.cumsum(steps)))
    return stamps, int((steps > 2_000_000).sum())


def _write_humble(path: Path, stamps: np.ndarray) -> None:
    connection = sqlite3.connect(path)
    try:
        connection.executescript(
            'CREATE TABLE topics(id INTEGER PRIMARY KEY, name TEXT NOT NULL, type TEXT NOT '
            'NULL, serialization_format TEXT NOT NULL, offered_qos_profiles TEXT NOT NULL);'
            'CREATE TABLE messages(id INTEGER PRIMARY KEY, topic_id INTEGER NOT NULL, '
            'timestamp INTEGER NOT NULL, data BLOB NOT NULL);'
            'CREATE INDEX timestamp_idx ON messages (timestamp ASC);')
        connection.executemany('INSERT INTO topics VALUES (?, ?, ?, ?, ?)',
                               [(1, TOPICS[0], MSG_TYPE, 'cdr', ''),
                                (2, TOPICS[1], MSG_TYPE, 'cdr', '')])
        connection.executemany(
            'INSERT INTO messages (topic_id, timestamp, data) VALUES (?, ?, ?)',
            ((1 + number % 2, stamp + LATENCY_NS, _cdr(stamp))
             for number, stamp in enumerate(stamps.tolist())))
        connection.commit()
    finally:
        connection.close()


def _write_jazzy(path: Path, stamps: np.ndarray) -> None:
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    with Writer(path, version=9, storage_plugin=StoragePlugin.SQLITE3) as writer:
        conns = [writer.add_connection(topic, MSG_TYPE, typestore=store) for topic in TOPICS]
        for number, stamp in enumerate(stamps.tolist()):
            writer.write(conns[number % 2], stamp + LATENCY_NS, _cdr(stamp))


def main() -> None:
    """Write the bag and print the figures."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--messages', type=int, default=1_000_000)
    parser.add_argument('--repeat', type=int, default=3)
    parser.add_argument('--dir', type=Path, help='keep the bag here (reused when present)')
    parser.add_argument('--jazzy', action='store_true',
                        help='a rosbag2 directory with definitions (rosbags writer)')
    args = parser.parse_args()
    with contextlib.ExitStack() as stack:
        directory = args.dir or Path(stack.enter_context(tempfile.TemporaryDirectory()))
        directory.mkdir(parents=True, exist_ok=True)
        stamps, violations = _plan(args.messages)
        bag = directory / (f'jazzy_{args.messages}' if args.jazzy
                           else f'humble_{args.messages}.db3')
        if not bag.exists():
            started = time.perf_counter()
            (_write_jazzy if args.jazzy else _write_humble)(bag, stamps)
            print(f'wrote {args.messages} messages to {bag} in '
                  f'{time.perf_counter() - started:.1f} s')
        config = directory / 'loops.yaml'
        config.write_text(f'loops:\n  - name: bench\n    mati: {MATI_S}\n    channels:\n'
                          f'      - {{topic: {TOPICS[0]}, node: 0}}\n'
                          f'      - {{topic: {TOPICS[1]}, node: 1}}\n')
        reads, wholes = [], []
        for _ in range(args.repeat):
            started = time.perf_counter()
            with open_bag(bag) as opened:
                arrivals = opened.arrivals(TOPICS, 'header')
            reads.append(time.perf_counter() - started)
            assert len(arrivals) == args.messages
            assert np.array_equal(np.sort(arrivals.stamp_ns), stamps)
            out = io.StringIO()
            started = time.perf_counter()
            with contextlib.redirect_stdout(out):
                code = mati_main(['replay', str(bag), '--config', str(config), '--json'])
            wholes.append(time.perf_counter() - started)
            loop = json.loads(out.getvalue())['loops'][0]
            assert code == 1 and loop['violation_count'] == violations, loop['violation_count']
        read, whole = min(reads), min(wholes)
        kind = 'rosbag2 directory (Jazzy, definitions)' if args.jazzy else 'Humble .db3 file'
        print(f'{kind}, {args.messages} messages, best of {args.repeat}:')
        print(f'  read (open_bag + arrivals, header stamps): {read:.2f} s = '
              f'{args.messages / read / 1e3:.0f} k msgs/s')
        print(f'  mati replay --json end to end:             {whole:.2f} s = '
              f'{args.messages / whole / 1e3:.0f} k msgs/s ({violations} violations, as '
              'planned)')


if __name__ == '__main__':
    main()
