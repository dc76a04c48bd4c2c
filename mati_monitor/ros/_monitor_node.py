"""The ``mati_monitor`` ROS 2 node: a thin rclpy adapter around the ROS-free core.

:class:`MatiMonitorNode` loads the loop config, takes each loop's checked MATI
(:mod:`mati_monitor.plan`), subscribes raw to every channel, feeds ``(stamp, channel, receive
time)`` to a :class:`~mati_monitor.monitor.LoopMonitor`, arms a watchdog timer for the silence
deadline, publishes ``diagnostic_msgs/DiagnosticArray`` on ``/mati_status`` and ``/diagnostics``,
and hands raw messages and violations to the evidence recorder. Its parameters are the table
of :mod:`mati_monitor.ros._params`; the process around it (signals, exit codes) is
:mod:`mati_monitor.ros.node`.
"""

import os
import sys
import time
from pathlib import Path

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.event_handler import SubscriptionEventCallbacks, UnsupportedEventTypeError
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from mati_monitor.annotations import events_topic, interval_topic
from mati_monitor.diagnostics import (
    INTERVAL_LAYOUT,
    interval_values,
    seconds_down,
    seconds_up,
    status_notes,
    status_report,
)
from mati_monitor.errors import ConfigError
from mati_monitor.eventlog import THROTTLED, event_line, violation_line
from mati_monitor.loops import load_loops, resolve_topics
from mati_monitor.monitor import (
    DelayExceeded,
    GapClosed,
    LevelChange,
    OrderError,
    PersistenceError,
    Violation,
    WarnInterval,
)
from mati_monitor.plan import monitor_for, plan_loop
from mati_monitor.ros._args import one_line, param_source, resolve_path
from mati_monitor.ros._feed import LoopState, lost_counts, make_callback, set_single
from mati_monitor.ros._graph import (
    check_type,
    full_type_name,
    offered_qos_yaml,
    pick_type,
    slowest_deadline_ns,
)
from mati_monitor.ros._params import PARAMETERS, check_all, check_changes, descriptor
from mati_monitor.ros._shutdown import ignore_further_signals
from mati_monitor.units import NS_PER_S

__all__ = ['MatiMonitorNode']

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


class MatiMonitorNode(Node):
    """Monitor live transmission intervals of networked loops against their certified MATI."""

    def __init__(self, argv=None, **kwargs) -> None:
        super().__init__('mati_monitor', **kwargs)
        # The process arguments: a relative path set in a params file is relative to it.
        self._argv = sys.argv if argv is None else list(argv)
        self._loops: list[LoopState] = []
        self._closed = False
        self._foxglove = None   # the optional Foxglove WebSocket server (foxglove_port)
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
        self._sim_time = bool(self.get_parameter('use_sim_time').value)
        config = resolve_path(self._params['config'], param_source(self._argv, 'config'))
        # Fully qualified, as recorded in the evidence files.
        self._status_topic = self._resolve('status_topic', self._params['status_topic'])
        self._status_pub = self.create_publisher(DiagnosticArray, self._status_topic,
                                                 STATUS_QOS)
        self._diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', STATUS_QOS)
        error_hold_ns = round(self._params['error_hold_s'] * NS_PER_S)
        use_cache = self._params['use_certificate_cache']
        for loop_cfg in load_loops(config):
            # Relative and private names as this node subscribes to them (namespace, remaps):
            # the status keys, logs and evidence files then name the topics of the graph.
            loop_cfg = resolve_topics(loop_cfg, self.resolve_topic_name)
            plan = plan_loop(loop_cfg, use_cache=use_cache, log=self.get_logger().info)
            monitor = monitor_for(plan, error_hold_ns=error_hold_ns)
            loop = LoopState(plan, monitor, clock_is_ros=loop_cfg.stamp == 'header')
            loop.interval_pub = self.create_publisher(
                Float64MultiArray, self._interval_topic(loop_cfg.name), STATUS_QOS)
            self._loops.append(loop)
        self._setup_recorders()
        self._start_foxglove()
        for loop in self._loops:
            for index, chan in enumerate(loop.plan.config.channels):
                if chan.msg_type is None:
                    loop.pending[index] = chan.topic
                else:
                    try:
                        cls = check_type(chan.msg_type, chan.stamp == 'header')
                    except ConfigError as exc:
                        raise ConfigError(f'loop {loop.plan.config.name}: channel '
                                          f'{chan.topic}: {exc}') from None
                    self._subscribe(loop, index, chan.msg_type, cls)
            # Header stamps follow ROS time (sim time with use_sim_time); receive stamps are
            # wall clock, so their watchdog must not follow /clock.
            loop.timer = self.create_timer(loop.plan.mati_ns / NS_PER_S,
                                           lambda lp=loop: self._on_watchdog(lp),
                                           clock=None if loop.clock_is_ros else self._steady)
        # The graph is watched all along: types still to find, a wrong type that a correct
        # publisher may replace, the Deadline QoS new publishers offer.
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

    def _resolve(self, name: str, topic: str) -> str:
        try:
            return self.resolve_topic_name(topic)
        except Exception as exc:  # RCLError / NameValidationException: a bad name
            raise ConfigError(f'parameter {name}: {topic!r} is not a valid topic name: '
                              f'{one_line(exc).removeprefix("failed to resolve name: ")}'
                              ) from None

    def _start_foxglove(self) -> None:
        host, port = self._params['foxglove_host'], self._params['foxglove_port']
        if not port:
            return
        from mati_monitor.ros._foxglove_server import FoxgloveLive

        topics = [(self._interval_topic(loop.plan.config.name),
                   events_topic(self._status_topic, loop.plan.config.name))
                  for loop in self._loops]
        self._foxglove = FoxgloveLive(host, port, self._status_topic, topics)
        self.get_logger().info(f'Foxglove WebSocket server on ws://{host}:{self._foxglove.port}')

    def _interval_topic(self, loop_name: str) -> str:
        # /mati_status/<loop>/interval, named as replay --annotate names it.
        return self._resolve('status_topic', interval_topic(self._status_topic, loop_name))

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
        from mati_monitor.bag import EventRecorder
        log_dir = Path(os.path.expanduser(self._params['log_dir']))
        source = param_source(self._argv, 'log_dir')
        if source is not None and not log_dir.is_absolute():
            log_dir = source.parent / log_dir  # relative to the params file that set it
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

    def _check_recorder(self, loop: LoopState) -> None:
        """Log once when a loop's recording stopped (at start or later: a full disk, a log
        directory gone); /mati_status carries the reason from then on."""
        recorder = loop.recorder
        if recorder is not None and recorder.error and not loop.recording_error_logged:
            loop.recording_error_logged = True
            self.get_logger().error(f'loop {loop.plan.config.name}: recording disabled: '
                                    f'{recorder.error}')

    def _subscribe(self, loop: LoopState, index: int, msg_type: str, cls) -> None:
        chan = loop.plan.config.channels[index]
        full_type = full_type_name(msg_type)
        use_header = chan.stamp == 'header'
        # The receive time on the stamp clock: see feed.make_callback.
        callback = make_callback(loop, index, chan.topic, full_type, use_header,
                                 lambda events, lp=loop: self._handle(lp, events),
                                 self.get_clock() if use_header and self._sim_time else None)
        events = {'matched': lambda info, lp=loop, i=index: self._on_matched(lp, i, info)}
        if loop.lost_supported:
            events['message_lost'] = lambda info, lp=loop, i=index: self._on_lost(lp, i, info)
        try:
            sub = self.create_subscription(
                cls, chan.topic, callback, SUBSCRIPTION_QOS, raw=True,
                event_callbacks=SubscriptionEventCallbacks(**events))
        except UnsupportedEventTypeError:
            # Which events an RMW reports differs: without the message-lost event the status
            # says once that losses are not reported; without the matched event the
            # publisher count is polled (in _discover).
            if loop.lost_supported:
                loop.lost_supported = False
                self.get_logger().warning(
                    f'loop {loop.plan.config.name}: this RMW does not report lost messages: '
                    'messages the middleware drops make intervals look longer, unseen')
            try:
                sub = self.create_subscription(
                    cls, chan.topic, callback, SUBSCRIPTION_QOS, raw=True,
                    event_callbacks=SubscriptionEventCallbacks(**{
                        key: value for key, value in events.items() if key == 'matched'}))
            except UnsupportedEventTypeError:
                sub = self.create_subscription(cls, chan.topic, callback, SUBSCRIPTION_QOS,
                                               raw=True)
        loop.subscriptions[index] = sub
        if loop.lost_supported:
            loop.lost[index] = 0
        self.get_logger().info(f'loop {loop.plan.config.name}: subscribed to {chan.topic} '
                               f'({full_type}, node {chan.node}, stamp {chan.stamp})')

    def _on_matched(self, loop: LoopState, index: int, info) -> None:
        if info.current_count > 0:
            loop.matched[index] = True
        set_single(loop, index, info.current_count)
        self._check_deadline_qos(loop, index)

    def _on_lost(self, loop: LoopState, index: int, info) -> None:
        loop.lost[index] = int(info.total_count)

    def _check_deadline_qos(self, loop: LoopState, index: int) -> None:
        """Note a publisher whose offered Deadline is longer than the MATI (issue 10 §4)."""
        topic = loop.plan.config.channels[index].topic
        slowest = slowest_deadline_ns(
            info.qos_profile for info in self.get_publishers_info_by_topic(topic))
        if slowest is None or slowest <= loop.plan.mati_ns:
            loop.slow_deadlines.pop(index, None)
            return
        if loop.slow_deadlines.get(index) != slowest:
            self.get_logger().warning(
                f'loop {loop.plan.config.name}: a publisher of {topic} offers deadline '
                f'{seconds_up(slowest)} s > MATI {seconds_down(loop.plan.mati_ns)} s: it '
                'promises less than the certificate assumes')
        loop.slow_deadlines[index] = slowest

    def _discover(self) -> None:
        """Find the types still unknown, re-check failed ones, follow publishers' QoS."""
        unresolved = any(loop.pending or loop.failed for loop in self._loops)
        known = dict(self.get_topic_names_and_types()) if unresolved else {}
        for loop in self._loops:
            channels = loop.plan.config.channels
            for index in [*loop.pending, *loop.failed]:
                chan = channels[index]
                types = tuple(sorted(known.get(chan.topic, ())))
                # Tried again whenever the graph's types change: a correct publisher that
                # appears after a wrong one gets the channel monitored.
                if not types or loop.tried.get(index) == types:
                    continue
                loop.tried[index] = types
                msg_type, reason = pick_type(types, chan.stamp == 'header')
                if msg_type is None:
                    loop.pending.pop(index, None)
                    loop.failed[index] = reason
                    self.get_logger().error(f'loop {loop.plan.config.name}: channel '
                                            f'{chan.topic} not monitored: {reason}')
                    continue
                loop.pending.pop(index, None)
                was_failed = loop.failed.pop(index, None) is not None
                self._subscribe(loop, index, msg_type,
                                check_type(msg_type, chan.stamp == 'header'))
                if was_failed or len(types) > 1:
                    self.get_logger().info(
                        f'loop {loop.plan.config.name}: channel {chan.topic} monitored as '
                        f'{full_type_name(msg_type)} (graph types: {", ".join(types)})')
            for index, sub in loop.subscriptions.items():
                # The matched event covers new publishers; polled too, for an RMW without it
                # and for the Deadline QoS of a publisher that replaced another.
                count = sub.get_publisher_count()
                if count and not loop.matched[index]:
                    loop.matched[index] = True
                set_single(loop, index, count)
                if loop.publisher_counts.get(index) != count:
                    loop.publisher_counts[index] = count
                    self._check_deadline_qos(loop, index)

    # ------------------------------------------------------------------ hot path

    def _now_ns(self, loop: LoopState) -> int:
        return self.get_clock().now().nanoseconds if loop.clock_is_ros else time.time_ns()

    def _on_watchdog(self, loop: LoopState) -> None:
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
        # now is on the stamp clock, which is also the receive clock of observe().
        events = loop.monitor.check_deadline(now, now)
        if events:
            self._handle(loop, events)
        wake = loop.monitor.next_wakeup_ns()
        now = self._now_ns(loop)  # after the handling, which may have taken milliseconds
        period = loop.plan.mati_ns if wake is None else wake - now
        period = max(period, _MIN_TIMER_NS)
        if loop.timer.timer_period_ns != period:
            loop.timer.timer_period_ns = period
            loop.timer.reset()

    def _handle(self, loop: LoopState, events) -> None:
        # The verdict goes out first: logging (to /rosout) and writing the evidence's
        # pre-window take milliseconds and must not delay the ERROR on /mati_status.
        if any(isinstance(event, LevelChange) for event in events):
            self._publish_now()
        elif any(isinstance(event, (Violation, GapClosed, WarnInterval, OrderError,
                                    PersistenceError, DelayExceeded))
                 for event in events):
            self._publish_soon()
        name = loop.plan.config.name
        for event in events:
            if self._foxglove is not None:
                self._foxglove.event(self._loops.index(loop), name, event, time.time_ns())
            if isinstance(event, Violation):
                self._log_violation(loop, event)
                if loop.recorder is not None:
                    loop.recorder.trigger(event.as_dict(), now_ns=time.time_ns())
                    self._check_recorder(loop)
                continue
            line = event_line(name, event)
            if line is None:
                continue
            level, kind, text = line
            if kind in THROTTLED:
                # Throttled per kind on the steady clock: ROS time may jump back.
                at = time.monotonic_ns()
                if at - loop.logged_at.get(kind, -_LOG_THROTTLE_NS) < _LOG_THROTTLE_NS:
                    continue
                loop.logged_at[kind] = at
            # One call site per severity: rclpy refuses a second severity from one site
            # (ValueError, which would end the node).
            if level == 'info':
                self.get_logger().info(text)
            else:
                self.get_logger().warning(text)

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

    def _log_violation(self, loop: LoopState, event: Violation) -> None:
        # Throttled on the steady clock: ROS time may jump back (a bag played in a loop).
        now = time.monotonic_ns()
        if now - loop.last_log_ns < _LOG_THROTTLE_NS:
            loop.suppressed += 1
            return
        self.get_logger().warning(violation_line(loop.plan.config.name, event, loop.suppressed))
        loop.last_log_ns, loop.suppressed = now, 0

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
        for number, loop in enumerate(self._loops):
            status = loop.monitor.status(self._now_ns(loop))
            # Matched on this side: a publisher may see the monitor before the monitor sees it.
            publishers = {index: sub.get_publisher_count()
                          for index, sub in loop.subscriptions.items()}
            lost = lost_counts(loop)
            notes = status_notes(
                status, pending=loop.pending, failed=loop.failed, malformed=loop.malformed,
                lost=lost, lost_supported=loop.lost_supported,
                slow_deadlines=loop.slow_deadlines,
                recording_error=loop.recorder.error if loop.recorder is not None else None)
            report = status_report(status, loop.plan, '; '.join(notes) or None, publishers,
                                   lost)
            msg = DiagnosticStatus(level=_LEVEL_BYTES[report.level], name=report.name,
                                   message=report.message, hardware_id=report.hardware_id,
                                   values=[KeyValue(key=k, value=v) for k, v in report.values])
            array.status.append(msg)
            interval = _interval_message(status, loop.plan)
            loop.interval_pub.publish(interval)
            if self._foxglove is not None:
                self._foxglove.interval(number, interval, time.time_ns())
            if loop.recorder is not None:
                own = DiagnosticArray()
                own.header.stamp = stamp
                own.status.append(msg)
                loop.recorder.add_status(serialize_message(own), time.time_ns())
        self._status_pub.publish(array)
        self._diag_pub.publish(array)
        if self._foxglove is not None:
            self._foxglove.status(array, time.time_ns())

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
        if self._foxglove is not None:
            self._foxglove.close()
        for loop in self._loops:
            if loop.recorder is not None:
                for path in loop.recorder.close():
                    self._say(f'evidence written: {path}')
                self._check_recorder(loop)


def _interval_message(status, plan) -> Float64MultiArray:
    """The numeric companion of a loop's status (layout: diagnostics.INTERVAL_LAYOUT)."""
    msg = Float64MultiArray()
    # One dimension whose label lists the entries, so a plotting tool shows what data[i] is.
    msg.layout.dim = [MultiArrayDimension(label=','.join(INTERVAL_LAYOUT),
                                          size=len(INTERVAL_LAYOUT),
                                          stride=len(INTERVAL_LAYOUT))]
    msg.data = [float(value) for value in interval_values(status, plan)]
    return msg

