"""Tests of the monitor's checks of issues 10, 11, 12 and 13, in both paths of the core.

Bad stamps (future, stale, far ahead) against the receive clock, the silence deadline from
``min(stamp, receive time)``, the start-up wait, same-stamp messages as one transmission of
the union of their nodes, persistence, delays and ``h_min`` against the certificate's
hypotheses, and the counting of WARN events.
Each scenario runs through ``observe`` (with deadline checks where a live node makes them)
and through ``observe_many``.
"""

import numpy as np
import pytest

from mati_monitor.errors import ConfigError
from mati_monitor.monitor import (
    ChannelSpec,
    DelayExceeded,
    Level,
    LoopMonitor,
    MonitorSettings,
    OrderError,
    PersistenceError,
    TimeReset,
    Violation,
)
from mati_monitor.units import NS_PER_S, format_stamp

MS = 1_000_000
MATI = 281_700_000         # issue 13's loop: reset threshold 10 x MATI = 2.817 s
T0 = 1_700_000_000 * NS_PER_S
STEP = 10 * MS


def _monitor(channels=1, nodes=None, **kwargs):
    kwargs.setdefault('mati_ns', MATI)
    nodes = nodes if nodes is not None else list(range(channels))
    specs = [ChannelSpec(f'/ch{i}', node) for i, node in enumerate(nodes)]
    return LoopMonitor('loop', specs, MonitorSettings(**kwargs))


def _scalar(mon, messages, check_every=None):
    """Feed (stamp, channel, recv) one by one; with ``check_every``, a live node's deadline
    timer runs on the receive clock between messages."""
    events, clock = [], None
    for stamp, chan, recv in messages:
        if check_every is not None and clock is not None:
            while clock + check_every < recv:
                clock += check_every
                events += mon.check_deadline(clock)
        clock = recv
        events += mon.observe(stamp, chan, recv)
    return events


def _batch(mon, messages):
    stamps, chans, recv = (np.array(column, dtype=np.int64)
                           for column in zip(*messages, strict=True))
    return list(mon.observe_many(stamps, chans, recv))


def _regular(start, count, chan=0, step=STEP):
    return [(start + i * step, chan, start + i * step) for i in range(count)]


# ---------------------------------------------------------------- bad stamps (issue 13)

@pytest.mark.parametrize('path', ['scalar', 'batch'])
def test_stamp_two_seconds_ahead_cannot_hide_a_real_silence(path):
    before = _regular(T0, 50)
    now = before[-1][2] + STEP
    bogus = [(now + 2 * NS_PER_S, 0, now)]            # 2 s ahead: below the reset threshold
    resume = now + NS_PER_S                             # then a real 1 s silence
    after = _regular(resume, 100)
    mon = _monitor()
    if path == 'scalar':
        events = _scalar(mon, before + bogus + after, check_every=STEP)
    else:
        events = _batch(mon, before + bogus + after)
    status = mon.status(after[-1][0])
    assert status.future_stamps == 1 and status.channels[0].future_stamps == 1
    # The real silence is counted (from the last real stamp), the next messages are used.
    assert status.violations == 1 and status.late == 0
    assert status.transmissions == 150
    assert status.max_interval_ns == resume - before[-1][0]   # 1.01 s, not the bogus 2 s
    violation = next(e for e in events if isinstance(e, Violation))
    assert violation.prev_stamp_ns == before[-1][0]
    if path == 'scalar':   # found by the clock while it lasted, before the stamp's time
        assert violation.kind == 'silence'
        assert violation.stamp_ns == before[-1][0] + MATI
    assert 'stamps rejected: 1 future, 0 stale' in status.message


@pytest.mark.parametrize('path', ['scalar', 'batch'])
def test_stamp_100_s_in_the_past_is_stale_not_a_reset(path):
    before = _regular(T0, 20)
    now = before[-1][2] + STEP
    after = _regular(now + STEP, 20)
    messages = before + [(now - 100 * NS_PER_S, 0, now)] + after
    mon = _monitor()
    events = _scalar(mon, messages) if path == 'scalar' else _batch(mon, messages)
    status = mon.status(after[-1][0])
    assert status.stale_stamps == 1 and status.resets == 0 and status.violations == 0
    assert not [e for e in events if isinstance(e, (TimeReset, Violation))]
    assert status.max_interval_ns == 2 * STEP and status.level is Level.OK


@pytest.mark.parametrize('path', ['scalar', 'batch'])
def test_stamp_at_the_end_of_int32_seconds_leaves_the_statistics_alone(path):
    before = _regular(T0, 20)
    now = before[-1][2] + STEP
    after = _regular(now + STEP, 20)
    messages = before + [((2**31 - 1) * NS_PER_S, 0, now)] + after
    mon = _monitor()
    _scalar(mon, messages) if path == 'scalar' else _batch(mon, messages)
    status = mon.status(after[-1][0])
    assert status.future_stamps == 1
    assert status.max_interval_ns == 2 * STEP
    assert status.worst_ratio == 2 * STEP / MATI
    assert status.max_delay_ns == 0 and mon.newest_ns == after[-1][0]


def test_a_stamp_ahead_within_the_tolerance_cannot_postpone_the_error():
    mon = _monitor()
    mon.observe(T0, 0, T0)
    ahead = 200 * MS                                   # < tolerance (the MATI)
    assert mon.observe(T0 + STEP + ahead, 0, T0 + STEP) == ()
    # The deadline runs from the receive time, not from the stamp.
    assert mon.deadline_ns() == T0 + STEP + MATI + 1
    events = mon.check_deadline(T0 + STEP + MATI + 1)
    assert [type(e) for e in events] == [Violation, type(events[-1])]
    assert events[0].kind == 'silence' and events[0].stamp_ns == T0 + STEP + MATI
    assert mon.status(T0 + STEP + MATI + 1).level is Level.ERROR
    status = mon.status(T0 + STEP)
    assert status.last_delay_ns == -ahead and status.p99_delay_ns == 0.0


def test_both_clocks_jumping_back_is_a_reset_one_stamp_is_rejected():
    mon = _monitor()
    _scalar(mon, _regular(T0, 10))
    back = T0 - 10 * NS_PER_S
    # The stamp alone jumps back: stale. The receive clock with it: a reset.
    assert mon.observe(back, 0, T0 + 10 * STEP) == ()
    events = mon.observe(back, 0, back)
    assert isinstance(events[0], TimeReset)
    status = mon.status(back)
    assert status.stale_stamps == 1 and status.resets == 1 and status.violations == 0


def test_stamp_tolerance_setting():
    assert MonitorSettings(mati_ns=MATI).stamp_tolerance_ns == MATI
    assert MonitorSettings(mati_ns=MATI, stamp_tolerance_ns=5).stamp_tolerance_ns == 5
    mon = _monitor(stamp_tolerance_ns=0)
    mon.observe(T0, 0, T0)
    assert mon.observe(T0 + STEP, 0, T0 + STEP - 1) == ()        # 1 ns ahead: future
    assert mon.observe(T0 + 2 * STEP, 0, T0 + 2 * STEP + 1) == ()  # 1 ns behind: stale
    status = mon.status(T0)
    assert (status.future_stamps, status.stale_stamps, status.transmissions) == (1, 1, 1)
    for bad in ({'stamp_tolerance_ns': -1}, {'max_delay_ns': 0.5}, {'h_min_ns': 0},
                {'persistent_n': 0}, {'mad_ns': True}, {'start_when_all_channels': 1}):
        with pytest.raises(ConfigError):
            MonitorSettings(mati_ns=MATI, **bad)
    with pytest.raises(ConfigError, match='persistent_n 1 is below the number of nodes 2'):
        _monitor(channels=2, persistent_n=1)


# ---------------------------------------------------------------- start-up (issue 13)

@pytest.mark.parametrize('path', ['scalar', 'batch'])
def test_the_first_message_starts_the_loop_while_it_waits_for_the_others(path):
    # Issue 18 item 4: a silence right after the first message is a violation, although
    # /ch1 has not spoken yet; the loop is WARN "waiting" at least until it has.
    mon = _monitor(channels=2)
    early = [(T0, 0, T0), (T0 + 335 * MS, 0, T0 + 335 * MS)]    # a real 0.335 s gap
    events = _scalar(mon, early, check_every=STEP) if path == 'scalar' else _batch(mon, early)
    assert [e.kind for e in events if isinstance(e, Violation)] == \
        (['silence'] if path == 'scalar' else ['interval'])
    status = mon.status(T0 + 340 * MS)
    assert status.level is Level.ERROR and not status.started
    assert status.waiting_for == ('/ch1',) and status.violations == 1
    assert status.transmissions == 2 and status.channels[0].messages == 2
    quiet = _monitor(channels=2)
    _scalar(quiet, [(T0, 0, T0), (T0 + STEP, 0, T0 + STEP)])
    status = quiet.status(T0 + STEP)
    assert status.level is Level.WARN and status.violations == 0
    assert status.message == 'WARN: waiting for a first message on /ch1'
    start = T0 + 400 * MS
    rest = [(start + i * STEP, i % 2, start + i * STEP) for i in range(1, 11)]
    events = _scalar(mon, rest) if path == 'scalar' else _batch(mon, rest)
    status = mon.status(rest[-1][0])
    assert status.started and status.waiting_for == () and status.transmissions == 12
    assert status.violations == 1 and status.max_interval_ns == 335 * MS


def test_start_when_all_channels_off_measures_at_once():
    mon = _monitor(channels=2, start_when_all_channels=False)
    mon.observe(T0, 0, T0)
    assert mon.status(T0).started and mon.status(T0).transmissions == 1


# ---------------------------------------------------------------- node sets, RR, persistence

def test_nodes_at_one_stamp_cover_both_turns_in_any_arrival_order():
    mon = _monitor(channels=3, rr_order=(0, 1, 2), start_when_all_channels=False)
    stamp, events = T0, []
    for carried in ([0], [1], [2], [1, 0], [2], [2, 0, 1], [0], [1, 2]):
        stamp += STEP
        for node in carried:
            events += mon.observe(stamp, node, stamp)
    events += mon.flush()
    assert not [e for e in events if isinstance(e, OrderError)]
    status = mon.status(stamp)
    assert status.order_errors == 0 and status.transmissions == 8
    # {0, 2} when 0 and 1 were due: one order error, node 2 named.
    events = mon.observe(stamp + STEP, 2, stamp + STEP) + mon.observe(stamp + STEP, 0,
                                                                      stamp + STEP)
    events += mon.flush()
    assert [e for e in events if isinstance(e, OrderError)] == [
        OrderError('loop', stamp + STEP, 2, 0, '/ch2')]


@pytest.mark.parametrize('path', ['scalar', 'batch'])
def test_persistence_error_message_and_observed_n(path):
    mon = _monitor(channels=3, persistent_n=3, start_when_all_channels=False)
    nodes = [0, 1, 2, 0, 1, 2, 0, 1, 0, 1, 0, 2]    # node 2 skips 5 (0, 1, 0, 1, 0)
    messages = [(T0 + i * STEP, node, T0 + i * STEP) for i, node in enumerate(nodes)]
    events = _scalar(mon, messages) if path == 'scalar' else _batch(mon, messages)
    events += list(mon.flush())
    errors = [e for e in events if isinstance(e, PersistenceError)]
    # Node 2 last sent at index 5; the 3rd transmission without it is index 8 (node 0's).
    assert errors == [PersistenceError('loop', T0 + 8 * STEP, 2, 3, 3, '/ch0')]
    status = mon.status(T0 + 9 * STEP)
    assert status.persistence_errors == 1 and status.warnings == 1
    assert status.observed_n == 6      # 1 + the 5 transmissions between node 2's
    assert status.level is Level.WARN
    assert status.message.startswith(
        f'WARN: persistence 3 broken at {format_stamp(T0 + 8 * STEP)}: node 2 skipped 3 '
        'transmissions; the certificate assumes every node within 3; 1 persistence error(s)')


def test_observed_n_is_none_until_every_node_sent():
    mon = _monitor(channels=2, start_when_all_channels=False)
    for i in range(5):
        mon.observe(T0 + i * STEP, 0, T0 + i * STEP)
    assert mon.status(T0).observed_n is None
    mon.observe(T0 + 5 * STEP, 1, T0 + 5 * STEP)
    assert mon.status(T0).observed_n == 6       # node 1's open run since the start: 5
    single = _monitor()
    single.observe(T0, 0, T0)
    assert single.status(T0).observed_n == 1


# ---------------------------------------------------------------- delays and h_min

@pytest.mark.parametrize('path', ['scalar', 'batch'])
def test_delays_are_measured_and_checked(path):
    mon = _monitor(channels=2, max_delay_ns=4 * MS, mad_ns=6 * MS)
    delays = [1, 2, 5, 3, 7, 2]
    messages = [(T0 + i * STEP, i % 2, T0 + i * STEP + d * MS) for i, d in enumerate(delays)]
    events = _scalar(mon, messages) if path == 'scalar' else _batch(mon, messages)
    found = [e for e in events if isinstance(e, DelayExceeded)]
    assert found == [
        DelayExceeded('loop', T0 + 2 * STEP, 5 * MS, 4 * MS, '/ch0', 'max_delay'),
        DelayExceeded('loop', T0 + 4 * STEP, 7 * MS, 4 * MS, '/ch0', 'max_delay')]
    # The MAD is a hypothesis of the (one) certificate: the delay 7 ms > min(10 ms, 6 ms)
    # leaves it, judged when the transmission closes (the next one is used).
    assert [e for e in events if isinstance(e, Violation)] == [
        Violation('delay', 'loop', T0 + 4 * STEP, T0 + 4 * STEP, 7 * MS, MATI, '/ch0', None,
                  6 * MS)]
    status = mon.status(T0 + 5 * STEP)
    assert status.last_delay_ns == 2 * MS and status.max_delay_ns == 7 * MS
    assert abs(status.p99_delay_ns - float(np.quantile(np.array(delays) * MS, 0.99))) \
        <= 0.01 * 7 * MS
    assert [c.max_delay_ns for c in status.channels] == [7 * MS, 3 * MS]
    assert status.delay_warnings == 2 and status.warnings == 2
    assert status.violations == 1 and status.delay_violations == 1
    assert status.level is Level.ERROR
    assert status.message.startswith('ERROR: delay 0.007 s > 0.006 s (min of interval and '
                                     'MAD) at ')


@pytest.mark.parametrize('path', ['scalar', 'batch'])
def test_a_delay_longer_than_its_interval_leaves_the_delay_certificate(path):
    # d_k <= min(h_k, MAD) (NOTES 1.8): a MAD of 50 ms does not cover a 15 ms delay
    # when the next transmission comes 10 ms later.
    mon = _monitor(channels=1, mad_ns=50 * MS)
    delays = [1, 15, 1, 1]
    messages = [(T0 + i * STEP, 0, T0 + i * STEP + d * MS) for i, d in enumerate(delays)]
    events = _scalar(mon, messages) if path == 'scalar' else _batch(mon, messages)
    assert [e for e in events if isinstance(e, Violation)] == [
        Violation('delay', 'loop', T0 + STEP, T0 + STEP, 15 * MS, MATI, '/ch0', None,
                  10 * MS)]
    assert mon.status(T0 + 3 * STEP).delay_violations == 1


@pytest.mark.parametrize('path', ['scalar', 'batch'])
def test_a_short_interval_leaves_the_certificate_but_one_stamp_on_two_channels_does_not(path):
    mon = _monitor(channels=2, h_min_ns=2 * MS, start_when_all_channels=False)
    messages = [(T0, 0, T0), (T0, 1, T0), (T0 + STEP, 0, T0 + STEP),
                (T0 + STEP + MS, 1, T0 + STEP + MS), (T0 + 2 * STEP, 0, T0 + 2 * STEP)]
    events = _scalar(mon, messages) if path == 'scalar' else _batch(mon, messages)
    assert [e for e in events if isinstance(e, Violation)] == [
        Violation('short', 'loop', T0 + STEP + MS, T0 + STEP, MS, MATI, '/ch1', '/ch0',
                  2 * MS)]
    status = mon.status(T0 + 2 * STEP)
    assert status.short_intervals == 1 and status.violations == 1 and status.warnings == 0
    assert status.message.startswith('ERROR: interval 0.001 s < h_min 0.002 s at ')


def test_warnings_count_every_warn_event_by_cause():
    mon = _monitor(channels=2, rr_order=(0, 1), h_min_ns=MS, max_delay_ns=5 * MS,
                   start_when_all_channels=False)
    warn = MonitorSettings(mati_ns=MATI).warn_ns
    stamps = [T0, T0 + warn, T0 + warn + STEP, T0 + warn + STEP + MS // 2]
    chans = [0, 1, 1, 0]       # near miss; node 1 twice; a short interval
    for stamp, chan in zip(stamps, chans, strict=True):
        mon.observe(stamp, chan, stamp)
    mon.observe(stamps[-1] + STEP, 1, stamps[-1] + STEP + 6 * MS)   # slow
    status = mon.status(stamps[-1] + STEP)
    by_cause = (status.warn_intervals, status.order_errors, status.persistence_errors,
                status.delay_warnings)
    assert by_cause == (1, 1, 0, 1)
    assert status.warnings == sum(by_cause)
    assert status.short_intervals == 1 and status.violations == 1   # not a WARN event


# ---------------------------------------------------------------- with a reorder window

def test_reorder_window_with_the_new_checks():
    # Node 1's messages arrive 15 ms late; a 20 ms window merges them in stamp order, also
    # when node 1 carries node 0's stamp (one transmission of {0, 1}).
    mon = _monitor(channels=2, rr_order=(0, 1), persistent_n=2, reorder_window_ns=20 * MS,
                   max_delay_ns=20 * MS, h_min_ns=MS, start_when_all_channels=False)
    arrivals = []
    for i in range(40):
        stamp = T0 + 20 * i * MS
        arrivals.append((stamp, 0, stamp))
        late_stamp = stamp if i % 10 == 9 else stamp + 10 * MS
        arrivals.append((late_stamp, 1, late_stamp + 15 * MS))
    arrivals.sort(key=lambda a: a[2])
    events = _scalar(mon, arrivals)
    events += list(mon.flush())
    status = mon.status(arrivals[-1][2])
    assert status.late == 0 and status.buffered == 0
    assert status.transmissions == 76              # 4 of the 80 messages share a stamp
    assert status.order_errors == 0 and status.persistence_errors == 0
    assert status.observed_n == 2 and status.short_intervals == 0
    assert status.max_delay_ns == 15 * MS and status.delay_warnings == 0
    assert [c.max_delay_ns for c in status.channels] == [0, 15 * MS]
    assert not [e for e in events if isinstance(e, (OrderError, PersistenceError))]
