"""Benchmark of the mati_monitor node: throughput, CPU time and deadline-to-ERROR latency.

For aggregate rates of 1 k and 5 k msgs/s over two topics (PointStamped, reliable
publisher, sent in 1 ms ticks), it runs one after the other: the monitor node (record off;
record events; record events with the default reorder window of loops.py), and a bare
rclpy subscriber
receiving the same stream (deserialising, as a typical node does, and raw). It reports the
messages each counted against those sent and the CPU time (user + system, from /proc) of
each process over the whole run, as a ratio to the bare subscriber. Then it measures the
latency from a silence deadline (last stamp + MATI) to the arrival of the ERROR status at a
subscriber, over repeated silences.

``--windows 0,0.001,0.002`` instead runs only the monitor (record off) at ``--rate`` for
each reorder window and, for each, the latency: how the default ``reorder_window`` was
chosen (issue 10 §3: 0 late at 5 k msgs/s, deadline-to-ERROR p99 <= 10 ms).

Run: ``.venv/bin/python benchmarks/bench_node.py [--seconds S] [--trials N]
[--latency-only] [--windows W,W,... [--rate R]]``. Every process runs with
ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST on a ROS_DOMAIN_ID of the test range
(MATI_TEST_DOMAIN_BASE / MATI_TEST_DOMAIN_COUNT, see test/ros_harness.py).
"""

import argparse
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / 'test'))
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'

from ros_harness import (  # noqa: E402
    Probe,
    loop_status,
    next_domain_id,
    start_node,
    stop_node,
    values,
)

TOOLS = [sys.executable, str(HERE / '_ros_tools.py')]
TICKS = os.sysconf('SC_CLK_TCK')


def cpu_seconds(pid: int) -> float:
    fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICKS


def env(domain: int) -> dict:
    out = dict(os.environ)
    out.update(ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', ROS_DOMAIN_ID=str(domain),
               PYTHONUNBUFFERED='1')
    return out


def loops_file(directory: Path, mati: float, topics=('/b/x1', '/b/x2'),
               reorder_window: float | None = None) -> Path:
    # None: the loop config's default (loops.py).
    window = '' if reorder_window is None else f'    reorder_window: {reorder_window!r}\n'
    path = directory / 'loops.yaml'
    path.write_text(f'loops:\n  - name: bench\n    mati: {mati!r}\n'
                    f'{window}    channels:\n' + ''.join(
        f'      - {{topic: {t}, node: {i}, type: geometry_msgs/msg/PointStamped}}\n'
        for i, t in enumerate(topics)))
    return path


def run_stream(kind: str, rate: float, seconds: float, domain: int, tmp: Path,
               window: float | None = 0.0) -> dict:
    """Run one receiver under a published stream; return counts and CPU seconds."""
    if kind.startswith('monitor'):
        record = 'events' if kind.startswith('monitor+events') else 'off'
        window = None if kind.endswith('+window') else window
        receiver = start_node(loops_file(tmp, mati=10.0, reorder_window=window), domain,
                              tmp / 'cache', record=record, log_dir=str(tmp / 'logs'),
                              status_period=0.5)
        probe = Probe(domain, {})
        # Discovery first: under the stream it may take long enough to miss every status.
        probe.wait_status(lambda m: loop_status(m, 'bench') is not None, timeout=30)
    else:
        receiver = subprocess.Popen([*TOOLS, kind], env=env(domain), stdout=subprocess.PIPE,
                                    stderr=subprocess.STDOUT, text=True)
        probe = None
    time.sleep(2.0)
    cpu0 = cpu_seconds(receiver.pid)
    pub = subprocess.run([*TOOLS, 'publish', str(rate), str(seconds)], env=env(domain),
                         capture_output=True, text=True, timeout=seconds + 60)
    sent = int(pub.stdout.split()[1])
    time.sleep(1.0)
    cpu = cpu_seconds(receiver.pid) - cpu0
    counted, extra = None, {}
    if probe is not None:
        _, msg = probe.wait_status(lambda m: loop_status(m, 'bench') is not None, timeout=5)
        time.sleep(0.6)
        _, msg = probe.statuses[-1]
        kv = values(loop_status(msg, 'bench'))
        counted = int(kv['/b/x1/messages']) + int(kv['/b/x2/messages'])
        lost = [kv[f'{t}/lost_messages'] for t in ('/b/x1', '/b/x2')]
        extra = {'transmissions': int(kv['transmissions']), 'late': int(kv['late']),
                 'lost': 'n/a' if 'n/a' in lost else sum(int(n) for n in lost)}
        probe.close()
        stop_node(receiver)
    else:
        receiver.send_signal(signal.SIGINT)
        out, _ = receiver.communicate(timeout=20)
        counted = int(out.strip().split()[-1])
    return {'sent': sent, 'counted': counted, 'cpu': cpu, **extra}


def latency(trials: int, domain: int, tmp: Path, window: float | None = None) -> list[float]:
    """Deadline-to-ERROR latency over ``trials`` silences (MATI 50 ms, hold 0.1 s)."""
    mati = 0.05
    node = start_node(loops_file(tmp, mati, topics=('/l/x1', '/l/x2'), reorder_window=window),
                      domain, tmp / 'cache',
                      record='off', error_hold_s=0.1, status_period=1.0)
    probe = Probe(domain, {'/l/x1': 'geometry_msgs/msg/PointStamped',
                           '/l/x2': 'geometry_msgs/msg/PointStamped'})
    probe.wait_subscribed()
    out = []
    try:
        for _ in range(trials):
            for i in range(20):  # 0.2 s of traffic: the previous error hold (0.1 s) ends
                last = probe.publish('/l/x1' if i % 2 else '/l/x2')
                time.sleep(0.01)
            deadline = last / 1e9 + mati
            arrival, _ = probe.wait_status(
                lambda m: loop_status(m, 'bench') is not None
                and loop_status(m, 'bench').level == b'\x02', timeout=5, after=last / 1e9)
            out.append(arrival - deadline)
            time.sleep(0.25)  # let the hold end
    finally:
        probe.close()
        stop_node(node)
    return out


def _latency_line(lat: list[float]) -> str:
    lat = sorted(lat)
    p99 = lat[min(len(lat) - 1, int(round(0.99 * (len(lat) - 1))))]
    return (f'deadline-to-ERROR latency over {len(lat)} silences: '
            f'p50 {1e3 * statistics.median(lat):.2f} ms, p99 {1e3 * p99:.2f} ms, '
            f'max {1e3 * lat[-1]:.2f} ms (goal: within 10 ms); '
            f'{sum(x > 0.010 for x in lat)} of {len(lat)} above 10 ms')


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--seconds', type=float, default=10.0)
    parser.add_argument('--trials', type=int, default=40)
    parser.add_argument('--latency-only', action='store_true',
                        help='skip the throughput runs')
    parser.add_argument('--windows', help="comma-separated reorder windows (s) to compare; "
                        "'default' for the loop config's default")
    parser.add_argument('--rate', type=float, default=5000.0, help='with --windows')
    args = parser.parse_args()
    domain = next_domain_id()
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        if args.windows:
            for text in args.windows.split(','):
                # 'default': no reorder_window key, the loop config's default (loops.py).
                window = None if text == 'default' else float(text)
                r = run_stream('monitor-' + text, args.rate, args.seconds, domain, tmp,
                               window)
                print(f'reorder_window {text} s at {args.rate:.0f} msgs/s: counted '
                      f'{r["counted"]}/{r["sent"]}, {r["transmissions"]} transmissions, '
                      f'{r["late"]} late, {r["lost"]} reported lost by the middleware, '
                      f'CPU {r["cpu"]:.2f} s; '
                      + _latency_line(latency(args.trials, next_domain_id(), tmp, window)),
                      flush=True)
            return
        for rate in () if args.latency_only else (1000.0, 5000.0):
            results = {kind: run_stream(kind, rate, args.seconds, domain, tmp)
                       for kind in ('bare', 'bare-raw', 'monitor', 'monitor+events',
                                    'monitor+events+window')}
            base = results['bare']['cpu']
            print(f'--- {rate:.0f} msgs/s over two topics, {args.seconds:g} s')
            for kind, r in results.items():
                print(f'{kind:>15}: counted {r["counted"]}/{r["sent"]} '
                      f'({100 * r["counted"] / r["sent"]:.2f} %), CPU {r["cpu"]:.2f} s, '
                      f'{r["cpu"] / base:.2f}x bare' + (
                          f'; {r["transmissions"]} in-order transmissions, {r["late"]} late, '
                          f'{r["lost"]} reported lost'
                          if 'late' in r else ''))
        print(_latency_line(latency(args.trials, next_domain_id(), tmp)))


if __name__ == '__main__':
    main()
