"""The ``mati_monitor`` ROS 2 node: a thin rclpy adapter around the ROS-free core.

:class:`MatiMonitorNode` loads the loop config, takes each loop's checked MATI
(:mod:`mati_monitor.plan`), subscribes raw to every channel, feeds ``(stamp, channel, receive
time)`` to a :class:`~mati_monitor.monitor.LoopMonitor`, arms a watchdog timer for the silence
deadline, publishes ``diagnostic_msgs/DiagnosticArray`` on ``/mati_status`` and ``/diagnostics``,
and hands raw messages and violations to the evidence recorder. Its parameters are the table
of :mod:`mati_monitor.ros.params`; the process around it (signals, exit codes) is
:mod:`mati_monitor.ros.node`.
"""

import os
import sys
import time
from pathlib import Path

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message

from mati_monitor.bag import MalformedMessageError, header_stamp_ns
from mati_monitor.diagnostics import status_notes, status_report
from mati_monitor.errors import ConfigError
from mati_monitor.loops import load_loops, monitor_for, resolve_topics
from mati_monitor.monitor import (
    GapClosed,
    LevelChange,
    OrderError,
    TimeReset,
    Violation,
    WarnInterval,
)
from mati_monitor.plan import plan_loop
from mati_monitor.ros.graph import full_type_name, has_header, message_class, offered_qos_yaml
from mati_monitor.ros.params import PARAMETERS, check_all, check_changes, descriptor
from mati_monitor.ros.shutdown import ignore_further_signals
from mati_monitor.units import NS_PER_S, format_stamp

__all__ = ['MatiMonitorNode', 'one_line']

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
                ignore_further_signals()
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
        use_cache = self._params['use_certificate_cache']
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
        self.add_post_set_parameters_callback(self._on_parameters_set)
        self._publish_status()

    # ------------------------------------------------------------------ set-up

    def _declare_parameters(self) -> None:
        for spec in PARAMETERS:
            self.declare_parameter(spec.name, spec.default, descriptor(spec))
        if not self.has_parameter('use_sim_time'):
            self.declare_parameter('use_sim_time', False)

    def _validate_parameters(self) -> dict[str, object]:
        """Check every parameter once, before the (slow) certification.

        Raises
        ------
        ConfigError
            Naming the parameter and its value.
        """
        return check_all({spec.name: self.get_parameter(spec.name).value
                          for spec in PARAMETERS})

    def _warn_undeclared_overrides(self) -> None:
        # A misspelt `-p staus_period:=2` would otherwise be dropped without a word.
        overrides = getattr(self, '_parameter_overrides', None) or {}
        unknown = sorted(name for name in overrides
                         if not self.has_parameter(name) and not name.startswith('qos_overrides.'))
        if unknown:
            self.get_logger().warning('ignoring parameter(s) the node does not have: '
                                      + ', '.join(unknown))

    def _on_set_parameters(self, params) -> SetParametersResult:
        # Read-only parameters never get here: rclpy refuses them from their descriptor.
        return check_changes((param.name, param.value) for param in params)

    def _on_parameters_set(self, params) -> None:
        for param in params:
            if param.name == 'status_period':
                self._status_timer.timer_period_ns = round(param.value * NS_PER_S)
                # The new period counts from now, not from the last tick of the old one.
                self._status_timer.reset()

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
        if use_header and not has_header(msg_type):
            raise ConfigError(f'loop {loop.plan.config.name}: channel {chan.topic}: type '
                              f'{msg_type} without a header; use stamp: receive')
        full_type = full_type_name(msg_type)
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
                    reason = one_line(exc)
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
                except MalformedMessageError:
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
            # Matched on this side: a publisher may see the monitor before the monitor sees it.
            publishers = {index: sub.get_publisher_count()
                          for index, sub in loop.subscriptions.items()}
            notes = status_notes(
                status, pending=loop.pending, failed=loop.failed, publishers=publishers,
                malformed=loop.malformed,
                recording_error=loop.recorder.error if loop.recorder is not None else None)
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


def one_line(exc: Exception) -> str:
    """The message of ``exc`` on one line (as the node logs and prints errors)."""
    return ' '.join(str(exc).split())
