"""Time ``mati replay`` on a bag of a million messages against decoding each with mcap_ros2.

Usage::

    python benchmarks/bench_replay.py [--messages N] [--baseline N] [--repeat N] [--dir DIR]
                                      [--reorder-window S]

Writes (not timed) a bag of ``std_msgs/msg/Header`` messages on two topics, alternating, one
every millisecond, with a planned number of intervals in the warning band and above the MATI
(2 ms), under a temporary directory (or ``--dir``, kept for reruns); the loop's
``reorder_window`` is ``--reorder-window`` (default: the loop default, 0.002 s). Then times,
best of
``--repeat``:

- the whole ``mati replay BAG --config LOOPS.yaml --json`` pipeline (``cli.main`` in this
  process: config, plan, open, read, merge, monitor, JSON), whose verdict is checked against
  the plan; once more as a new process, interpreter start and imports included;
- its two halves: reading (``Bag.arrivals``: header stamps from the raw CDR bytes, receive
  times, merge order) and analysis (``LoopMonitor.observe_many`` + ``flush`` + ``status``);
- for scale, the per-message core (``LoopMonitor.observe`` in a loop) on the same arrays;
- the baseline: ``mcap`` + ``mcap_ros2`` decoding of the first ``--baseline`` messages (and
  reading their header stamps), extrapolated to the whole bag, since decoding all of them
  takes minutes.

Goal of issue 5: >= 1 M msgs/s end to end and >= 10x the baseline. Not a test.
"""

import argparse
import contextlib
import io
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from mati_monitor.bag import BagWriter, open_bag
from mati_monitor.cli.main import main as mati_main
from mati_monitor.loops import load_loops
from mati_monitor.plan import monitor_for, plan_loop

TOPICS = ('/bench/x1', '/bench/x2')
MSG_TYPE = 'std_msgs/msg/Header'
BASE_NS = 1_700_000_000_000_000_000
PERIOD_NS = 1_000_000
MATI_S = 0.002
#: Every VIOLATION_EVERY-th interval is 2.5 ms (> MATI), every WARN_EVERY-th 1.8 ms (warning).
VIOLATION_EVERY = 10_007
WARN_EVERY = 1_009
LATENCY_NS = 250_000


def header_cdr(stamp_ns: int, frame: bytes) -> bytes:
    """CDR (little endian) of a std_msgs/Header, as ``rclpy.serialization`` writes it."""
    sec, nanosec = divmod(stamp_ns, 1_000_000_000)
    return (b'\x00\x01\x00\x00' + struct.pack('<iII', sec, nanosec, len(frame) + 1)
            + frame + b'\x00')


def _check_encoding() -> None:
    """The hand-built bytes must be what rclpy serializes (when rclpy is installed)."""
    try:
        from builtin_interfaces.msg import Time
        from rclpy.serialization import serialize_message
        from std_msgs.msg import Header
    except ImportError:
        return
    stamp = BASE_NS + 123_456_789
    msg = Header(stamp=Time(sec=stamp // 10**9, nanosec=stamp % 10**9), frame_id='base_link')
    if serialize_message(msg) != header_cdr(stamp, b'base_link'):
        sys.exit('hand-built CDR differs from rclpy.serialization: fix header_cdr()')


def planned_steps(count: int) -> np.ndarray:
    """The intervals between consecutive messages (count - 1 of them)."""
    steps = np.full(count - 1, PERIOD_NS, dtype=np.int64)
    steps[WARN_EVERY - 1::WARN_EVERY] = 1_800_000
    steps[VIOLATION_EVERY - 1::VIOLATION_EVERY] = 2_500_000
    return steps


def make_bag(path: Path, count: int) -> float:
    """Write the bag; return the seconds it took (0 when it already exists)."""
    if path.exists():
        return 0.0
    stamps = BASE_NS + np.concatenate(([0], np.cumsum(planned_steps(count)))).astype(np.int64)
    frames = (b'base_link', b'map', b'odom')
    start = time.perf_counter()
    with BagWriter(path, fsync=False) as bag:
        for index, stamp in enumerate(stamps.tolist()):
            frame = frames[0] if index % 1000 else frames[(index // 1000) % 3]
            bag.add_message(TOPICS[index % 2], MSG_TYPE, header_cdr(stamp, frame),
                            stamp + LATENCY_NS, stamp)
    return time.perf_counter() - start


def write_config(path: Path, window_s: float | None = None) -> Path:
    chans = ''.join(f'      - {{topic: {topic}, node: {number}}}\n'
                    for number, topic in enumerate(TOPICS))
    window = '' if window_s is None else f'    reorder_window: {window_s!r}\n'
    path.write_text(f'loops:\n  - name: bench\n    mati: {MATI_S}\n    warn_ratio: 0.8\n'
                    f'{window}    channels:\n{chans}')
    return path


def best_of(repeat: int, action) -> tuple[float, object]:
    best, result = float('inf'), None
    for _ in range(repeat):
        start = time.perf_counter()
        result = action()
        best = min(best, time.perf_counter() - start)
    return best, result


def time_pipeline(bag: Path, config: Path, repeat: int) -> tuple[float, str]:
    def once():
        out = io.StringIO()
        with contextlib.redirect_stdout(out):
            code = mati_main(['replay', str(bag), '--config', str(config), '--json'])
        return code, out.getvalue()

    seconds, (code, text) = best_of(repeat, once)
    if code not in (0, 1):
        sys.exit(f'mati replay failed with exit code {code}')
    return seconds, text


def time_decoding(path: Path, limit: int) -> tuple[float, int]:
    """Decode the first ``limit`` messages with mcap_ros2 and read their stamps."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    start = time.perf_counter()
    done = 0
    stamps = []
    with open(path, 'rb') as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        for _, _, _, msg in reader.iter_decoded_messages(topics=list(TOPICS)):
            stamps.append(msg.stamp.sec * 1_000_000_000 + msg.stamp.nanosec)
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
    parser.add_argument('--scalar', type=int, default=200_000,
                        help='messages fed to the per-message observe() loop (extrapolated)')
    parser.add_argument('--repeat', type=int, default=3)
    parser.add_argument('--dir', type=Path, help='keep the bag here (default: a temp dir)')
    parser.add_argument('--reorder-window', type=float, default=None, metavar='S',
                        help="the loop's reorder_window in seconds (default: the loop "
                             'default)')
    args = parser.parse_args(argv)
    _check_encoding()
    with contextlib.ExitStack() as stack:
        root = args.dir or Path(stack.enter_context(tempfile.TemporaryDirectory()))
        root.mkdir(parents=True, exist_ok=True)
        bag = root / f'mati_bench_replay_{args.messages}.mcap'
        config = write_config(root / 'bench_loops.yaml', args.reorder_window)
        written = make_bag(bag, args.messages)
        count = args.messages
        (loop_cfg,) = load_loops(config)
        print(f'reorder_window: {loop_cfg.reorder_window_s} s')
        print(f'{count:,} std_msgs/msg/Header messages on {len(TOPICS)} topics, '
              f'{bag.stat().st_size / 1e6:.1f} MB, {bag}'
              + (f' (written in {written:.1f} s, not timed)' if written else ' (reused)'))

        # Measuring starts at the first message (issue 18): every interval counts.
        steps = planned_steps(count)
        planned_violations = int(np.count_nonzero(steps > MATI_S * 1e9))
        planned_warnings = int(np.count_nonzero((steps >= 0.8 * MATI_S * 1e9)
                                                & (steps <= MATI_S * 1e9)))

        pipeline_s, text = time_pipeline(bag, config, args.repeat)
        import json
        loop = json.loads(text)['loops'][0]
        if (len(loop['violations']) != planned_violations or loop['warnings'] !=
                planned_warnings or loop['transmissions'] != count):
            sys.exit(f'wrong verdict: {len(loop["violations"])} violations, '
                     f'{loop["warnings"]} warnings, {loop["transmissions"]} transmissions; '
                     f'planned {planned_violations}, {planned_warnings}, {count}')

        start = time.perf_counter()
        child = subprocess.run([sys.executable, '-m', 'mati_monitor.cli', 'replay', str(bag),
                                '--config', str(config), '--json'], capture_output=True)
        process_s = time.perf_counter() - start
        if child.returncode not in (0, 1):
            sys.exit(f'mati replay in a new process failed: {child.stderr.decode()}')

        def read():
            with open_bag(bag) as opened:
                return opened.arrivals(list(TOPICS), 'header')

        read_s, arrivals = best_of(args.repeat, read)
        plan = plan_loop(loop_cfg)

        def analyse():
            monitor = monitor_for(plan)
            events = monitor.observe_many(arrivals.stamp_ns, arrivals.topic_index,
                                          arrivals.log_time_ns) + monitor.flush()
            return monitor.status(monitor.newest_ns), events

        analyse_s, (status, _) = best_of(args.repeat, analyse)
        assert status.violations == planned_violations

        subset = min(args.scalar, count)
        monitor = monitor_for(plan)
        observe = monitor.observe
        triples = list(zip(arrivals.stamp_ns[:subset].tolist(),
                           arrivals.topic_index[:subset].tolist(),
                           arrivals.log_time_ns[:subset].tolist(), strict=True))
        start = time.perf_counter()
        for stamp, chan, recv in triples:
            observe(stamp, chan, recv)
        scalar_rate = subset / (time.perf_counter() - start)

        decode_s, decoded = time_decoding(bag, min(args.baseline, count))
        decode_rate = decoded / decode_s
        rate = count / pipeline_s
        print(f'verdict: {len(loop["violations"])} violations, {loop["warnings"]} warnings, '
              f'{loop["transmissions"]:,} transmissions (as planned)')
        print(f'\nmati replay, whole pipeline (best of {args.repeat}): {pipeline_s:.3f} s '
              f'-> {rate:,.0f} msgs/s')
        print(f'  as a new process (interpreter start and imports included, one run): '
              f'{process_s:.3f} s -> {count / process_s:,.0f} msgs/s')
        print(f'  read  (Bag.arrivals, raw CDR stamps): {read_s:.3f} s -> '
              f'{count / read_s:,.0f} msgs/s')
        print(f'  check (observe_many + flush + status): {analyse_s:.3f} s -> '
              f'{count / analyse_s:,.0f} msgs/s')
        print(f'  for scale, observe() per message: {scalar_rate:,.0f} msgs/s '
              f'(first {subset:,} messages, extrapolated: {count / scalar_rate:.2f} s)')
        print(f'baseline, mcap_ros2 decoding: {decoded:,} messages decoded in {decode_s:.2f} s '
              f'-> {decode_rate:,.0f} msgs/s; extrapolated to {count:,}: '
              f'{count / decode_rate:.1f} s')
        print(f'speed-up of replay over decoding alone: {rate / decode_rate:,.1f}x')
        goal = rate >= 1e6 and rate >= 10 * decode_rate
        print(f'goal (>= 1 M msgs/s and >= 10x the baseline): {"met" if goal else "NOT met"}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
