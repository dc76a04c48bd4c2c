"""The ROS 2 nodes of ``mati demo``: plant, network and controller, one process each.

The console scripts ``mati_demo_plant``, ``mati_demo_network`` and ``mati_demo_controller``
(or ``python -m mati_monitor.demo.nodes {plant,network,controller} ...``) run one of them;
``mati demo`` starts all three beside the real ``mati_monitor`` node. The loop is the paper's
Example 2 (or any model file with a static output feedback ``u = D_C y_hat`` whose outputs
cross the network):

- **plant** integrates ``x_P' = A_P x_P + B_P u_hat`` (RK4, fixed step, simulated time equal
  to wall time) and publishes the outputs of network node ``i`` as
  ``geometry_msgs/PointStamped`` on ``/plant/x<i+1>`` (header.stamp = sampling time). It holds
  its initial state until the first control value arrives, so that the open-loop unstable
  plant does not drift while the others start.
- **network** keeps the newest sample of each node, and at the instants of a seeded
  :class:`~mati_monitor.demo.TransmissionSchedule` transmits one node (TOD: the
  largest error ``|y_i - y_hat_i|``; RR: in turn) as a PointStamped on its ``/ncs`` topic,
  stamped with the transmission time. It logs every transmission to a CSV file (the ground
  truth the demo compares the monitor's verdicts with).
- **controller** holds the newest transmitted value of each node (zero-order hold) and
  publishes ``u = D_C y_hat = -K x_hat`` on ``/ncs/u`` (``geometry_msgs/Vector3Stamped``,
  stamped with the transmission that caused it) after every transmission.

Every process keeps ROS discovery on loopback (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``)
and stops cleanly on SIGINT or SIGTERM (exit 0), writing its files first.
"""

import argparse
import csv
import json
import os
import signal
import sys
import threading
import time
from pathlib import Path

import numpy as np

from mati_monitor.certify import load_model
from mati_monitor.demo._schedule import (
    ScheduleSettings,
    TransmissionSchedule,
    choose_node,
    rk4_step,
    static_feedback,
)
from mati_monitor.errors import EXIT_OK, EXIT_USAGE, MatiError
from mati_monitor.units import NS_PER_S

__all__ = ['main', 'build_parser', 'run_plant', 'run_network', 'run_controller']

#: Topic of the control value, plant-side.
INPUT_TOPIC = '/ncs/u'
#: Exit code when the nodes around did not show up in time.
EXIT_NOT_READY = 3


# ---------------------------------------------------------------------- process plumbing

class _Stop:
    """SIGINT/SIGTERM set a flag; the node's loop ends at its next check."""

    def __init__(self) -> None:
        self.event = threading.Event()
        signal.signal(signal.SIGINT, self._handler)
        signal.signal(signal.SIGTERM, self._handler)

    def _handler(self, signum, frame) -> None:
        self.event.set()

    @property
    def requested(self) -> bool:
        return self.event.is_set()


def _ros_start(name: str):
    """Init rclpy on loopback in its own context; return (context, node, executor)."""
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    try:  # rclpy >= 7.1.4: dispatches from C++, a fraction of the CPU per message
        from rclpy.experimental import EventsExecutor as ExecutorType
    except ImportError:
        from rclpy.executors import SingleThreadedExecutor as ExecutorType

    context = rclpy.context.Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node(name, context=context)
    executor = ExecutorType(context=context)
    executor.add_node(node)
    return context, node, executor


def _spin_in_thread(context, executor, stop: _Stop) -> threading.Thread:
    def spin() -> None:
        while not stop.requested and context.ok():
            executor.spin_once(timeout_sec=0.05)

    thread = threading.Thread(target=spin, name='executor', daemon=True)
    thread.start()
    return thread


#: Seconds the rclpy teardown may take before the process exits without it.
_TEARDOWN_S = 3.0


def _ros_stop(context, node, executor, thread: threading.Thread | None,
              code: int = EXIT_OK) -> None:
    """Tear rclpy down; called once the node's results are written.

    The teardown (executor shutdown, node destruction) hangs now and then inside the
    middleware (seen once, in the RR demo test's controller, in some 20 suite runs). The
    node's files are finished by then, so after :data:`_TEARDOWN_S` the process says so and
    exits with ``code`` instead of waiting for the demo to kill it.
    """
    name = node.get_name()

    def teardown() -> None:
        if thread is not None:
            thread.join(timeout=2.0)
        executor.shutdown()
        node.destroy_node()
        context.try_shutdown()

    worker = threading.Thread(target=teardown, name='teardown', daemon=True)
    worker.start()
    worker.join(_TEARDOWN_S)
    if worker.is_alive():
        print(f'{name}: the rclpy teardown did not finish within {_TEARDOWN_S:g} s; exiting '
              'without it (results already written)', flush=True)
        os._exit(code)


def _sleep_until(target_ns: int, stop: _Stop, spin_ns: int = 0) -> bool:
    """Sleep until ``time.time_ns() >= target_ns``; False if a stop came first.

    Sleeps in slices (to notice a stop); with ``spin_ns`` it sleeps only until that long
    before the target and then yields until it, for a publish close to its stamp.
    """
    while True:
        remaining = target_ns - time.time_ns()
        if remaining <= 0:
            return True
        if stop.requested:
            return False
        if remaining > spin_ns:
            time.sleep(min(remaining - spin_ns, 50_000_000) / NS_PER_S)
        else:
            time.sleep(0)


def _set_stamp(header, stamp_ns: int) -> None:
    header.stamp.sec, header.stamp.nanosec = divmod(stamp_ns, NS_PER_S)


def _stamp_ns(header) -> int:
    return header.stamp.sec * NS_PER_S + header.stamp.nanosec


# ---------------------------------------------------------------------- plant

def run_plant(args: argparse.Namespace) -> int:
    """Integrate the plant in wall time and publish each node's outputs as sensor samples."""
    from geometry_msgs.msg import PointStamped, Vector3Stamped
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    Ap, Bp, Cp, _, nodes = static_feedback(load_model(args.model))
    stop = _Stop()
    context, node, executor = _ros_start('plant')
    sample_qos = QoSProfile(depth=5, reliability=ReliabilityPolicy.BEST_EFFORT)
    publishers = [node.create_publisher(PointStamped, f'/plant/x{i + 1}', sample_qos)
                  for i in range(len(nodes))]
    u_hat = np.zeros(Bp.shape[1])
    state = {'u': u_hat, 'inputs': 0, 'max_delay_ns': 0}

    def on_input(msg) -> None:
        values = (msg.vector.x, msg.vector.y, msg.vector.z)[:Bp.shape[1]]
        state['u'] = np.array(values, dtype=float)
        state['inputs'] += 1
        state['max_delay_ns'] = max(state['max_delay_ns'], time.time_ns() - _stamp_ns(msg.header))

    node.create_subscription(Vector3Stamped, INPUT_TOPIC, on_input,
                             QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
    thread = _spin_in_thread(context, executor, stop)

    x = np.array(args.x0, dtype=float)
    if x.shape != (Ap.shape[0],):
        raise MatiError(f'--x0 needs {Ap.shape[0]} values, found {len(args.x0)}')
    radius = float(np.linalg.norm(x))
    rng = np.random.default_rng(args.seed)
    dt_ns = round(NS_PER_S / args.rate)
    dt = dt_ns / NS_PER_S
    sample_every = max(1, round(args.rate / args.sample_rate))
    log_every = max(1, round(args.rate / args.log_rate))
    t0 = (time.time_ns() // dt_ns + 1) * dt_ns
    started_ns = None
    next_kick_ns = None
    steps = overruns = 0
    out = open(args.log, 'w', newline='', encoding='utf-8')  # noqa: SIM115 - closed below
    writer = csv.writer(out)
    writer.writerow(['stamp_ns', *[f'x{i + 1}' for i in range(x.size)],
                     *[f'u{j + 1}' for j in range(u_hat.size)], 'kick'])
    try:
        k = 0
        while not stop.requested:
            stamp = t0 + k * dt_ns
            if not _sleep_until(stamp, stop):
                break
            if started_ns is not None and time.time_ns() - stamp > 10 * dt_ns:
                overruns += 1
            u = state['u']
            kick = 0
            if started_ns is None and state['inputs']:
                started_ns = stamp  # the loop is closed: the simulation starts now
                if args.kick_period > 0:
                    next_kick_ns = stamp + round(args.kick_period * NS_PER_S)
                writer.writerow([stamp, *(f'{v:.9g}' for v in x), *(f'{v:.9g}' for v in u), 0])
            if started_ns is not None:
                x = rk4_step(Ap, Bp @ u, x, dt)
                steps += 1
                if next_kick_ns is not None and stamp >= next_kick_ns:
                    # An impulsive disturbance: a jump to a random state of the initial size.
                    direction = rng.standard_normal(x.size)
                    x = radius * direction / np.linalg.norm(direction)
                    next_kick_ns += round(args.kick_period * NS_PER_S)
                    kick = 1
            if k % sample_every == 0:
                y = Cp @ x
                for pub, components in zip(publishers, nodes, strict=True):
                    msg = PointStamped()
                    _set_stamp(msg.header, stamp)
                    msg.header.frame_id = 'plant'
                    values = [float(y[c]) for c in components] + [0.0, 0.0]
                    msg.point.x, msg.point.y, msg.point.z = values[:3]
                    pub.publish(msg)
            if started_ns is not None and ((k + 1) % log_every == 0 or kick):
                writer.writerow([stamp, *(f'{v:.9g}' for v in x), *(f'{v:.9g}' for v in u),
                                 kick])
            k += 1
    finally:
        out.close()
        stats = {'steps': steps, 'step_s': dt, 'inputs': state['inputs'],
                 'max_input_delay_s': state['max_delay_ns'] / NS_PER_S, 'late_steps': overruns,
                 'started_ns': started_ns}
        if args.stats is not None:
            args.stats.write_text(json.dumps(stats) + '\n', encoding='utf-8')
        print(f'plant: {steps} RK4 steps of {dt * 1e3:g} ms, {state["inputs"]} control values '
              f'(at most {state["max_delay_ns"] / 1e6:.3f} ms after their transmission), '
              f'{overruns} steps more than 10 ms late; log {args.log}', flush=True)
        _ros_stop(context, node, executor, thread)
    return EXIT_OK


# ---------------------------------------------------------------------- controller

def run_controller(args: argparse.Namespace) -> int:
    """ZOH of the transmitted outputs, ``u = D_C y_hat`` published after each transmission."""
    from geometry_msgs.msg import PointStamped, Vector3Stamped
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    _, _, _, Dc, nodes = static_feedback(load_model(args.model))
    if len(args.topics) != len(nodes):
        raise MatiError(f'--topics needs {len(nodes)} topics (one per network node)')
    stop = _Stop()
    context, node, executor = _ros_start('controller')
    reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    pub = node.create_publisher(Vector3Stamped, INPUT_TOPIC, reliable)
    y_hat = np.zeros(Dc.shape[1])
    counts = [0]

    def make_callback(components: list[int]):
        def callback(msg) -> None:
            values = (msg.point.x, msg.point.y, msg.point.z)
            for j, c in enumerate(components):
                y_hat[c] = values[j]
            u = [float(v) for v in Dc @ y_hat] + [0.0, 0.0]
            out = Vector3Stamped()
            out.header.stamp = msg.header.stamp
            out.header.frame_id = 'controller'
            out.vector.x, out.vector.y, out.vector.z = u[:3]
            pub.publish(out)
            counts[0] += 1
        return callback

    for topic, components in zip(args.topics, nodes, strict=True):
        node.create_subscription(PointStamped, topic, make_callback(components), reliable)
    try:
        while not stop.requested and context.ok():
            executor.spin_once(timeout_sec=0.05)
    finally:
        print(f'controller: {counts[0]} control values published', flush=True)
        _ros_stop(context, node, executor, None)
    return EXIT_OK


# ---------------------------------------------------------------------- network

def _wait_ready(node, publishers, topics, wait_for, samples, stop: _Stop,
                timeout_s: float) -> bool:
    """Wait until every topic has the named subscribers matched and every node a sample."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and not stop.requested:
        ready = all(sample is not None for sample in samples)
        for pub, topic in zip(publishers, topics, strict=True):
            infos = node.get_subscriptions_info_by_topic(topic)
            names = {info.node_name for info in infos}
            ready = ready and set(wait_for) <= names and \
                pub.get_subscription_count() >= len(infos)
        if ready:
            return True
        time.sleep(0.05)
    return False


def run_network(args: argparse.Namespace) -> int:
    """Schedule transmissions by the protocol at seeded instants and log each of them."""
    from geometry_msgs.msg import PointStamped
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    _, _, _, _, nodes = static_feedback(load_model(args.model))
    if len(args.topics) != len(nodes):
        raise MatiError(f'--topics needs {len(nodes)} topics (one per network node)')
    settings = ScheduleSettings(
        mati_ns=args.mati_ns, seed=args.seed, warmup_ns=round(args.warmup * NS_PER_S),
        excursion_end_ns=round((args.duration - args.quiet) * NS_PER_S),
        excursion_probability=args.excursion_probability)
    schedule = TransmissionSchedule(settings)
    stop = _Stop()
    context, node, executor = _ros_start('network')
    reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    publishers = [node.create_publisher(PointStamped, topic, reliable) for topic in args.topics]
    samples: list = [None] * len(nodes)

    def make_callback(i: int):
        def callback(msg) -> None:
            # One tuple assignment: the sender thread reads either the old or the new sample.
            samples[i] = (_stamp_ns(msg.header), (msg.point.x, msg.point.y, msg.point.z))
        return callback

    sample_qos = QoSProfile(depth=5, reliability=ReliabilityPolicy.BEST_EFFORT)
    for i in range(len(nodes)):
        node.create_subscription(PointStamped, f'/plant/x{i + 1}', make_callback(i), sample_qos)
    thread = _spin_in_thread(context, executor, stop)
    code = EXIT_OK
    sent = 0
    max_late_ns = 0
    out = open(args.schedule, 'w', newline='', encoding='utf-8')  # noqa: SIM115 - closed below
    writer = csv.writer(out)
    writer.writerow(['index', 'stamp_ns', 'node', 'interval_ns', 'phase', 'value', 'error',
                     'sample_age_ns', 'late_ns'])
    try:
        if not _wait_ready(node, publishers, args.topics, args.wait_for, samples, stop,
                           args.ready_timeout):
            if not stop.requested:
                print(f'network: error: subscribers {", ".join(args.wait_for)} on '
                      f'{", ".join(args.topics)} or plant samples missing after '
                      f'{args.ready_timeout:g} s', file=sys.stderr, flush=True)
                code = EXIT_NOT_READY
            return code
        # Both directions of discovery must be complete before anything counts: a reader
        # that has not yet matched a writer drops its messages (and would see a long gap).
        time.sleep(args.grace)
        held = [np.zeros(len(components)) for components in nodes]
        t0 = (time.time_ns() // 1_000_000 + 10) * 1_000_000
        stamp, interval = t0, None
        while not stop.requested:
            if not _sleep_until(stamp, stop, spin_ns=1_000_000):
                break
            current = [np.array(sample[1][:len(comp)]) for sample, comp in
                       zip(samples, nodes, strict=True)]
            errors = [float(np.linalg.norm(c - h)) for c, h in zip(current, held, strict=True)]
            chosen = choose_node(args.protocol, errors, sent)
            msg = PointStamped()
            _set_stamp(msg.header, stamp)
            msg.header.frame_id = f'node{chosen}'
            values = [float(v) for v in current[chosen]] + [0.0, 0.0]
            msg.point.x, msg.point.y, msg.point.z = values[:3]
            publishers[chosen].publish(msg)
            late = time.time_ns() - stamp
            max_late_ns = max(max_late_ns, late)
            held[chosen] = current[chosen]
            phase = settings.phase(stamp - t0)
            writer.writerow([sent, stamp, chosen, '' if interval is None else interval, phase,
                             ' '.join(f'{v:.9g}' for v in current[chosen]),
                             f'{errors[chosen]:.6g}', stamp - samples[chosen][0], late])
            sent += 1
            interval = schedule.next_interval_ns()
            stamp += interval
    finally:
        out.close()
        print(f'network: {sent} transmissions ({args.protocol}), published at most '
              f'{max_late_ns / 1e6:.3f} ms after their stamps; schedule {args.schedule}',
              flush=True)
        _ros_stop(context, node, executor, thread, code)
    return code


# ---------------------------------------------------------------------- command line

def build_parser() -> argparse.ArgumentParser:
    """Parser of ``python -m mati_monitor.demo.nodes``."""
    parser = argparse.ArgumentParser(prog='mati_monitor.demo.nodes',
                                     description=__doc__.split('\n\n')[0])
    sub = parser.add_subparsers(dest='role', required=True)
    plant = sub.add_parser('plant', help='integrate the plant, publish sensor samples')
    plant.add_argument('--model', type=Path, required=True)
    plant.add_argument('--x0', type=float, nargs='+', default=[1.0, -0.5])
    plant.add_argument('--rate', type=float, default=1000.0, help='RK4 steps per second')
    plant.add_argument('--sample-rate', type=float, default=250.0,
                       help='sensor samples per second and node')
    plant.add_argument('--log-rate', type=float, default=100.0, help='log rows per second')
    plant.add_argument('--kick-period', type=float, default=6.0,
                       help='seconds between impulsive disturbances (0: none)')
    plant.add_argument('--seed', type=int, default=1)
    plant.add_argument('--log', type=Path, required=True, help='CSV of the state')
    plant.add_argument('--stats', type=Path, help='JSON of step and input-delay counts')
    plant.set_defaults(run=run_plant)

    network = sub.add_parser('network', help='schedule and publish transmissions')
    network.add_argument('--model', type=Path, required=True)
    network.add_argument('--protocol', choices=('TOD', 'RR'), required=True)
    network.add_argument('--topics', nargs='+', required=True, help='one per network node')
    network.add_argument('--mati-ns', type=int, required=True)
    network.add_argument('--seed', type=int, default=1)
    network.add_argument('--duration', type=float, required=True,
                         help='seconds of the run, from the first transmission')
    network.add_argument('--warmup', type=float, default=1.0,
                         help='seconds without excursions at the start')
    network.add_argument('--quiet', type=float, default=1.5,
                         help='seconds without excursions before the end of --duration')
    network.add_argument('--excursion-probability', type=float, default=0.08)
    network.add_argument('--wait-for', nargs='*', default=['mati_monitor', 'controller'],
                         help='node names that must subscribe to every topic first')
    network.add_argument('--ready-timeout', type=float, default=30.0)
    network.add_argument('--grace', type=float, default=0.5,
                         help='seconds to wait after the subscribers matched')
    network.add_argument('--schedule', type=Path, required=True, help='CSV of transmissions')
    network.set_defaults(run=run_network)

    controller = sub.add_parser('controller', help='u = D_C y_hat after each transmission')
    controller.add_argument('--model', type=Path, required=True)
    controller.add_argument('--topics', nargs='+', required=True, help='one per network node')
    controller.set_defaults(run=run_controller)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run one demo node until SIGINT/SIGTERM (``ROLE`` first: plant, network, controller)."""
    args = build_parser().parse_args(argv)
    try:
        return args.run(args)
    except MatiError as exc:
        print(f'{args.role}: error: {exc}', file=sys.stderr, flush=True)
        return EXIT_USAGE


def _role_main(role: str) -> int:
    return main([role, *sys.argv[1:]])


def plant_main() -> int:
    """Console script ``mati_demo_plant``: the plant node (as ros2/demos registers talker)."""
    return _role_main('plant')


def network_main() -> int:
    """Console script ``mati_demo_network``: the network node."""
    return _role_main('network')


def controller_main() -> int:
    """Console script ``mati_demo_controller``: the controller node."""
    return _role_main('controller')


if __name__ == '__main__':
    sys.exit(main())
