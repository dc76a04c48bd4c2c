"""The notes of a loop's /mati_status message, built in-process (no ROS, no node)."""

import math
from dataclasses import replace

from mati_monitor.certify import persistent
from mati_monitor.diagnostics import (
    INTERVAL_LAYOUT,
    interval_values,
    ratio_text,
    seconds_down,
    seconds_up,
    status_notes,
    status_report,
)
from mati_monitor.loops import load_loops
from mati_monitor.monitor import ChannelSpec, LoopMonitor, MonitorSettings
from mati_monitor.plan import plan_loop

MS = 1_000_000
T0 = 1_000 * 1_000_000_000
TOPICS = ('/t/a', '/t/b', '/t/c')


def _status(messages_on=(), channels=TOPICS):
    """A loop's status after one message on each channel index in ``messages_on``."""
    mon = LoopMonitor('lp', [ChannelSpec(topic, i) for i, topic in enumerate(channels)],
                      MonitorSettings(mati_ns=100 * MS))
    for k, index in enumerate(messages_on):
        stamp = T0 + k * 10 * MS
        mon.observe(stamp, index, stamp)
    return mon.status(T0 + 50 * MS)


def test_nothing_to_note_when_every_channel_delivers():
    status = _status(messages_on=(0, 1, 2))
    assert status_notes(status) == ()


def _plan(tmp_path, extra=''):
    path = tmp_path / 'loops.yaml'
    path.write_text('loops:\n  - name: lp\n    mati: 0.1\n' + extra + '    channels:\n'
                    + ''.join(f'      - {{topic: {t}, node: {i}}}\n'
                              for i, t in enumerate(TOPICS)))
    return plan_loop(load_loops(path)[0], use_cache=False)


def test_silent_channel_named_once_in_the_core_wording_with_its_publisher_state(tmp_path):
    # One wording (start_when_all_channels): the loop is STALE and the core's message says
    # "waiting for a first message on ..."; the node marks the channels whose subscription
    # matched no publisher. No second "no message yet" note.
    status = _status(messages_on=(0,))
    assert not status.started and status.waiting_for == ('/t/b', '/t/c')
    assert status_notes(status) == ()
    report = status_report(status, _plan(tmp_path), None, {0: 1, 1: 1, 2: 0})
    assert 'waiting for a first message on /t/b, /t/c (no publisher)' in report.message
    assert report.message.count('/t/c') == 1 and 'no message yet' not in report.message
    # A channel not subscribed yet (type pending) is not called publisher-less.
    report = status_report(status, _plan(tmp_path), None, {0: 1, 2: 3})
    assert report.message == status.message


def test_pending_and_failed_channels_are_not_called_silent():
    status = _status(messages_on=(0,))
    notes = status_notes(status, pending={1: '/t/b'},
                         failed={2: 'type std_msgs/msg/String without a header; use stamp: '
                                 'receive'})
    assert notes == ('waiting for the type of /t/b',
                     'channel /t/c: type std_msgs/msg/String without a header; use stamp: '
                     'receive')


def test_malformed_and_recording_notes_come_last_in_order():
    status = _status(messages_on=(0, 1))
    notes = status_notes(status, pending={2: '/t/c'}, malformed=3,
                         recording_error='disk full')
    assert notes == ('waiting for the type of /t/c', '3 malformed message(s) skipped',
                     'recording disabled: disk full')


def test_several_pending_topics_in_one_note():
    notes = status_notes(_status(), pending={0: '/t/a', 2: '/t/c'})
    assert notes == ('waiting for the type of /t/a, /t/c',)


def test_notes_are_appended_to_the_status_message(tmp_path):
    plan = _plan(tmp_path)
    status = _status(messages_on=(0,))
    notes = status_notes(status, recording_error='disk full')
    report = status_report(status, plan, '; '.join(notes) or None, {0: 1})
    assert report.message == (f'{status.message}; recording disabled: disk full')
    assert ('/t/a/publishers', '1') in report.values
    assert not any(key == '/t/b/publishers' for key, _ in report.values)


def _values(report):
    return dict(report.values)


def test_values_that_do_not_exist_yet_read_n_a_and_keep_their_keys(tmp_path):
    report = status_report(_status(), _plan(tmp_path))
    kv = _values(report)
    for key in ('last_interval_s', 'max_interval_s', 'mean_interval_s', 'p99_interval_s',
                'since_last_s', 'worst_ratio', 'observed_N', 'mati_observed_s',
                'last_delay_s', 'max_delay_s', 'p99_delay_s', 'delta', 'baseline_mati_s',
                'h_min_s', 'mad_s', '/t/a/max_interval_s', '/t/a/max_delay_s',
                '/t/a/lost_messages'):
        assert kv[key] == 'n/a', key
    assert not any('nan' in value.lower() for value in kv.values()), kv
    assert kv['protocol_checked'] == 'false'  # a fixed MATI: nothing known to check
    assert kv['method'] == 'fixed' and kv['started'] == 'false'
    for key in ('warnings', 'warn_intervals', 'order_errors', 'persistence_errors',
                'delay_warnings', 'short_intervals', 'future_stamps', 'stale_stamps',
                '/t/a/future_stamps', '/t/a/stale_stamps'):
        assert kv[key] == '0', key


def test_fixed_precision_rounds_a_mati_down_and_a_measured_duration_up():
    assert seconds_down(281_706_999) == '0.281706'
    assert seconds_up(281_706_001) == '0.281707'
    assert seconds_up(69_385_400) == '0.069386' and seconds_down(69_385_400) == '0.069385'
    assert seconds_up(-1_500) == '-0.000001' and seconds_up(0) == '0.000000'
    assert seconds_up(2_000_000_000.4) == '2.000001'
    assert seconds_up(None) == seconds_down(None) == ratio_text(None) == 'n/a'
    assert ratio_text(0.123456) == '0.1235'


def test_observed_persistence_gives_the_certified_mati_for_it(tmp_path):
    graded = ((3, 150 * MS), (4, 123_456_700), (5, 100 * MS))
    plan = replace(_plan(tmp_path), mati_by_n=graded, protocol=persistent(3, 3))

    def monitor(graded):
        return LoopMonitor('lp', [ChannelSpec(topic, i) for i, topic in enumerate(TOPICS)],
                           MonitorSettings(mati_ns=100 * MS, persistent_n=3,
                                           graded_mati_ns=graded))

    mon, mon4 = monitor(graded), monitor(graded[:2])
    # Nodes 0, 1, 2, then 0, 1, 0, 1, 2: node 2 skipped 4 transmissions (N = 3 broken).
    for k, node in enumerate((0, 1, 2, 0, 1, 0, 1, 2, 0)):
        stamp = T0 + k * 10 * MS
        mon.observe(stamp, node, stamp)
        mon4.observe(stamp, node, stamp)
    status = mon.status(T0 + 90 * MS)
    kv = _values(status_report(status, plan))
    assert kv['observed_N'] == '5' and kv['mati_observed_s'] == '0.100000'
    assert int(kv['persistence_errors']) == status.persistence_errors >= 1
    assert int(kv['warnings']) == status.warnings >= 1
    assert kv['protocol_checked'] == 'true'
    status4 = mon4.status(T0 + 90 * MS)
    assert _values(status_report(status4, plan))['mati_observed_s'] == 'n/a'  # outside
    settings = mon.settings
    assert settings.mati_for_n(4) == 123_456_700 and settings.mati_for_n(2) == 150 * MS
    assert settings.mati_for_n(6) is None and settings.mati_for_n(None) is None
    assert seconds_down(123_456_700) == '0.123456'


def test_lost_messages_and_slow_deadlines_are_keys_and_notes(tmp_path):
    status = _status(messages_on=(0, 1, 2))
    report = status_report(status, _plan(tmp_path), None, {0: 1, 1: 1, 2: 1},
                           lost={0: 0, 1: 7})
    kv = _values(report)
    assert kv['/t/a/lost_messages'] == '0' and kv['/t/b/lost_messages'] == '7'
    assert kv['/t/c/lost_messages'] == 'n/a'
    notes = status_notes(status, lost={0: 0, 1: 7}, slow_deadlines={2: 500_000_000})
    assert notes == ('messages lost by the middleware (intervals may look longer): /t/b 7',
                     'a publisher of /t/c offers deadline 0.500000 s > MATI 0.100000 s')
    assert status_notes(status, lost_supported=False) == \
        ("no message-lost events from this RMW: lost_messages counts only gaps in a single "
         "publisher's sequence numbers",)


def test_interval_companion_follows_its_documented_layout(tmp_path):
    plan = _plan(tmp_path)
    assert INTERVAL_LAYOUT[:4] == ('last_interval_s', 'mati_s', 'max_interval_s', 'level')
    empty = interval_values(_status(), plan)
    assert len(empty) == len(INTERVAL_LAYOUT)
    assert math.isnan(empty[0]) and empty[1] == 0.1 and empty[3] == 3.0  # STALE
    status = _status(messages_on=(0, 1, 2, 0))  # measuring starts at the third message
    numbers = dict(zip(INTERVAL_LAYOUT, interval_values(status, plan), strict=True))
    assert numbers['last_interval_s'] == status.last_interval_ns / 1e9 == 0.01
    assert numbers['level'] == float(int(status.level)) == 0.0
    assert numbers['last_delay_s'] == 0.0 and numbers['violations'] == 0.0


def test_certified_bounds_are_shown_on_the_safe_side(tmp_path):
    plan = replace(_plan(tmp_path), h_min_ns=10_000_001, mad_ns=50_000_000,
                   baseline_mati_s=0.0999999999)
    kv = _values(status_report(_status(), plan))
    # h_min is a lower bound (shown up), the MAD and the MATIs upper bounds (shown down).
    assert kv['h_min_s'] == '0.010001' and kv['mad_s'] == '0.050000'
    assert kv['baseline_mati_s'] == '0.099999' and kv['mati_s'] == '0.100000'
