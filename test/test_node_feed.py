"""The node's per-message path (mati_monitor.ros._feed) in-process, with rmw-like infos."""

import struct

from mati_monitor.loops import load_loops
from mati_monitor.plan import monitor_for, plan_loop
from mati_monitor.ros._feed import LoopState, lost_counts, make_callback, set_single

T0 = 1_000 * 1_000_000_000


class _Sub:
    def __init__(self, count):
        self.count = count

    def get_publisher_count(self):
        return self.count


def _loop(tmp_path):
    path = tmp_path / 'loops.yaml'
    path.write_text('loops:\n  - name: lp\n    mati: 0.1\n    channels:\n'
                    '      - {topic: /a, node: 0, type: std_msgs/msg/Header}\n')
    plan = plan_loop(load_loops(path)[0], use_cache=False)
    return LoopState(plan, monitor_for(plan), clock_is_ros=True)


def _header(stamp_ns):
    sec, nsec = divmod(stamp_ns, 1_000_000_000)
    return b'\x00\x01\x00\x00' + struct.pack('<iI', sec, nsec) + b'\x00\x00\x00\x00'


def _info(seq, recv):
    return {'publication_sequence_number': seq, 'reception_sequence_number': seq,
            'received_timestamp': recv, 'source_timestamp': recv}


def test_gaps_in_a_single_publishers_sequence_count_as_lost(tmp_path):
    loop = _loop(tmp_path)
    loop.subscriptions[0] = _Sub(1)
    callback = make_callback(loop, 0, '/a', 'std_msgs/msg/Header', True, lambda events: None)
    set_single(loop, 0, 1)
    for k, seq in enumerate((1, 2, 5, 6, 10)):   # 3, 4 and 7, 8, 9 never arrived
        stamp = T0 + k * 10_000_000
        callback(_header(stamp), _info(seq, stamp))
    assert lost_counts(loop) == {0: 5}
    assert loop.monitor.status(T0 + 50_000_000).channels[0].messages == 5
    # A second publisher: sequences interleave, no gap is counted; back to one: new sequence.
    set_single(loop, 0, 2)
    callback(_header(T0 + 60_000_000), _info(100, T0 + 60_000_000))
    set_single(loop, 0, 1)
    callback(_header(T0 + 70_000_000), _info(3, T0 + 70_000_000))
    callback(_header(T0 + 80_000_000), _info(4, T0 + 80_000_000))
    assert lost_counts(loop) == {0: 5}
    # The message-lost events' count wins when it is larger (both are lower bounds).
    loop.lost[0] = 9
    assert lost_counts(loop) == {0: 9}


def test_nothing_is_fed_before_the_subscription_matched_a_publisher(tmp_path):
    loop = _loop(tmp_path)
    sub = loop.subscriptions[0] = _Sub(0)
    callback = make_callback(loop, 0, '/a', 'std_msgs/msg/Header', True, lambda events: None)
    callback(_header(T0), _info(1, T0))
    assert loop.monitor.status(T0).channels[0].messages == 0
    sub.count = 1
    callback(_header(T0 + 1), _info(2, T0 + 1))
    assert loop.matched[0] and loop.monitor.status(T0 + 1).channels[0].messages == 1


def test_receive_time_comes_from_the_sim_clock_when_given(tmp_path):
    class _Clock:
        def now(self):
            return type('T', (), {'nanoseconds': 5 * 1_000_000_000})()

    loop = _loop(tmp_path)
    loop.subscriptions[0] = _Sub(1)
    callback = make_callback(loop, 0, '/a', 'std_msgs/msg/Header', True, lambda events: None,
                             sim_clock=_Clock())
    # Sim stamp 5 s, rmw's wall-clock receive time far away: the delay is on the sim clock.
    callback(_header(5 * 1_000_000_000 - 2_000_000), _info(1, T0))
    status = loop.monitor.status(5 * 1_000_000_000)
    assert status.stale_stamps == 0 and status.future_stamps == 0
    assert status.last_delay_ns == 2_000_000
