"""Helpers for tests that run the mati_monitor node in its own process.

The node under test runs as a separate process (its console script); the test process hosts
a probe node that publishes stamped messages and records every ``/mati_status`` and
``/diagnostics`` message with its arrival time. Both use loopback discovery and a
test-unique ROS_DOMAIN_ID.
"""

import itertools
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path


def _domain_range() -> tuple[int, int]:
    """The domain ids tests may use: ``MATI_TEST_DOMAIN_BASE`` (default 100) and
    ``MATI_TEST_DOMAIN_COUNT`` (default 132), so two suites on one host stay apart."""
    base = int(os.environ.get('MATI_TEST_DOMAIN_BASE', '100'))
    count = int(os.environ.get('MATI_TEST_DOMAIN_COUNT', '132'))
    if not 0 <= base <= 232 or count < 1 or base + count > 233:
        raise ValueError(f'MATI_TEST_DOMAIN_BASE={base} and MATI_TEST_DOMAIN_COUNT={count} '
                         'must give domain ids within 0..232')
    return base, count


_BASE, _COUNT = _domain_range()
_DOMAINS = itertools.count(os.getpid() % _COUNT)


def next_domain_id() -> int:
    """A ROS_DOMAIN_ID not used by another test of this session, in the range above."""
    return next(_DOMAINS) % _COUNT + _BASE


def node_env(domain_id: int, cache_dir: Path) -> dict[str, str]:
    env = dict(os.environ)
    env.update(ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', ROS_DOMAIN_ID=str(domain_id),
               PYTHONUNBUFFERED='1', MATI_CACHE_DIR=str(cache_dir))
    return env


def start_node(config: Path, domain_id: int, cache_dir: Path, ros_args=(),
               **params) -> subprocess.Popen:
    """Start the ``mati_monitor`` console script with ``-p`` parameters (and further
    ``ros_args`` such as ``('-r', '__ns:=/robot')``)."""
    script = Path(sys.executable).with_name('mati_monitor')
    command = [str(script)] if script.exists() else [sys.executable, '-m', 'mati_monitor.ros.node']
    args = [*command, '--ros-args', *ros_args, '-p', f'config:={config}']
    for key, value in params.items():
        args += ['-p', f'{key}:={value}']
    return subprocess.Popen(args, env=node_env(domain_id, cache_dir), stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)


def stop_node(proc: subprocess.Popen, sig=signal.SIGINT, timeout: float = 15.0) -> str:
    """Stop the node with ``sig`` and return its output."""
    if proc.poll() is None:
        proc.send_signal(sig)
    try:
        out, _ = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
    return out


class Probe:
    """An in-process node: publishers for the loop's topics and a recorder of statuses."""

    def __init__(self, domain_id: int, topics: dict[str, str], status_reliable: bool = True):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import QoSProfile, ReliabilityPolicy

        os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
        self.context = rclpy.context.Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node('probe', context=self.context)
        self.publishers = {}
        for topic, type_name in topics.items():
            pkg, _, name = type_name.split('/')
            cls = getattr(__import__(f'{pkg}.msg', fromlist=[name]), name)
            self.publishers[topic] = (self.node.create_publisher(cls, topic, 10), cls)
        self.statuses: list[tuple[float, object]] = []
        self.diagnostics: list[tuple[float, object]] = []
        self._lock = threading.Lock()
        qos = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE if status_reliable
                         else ReliabilityPolicy.BEST_EFFORT)
        self.node.create_subscription(DiagnosticArray, '/mati_status',
                                      lambda m: self._store(self.statuses, m), qos)
        self.node.create_subscription(DiagnosticArray, '/diagnostics',
                                      lambda m: self._store(self.diagnostics, m), qos)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._running = True
        self._thread.start()

    def _spin(self):
        while self._running and self.context.ok():
            self.executor.spin_once(timeout_sec=0.05)

    def _store(self, target, msg):
        with self._lock:
            target.append((time.time(), msg))

    def now_ns(self) -> int:
        return time.time_ns()

    def publish(self, topic: str, stamp_ns: int | None = None) -> int:
        """Publish one stamped message on ``topic``; returns its stamp (ns)."""
        pub, cls = self.publishers[topic]
        msg = cls()
        stamp_ns = time.time_ns() if stamp_ns is None else stamp_ns
        target = msg.header.stamp if hasattr(msg, 'header') else msg.stamp
        target.sec, target.nanosec = divmod(stamp_ns, 1_000_000_000)
        pub.publish(msg)
        return stamp_ns

    def wait_subscribed(self, timeout: float = 20.0) -> None:
        """Wait until the node under test subscribes to every topic and has matched the
        probe's publisher on its side too.

        Discovery is asymmetric: the probe's publisher may count the node's subscription
        while the node has not matched the publisher yet, and its best-effort subscription
        drops what comes from an unmatched writer. The node reports its side as
        ``<topic>/publishers`` in its status.
        """
        deadline = time.time() + timeout
        while time.time() < deadline:
            if all(pub.get_subscription_count() > 0 for pub, _ in self.publishers.values()):
                break
            time.sleep(0.05)
        else:
            raise TimeoutError('the node did not subscribe to ' + ', '.join(self.publishers))
        if not self.publishers:
            return

        def matched(array) -> bool:
            counts = {kv.key: kv.value for status in array.status for kv in status.values}
            return all(int(counts.get(f'{topic}/publishers', '0')) > 0
                       for topic in self.publishers)

        try:
            self.wait_status(matched, timeout=max(deadline - time.time(), 1.0))
        except TimeoutError:
            raise TimeoutError('the node did not match the publishers of '
                               + ', '.join(self.publishers)) from None

    def wait_status(self, predicate, timeout: float = 10.0, source: str = 'statuses',
                    after: float = 0.0):
        """Wait for a status message (of ``source``, arrived after ``after``) satisfying
        ``predicate``; return ``(arrival time, message)``."""
        deadline = time.time() + timeout
        seen = 0
        while time.time() < deadline:
            with self._lock:
                items = list(getattr(self, source))
            for arrival, msg in items[seen:]:
                if arrival > after and predicate(msg):
                    return arrival, msg
            seen = len(items)
            time.sleep(0.005)
        raise TimeoutError('no matching status message')

    def close(self):
        self._running = False
        self._thread.join(timeout=5)
        self.executor.shutdown()
        self.node.destroy_node()
        self.context.try_shutdown()


def values(status) -> dict[str, str]:
    """The key/values of a DiagnosticStatus as a dict."""
    return {kv.key: kv.value for kv in status.values}


def loop_status(array, loop: str):
    for status in array.status:
        if status.name == f'mati_monitor: {loop}':
            return status
    return None
