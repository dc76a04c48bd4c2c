"""Processes used by bench_node.py: a rate-controlled publisher and a bare subscriber."""

import sys
import time

import rclpy
from geometry_msgs.msg import PointStamped
from rclpy.executors import ExternalShutdownException
from rclpy.qos import QoSProfile, ReliabilityPolicy


def publish(rate: float, seconds: float) -> None:
    """Publish PointStamped alternately on /b/x1 and /b/x2 at ``rate`` msgs/s in total."""
    rclpy.init()
    node = rclpy.create_node('bench_publisher')
    qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    pubs = [node.create_publisher(PointStamped, '/b/x1', qos),
            node.create_publisher(PointStamped, '/b/x2', qos)]
    deadline = time.time() + 20
    while time.time() < deadline and not all(p.get_subscription_count() for p in pubs):
        time.sleep(0.05)
    time.sleep(0.5)
    msg = PointStamped()
    count = int(rate * seconds)
    # Ticks of 1 ms with rate/1000 messages each, slept between: a busy-waiting publisher
    # would take a whole core of this 2-core machine from the receiver being measured.
    per_tick = max(1, round(rate / 1000.0))
    tick = per_tick / rate
    start = time.perf_counter()
    for i in range(count):
        if i % per_tick == 0:
            delay = start + (i // per_tick) * tick - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(time.time_ns(), 1_000_000_000)
        pubs[i % 2].publish(msg)
    elapsed = time.perf_counter() - start
    print(f'sent {count} {elapsed:.3f}', flush=True)
    time.sleep(0.5)
    node.destroy_node()
    rclpy.try_shutdown()


def bare_subscriber(raw: bool) -> None:
    """Count messages on /b/x1 and /b/x2 with a plain rclpy subscriber until SIGINT."""
    rclpy.init()
    node = rclpy.create_node('bench_bare')
    count = [0]

    def callback(msg):
        count[0] += 1

    qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.BEST_EFFORT)
    for topic in ('/b/x1', '/b/x2'):
        node.create_subscription(PointStamped, topic, callback, qos, raw=raw)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        print(f'received {count[0]}', flush=True)
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    if sys.argv[1] == 'publish':
        publish(float(sys.argv[2]), float(sys.argv[3]))
    else:
        bare_subscriber(sys.argv[1] == 'bare-raw')
