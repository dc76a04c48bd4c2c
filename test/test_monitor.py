"""Tests of the interval monitor core: merge, statistics, levels, silence, resets, RR order."""

import dataclasses
import json
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mati_monitor.errors import ConfigError
from mati_monitor.monitor import (
    ChannelSpec,
    GapClosed,
    Level,
    LevelChange,
    LoopMonitor,
    MonitorSettings,
    OrderError,
    TimeReset,
    Violation,
    WarnInterval,
)
from mati_monitor.units import NS_PER_S

MS = 1_000_000
MATI = 100 * MS            # 0.1 s
HOLD = NS_PER_S            # default error_hold_ns
T0 = 1_000 * NS_PER_S      # stamps near 1000 s


def _monitor(channels=1, **kwargs) -> LoopMonitor:
    kwargs.setdefault('mati_ns', MATI)
    # The rule tests measure from the first message; the start-up wait has its own tests.
    kwargs.setdefault('start_when_all_channels', False)
    specs = [ChannelSpec(f'/ch{i}', i) for i in range(channels)]
    return LoopMonitor('loop', specs, MonitorSettings(**kwargs))


def _feed(mon, stamps, channel=0):
    events = []
    for stamp in stamps:
        events += mon.observe(stamp, channel, stamp)
    return events


def _kinds(events):
    return [type(event).__name__ for event in events]


# ---------------------------------------------------------------- settings and construction

def test_settings_defaults_and_validation():
    s = MonitorSettings(mati_ns=MATI)
    assert s.reset_threshold_ns == NS_PER_S           # max(1 s, 10 * 0.1 s)
    assert MonitorSettings(mati_ns=NS_PER_S).reset_threshold_ns == 10 * NS_PER_S
    assert s.warn_ns == 80 * MS
    assert MonitorSettings(mati_ns=281 * MS, warn_ratio=0.8).warn_ns == 224_800_000
    for bad in ({'mati_ns': 0}, {'mati_ns': -5}, {'mati_ns': 0.1}, {'mati_ns': True},
                {'mati_ns': MATI, 'warn_ratio': 0.0}, {'mati_ns': MATI, 'warn_ratio': 1.5},
                {'mati_ns': MATI, 'error_hold_ns': -1},
                {'mati_ns': MATI, 'reorder_window_ns': -1},
                {'mati_ns': MATI, 'reset_threshold_ns': 0},
                {'mati_ns': MATI, 'reorder_capacity': 0},
                {'mati_ns': MATI, 'rr_order': ()},
                {'mati_ns': MATI, 'rr_order': (0, 0, 1)}):
        with pytest.raises(ConfigError, match='monitor'):
            MonitorSettings(**bad)
    assert MonitorSettings(mati_ns=MATI, rr_order=[1, 0]).rr_order == (1, 0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.mati_ns = 5


def test_monitor_validation():
    with pytest.raises(ConfigError, match='no channels'):
        LoopMonitor('l', [], MonitorSettings(mati_ns=MATI))
    with pytest.raises(ConfigError, match='listed twice: /a'):
        LoopMonitor('l', [ChannelSpec('/a'), ChannelSpec('/a', 1)], MonitorSettings(mati_ns=MATI))
    with pytest.raises(ConfigError, match='node must be'):
        LoopMonitor('l', [ChannelSpec('/a', -1)], MonitorSettings(mati_ns=MATI))
    with pytest.raises(ConfigError, match='rr_order'):
        _monitor(2, rr_order=(0, 1, 2))
    with pytest.raises(IndexError):
        _monitor().observe(T0, -1, T0)
    with pytest.raises(IndexError):
        _monitor().observe(T0, 1, T0)


def test_core_imports_no_ros():
    code = ('import sys, mati_monitor.monitor, mati_monitor.loops, '
            'mati_monitor.monitor._quantiles; '
            'print([m for m in sys.modules if m.split(".")[0] in '
            '("rclpy", "std_msgs", "diagnostic_msgs", "rosidl_runtime_py")])')
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == '[]'


# ---------------------------------------------------------------- levels

def test_stale_before_any_transmission():
    mon = _monitor()
    status = mon.status(T0)
    assert status.level is Level.STALE
    assert status.transmissions == 0 and status.since_last_ns is None
    assert status.max_interval_ns is None and status.worst_ratio is None
    assert mon.deadline_ns() is None
    assert mon.check_deadline(T0 + 10 * MATI) == ()
    assert mon.observe(0, 0, T0) == ()
    status = mon.status(T0)
    assert status.level is Level.STALE and status.zero_stamps == 1
    assert status.message == 'STALE: no transmission yet; 1 message(s) with a zero stamp'


def test_regular_stream_is_ok_with_exact_statistics():
    mon = _monitor()
    stamps = [T0 + i * 50 * MS for i in range(100)]
    events = _feed(mon, stamps)
    assert events == [LevelChange('loop', Level.STALE, Level.OK, T0)]
    status = mon.status(stamps[-1])
    assert status.level is Level.OK
    assert status.message == 'OK: max interval 0.05 s of MATI 0.1 s'
    assert status.transmissions == 100
    assert status.last_interval_ns == status.max_interval_ns == 50 * MS
    assert status.mean_interval_ns == 50 * MS
    assert status.p50_interval_ns == status.p99_interval_ns == 50 * MS  # clamped to min = max
    assert status.violations == status.warnings == status.late == status.duplicates == 0
    assert status.worst_ratio == pytest.approx(0.5, rel=1e-12)
    assert status.since_last_ns == 0
    assert mon.deadline_ns() == stamps[-1] + MATI + 1
    (chan,) = status.channels
    assert (chan.name, chan.node, chan.messages) == ('/ch0', 0, 100)
    assert chan.max_interval_ns == chan.last_interval_ns == 50 * MS


def test_no_event_returns_the_shared_empty_tuple():
    mon = _monitor()
    mon.observe(T0, 0, T0)
    first = mon.observe(T0 + MS, 0, T0 + MS)
    second = mon.observe(T0 + 2 * MS, 0, T0 + 2 * MS)
    assert first == () and first is second


def test_interval_in_warn_band_warns_and_is_held():
    mon = _monitor()
    _feed(mon, [T0, T0 + 50 * MS])
    stamp = T0 + 50 * MS + 80 * MS                       # exactly warn_ratio * MATI
    events = mon.observe(stamp, 0, stamp)
    assert _kinds(events) == ['WarnInterval', 'LevelChange']
    warn = events[0]
    assert warn == WarnInterval('loop', stamp, T0 + 50 * MS, 80 * MS, MATI, 80 * MS,
                                '/ch0', '/ch0')
    assert warn.ratio == pytest.approx(0.8)
    assert events[1].old is Level.OK and events[1].new is Level.WARN
    status = mon.status(stamp)
    assert status.level is Level.WARN and status.warnings == 1 and status.violations == 0
    assert status.message.startswith('WARN: interval 0.08 s >= 0.8 x MATI 0.1 s at ')
    # Held for error_hold_ns after the stamp, on the stamp clock.
    regular = [stamp + i * 50 * MS for i in range(1, 20)]   # up to stamp + 0.95 s
    assert _feed(mon, regular) == []
    events = mon.observe(stamp + HOLD, 0, stamp + HOLD)
    assert events == (LevelChange('loop', Level.WARN, Level.OK, stamp + HOLD),)


def test_just_below_warn_band_is_ok():
    mon = _monitor()
    events = _feed(mon, [T0, T0 + 80 * MS - 1])
    assert _kinds(events) == ['LevelChange']
    assert mon.status(T0 + 80 * MS).warnings == 0


def test_interval_equal_to_mati_is_a_warning_not_a_violation():
    mon = _monitor()
    events = _feed(mon, [T0, T0 + MATI])
    assert 'Violation' not in _kinds(events) and 'WarnInterval' in _kinds(events)


def test_interval_above_mati_is_error_then_ok_after_hold():
    mon = _monitor()
    _feed(mon, [T0, T0 + 50 * MS])
    stamp = T0 + 50 * MS + MATI + 1
    events = mon.observe(stamp, 0, stamp)
    assert events == (
        Violation('interval', 'loop', stamp, T0 + 50 * MS, MATI + 1, MATI, '/ch0', '/ch0'),
        LevelChange('loop', Level.OK, Level.ERROR, stamp),
    )
    status = mon.status(stamp)
    assert status.level is Level.ERROR and status.violations == 1
    # The interval (0.100000001 s) is printed rounded up, the MATI down: '>' reads true.
    assert status.message.startswith('ERROR: interval 0.1001 s > MATI 0.1 s at 1000.150 s')
    info = events[0].as_dict()
    assert info['interval_s'] == pytest.approx(0.100000001, rel=1e-12)
    assert info['mati_s'] == 0.1 and info['kind'] == 'interval' and info['channel'] == '/ch0'
    data = status.as_dict()
    assert data['level'] == 'ERROR' and data['channels'][0]['name'] == '/ch0'
    json.dumps(data)
    # Still ERROR 1 ns before the hold ends, OK at its end (also from the clock alone).
    assert mon.status(stamp + HOLD - 1).level is Level.ERROR
    assert _feed(mon, [stamp + i * 50 * MS for i in range(1, 20)]) == []
    assert mon.check_deadline(stamp + HOLD - 1) == ()
    assert mon.check_deadline(stamp + HOLD) == (
        LevelChange('loop', Level.ERROR, Level.OK, stamp + HOLD),)
    status = mon.status(stamp + HOLD)
    assert status.level is Level.OK
    assert status.message.endswith('; 1 violation(s) earlier')
    assert status.worst_ratio == pytest.approx((MATI + 1) / MATI)


def test_zero_hold_error_is_only_at_the_violating_stamp():
    mon = _monitor(error_hold_ns=0)
    _feed(mon, [T0])
    events = mon.observe(T0 + 2 * MATI, 0, T0 + 2 * MATI)
    # With no hold the level is evaluated after the stamp: the violation is reported, the
    # level stays OK since no time is left in the latch.
    assert _kinds(events) == ['Violation']
    assert mon.status(T0 + 2 * MATI).violations == 1


# ---------------------------------------------------------------- silence

def test_silence_found_by_check_deadline_exactly_once():
    mon = _monitor(channels=2)
    mon.observe(T0, 1, T0)
    last = T0 + 40 * MS
    mon.observe(last, 0, last)
    assert mon.deadline_ns() == last + MATI + 1
    # Not yet a violation (the silence must exceed the MATI), but in the warning band.
    assert mon.check_deadline(last + MATI) == (
        LevelChange('loop', Level.OK, Level.WARN, last + MATI),)
    # status already sees the silence in progress and counts it
    status = mon.status(last + MATI + 1)
    assert status.level is Level.ERROR and status.violations == 1
    assert mon.check_deadline(last + MATI + 1) == (
        Violation('silence', 'loop', last + MATI, last, MATI + 1, MATI, None, '/ch0'),
        LevelChange('loop', Level.WARN, Level.ERROR, last + MATI + 1),
    )
    assert mon.deadline_ns() is None
    for later in (last + 2 * MATI, last + 5 * MATI):
        assert mon.check_deadline(later) == ()
    status = mon.status(last + 3 * MATI + 10 * MS)
    assert status.violations == 1
    assert status.message == ('ERROR: silence 0.31 s > MATI 0.1 s since 1000.040 s; '
                              '1 violation(s) in total')
    assert status.since_last_ns == 3 * MATI + 10 * MS
    # The transmission that ends the gap records the real interval but is not a 2nd violation.
    end = last + 5 * MATI
    events = mon.observe(end, 1, end)
    assert events == (GapClosed('loop', end, last, 5 * MATI, MATI, '/ch1', '/ch0'),)
    status = mon.status(end)
    assert status.violations == 1
    assert status.max_interval_ns == status.last_interval_ns == 5 * MATI
    assert status.level is Level.ERROR                   # latched after the end of the gap
    assert status.message.startswith('ERROR: silence > MATI 0.1 s after 1000.040 s, ended at')
    assert _feed(mon, [end + i * 50 * MS for i in range(1, 20)]) == []
    assert mon.observe(end + HOLD, 0, end + HOLD) == (
        LevelChange('loop', Level.ERROR, Level.OK, end + HOLD),)
    # A new gap is a new violation.
    assert _kinds(mon.check_deadline(end + HOLD + MATI + 1)) == ['Violation', 'LevelChange']
    assert mon.status(end + HOLD + MATI + 1).violations == 2


def test_silence_in_warn_band_and_wakeups():
    mon = _monitor()
    mon.observe(T0, 0, T0)
    assert mon.next_wakeup_ns() == T0 + 80 * MS          # start of the warning band
    assert mon.check_deadline(T0 + 80 * MS) == (
        LevelChange('loop', Level.OK, Level.WARN, T0 + 80 * MS),)
    assert mon.status(T0 + 90 * MS).message.startswith('WARN: silent for 0.09 s')
    assert mon.next_wakeup_ns() == T0 + MATI + 1
    mon.check_deadline(T0 + MATI + 1)
    assert mon.next_wakeup_ns() is None                  # only a transmission can help now
    mon.observe(T0 + 2 * MATI, 0, T0 + 2 * MATI)
    assert mon.next_wakeup_ns() == T0 + 2 * MATI + 80 * MS
    mon.observe(T0 + 2 * MATI + 10 * MS, 0, T0 + 2 * MATI + 10 * MS)
    assert mon.next_wakeup_ns() == T0 + 2 * MATI + 10 * MS + 80 * MS


def test_message_after_late_delivery_closes_silence_within_mati():
    # Delivered after the deadline although stamped before it: still one violation.
    mon = _monitor()
    mon.observe(T0, 0, T0)
    mon.check_deadline(T0 + MATI + 5 * MS)
    events = mon.observe(T0 + 60 * MS, 0, T0 + MATI + 6 * MS)
    assert _kinds(events) == ['GapClosed']
    assert events[0].interval_ns == 60 * MS
    assert mon.status(T0 + MATI + 6 * MS).violations == 1


# ---------------------------------------------------------------- merge details

def test_duplicates_and_shared_stamps():
    mon = _monitor(channels=2)
    mon.observe(T0, 0, T0)
    assert mon.observe(T0, 0, T0 + 1) == ()              # same stamp, same channel
    assert mon.observe(T0, 1, T0 + 2) == ()              # same transmission on channel 1
    mon.observe(T0 + 10 * MS, 1, T0 + 10 * MS)
    mon.observe(T0 + 10 * MS, 0, T0 + 10 * MS)
    mon.observe(T0 + 10 * MS, 0, T0 + 10 * MS)
    status = mon.status(T0 + 10 * MS)
    assert status.transmissions == 2
    assert status.duplicates == 2 and status.late == 0
    assert status.max_interval_ns == 10 * MS
    assert [c.messages for c in status.channels] == [4, 2]
    assert [c.duplicates for c in status.channels] == [2, 0]


def test_zero_stamps_are_counted_and_ignored():
    mon = _monitor(channels=2)
    mon.observe(T0, 0, T0)
    for _ in range(3):
        assert mon.observe(0, 1, T0 + MS) == ()
    mon.observe(T0 + 20 * MS, 0, T0 + 20 * MS)
    status = mon.status(T0 + 20 * MS)
    assert status.zero_stamps == 3 and status.transmissions == 2
    assert status.max_interval_ns == 20 * MS
    assert [c.zero_stamps for c in status.channels] == [0, 3]


def test_late_stamp_without_window():
    mon = _monitor(channels=2)
    _feed(mon, [T0, T0 + 20 * MS])
    assert mon.observe(T0 + 10 * MS, 1, T0 + 21 * MS) == ()
    status = mon.status(T0 + 21 * MS)
    assert status.late == 1 and status.transmissions == 2 and status.resets == 0
    assert status.max_interval_ns == 20 * MS


def test_out_of_order_channels_are_merged_by_the_window():
    # Node 0 stamps 0, 20, 40 ms..., node 1 stamps 10, 30, ... but arrives 15 ms late.
    arrivals = []
    for i in range(50):
        arrivals.append((T0 + 20 * i * MS, 0, T0 + 20 * i * MS))
        arrivals.append((T0 + (20 * i + 10) * MS, 1, T0 + (20 * i + 25) * MS))
    arrivals.sort(key=lambda a: a[2])

    plain = _monitor(channels=2)
    for stamp, chan, recv in arrivals:
        plain.observe(stamp, chan, recv)
    assert plain.status(T0).late > 0

    merged = _monitor(channels=2, reorder_window_ns=20 * MS)
    for stamp, chan, recv in arrivals:
        merged.observe(stamp, chan, recv)
    assert 0 < merged.status(T0).buffered <= 4
    merged.flush()
    status = merged.status(T0 + NS_PER_S)
    assert status.buffered == 0 and status.late == 0
    assert status.transmissions == 100
    assert status.max_interval_ns == 10 * MS and status.mean_interval_ns == 10 * MS
    assert [c.max_interval_ns for c in status.channels] == [20 * MS, 20 * MS]


def test_window_does_not_cause_false_silence_and_releases_on_deadline_check():
    mon = _monitor(reorder_window_ns=50 * MS)
    mon.observe(T0, 0, T0)
    mon.observe(T0 + 90 * MS, 0, T0 + 90 * MS)          # buffered
    assert mon.status(T0 + 90 * MS).buffered >= 1
    # 150 ms after the first stamp but 60 ms after the buffered one: no silence.
    assert all(not isinstance(e, Violation) for e in mon.check_deadline(T0 + 150 * MS))
    events = mon.check_deadline(T0 + 150 * MS, recv_ns=T0 + 150 * MS)
    assert mon.status(T0 + 150 * MS).buffered == 0
    assert 'WarnInterval' in _kinds(events)              # 90 ms interval released by the timer
    assert mon.status(T0 + 150 * MS).max_interval_ns == 90 * MS


def test_reorder_buffer_is_bounded():
    mon = _monitor(reorder_window_ns=10**15, reorder_capacity=8)
    stamps = [T0 + i * MS for i in range(1000)]
    for stamp in stamps:
        mon.observe(stamp, 0, stamp)
        assert mon.status(stamp).buffered <= 8
    mon.flush()
    status = mon.status(stamps[-1])
    assert status.transmissions == 1000 and status.max_interval_ns == MS and status.late == 0


def test_flush_with_now_checks_the_deadline():
    mon = _monitor(reorder_window_ns=10 * MS)
    mon.observe(T0, 0, T0)
    events = mon.flush(T0 + 2 * MATI)
    assert _kinds(events) == ['Violation', 'LevelChange']
    assert events[0].kind == 'silence'


# ---------------------------------------------------------------- time reset

def test_time_jump_back_resets_the_sequence():
    mon = _monitor()
    _feed(mon, [T0 + i * 50 * MS for i in range(5)])
    newest = T0 + 200 * MS
    small = newest - 500 * MS                            # older, but within the threshold
    assert mon.observe(small, 0, small) == ()
    assert mon.status(newest).late == 1
    back = 10 * NS_PER_S                                 # jumped back ~990 s
    events = mon.observe(back, 0, back)
    assert events == (TimeReset('loop', back, newest, newest - back, '/ch0'),)
    _feed(mon, [back + 30 * MS, back + 60 * MS])
    status = mon.status(back + 60 * MS)
    assert status.resets == 1 and status.violations == 0
    assert status.transmissions == 8                     # 5 + 3 in the new sequence
    assert status.max_interval_ns == 50 * MS and status.last_interval_ns == 30 * MS
    assert status.level is Level.OK
    assert mon.deadline_ns() == back + 60 * MS + MATI + 1


def test_reset_threshold_boundary_and_latch_carried_over():
    mon = _monitor(reset_threshold_ns=5 * NS_PER_S)
    mon.observe(T0, 0, T0)
    stamp = T0 + 2 * MATI
    mon.observe(stamp, 0, stamp)                        # violation, ERROR until stamp + HOLD
    assert mon.observe(stamp - 5 * NS_PER_S + 1, 0, 0) == ()  # late, no reset
    back = stamp - 5 * NS_PER_S
    events = mon.observe(back, 0, back)
    assert _kinds(events) == ['TimeReset']
    # The remaining second of ERROR continues on the new time line.
    assert _feed(mon, [back + i * 50 * MS for i in range(1, 20)]) == []
    assert mon.status(back + HOLD - 1).level is Level.ERROR
    assert mon.observe(back + HOLD, 0, back + HOLD) == (
        LevelChange('loop', Level.ERROR, Level.OK, back + HOLD),)


def test_reset_drops_an_expired_latch():
    # An ERROR hold that ended before the clock jumped back must not come alive again on the
    # new time line (a bag looping, a simulation restart).
    mon = _monitor()
    mon.observe(T0, 0, T0)
    mon.observe(T0 + 2 * MATI, 0, T0 + 2 * MATI)           # violation, ERROR for HOLD
    start = T0 + 2 * MATI
    _feed(mon, [start + i * 50 * MS for i in range(1, 41)])  # 2 s of traffic: hold over
    later = start + 40 * 50 * MS
    assert mon.status(later).level is Level.OK
    back = T0 - 50 * NS_PER_S
    events = mon.observe(back, 0, back)
    assert _kinds(events) == ['TimeReset']
    _feed(mon, [back + i * 50 * MS for i in range(1, 4)])
    assert mon.status(back + 150 * MS).level is Level.OK
    assert mon.status(back + 150 * MS).violations == 1


def test_reset_flushes_the_buffer_first():
    mon = _monitor(reorder_window_ns=NS_PER_S)
    _feed(mon, [T0, T0 + 10 * MS, T0 + 20 * MS])
    # The stamps and the receive clock jump back together: a reset, not a stale stamp.
    events = mon.observe(5 * NS_PER_S, 0, 5 * NS_PER_S)
    assert _kinds(events) == ['TimeReset']
    status = mon.status(5 * NS_PER_S)
    assert status.transmissions == 3 and status.max_interval_ns == 10 * MS
    assert status.buffered == 1


# ---------------------------------------------------------------- round robin

def test_round_robin_order_errors():
    mon = _monitor(channels=3, rr_order=(0, 1, 2))
    nodes = [0, 1, 2, 0, 2, 1, 2, 0]
    events = []
    for i, node in enumerate(nodes):
        stamp = T0 + i * 10 * MS
        events += mon.observe(stamp, node, stamp)
    errors = [e for e in events if isinstance(e, OrderError)]
    # 0 -> 2 (1 was due) and 2 -> 1 (0 was due); then 1 -> 2 -> 0 is in turn again.
    assert errors == [OrderError('loop', T0 + 40 * MS, 2, 1, '/ch2'),
                      OrderError('loop', T0 + 50 * MS, 1, 0, '/ch1')]
    assert mon.status(T0).order_errors == 2


def test_round_robin_order_error_is_a_latched_warn():
    mon = _monitor(channels=2, rr_order=(0, 1), error_hold_ns=100 * MS)
    for i, node in enumerate([0, 1, 0, 1]):
        mon.observe(T0 + i * 10 * MS, node, T0 + i * 10 * MS)
    assert mon.status(T0 + 30 * MS).level is Level.OK
    # Node 1 twice: 0 was due. Checked when the transmission is closed (a message with its
    # stamp from node 0 would still make it {0, 1}), i.e. with the next one.
    assert mon.observe(T0 + 40 * MS, 1, T0 + 40 * MS) == ()
    events = mon.observe(T0 + 50 * MS, 0, T0 + 50 * MS)
    assert events == (OrderError('loop', T0 + 40 * MS, 1, 0, '/ch1'),
                      LevelChange('loop', Level.OK, Level.WARN, T0 + 50 * MS))
    status = mon.status(T0 + 55 * MS)
    assert status.level is Level.WARN and status.order_errors == 1
    assert status.warnings == 1 and status.warn_intervals == 0   # every WARN event counts
    assert 'round-robin order broken' in status.message and 'node 0 was due' in status.message
    for i, node in enumerate([1, 0, 1, 0, 1, 0, 1, 0, 1, 0, 1, 0, 1]):
        stamp = T0 + (60 + 10 * i) * MS
        mon.observe(stamp, node, stamp)                          # in turn again
    assert mon.status(T0 + 180 * MS).level is Level.OK          # the latch ran out
    assert mon.status(T0 + 180 * MS).order_errors == 1
    assert mon.status(T0 + 180 * MS).warnings == 1


def test_round_robin_shared_stamp_is_one_transmission():
    specs = [ChannelSpec('/x', 0), ChannelSpec('/x_copy', 0), ChannelSpec('/y', 1)]
    mon = LoopMonitor('rr', specs, MonitorSettings(mati_ns=MATI, rr_order=(0, 1),
                                                   start_when_all_channels=False))
    for i in range(6):
        stamp = T0 + i * 10 * MS
        if i % 2 == 0:
            mon.observe(stamp, 0, stamp)
            mon.observe(stamp, 1, stamp)
        else:
            mon.observe(stamp, 2, stamp)
    status = mon.status(T0)
    assert status.order_errors == 0 and status.transmissions == 6


# ---------------------------------------------------------------- cost

def test_a_long_steady_stream_keeps_the_state_bounded():
    # The cost per message is a benchmark (benchmarks/bench_replay.py: observe() per
    # message), not a timed test; here: 50 000 messages leave no state that grows with them.
    mon = _monitor(channels=2)
    n = 50_000
    for i in range(n):
        stamp = T0 + i * 200_000
        mon.observe(stamp, i & 1, stamp)
    assert mon.status(T0).transmissions == n
    snap = mon.snapshot()
    assert len(snap.buffered) <= 2 and len(snap.arrivals) <= mon.settings.reorder_capacity
    assert len(mon.delays.buffer) < 1024 and not mon.intervals.gap_pending


# ---------------------------------------------------------------- properties

@st.composite
def _arrivals(draw):
    """Distinct stamps on 1-3 channels, some shared, delivered with latency <= window."""
    stamps = sorted(draw(st.sets(st.integers(1, 3 * NS_PER_S), min_size=1, max_size=120)))
    n_channels = draw(st.integers(1, 3))
    window = draw(st.sampled_from([0, 1, 1000, 5 * MS, 50 * MS]))
    messages = []
    for stamp in stamps:
        first = draw(st.integers(0, n_channels - 1))
        copies = {first}
        if n_channels > 1 and draw(st.booleans()):
            copies.add(draw(st.integers(0, n_channels - 1)))
        for chan in copies:
            latency = draw(st.integers(0, window))
            tie = draw(st.integers(0, 3))
            messages.append((stamp + latency, tie, stamp, chan))
    messages.sort()
    return stamps, n_channels, window, [(s, c, r) for r, _, s, c in messages]


@settings(max_examples=150, deadline=None)
@given(data=_arrivals(), mati=st.integers(1, NS_PER_S), ratio=st.sampled_from([0.5, 0.8, 1.0]))
def test_merged_stats_equal_numpy_on_sorted_stamps(data, mati, ratio):
    stamps, n_channels, window, messages = data
    specs = [ChannelSpec(f'/c{i}', i) for i in range(n_channels)]
    mon = LoopMonitor('p', specs, MonitorSettings(
        mati_ns=mati, warn_ratio=ratio, reorder_window_ns=window, reset_threshold_ns=10**15,
        stamp_tolerance_ns=window, start_when_all_channels=False))
    for stamp, chan, recv in messages:
        mon.observe(stamp, chan, recv)
    mon.flush()
    status = mon.status(stamps[-1])
    assert status.transmissions == len(stamps)
    assert status.late == 0 and status.duplicates == 0 and status.buffered == 0
    assert sum(c.messages for c in status.channels) == len(messages)
    if len(stamps) == 1:
        assert status.max_interval_ns is None and status.violations == 0
        return
    intervals = np.diff(np.array(stamps, dtype=np.int64))
    assert status.max_interval_ns == int(intervals.max())
    assert status.last_interval_ns == int(intervals[-1])
    assert status.mean_interval_ns == int(intervals.sum()) / len(intervals)
    for q, estimate in ((0.5, status.p50_interval_ns), (0.99, status.p99_interval_ns)):
        reference = float(np.quantile(intervals, q))
        assert abs(estimate - reference) <= 0.01 * reference + 1e-6
    assert status.violations == int((intervals > mati).sum())
    warn_ns = round(ratio * mati)
    assert status.warnings == int(((intervals >= warn_ns) & (intervals <= mati)).sum())
    assert status.worst_ratio == int(intervals.max()) / mati


@settings(max_examples=150, deadline=None)
@given(stamps=st.sets(st.integers(1, 2 * NS_PER_S), min_size=2, max_size=80),
       mati=st.integers(1, 200 * MS), checks=st.lists(st.floats(0, 1), min_size=1, max_size=80),
       tail=st.integers(0, 400 * MS))
def test_one_violation_per_gap_with_deadline_checks(stamps, mati, checks, tail):
    stamps = sorted(stamps)
    mon = LoopMonitor('p', [ChannelSpec('/c', 0)], MonitorSettings(
        mati_ns=mati, reset_threshold_ns=10**15))
    silences = closed = 0
    prev = None
    for i, stamp in enumerate(stamps):
        if prev is not None:
            # A timer check somewhere in the gap, on a monotonic clock.
            now = prev + int(checks[i % len(checks)] * (stamp - prev))
            for event in mon.check_deadline(now):
                silences += isinstance(event, Violation) and event.kind == 'silence'
        for event in mon.observe(stamp, 0, stamp):
            closed += isinstance(event, GapClosed)
            assert not (isinstance(event, Violation) and event.kind == 'silence')
        prev = stamp
    final = mon.check_deadline(stamps[-1] + tail)
    open_silence = any(isinstance(e, Violation) for e in final)
    intervals = np.diff(np.array(stamps, dtype=np.int64))
    status = mon.status(stamps[-1] + tail)
    assert closed == silences
    assert status.violations == int((intervals > mati).sum()) + open_silence
    assert open_silence == (tail > mati)
    assert status.max_interval_ns == int(intervals.max())
    if tail > mati:
        assert status.level is Level.ERROR


@settings(max_examples=100, deadline=None)
@given(stamps=st.lists(st.integers(0, 10**6), min_size=1, max_size=100))
def test_single_channel_duplicates_late_and_zero_stamps(stamps):
    mon = LoopMonitor('p', [ChannelSpec('/c', 0)], MonitorSettings(
        mati_ns=1000, reset_threshold_ns=10**15))
    for stamp in stamps:
        mon.observe(stamp, 0, stamp)
    status = mon.status(max(stamps))
    # Reference: window 0, one channel. A positive stamp equal to the newest is a duplicate,
    # older is late, newer is a transmission.
    used, duplicates, late = [], 0, 0
    for stamp in stamps:
        if stamp <= 0:
            continue
        if used and stamp == used[-1]:
            duplicates += 1
        elif used and stamp < used[-1]:
            late += 1
        else:
            used.append(stamp)
    assert status.zero_stamps == stamps.count(0)
    assert (status.duplicates, status.late, status.transmissions) == (
        duplicates, late, len(used))
    if len(used) > 1:
        assert status.max_interval_ns == int(np.diff(used).max())
        assert status.violations == int((np.diff(used) > 1000).sum())
