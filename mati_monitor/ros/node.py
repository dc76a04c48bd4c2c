"""The ``mati_monitor`` ROS 2 node: a thin rclpy adapter around the ROS-free core.

It loads the loop config, takes each loop's checked MATI (:mod:`mati_monitor.plan`),
subscribes raw to every channel, feeds ``(stamp, channel, receive time)`` to a
:class:`~mati_monitor.monitor.core.LoopMonitor`, arms a watchdog timer for the silence deadline,
publishes ``diagnostic_msgs/DiagnosticArray`` on ``/mati_status`` and ``/diagnostics``, and
hands raw messages and violations to the evidence recorder.

Run it as ``mati_monitor --ros-args -p config:=loops.yaml`` (console script),
``ros2 run mati_monitor mati_monitor --ros-args --params-file config/params.yaml`` or with
``launch/mati_monitor.launch.py`` on a full ROS install. Exit codes: 0 after SIGINT/SIGTERM,
2 for a bad configuration (one line in the log, no traceback).
"""

import importlib
import math
import os
import signal
import sys
import time
from pathlib import Path

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import NameValidationException, ParameterException
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message

from mati_monitor.bag.cdr import MalformedMessage, header_stamp_ns
from mati_monitor.diagnostics import status_report
from mati_monitor.errors import EXIT_OK, EXIT_USAGE, ConfigError, MatiError
from mati_monitor.loops import load_loops, monitor_for, resolve_topics
from mati_monitor.monitor.core import (
    NS_PER_S,
    GapClosed,
    LevelChange,
    OrderError,
    TimeReset,
    Violation,
    WarnInterval,
    format_stamp,
)
from mati_monitor.plan import plan_loop

__all__ = ['MatiMonitorNode', 'main', 'message_class', 'offered_qos_yaml']

#: Subscriptions: best effort connects to reliable and best-effort publishers alike.
SUBSCRIPTION_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                              reliability=ReliabilityPolicy.BEST_EFFORT,
                              durability=DurabilityPolicy.VOLATILE)
#: Status: reliable, so that reliable and best-effort subscribers both connect.
STATUS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE)

_LEVEL_BYTES = (DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR,
                DiagnosticStatus.STALE)
_DISCOVERY_PERIOD_S = 0.5
_MIN_TIMER_NS = 100_000
# A watchdog that wakes this long after its deadline first lets queued messages in.
_STALL_NS = 5_000_000
# At most one violation log line per loop and second; the first is always shown.
_LOG_THROTTLE_NS = NS_PER_S
# At most one status published for violations per this interval (level changes: always).
_BURST_NS = 50_000_000


def message_class(msg_type: str):
    """Import the Python class of ``pkg/msg/Type``.

    Raises
    ------
    ConfigError
        When the package or type cannot be imported.
    """
    parts = msg_type.split('/')
    if len(parts) == 2:
        parts = [parts[0], 'msg', parts[1]]
    if len(parts) != 3 or parts[1] != 'msg':
        raise ConfigError(f'message type {msg_type!r} is not of the form pkg/msg/Type')
    try:
        module = importlib.import_module(f'{parts[0]}.msg')
        return getattr(module, parts[2])
    except (ImportError, AttributeError):
        raise ConfigError(f'unknown message type {msg_type!r}: is its package installed and '
                          'sourced?') from None


def has_header(cls) -> bool:
    """Whether a message starts with a header stamp: ``std_msgs/Header`` itself, or a type
    whose first field is ``std_msgs/Header header``."""
    if cls.__name__ == 'Header' and cls.__module__.split('.')[0] == 'std_msgs':
        return True
    fields = list(cls.get_fields_and_field_types().items())
    return bool(fields) and fields[0] == ('header', 'std_msgs/Header')


def offered_qos_yaml(profiles) -> str:
    """The ``offered_qos_profiles`` channel metadata rosbag2 (Jazzy) writes for a topic.

    One YAML list entry per publisher, from the QoS profiles of
    ``get_publishers_info_by_topic``; history and depth are not part of DDS discovery, so
    they read ``unknown`` and 0, as in bags recorded by ``ros2 bag record``.
    """
    def duration(value) -> str:
        sec, nsec = divmod(value.nanoseconds, NS_PER_S)
        return f'\n    sec: {sec}\n    nsec: {nsec}'

    entries = []
    for qos in profiles:
        entries.append(
            f'- history: {qos.history.name.lower()}\n  depth: {int(qos.depth)}\n'
            f'  reliability: {qos.reliability.name.lower()}\n'
            f'  durability: {qos.durability.name.lower()}\n'
            f'  deadline:{duration(qos.deadline)}\n  lifespan:{duration(qos.lifespan)}\n'
            f'  liveliness: {qos.liveliness.name.lower()}\n'
            f'  liveliness_lease_duration:{duration(qos.liveliness_lease_duration)}\n'
            f'  avoid_ros_namespace_conventions: '
            f'{str(bool(qos.avoid_ros_namespace_conventions)).lower()}')
    return '\n'.join(entries)


class _Loop:
    """Runtime state of one monitored loop inside the node."""

    def __init__(self, plan, monitor, clock_is_ros: bool) -> None:
        self.plan = plan
        self.monitor = monitor
        self.clock_is_ros = clock_is_ros
        self.timer = None
        self.recorder = None
        self.recording_error_logged = False
        self.malformed = 0
        self.pending: dict[int, str] = {}     # channel index -> topic still to subscribe
        self.failed: dict[int, str] = {}      # channel index -> why it is not subscribed
        self.subscriptions: dict[int, object] = {}  # channel index -> rclpy Subscription
        self.deferred = False
        self.last_log_ns = -_LOG_THROTTLE_NS
        self.suppressed = 0


class MatiMonitorNode(Node):
    """Monitor live transmission intervals of networked loops against their certified MATI."""

    def __init__(self, **kwargs) -> None:
        super().__init__('mati_monitor', **kwargs)
        self._loops: list[_Loop] = []
        self._closed = False
        try:
            self._setup()
        except BaseException as exc:
            # Interrupted (SIGINT during certification) or a bad configuration: finish the
            # evidence files a recorder may have opened and free the rcl handles, then let
            # main() decide the exit code.
            if isinstance(exc, KeyboardInterrupt) or not self.context.ok():
                _ignore_further_signals()
            self.close()
            try:
                self.destroy_node()
            except Exception:  # the context may be shut down already
                pass
            raise

    def _setup(self) -> None:
        self._declare_parameters()
        self._params = self._validate_parameters()
        self._warn_undeclared_overrides()
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        config = self._params['config']
        # Fully qualified, as recorded in the evidence files.
        self._status_topic = self.resolve_topic_name(self._params['status_topic'])
        self._status_pub = self.create_publisher(DiagnosticArray, self._status_topic,
                                                 STATUS_QOS)
        self._diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', STATUS_QOS)
        error_hold_ns = round(self._params['error_hold_s'] * NS_PER_S)
        use_cache = self.get_parameter('use_certificate_cache').value
        for loop_cfg in load_loops(config):
            # Relative and private names as this node subscribes to them (namespace, remaps):
            # the status keys, logs and evidence files then name the topics of the graph.
            loop_cfg = resolve_topics(loop_cfg, self.resolve_topic_name)
            stamps = {chan.stamp for chan in loop_cfg.channels}
            if len(stamps) > 1:
                raise ConfigError(f'loop {loop_cfg.name}: all channels of a loop must use the '
                                  'same stamp source (header or receive)')
            plan = plan_loop(loop_cfg, use_cache=use_cache, log=self.get_logger().info)
            monitor = monitor_for(loop_cfg, plan.mati_ns, plan.protocol, error_hold_ns)
            self._loops.append(_Loop(plan, monitor, clock_is_ros=stamps == {'header'}))
        self._setup_recorders()
        for loop in self._loops:
            for index, chan in enumerate(loop.plan.config.channels):
                if chan.msg_type is None:
                    loop.pending[index] = chan.topic
                else:
                    self._subscribe(loop, index, chan.msg_type)
            # Header stamps follow ROS time (sim time with use_sim_time); receive stamps are
            # wall clock, so their watchdog must not follow /clock.
            loop.timer = self.create_timer(loop.plan.mati_ns / NS_PER_S,
                                           lambda lp=loop: self._on_watchdog(lp),
                                           clock=None if loop.clock_is_ros else self._steady)
        if any(loop.pending for loop in self._loops):
            self._discover()
            self._discovery_timer = self.create_timer(_DISCOVERY_PERIOD_S, self._discover,
                                                      clock=self._steady)
        self._last_immediate_ns = -_BURST_NS
        self._burst_timer = self.create_timer(_BURST_NS / NS_PER_S, self._on_burst_timer,
                                              clock=self._steady)
        self._burst_timer.cancel()
        period = self._params['status_period']
        # Status, discovery and recorder timers run on the steady clock: with use_sim_time a
        # paused bag must not freeze the dashboards. Only the watchdog follows ROS time.
        self._status_timer = self.create_timer(period, self._on_status_timer,
                                               clock=self._steady)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self._publish_status()

    # ------------------------------------------------------------------ set-up

    def _declare_parameters(self) -> None:
        def declare(name, default, description, dynamic=False):
            descriptor = ParameterDescriptor(description=description, dynamic_typing=dynamic)
            self.declare_parameter(name, default, descriptor)

        declare('config', '', 'Loop config file (YAML): loops, their models and channels.')
        declare('status_topic', '/mati_status', 'Topic of the DiagnosticArray verdicts.')
        # Numbers are dynamically typed: `status_period:=2` (an integer) and
        # `max_log_bytes:=1e9` (a float) are what users type; _validate_parameters checks them.
        declare('status_period', 1.0, 'Seconds between periodic status messages (also sent '
                'at once on every change of level).', dynamic=True)
        declare('error_hold_s', 1.0, 'Seconds ERROR (and WARN) stay latched after the event.',
                dynamic=True)
        declare('log_dir', '~/.ros/mati_monitor', 'Directory of the MCAP evidence files.')
        declare('pre_trigger_s', 2.0, 'Seconds of messages kept before a violation.',
                dynamic=True)
        declare('post_trigger_s', 2.0, 'Seconds of messages recorded after a violation.',
                dynamic=True)
        # Dynamically typed: YAML and --ros-args read a bare `off` as the boolean false.
        declare('record', 'events', "Recording mode: 'events' (files around violations), "
                "'all' (everything, split by size) or 'off'.", dynamic=True)
        declare('max_log_bytes', 1_000_000_000, 'Disk budget of log_dir; the oldest event '
                'files are deleted first.', dynamic=True)
        declare('split_bytes', 256 * 2**20, "With record 'all': bytes after which a new file "
                'is started.', dynamic=True)
        declare('use_certificate_cache', True, 'Reuse a saved certificate whose model digest '
                'matches (it is checked again on load).')
        if not self.has_parameter('use_sim_time'):
            self.declare_parameter('use_sim_time', False)

    def _validate_parameters(self) -> dict[str, object]:
        """Check every parameter once, before the (slow) certification.

        Raises
        ------
        ConfigError
            Naming the parameter and its value.
        """
        def get(name):
            return self.get_parameter(name).value

        def number(name, positive: bool) -> float:
            value = get(name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or \
                    not math.isfinite(value):
                raise ConfigError(f'parameter {name} must be a finite number, found {value!r}')
            if value < 0 or (positive and value == 0):
                bound = '> 0' if positive else '>= 0'
                raise ConfigError(f'parameter {name} must be {bound}, found {value!r}')
            return float(value)

        params: dict[str, object] = {
            'status_period': number('status_period', positive=True),
            'error_hold_s': number('error_hold_s', positive=False),
            'pre_trigger_s': number('pre_trigger_s', positive=False),
            'post_trigger_s': number('post_trigger_s', positive=False),
            'max_log_bytes': int(number('max_log_bytes', positive=True)),
            'split_bytes': int(number('split_bytes', positive=True)),
        }
        for name in ('max_log_bytes', 'split_bytes'):
            if params[name] <= 0:
                raise ConfigError(f'parameter {name} must be >= 1 (bytes), found '
                                  f'{get(name)!r}')
        mode = get('record')
        if mode is False:  # YAML and --ros-args read a bare `off` as false
            mode = 'off'
        if mode not in ('events', 'all', 'off'):
            raise ConfigError(f"parameter record must be 'events', 'all' or 'off', found "
                              f'{mode!r}')
        params['record'] = mode
        for name in ('config', 'log_dir', 'status_topic'):
            value = get(name)
            if not isinstance(value, str):
                raise ConfigError(f'parameter {name} must be a string, found {value!r}')
            params[name] = value.strip()
        if not params['config']:
            raise ConfigError(f"parameter config is empty ({get('config')!r}): set it to a "
                              'loop config file, e.g. --ros-args -p config:=loops.yaml')
        if mode != 'off' and not params['log_dir']:
            raise ConfigError(f"parameter log_dir is empty ({get('log_dir')!r}) with record "
                              f'{mode!r}: set a directory or record:=off')
        return params

    def _warn_undeclared_overrides(self) -> None:
        # A misspelt `-p staus_period:=2` would otherwise be dropped without a word.
        overrides = getattr(self, '_parameter_overrides', None) or {}
        unknown = sorted(name for name in overrides
                         if not self.has_parameter(name) and not name.startswith('qos_overrides.'))
        if unknown:
            self.get_logger().warning('ignoring parameter(s) the node does not have: '
                                      + ', '.join(unknown))

    def _on_set_parameters(self, params) -> SetParametersResult:
        # The loops and their certificates are set up once; changing them needs a restart.
        fixed = {'config', 'status_topic', 'log_dir', 'record', 'error_hold_s',
                 'pre_trigger_s', 'post_trigger_s', 'max_log_bytes', 'use_certificate_cache'}
        for param in params:
            if param.name in fixed:
                return SetParametersResult(successful=False,
                                           reason=f'{param.name} is read at start only')
            if param.name == 'status_period':
                value = param.value
                if param.type_ not in (Parameter.Type.DOUBLE, Parameter.Type.INTEGER) or \
                        not math.isfinite(value) or value <= 0:
                    return SetParametersResult(
                        successful=False,
                        reason=f'status_period must be a finite number > 0, found {value!r}')
                self._status_timer.timer_period_ns = round(value * NS_PER_S)
                # The new period counts from now, not from the last tick of the old one.
                self._status_timer.reset()
        return SetParametersResult(successful=True)

    def _setup_recorders(self) -> None:
        mode = self._params['record']
        if mode == 'off':
            return
        from mati_monitor.bag.recorder import EventRecorder
        log_dir = Path(os.path.expanduser(self._params['log_dir']))
        for loop in self._loops:
            loop.recorder = EventRecorder(
                loop.plan.config.name, log_dir, mode=mode,
                pre_trigger_ns=round(self._params['pre_trigger_s'] * NS_PER_S),
                post_trigger_ns=round(self._params['post_trigger_s'] * NS_PER_S),
                max_log_bytes=self._params['max_log_bytes'],
                split_bytes=self._params['split_bytes'],
                status_topic=self._status_topic, qos_for=self._offered_qos)
            self._check_recorder(loop)
            stale = loop.recorder.stale_parts
            if stale:
                # Left by a run that was killed (SIGKILL, power loss): the evidence is still
                # in them, but no reader opens a file without its footer.
                self.get_logger().warning(
                    f'loop {loop.plan.config.name}: {len(stale)} unfinished evidence file(s) '
                    f'from an earlier run in {loop.recorder.directory}; restore each with '
                    f'`mati recover FILE`, e.g. mati recover {stale[-1]}')
        self._poll_timer = self.create_timer(0.2, self._poll_recorders, clock=self._steady)

    def _offered_qos(self, topic: str) -> str | None:
        # Asked once per channel and file, when the recorder registers the channel: the
        # publishers of that moment, as rosbag2 records them.
        infos = self.get_publishers_info_by_topic(topic)
        return offered_qos_yaml([info.qos_profile for info in infos]) if infos else None

    def _check_recorder(self, loop: _Loop) -> None:
        """Log once when a loop's recording stopped (at start or later: a full disk, a log
        directory gone); /mati_status carries the reason from then on."""
        recorder = loop.recorder
        if recorder is not None and recorder.error and not loop.recording_error_logged:
            loop.recording_error_logged = True
            self.get_logger().error(f'loop {loop.plan.config.name}: recording disabled: '
                                    f'{recorder.error}')

    def _subscribe(self, loop: _Loop, index: int, msg_type: str) -> None:
        chan = loop.plan.config.channels[index]
        cls = message_class(msg_type)
        use_header = chan.stamp == 'header'
        if use_header and not has_header(cls):
            raise ConfigError(f'loop {loop.plan.config.name}: channel {chan.topic}: type '
                              f'{msg_type} without a header; use stamp: receive')
        full_type = msg_type if msg_type.count('/') == 2 else msg_type.replace('/', '/msg/')
        callback = self._make_callback(loop, index, chan.topic, full_type, use_header)
        loop.subscriptions[index] = self.create_subscription(
            cls, chan.topic, callback, SUBSCRIPTION_QOS, raw=True)
        self.get_logger().info(f'loop {loop.plan.config.name}: subscribed to {chan.topic} '
                               f'({full_type}, node {chan.node}, stamp {chan.stamp})')

    def _discover(self) -> None:
        known = dict(self.get_topic_names_and_types())
        for loop in self._loops:
            for index, name in list(loop.pending.items()):
                types = known.get(name)
                if not types:
                    continue
                if len(types) > 1:
                    self.get_logger().error(f'{name} carries several types {types}: give the '
                                            'type in the loop config', once=True)
                    continue
                del loop.pending[index]
                try:
                    self._subscribe(loop, index, types[0])
                except ConfigError as exc:
                    # The type came from the graph, not from the config: a stray publisher
                    # of a wrong type must not stop the monitoring of the other channels.
                    # The channel stays unsubscribed; /mati_status tells why.
                    reason = _one_line(exc)
                    prefix = f'loop {loop.plan.config.name}: channel {name}: '
                    reason = reason.removeprefix(prefix)
                    loop.failed[index] = reason
                    self.get_logger().error(f'loop {loop.plan.config.name}: channel {name} '
                                            f'not monitored: {reason}')
        if not any(loop.pending for loop in self._loops) and \
                getattr(self, '_discovery_timer', None) is not None:
            self._discovery_timer.cancel()

    # ------------------------------------------------------------------ hot path

    def _make_callback(self, loop: _Loop, index: int, topic: str, msg_type: str,
                       use_header: bool):
        observe = loop.monitor.observe
        recorder_add = loop.recorder.add if loop.recorder is not None else None

        def callback(data: bytes, info) -> None:
            recv = info['received_timestamp']
            if use_header:
                try:
                    stamp = header_stamp_ns(data)
                except MalformedMessage:
                    loop.malformed += 1
                    return
            else:
                stamp = recv
            if recorder_add is not None:
                recorder_add(topic, msg_type, data, recv, info['source_timestamp'])
            events = observe(stamp, index, recv)
            if events:
                self._handle(loop, events)

        return callback

    def _now_ns(self, loop: _Loop) -> int:
        return self.get_clock().now().nanoseconds if loop.clock_is_ros else time.time_ns()

    def _on_watchdog(self, loop: _Loop) -> None:
        # The timer is never re-armed from the message callbacks (that would cost an rcl
        # call per message). New messages only move the deadline later, so a timer armed for
        # the previous deadline fires early, never late: it then re-arms for the current one.
        now = self._now_ns(loop)
        deadline = loop.monitor.deadline_ns()
        if deadline is not None and now - deadline > _STALL_NS and not loop.deferred:
            # Woken well past the deadline: the process stalled, and the message that closed
            # the gap in time may be queued behind this timer (the executor runs ready timers
            # before ready subscriptions). Let those run first, then decide.
            loop.deferred = True
            loop.timer.timer_period_ns = _MIN_TIMER_NS
            loop.timer.reset()
            return
        loop.deferred = False
        events = loop.monitor.check_deadline(now, time.time_ns())
        if events:
            self._handle(loop, events)
        wake = loop.monitor.next_wakeup_ns()
        now = self._now_ns(loop)  # after the handling, which may have taken milliseconds
        period = loop.plan.mati_ns if wake is None else wake - now
        period = max(period, _MIN_TIMER_NS)
        if loop.timer.timer_period_ns != period:
            loop.timer.timer_period_ns = period
            loop.timer.reset()

    def _handle(self, loop: _Loop, events) -> None:
        # The verdict goes out first: logging (to /rosout) and writing the evidence's
        # pre-window take milliseconds and must not delay the ERROR on /mati_status.
        if any(isinstance(event, LevelChange) for event in events):
            self._publish_now()
        elif any(isinstance(event, (Violation, GapClosed, WarnInterval)) for event in events):
            self._publish_soon()
        name = loop.plan.config.name
        now = self._now_ns(loop)
        for event in events:
            if isinstance(event, Violation):
                self._log_violation(loop, event, now)
                if loop.recorder is not None:
                    loop.recorder.trigger(event.as_dict(), now_ns=time.time_ns())
                    self._check_recorder(loop)
            elif isinstance(event, GapClosed):
                self.get_logger().info(
                    f'loop {name}: silence ended after {event.interval_ns / NS_PER_S:.4g} s '
                    f'(MATI {event.mati_ns / NS_PER_S:.4g} s) on {event.channel}')
            elif isinstance(event, TimeReset):
                self.get_logger().warning(
                    f'loop {name}: time jumped back by {event.jump_ns / NS_PER_S:.4g} s on '
                    f'{event.channel}: statistics continue, the sequence restarts')
            elif isinstance(event, OrderError):
                self.get_logger().warning(
                    f'loop {name}: round-robin order broken: node {event.node} sent on '
                    f'{event.channel}, node {event.expected_node} was due',
                    throttle_duration_sec=1.0)

    def _publish_now(self) -> None:
        self._last_immediate_ns = time.monotonic_ns()
        self._publish_status()

    def _publish_soon(self) -> None:
        # A violation (or the end of a silence) is published at once, but at most once per
        # _BURST_NS: a loop far beyond its MATI must not flood the dashboards. A held-back
        # status follows from a one-shot timer within _BURST_NS.
        if time.monotonic_ns() - self._last_immediate_ns >= _BURST_NS:
            self._publish_now()
        elif self._burst_timer.is_canceled():
            self._burst_timer.reset()

    def _on_burst_timer(self) -> None:
        self._burst_timer.cancel()
        self._publish_now()

    def _log_violation(self, loop: _Loop, event: Violation, now: int) -> None:
        # Throttled on the steady clock: ROS time may jump back (a bag played in a loop).
        now = time.monotonic_ns()
        if now - loop.last_log_ns < _LOG_THROTTLE_NS:
            loop.suppressed += 1
            return
        more = f' ({loop.suppressed} more since the last report)' if loop.suppressed else ''
        loop.last_log_ns, loop.suppressed = now, 0
        what = 'silence' if event.kind == 'silence' else 'interval'
        between = (f'after {event.prev_channel}' if event.channel is None
                   else f'between {event.prev_channel} and {event.channel}')
        self.get_logger().warning(
            f'MATI violated on loop {loop.plan.config.name}: {what} '
            f'{event.interval_ns / NS_PER_S:.4g} s > MATI {event.mati_ns / NS_PER_S:.4g} s '
            f'{between} (last transmission {format_stamp(event.prev_stamp_ns)}){more}')

    # ------------------------------------------------------------------ status

    def _on_status_timer(self) -> None:
        self._publish_status()

    def _poll_recorders(self) -> None:
        now = time.time_ns()
        for loop in self._loops:
            if loop.recorder is not None:
                loop.recorder.poll(now)
                self._check_recorder(loop)

    def _publish_status(self) -> None:
        stamp = self.get_clock().now().to_msg()
        array = DiagnosticArray()
        array.header.stamp = stamp
        for loop in self._loops:
            status = loop.monitor.status(self._now_ns(loop))
            notes = []
            if loop.pending:
                notes.append('waiting for the type of ' + ', '.join(loop.pending.values()))
            topics = loop.plan.config.channels
            # Matched on this side: a publisher may see the monitor before the monitor sees it,
            # and a best-effort subscription drops what comes from an unmatched writer.
            publishers = {index: sub.get_publisher_count()
                          for index, sub in loop.subscriptions.items()}
            notes.extend(f'channel {topics[index].topic}: {reason}'
                         for index, reason in loop.failed.items())
            if status.transmissions:
                # A channel that stays silent while the others transmit: a wrong topic name,
                # a QoS mismatch or a dead node.
                silent = [chan.name + ('' if publishers.get(index) else ' (no publisher)')
                          for index, chan in enumerate(status.channels)
                          if chan.messages == 0 and index not in loop.pending
                          and index not in loop.failed]
                if silent:
                    notes.append('no message yet on ' + ', '.join(silent))
            if loop.malformed:
                notes.append(f'{loop.malformed} malformed message(s) skipped')
            if loop.recorder is not None and loop.recorder.error:
                notes.append(f'recording disabled: {loop.recorder.error}')
            report = status_report(status, loop.plan, '; '.join(notes) or None, publishers)
            msg = DiagnosticStatus(level=_LEVEL_BYTES[report.level], name=report.name,
                                   message=report.message, hardware_id=report.hardware_id,
                                   values=[KeyValue(key=k, value=v) for k, v in report.values])
            array.status.append(msg)
            if loop.recorder is not None:
                own = DiagnosticArray()
                own.header.stamp = stamp
                own.status.append(msg)
                loop.recorder.add_status(serialize_message(own), time.time_ns())
        self._status_pub.publish(array)
        self._diag_pub.publish(array)

    # ------------------------------------------------------------------ shutdown

    def _say(self, text: str) -> None:
        # After SIGINT/SIGTERM rclpy has shut the context down and /rosout is gone.
        if self.context.ok():
            self.get_logger().info(text)
        else:
            print(f'[INFO] [mati_monitor]: {text}', file=sys.stderr, flush=True)

    def close(self) -> None:
        """Finish open evidence files (called on SIGINT/SIGTERM before the node goes)."""
        if self._closed:
            return
        self._closed = True
        for loop in self._loops:
            if loop.recorder is not None:
                for path in loop.recorder.close():
                    self._say(f'evidence written: {path}')
                self._check_recorder(loop)


def _one_line(exc: Exception) -> str:
    return ' '.join(str(exc).split())


def _ignore_further_signals() -> None:
    # Once shutdown has begun, a repeated Ctrl-C (or SIGTERM after SIGINT) must not abort
    # close() half way: the evidence files would be left unfinished. SIGKILL still works.
    # SIG_IGN, not a no-op handler: Python resets handlers (not ignored signals) to SIG_DFL
    # while it finalizes, and a signal then would kill the process.
    for signum in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        try:
            signal.signal(signum, signal.SIG_IGN)
        except (ValueError, OSError):  # not the main thread: nothing to protect
            pass


#: Whether SIGINT may raise KeyboardInterrupt: only while the node starts.
_starting = False


def _on_interrupt(signum, frame) -> None:
    # rclpy's own handler shuts the context down and then calls this one. Certification
    # may take seconds and runs no rcl call, so it is cut short here. Once the node spins,
    # the shutdown ends the spin after the running callback: a KeyboardInterrupt inside a
    # callback could cut short the finishing of an evidence file (left complete as .part).
    if _starting:
        raise KeyboardInterrupt


def _on_hangup(signum, frame) -> None:
    # The terminal went away (ssh dropped, tmux pane closed): stop as on SIGTERM, so that
    # the evidence files are finished instead of left as .part by the default action.
    rclpy.try_shutdown()
    if _starting:
        raise KeyboardInterrupt


def main(args=None) -> int:
    """Run the node until SIGINT/SIGTERM/SIGHUP (exit 0); a bad configuration exits 2.

    SIGINT/SIGTERM shut the rclpy context down from rclpy's signal handler, at any point of
    the start-up (certification) or of a callback; the rcl call that runs next then fails
    (``RCLError``: context is not valid, failed to create timer, failed to publish). Any
    exception raised once the context is no longer ok is therefore a clean shutdown. SIGHUP
    does the same from a Python handler (within a status period while idle). SIGINT and
    SIGHUP raise KeyboardInterrupt only during the start-up, to cut certification short; a
    running callback always ends normally, and then the spin ends.
    """
    global _starting
    try:
        # Before rclpy.init: rclpy chains its handler to the one installed before it.
        signal.signal(signal.SIGINT, _on_interrupt)
        signal.signal(signal.SIGHUP, _on_hangup)
    except ValueError:  # not the main thread (embedded): leave the signals alone
        pass
    rclpy.init(args=args)
    node = None
    code = EXIT_OK
    try:
        _starting = True
        try:
            node = MatiMonitorNode()
        finally:
            _starting = False
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        _ignore_further_signals()
    except Exception as exc:
        if not rclpy.ok():
            _ignore_further_signals()  # interrupted by SIGINT/SIGTERM: see above
        elif isinstance(exc, (MatiError, ParameterException, NameValidationException)):
            print(f'mati_monitor: error: {_one_line(exc)}', file=sys.stderr)
            code = EXIT_USAGE
        else:
            raise
    finally:
        _ignore_further_signals()
        if node is not None:
            _close_node(node)
        rclpy.try_shutdown()
        _ignore_further_signals()  # try_shutdown restored the handlers of before init
    return code


def _close_node(node: 'MatiMonitorNode') -> None:
    node.close()
    try:
        node.destroy_node()
    except Exception:
        if rclpy.ok():
            raise

if __name__ == '__main__':
    sys.exit(main())
