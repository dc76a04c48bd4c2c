"""``LoopMonitor.observe_many`` against a loop of ``observe``: same events, same state.

The property tests draw streams with every case the core distinguishes -- regular, warning,
violating and short (h_min) intervals, duplicates, zero stamps, stamps shared by channels
of different nodes (one transmission of their union), late stamps, future and stale stamps
(beyond the stamp tolerance) and stamps ahead of their receive time within it, delays above
the limits, jumps back of both clocks, round-robin order, persistence, the start-up wait --
cut into batches with deadline checks between
them (so that gaps reported as silences are closed inside a batch), and compare the events
and the complete public snapshot (``LoopMonitor.snapshot()``: counts, statistics, latches,
level, the reorder buffer, quantile histograms cell by cell) after each batch. The block
sizes of the vectorised path are drawn as well, down to one message, so that block ends,
resets at block starts and the per-message runs after resets are all exercised. The same
is done with a reorder window (drawn from 1 ns to 3 MATI, sometimes with a capacity of 1 to
3 arrivals), stamps out of order across channels by less than the window, bursts received
at one time and receive times going back: the heap, arrival queue and watermark are part of
the snapshot compared.
"""

import dataclasses

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mati_monitor.monitor import (
    ChannelSpec,
    GapClosed,
    Hypotheses,
    Level,
    LevelChange,
    LoopMonitor,
    MonitorSettings,
    OrderError,
    PersistenceError,
    QuantileSketch,
    SketchSnapshot,
    TimeReset,
    Violation,
    WarnInterval,
)
from mati_monitor.monitor import _batch as batch_module
from mati_monitor.monitor._rules import rr_turns

T0 = 10_000_000


# ---------------------------------------------------------------- helpers

def _typed(value):
    """A value with its type, so that a numpy integer never passes for a Python int.

    Dataclasses (snapshots, events) are expanded field by field; histogram cells come from
    an ``array('q')`` and are compared as they are.
    """
    if isinstance(value, SketchSnapshot):
        return (value.counts, _typed(value.count), _typed(value.total), _typed(value.min),
                _typed(value.max))
    if dataclasses.is_dataclass(value):
        return (type(value).__name__,
                tuple(_typed(getattr(value, f.name)) for f in dataclasses.fields(value)))
    if isinstance(value, (list, tuple)):
        return tuple(_typed(item) for item in value)
    return (type(value).__name__, value)


def _sketch_state(sketch: QuantileSketch) -> tuple:
    return _typed(sketch.snapshot())


def _state(mon: LoopMonitor) -> tuple:
    """The monitor's complete public snapshot, typed."""
    return _typed(mon.snapshot())


def _event_fields(events) -> list:
    """Events as (class, typed fields), so that int fields must be Python ints."""
    return [_typed(event) for event in events]


def _pair(channels: int, nodes: int, **kwargs) -> tuple[LoopMonitor, LoopMonitor]:
    specs = [ChannelSpec(f'/ch{i}', i % nodes) for i in range(channels)]
    return (LoopMonitor('loop', specs, MonitorSettings(**kwargs)),
            LoopMonitor('loop', specs, MonitorSettings(**kwargs)))


def _loop(mon: LoopMonitor, stamps, chans, recv) -> tuple[list, np.ndarray]:
    events, used = [], np.zeros(len(stamps), dtype=bool)
    for number, (stamp, chan, when) in enumerate(zip(stamps.tolist(), chans.tolist(),
                                                     recv.tolist(), strict=True)):
        before = mon.transmissions
        events += mon.observe(stamp, chan, when)
        used[number] = mon.transmissions != before
    return events, used


def _assert_same(scalar: LoopMonitor, batch: LoopMonitor, nows) -> None:
    assert _state(batch) == _state(scalar)
    for now in nows:
        assert batch.status(now) == scalar.status(now)
    assert batch.level is scalar.level
    assert batch.deadline_ns() == scalar.deadline_ns()
    assert batch.next_wakeup_ns() == scalar.next_wakeup_ns()


@st.composite
def _streams(draw, window=False):
    """A monitor configuration and a stream of (stamp, channel, receive time) batches.

    Receive times follow a receive clock that only moves on (but for a time reset, where it
    jumps back with the stamps); stamps lag it by a drawn delay, or are drawn ahead of it,
    beyond the stamp tolerance either way, or shared between channels of different nodes.
    The new checks (persistence, delays, h_min, start-up) are drawn on or off. With
    ``window`` a reorder window (and sometimes a tiny reorder capacity) is drawn too, and
    stamps out of order across channels by less than the window ('jitter'), bursts of
    messages received at one time ('burst') and receive times going back ('recv_back', bad
    input the per-message path accepts).
    """
    channels = draw(st.integers(1, 3))
    nodes = draw(st.integers(1, channels))
    mati = draw(st.integers(1, 60))
    warn_ratio = draw(st.sampled_from([0.5, 0.8, 1.0]) | st.floats(0.05, 1.0))
    hold = draw(st.integers(0, 4 * mati))
    reset = draw(st.integers(1, 12 * mati))
    rr = draw(st.booleans())
    # Most channels draw from a few favourites, so that some nodes fall silent for a while.
    favourite = draw(st.lists(st.integers(0, channels - 1), min_size=1, max_size=3))
    tolerance = draw(st.none() | st.integers(0, 3 * mati))
    tol = mati if tolerance is None else tolerance
    warn = MonitorSettings(mati_ns=mati, warn_ratio=warn_ratio).warn_ns
    config = {'mati_ns': mati, 'warn_ratio': warn_ratio, 'error_hold_ns': hold,
              'reset_threshold_ns': reset, 'rr_order': tuple(range(nodes)) if rr else None,
              'stamp_tolerance_ns': tolerance,
              'start_when_all_channels': draw(st.booleans()),
              'persistent_n': draw(st.none() | st.integers(nodes, nodes + 1)
                                   | st.integers(nodes, nodes + 3)),
              'max_delay_ns': draw(st.none() | st.integers(0, tol)),
              'mad_ns': draw(st.none() | st.integers(0, tol)),
              'h_min_ns': draw(st.none() | st.integers(1, max(1, warn)))}
    if draw(st.booleans()):
        # Several certificates (issue 18): the segments, the covering set and its MATI.
        # The first has the loop's MATI; the others are smaller, with their own h_min and
        # merges (MAD-judged loops run through observe() whole: left out here).
        certs = [Hypotheses('c0', mati, draw(st.integers(0, mati)), draw(st.booleans()))]
        for number, (tau, h_min, merges) in enumerate(draw(st.lists(
                st.tuples(st.integers(1, mati), st.integers(0, mati), st.booleans()),
                min_size=1, max_size=3))):
            certs.append(Hypotheses(f'c{number + 1}', tau, min(h_min, tau), merges))
        config['certificates'] = tuple(certs)
    names = ['ok', 'ok', 'ok', 'warn', 'violation', 'far', 'dup', 'zero', 'shared', 'shared',
             'late', 'reset', 'same_channel', 'check', 'future', 'stale', 'ahead', 'short']
    width = 0
    if window:
        width = draw(st.integers(1, 3 * mati) | st.integers(1, 4))
        config['reorder_window_ns'] = width
        config['reorder_capacity'] = draw(st.sampled_from([10_000, 10_000, 1, 2, 3]))
        names += ['jitter', 'jitter', 'jitter', 'burst', 'recv_back']
    kinds = st.sampled_from(names)
    pick = st.integers(0, channels - 1) | st.sampled_from(favourite)
    ops = draw(st.lists(st.tuples(kinds, pick, st.integers(0, 1 << 20)),
                        min_size=8 if window else 1, max_size=120))
    newest = now = T0
    last_of = {}
    batches, current = [], []
    for kind, chan, salt in ops:
        if kind == 'check':
            now += salt % (3 * mati + 2)
            batches.append((current, now))
            current = []
            continue
        recv = None
        if kind == 'jitter':
            stamp = max(1, newest - salt % (width + 1))
        elif kind == 'burst':
            stamp, recv = newest + 1 + salt % max(1, warn), now
        elif kind == 'recv_back':
            stamp = newest + 1 + salt % max(1, warn)
            recv = max(stamp, now - 1 - salt % (width + 1))
        elif kind == 'ok':
            stamp = newest + 1 + salt % max(1, warn - 1)
        elif kind == 'short':
            stamp = newest + 1 + salt % max(1, config['h_min_ns'] or 1)
        elif kind == 'warn':
            stamp = newest + warn + salt % (mati - warn + 1)
        elif kind == 'violation':
            stamp = newest + mati + 1 + salt % (2 * mati)
        elif kind == 'far':
            stamp = newest + salt % (20 * mati + 1)
        elif kind == 'dup':
            stamp = last_of.get(chan, newest)
        elif kind == 'zero':
            stamp = -(salt % 3)
        elif kind == 'shared':
            stamp = newest
        elif kind == 'late':
            stamp = newest - 1 - salt % (2 * mati)
        elif kind == 'same_channel':
            stamp = last_of.get(chan, newest) + salt % (2 * mati)
        elif kind == 'future':
            stamp, recv = now + tol + 1 + salt % (3 * mati + 1), now
        elif kind == 'stale':
            stamp, recv = now - tol - 1 - salt % (3 * mati + 1), now
        elif kind == 'ahead':
            stamp, recv = now + salt % (tol + 1), now
        else:  # reset: a jump back of at least the threshold (sometimes exactly it)
            stamp = newest - reset - (0 if salt % 3 == 0 else salt % (3 * reset))
            recv = stamp + salt % (tol + 1)  # the receive clock jumps back with it
            now = recv
        if recv is None:
            recv = max(now, stamp + (salt >> 4) % (tol + 1))
        if kind != 'recv_back':
            now = max(now, recv)
        if stamp > 0 and kind not in ('future', 'stale'):
            newest = max(newest, stamp)
            last_of[chan] = max(last_of.get(chan, stamp), stamp)
        current.append((stamp, chan, recv))
    batches.append((current, None))
    blocks = (draw(st.integers(1, 9)), draw(st.integers(1, 40)), draw(st.integers(1, 5)),
              draw(st.integers(1, 12)))
    return channels, nodes, config, batches, blocks


def _set_blocks(blocks) -> tuple:
    names = ('_FIRST_BLOCK', '_MAX_BLOCK', '_SCALAR_RUN', '_MAX_SCALAR_RUN')
    old = tuple(getattr(batch_module, name) for name in names)
    first, largest, run, longest = blocks
    for name, value in zip(names, (first, max(first, largest), run, max(run, longest)),
                           strict=True):
        setattr(batch_module, name, value)
    return old


# ---------------------------------------------------------------- properties

@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_streams())
def test_observe_many_equals_observe_loop(case):
    channels, nodes, config, batches, blocks = case
    scalar, batch = _pair(channels, nodes, **config)
    old = _set_blocks(blocks)
    try:
        for items, check_at in batches:
            stamps = np.array([item[0] for item in items], dtype=np.int64)
            chans = np.array([item[1] for item in items], dtype=np.int64)
            recv = np.array([item[2] for item in items], dtype=np.int64)
            expected, expected_used = _loop(scalar, stamps, chans, recv)
            used = np.ones(stamps.size, dtype=bool)
            got = batch.observe_many(stamps, chans, recv, used=used)
            assert isinstance(got, tuple)
            assert _event_fields(got) == _event_fields(expected)
            assert np.array_equal(used, expected_used)
            newest = int(stamps.max()) if stamps.size else T0
            _assert_same(scalar, batch, (newest, newest + config['mati_ns'] + 1))
            if check_at is not None:
                assert batch.check_deadline(check_at) == scalar.check_deadline(check_at)
                _assert_same(scalar, batch, (check_at,))
        assert batch.flush(newest + 1) == scalar.flush(newest + 1)
        _assert_same(scalar, batch, (newest + 1,))
    finally:
        _set_blocks(old)


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_streams(window=True), st.booleans())
def test_observe_many_with_a_reorder_window_equals_observe_loop(case, expire_on_checks):
    # The vectorised reorder buffer against observe(): events and the complete snapshot
    # (heap, arrival queue, watermark, arrival count included) after every batch, deadline
    # checks with and without expiring the buffer, and the flush.
    channels, nodes, config, batches, blocks = case
    scalar, batch = _pair(channels, nodes, **config)
    old = _set_blocks(blocks)
    newest = T0
    try:
        for items, check_at in batches:
            stamps = np.array([item[0] for item in items], dtype=np.int64)
            chans = np.array([item[1] for item in items], dtype=np.int64)
            recv = np.array([item[2] for item in items], dtype=np.int64)
            expected, _ = _loop(scalar, stamps, chans, recv)
            got = batch.observe_many(stamps, chans, recv)
            assert isinstance(got, tuple)
            assert _event_fields(got) == _event_fields(expected)
            newest = int(stamps.max()) if stamps.size else newest
            _assert_same(scalar, batch, (newest, newest + config['mati_ns'] + 1))
            if check_at is not None:
                when = check_at if expire_on_checks else None
                assert batch.check_deadline(check_at, when) == \
                    scalar.check_deadline(check_at, when)
                _assert_same(scalar, batch, (check_at,))
        assert batch.flush(newest + 1) == scalar.flush(newest + 1)
        _assert_same(scalar, batch, (newest + 1,))
    finally:
        _set_blocks(old)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.integers(0, 10**14), max_size=300))
def test_vectorised_sketch_update_equals_add(values):
    one, many = QuantileSketch(), QuantileSketch()
    for value in values:
        one.add(value)
    many.update(np.array(values, dtype=np.int64))
    assert _sketch_state(many) == _sketch_state(one)
    assert many.quantiles((0.0, 0.5, 0.99, 1.0)) == one.quantiles((0.0, 0.5, 0.99, 1.0))


# ---------------------------------------------------------------- large and exact cases

def test_sketch_update_at_every_bin_edge_and_beyond_int64_sums():
    sketch = QuantileSketch()
    # Integers right at and around the bin edges lo * gamma**k, where np.log and math.log
    # may round differently.
    edges = np.unique(np.round(sketch.lo * sketch._gamma ** np.arange(1, 1400)))
    values = np.concatenate([edges - 1, edges, edges + 1]).astype(np.int64)
    values = values[values >= 0]
    one, many = QuantileSketch(), QuantileSketch()
    for value in values.tolist():
        one.add(value)
    many.update(values)
    assert _sketch_state(many) == _sketch_state(one)
    big = np.full(4, 2**62, dtype=np.int64)  # the sum overflows int64, not the sketch
    many.update(big)
    assert many.total == one.total + 4 * 2**62
    with pytest.raises(ValueError, match='>= 0'):
        many.update(np.array([3, -1]))


def test_million_messages_with_resets_equal_the_loop():
    rng = np.random.default_rng(5)
    count = 200_000
    mati = 1_000_000
    steps = rng.choice([300_000, 850_000, 1_200_000, 0], size=count, p=[0.9, 0.05, 0.03, 0.02])
    stamps = T0 + np.cumsum(steps)
    stamps[rng.random(count) < 0.001] = 0
    jumps = rng.random(count) < 0.0005
    stamps[jumps] -= 5 * 10**9
    late = rng.random(count) < 0.01
    stamps[late] -= 400_000
    chans = rng.integers(0, 2, count)
    scalar, batch = _pair(2, 2, mati_ns=mati, rr_order=(0, 1))
    expected, _ = _loop(scalar, stamps, chans, stamps)
    got = batch.observe_many(stamps, chans, stamps)
    assert got == tuple(expected)
    _assert_same(scalar, batch, (int(stamps.max()),))
    status = batch.status(int(stamps.max()))
    assert status.resets > 50 and status.violations > 1000 and status.late > 100
    assert status.order_errors > 1000 and status.duplicates > 100 and status.zero_stamps > 50


def test_large_windowed_stream_with_jitter_and_resets_equals_the_loop(monkeypatch):
    # Big blocks through the vectorised buffer: three channels whose delays jitter by more
    # than the period (stamps arrive out of order across channels, some later than the
    # window), shared stamps, duplicates, zero stamps, stamps beyond the tolerance, resets.
    rng = np.random.default_rng(11)
    count = 120_000
    mati = 1_000_000
    steps = rng.choice([250_000, 850_000, 1_200_000, 0], size=count, p=[0.9, 0.05, 0.03, 0.02])
    stamps = 10**12 + np.cumsum(steps)
    jumps = rng.random(count) < 0.0003
    stamps -= np.cumsum(jumps) * 5 * 10**9  # the stamps and the receive clock jump back
    recv = stamps + rng.integers(0, 900_000, count)
    recv[rng.random(count) < 0.001] += 3 * mati  # stale
    stamps[rng.random(count) < 0.001] = 0
    chans = rng.integers(0, 3, count)
    order = np.lexsort((np.arange(count), recv))  # received in receive-time order
    order = order[np.argsort(np.cumsum(jumps)[order], kind='stable')]
    stamps, chans, recv = stamps[order], chans[order], recv[order]
    one_by_one = []
    feed = batch_module._observe_each

    def counted(mon, stamps, *args):
        one_by_one.append(stamps.size)
        return feed(mon, stamps, *args)

    monkeypatch.setattr(batch_module, '_observe_each', counted)
    for window in (300_000, 2_000_000):
        one_by_one.clear()
        scalar, batch = _pair(3, 3, mati_ns=mati, rr_order=(0, 1, 2), persistent_n=4,
                              max_delay_ns=800_000, reorder_window_ns=window,
                              reorder_capacity=40)
        expected, _ = _loop(scalar, stamps, chans, recv)
        got = batch.observe_many(stamps, chans, recv)
        assert _event_fields(got) == _event_fields(expected)
        _assert_same(scalar, batch, (int(stamps.max()),))
        assert batch.flush() == scalar.flush()
        _assert_same(scalar, batch, (int(stamps.max()),))
        status = batch.status(int(stamps.max()))
        assert status.resets > 10 and status.violations > 1000
        assert status.order_errors > 1000 and status.stale_stamps > 50
        assert status.delay_warnings > 1000 and status.duplicates > 100
        # Jitter up to 0.9 ms: some stamps come later than 0.3 ms, none later than 2 ms.
        assert status.late > 1000 if window < 900_000 else status.late == 0
        assert sum(one_by_one) < count // 20  # the resets' short runs, not the stream


def test_dense_resets_are_handled_and_exact():
    # Every other stamp jumps back: the vectorised blocks give way to observe() runs.
    count = 20_000
    stamps = np.where(np.arange(count) % 2 == 0, 100 * 10**9, 10 * 10**9) \
        + np.arange(count) * 1000
    chans = np.zeros(count, dtype=np.int64)
    scalar, batch = _pair(1, 1, mati_ns=10**6)
    expected, _ = _loop(scalar, stamps, chans, stamps)
    assert batch.observe_many(stamps, chans, stamps) == tuple(expected)
    _assert_same(scalar, batch, (int(stamps.max()),))
    assert batch.status(0).resets == count // 2  # each jump back; each jump ahead violates
    assert batch.status(0).violations == count // 2 - 1


def test_example_events_and_bad_input():
    mon = LoopMonitor('loop', [ChannelSpec('/a', 0), ChannelSpec('/b', 1)],
                      MonitorSettings(mati_ns=100, warn_ratio=0.8, error_hold_ns=50,
                                      reset_threshold_ns=500, rr_order=(0, 1),
                                      start_when_all_channels=False))
    stamps = np.array([1000, 1050, 1050, 1140, 1300, 0, 1290, 1350, 1350, 100])
    chans = np.array([0, 1, 0, 0, 1, 0, 0, 1, 1, 0])
    used = np.zeros(stamps.size, dtype=bool)
    events = mon.observe_many(stamps, chans, stamps, used=used)
    assert events == (
        LevelChange('loop', Level.STALE, Level.OK, 1000),
        WarnInterval('loop', 1140, 1050, 90, 100, 80, '/a', '/b'),
        LevelChange('loop', Level.OK, Level.WARN, 1140),
        # 1050 on /b and /a is one transmission of nodes {1, 0}: both turns, ending at 0;
        # so node 0 at 1140 is out of order (found when 1300 closes it).
        OrderError('loop', 1140, 0, 1, '/a'),
        Violation('interval', 'loop', 1300, 1140, 160, 100, '/b', '/a'),
        LevelChange('loop', Level.WARN, Level.ERROR, 1300),
        LevelChange('loop', Level.ERROR, Level.OK, 1350),
        # The reset closes the transmission at 1350 (node 1 again: 0 was due) first.
        OrderError('loop', 1350, 1, 0, '/b'),
        TimeReset('loop', 100, 1350, 1250, '/a'),
        # The order error's latch, moved onto the new time line.
        LevelChange('loop', Level.OK, Level.WARN, 100))
    assert used.tolist() == [True, True, False, True, True, False, False, True, False, True]
    status = mon.status(100)
    assert (status.transmissions, status.warnings, status.violations, status.zero_stamps,
            status.late, status.duplicates, status.resets, status.order_errors) == \
        (6, 3, 1, 1, 1, 1, 1, 2)
    assert [chan.messages for chan in status.channels] == [6, 4]
    assert mon.observe_many(np.zeros(0, np.int64), np.zeros(0, np.int64),
                            np.zeros(0, np.int64)) == ()
    with pytest.raises(IndexError, match='out of range'):
        mon.observe_many(np.array([5]), np.array([2]), np.array([5]))
    with pytest.raises(IndexError, match='< 0'):
        mon.observe_many(np.array([5]), np.array([-1]), np.array([5]))
    with pytest.raises(ValueError, match='1-D'):
        mon.observe_many(np.array([5, 6]), np.array([0]), np.array([5, 6]))
    with pytest.raises(ValueError, match='integers'):
        mon.observe_many(np.array([5.0]), np.array([0]), np.array([5]))
    windowed = LoopMonitor('w', [ChannelSpec('/a')],
                           MonitorSettings(mati_ns=100, reorder_window_ns=10))
    with pytest.raises(ValueError, match='reorder'):
        windowed.observe_many(np.array([5]), np.array([0]), np.array([5]),
                              used=np.zeros(1, dtype=bool))


def test_gap_reported_as_silence_is_closed_inside_a_batch():
    scalar, batch = _pair(1, 1, mati_ns=100)
    for mon in (scalar, batch):
        mon.observe(1000, 0, 1000)
        silence = mon.check_deadline(1200)
        assert isinstance(silence[0], Violation) and silence[0].kind == 'silence'
    stamps = np.array([1250, 1300, 1500])
    expected, _ = _loop(scalar, stamps, np.zeros(3, np.int64), stamps)
    got = batch.observe_many(stamps, np.zeros(3, np.int64), stamps)
    assert got == tuple(expected)
    assert isinstance(got[0], GapClosed) and got[0].interval_ns == 250
    assert sum(isinstance(event, Violation) for event in got) == 1  # 1300 -> 1500
    _assert_same(scalar, batch, (1500,))
    assert batch.status(1500).violations == 2


# ---------------------------------------------------------------- schedules of node sets

@st.composite
def _schedules(draw):
    """Transmissions as node sets (each sent on its nodes' channels in a drawn order)."""
    nodes = draw(st.integers(1, 4))
    copies = draw(st.booleans())  # a second channel for node 0
    specs = [ChannelSpec(f'/n{node}', node) for node in range(nodes)]
    if copies:
        specs.append(ChannelSpec('/n0_copy', 0))
    favourite = draw(st.lists(st.integers(0, nodes - 1), min_size=1, max_size=2))
    one = st.sampled_from(favourite).map(lambda node: [node])
    many = st.lists(st.integers(0, nodes - 1), min_size=1, max_size=nodes, unique=True)
    sets = draw(st.lists(one | many, min_size=1, max_size=80))
    messages, stamp = [], T0
    for carried in sets:
        stamp += draw(st.integers(1, 50))
        for node in draw(st.permutations(carried)):
            chan = node if not (copies and node == 0 and draw(st.booleans())) else nodes
            messages.append((stamp, chan))
    config = {'mati_ns': 100, 'rr_order': tuple(range(nodes)) if draw(st.booleans()) else None,
              'persistent_n': draw(st.integers(nodes, nodes + 2)),
              'start_when_all_channels': False}
    blocks = (draw(st.integers(1, 9)), draw(st.integers(1, 40)), 1, 1)
    return specs, config, sets, messages, blocks


def _persistence_oracle(sets, nodes, n):
    """observed N and the (stamp index, node) of each persistence error, counted directly."""
    since, worst, errors = [0] * nodes, 0, []
    for number, carried in enumerate(sets[:-1]):  # the last transmission is still open
        for node in range(nodes):
            since[node] = 0 if node in carried else since[node] + 1
            worst = max(worst, since[node])
            if since[node] == n:
                errors.append((number, node))
    everyone = set().union(*map(set, sets)) == set(range(nodes))
    return (1 + worst if everyone else None), errors


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_schedules())
def test_node_sets_order_and_persistence_in_both_paths(case):
    specs, config, sets, messages, blocks = case
    scalar = LoopMonitor('loop', specs, MonitorSettings(**config))
    batch = LoopMonitor('loop', specs, MonitorSettings(**config))
    stamps = np.array([m[0] for m in messages], dtype=np.int64)
    chans = np.array([m[1] for m in messages], dtype=np.int64)
    old = _set_blocks(blocks)
    try:
        expected, _ = _loop(scalar, stamps, chans, stamps)
        got = batch.observe_many(stamps, chans, stamps)
    finally:
        _set_blocks(old)
    assert _event_fields(got) == _event_fields(expected)
    _assert_same(scalar, batch, (int(stamps[-1]),))
    nodes = len({spec.node for spec in specs})
    observed, errors = _persistence_oracle(sets, nodes, config['persistent_n'])
    status = batch.status(int(stamps[-1]))
    assert status.observed_n == observed
    stamp_of = sorted(set(stamps.tolist()))
    assert [(event.stamp_ns, event.node) for event in got
            if isinstance(event, PersistenceError)] == \
        [(stamp_of[number], node) for number, node in errors]
    assert status.transmissions == len(sets) and status.late == 0
    if config['rr_order'] is not None:
        # In order exactly when each set is the next len(set) turns (any arrival order).
        pos, broken = None, []
        for number, carried in enumerate(sets[:-1]):
            due = [(pos + step) % nodes for step in range(1, len(carried) + 1)] \
                if pos is not None else sorted(carried)
            if pos is not None and set(due) != set(carried):
                broken.append(stamp_of[number])
            pos = rr_turns(pos, sum(1 << node for node in carried),
                           tuple((p + 1) % nodes for p in range(nodes)))[3]
        assert [event.stamp_ns for event in got if isinstance(event, OrderError)] == broken
    assert batch.flush() == scalar.flush()
    _assert_same(scalar, batch, (int(stamps[-1]),))
