"""A loop's runtime state in the node and its subscription callbacks (the hot path).

Kept apart from :mod:`mati_monitor.ros._monitor_node` so the per-message path reads on its
own: what a callback does with a message, and which counts it keeps besides the monitor's
(the gaps in a publisher's sequence numbers, the messages before a match).
"""

from collections.abc import Callable

from mati_monitor.bag import MalformedMessageError, header_stamp_ns
from mati_monitor.units import NS_PER_S

__all__ = ['LoopState', 'make_callback', 'set_single', 'lost_counts']

# rmw's "sequence number unsupported" is UINT64_MAX; 0 is never a real one.
_SEQ_UNSUPPORTED = 2**63


class LoopState:
    """Runtime state of one monitored loop inside the node (its monitor, subscriptions, counts)."""

    def __init__(self, plan, monitor, clock_is_ros: bool) -> None:
        self.plan = plan
        self.monitor = monitor
        self.clock_is_ros = clock_is_ros
        self.timer = None
        self.recorder = None
        self.interval_pub = None
        self.recording_error_logged = False
        self.malformed = 0
        count = len(plan.config.channels)
        self.pending: dict[int, str] = {}     # channel index -> topic still to subscribe
        self.failed: dict[int, str] = {}      # channel index -> why it is not subscribed
        self.tried: dict[int, tuple] = {}     # channel index -> graph types last tried
        self.subscriptions: dict[int, object] = {}  # channel index -> rclpy Subscription
        # A channel is fed only once its subscription has matched a publisher (issue 13).
        self.matched = [False] * count
        self.lost: dict[int, int] = {}        # channel index -> message-lost events' count
        self.lost_supported = True
        # Gaps in the publisher's sequence numbers (one publisher on the topic): messages
        # the subscription never delivered, dropped from its history queue included.
        self.single = [False] * count
        self.last_seq = [0] * count
        self.gaps = [0] * count
        self.publisher_counts: dict[int, int] = {}
        self.slow_deadlines: dict[int, int] = {}  # channel index -> offered deadline > MATI
        self.deferred = False
        self.last_log_ns = -NS_PER_S  # the first violation is always logged
        self.logged_at: dict[str, int] = {}   # event kind -> last log (steady ns)
        self.suppressed = 0


def make_callback(loop: LoopState, index: int, topic: str, msg_type: str, use_header: bool,
                  handle: Callable, sim_clock=None) -> Callable:
    """The raw subscription callback of channel ``index``: feed the monitor, record.

    ``handle(events)`` gets the monitor's events. ``sim_clock`` (the node's ROS clock, with
    use_sim_time and header stamps) gives the receive time on the stamp clock; otherwise
    rmw's ``received_timestamp``, system time, which is ROS time (CONTRACT "Clocks").
    """
    observe = loop.monitor.observe
    recorder_add = loop.recorder.add if loop.recorder is not None else None
    matched = loop.matched
    subscriptions = loop.subscriptions
    single, last_seq, gaps = loop.single, loop.last_seq, loop.gaps

    def callback(data: bytes, info) -> None:
        if not matched[index]:
            # Fed only once the subscription has matched a publisher (one rcl call per
            # message until then; the matched event usually comes first).
            if not subscriptions[index].get_publisher_count():
                return
            matched[index] = True
        seq = info['publication_sequence_number']
        if single[index] and 0 < seq < _SEQ_UNSUPPORTED:
            last = last_seq[index]
            if last and seq > last + 1:
                gaps[index] += seq - last - 1
            last_seq[index] = seq
        recv = info['received_timestamp']
        if use_header:
            try:
                stamp = header_stamp_ns(data)
            except MalformedMessageError:
                loop.malformed += 1
                return
            at = recv if sim_clock is None else sim_clock.now().nanoseconds
        else:
            stamp = at = recv
        if recorder_add is not None:
            recorder_add(topic, msg_type, data, recv, info['source_timestamp'])
        events = observe(stamp, index, at)
        if events:
            handle(events)

    return callback


def set_single(loop: LoopState, index: int, publishers: int) -> None:
    """Record that channel ``index`` has ``publishers`` matched publishers."""
    # Sequence numbers are per publisher: gaps count only with exactly one, and a change
    # of publishers starts a new sequence.
    single = publishers == 1
    if single != loop.single[index]:
        loop.last_seq[index] = 0
        loop.single[index] = single


def lost_counts(loop: LoopState) -> dict[int, int]:
    """Per subscribed channel, the messages known lost: the larger of the message-lost
    events' count and the gaps in the publisher's sequence numbers (each a lower bound)."""
    return {index: max(loop.lost.get(index, 0), loop.gaps[index])
            for index in loop.subscriptions}
