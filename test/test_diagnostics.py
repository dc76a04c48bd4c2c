"""The notes of a loop's /mati_status message, built in-process (no ROS, no node)."""

from mati_monitor.diagnostics import status_notes, status_report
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
    assert status_notes(status, publishers={0: 1, 1: 1, 2: 2}) == ()


def test_no_note_about_silent_channels_before_any_transmission():
    # STALE already says that nothing came; naming every channel would repeat it.
    assert status_notes(_status(), publishers={0: 0, 1: 0, 2: 0}) == ()


def test_silent_channel_named_with_its_publisher_state():
    status = _status(messages_on=(0,))
    notes = status_notes(status, publishers={0: 1, 1: 1, 2: 0})
    assert notes == ('no message yet on /t/b, /t/c (no publisher)',)
    # A channel absent from the publisher counts has no matched publisher either.
    assert status_notes(status, publishers={0: 1, 2: 3}) == \
        ('no message yet on /t/b (no publisher), /t/c',)


def test_pending_and_failed_channels_are_not_called_silent():
    status = _status(messages_on=(0,))
    notes = status_notes(status, pending={1: '/t/b'},
                         failed={2: 'type std_msgs/msg/String without a header; use stamp: '
                                 'receive'},
                         publishers={0: 1})
    assert notes == ('waiting for the type of /t/b',
                     'channel /t/c: type std_msgs/msg/String without a header; use stamp: '
                     'receive')


def test_malformed_and_recording_notes_come_last_in_order():
    status = _status(messages_on=(0, 1))
    notes = status_notes(status, pending={2: '/t/c'}, publishers={0: 1, 1: 1}, malformed=3,
                         recording_error='disk full')
    assert notes == ('waiting for the type of /t/c', '3 malformed message(s) skipped',
                     'recording disabled: disk full')


def test_several_pending_topics_in_one_note():
    notes = status_notes(_status(), pending={0: '/t/a', 2: '/t/c'})
    assert notes == ('waiting for the type of /t/a, /t/c',)


def test_notes_are_appended_to_the_status_message(tmp_path):
    path = tmp_path / 'loops.yaml'
    path.write_text('loops:\n  - name: lp\n    mati: 0.1\n    channels:\n'
                    + ''.join(f'      - {{topic: {t}, node: {i}}}\n'
                              for i, t in enumerate(TOPICS)))
    plan = plan_loop(load_loops(path)[0], use_cache=False)
    status = _status(messages_on=(0,))
    notes = status_notes(status, publishers={0: 1}, recording_error='disk full')
    report = status_report(status, plan, '; '.join(notes) or None, {0: 1})
    assert report.message == (f'{status.message}; no message yet on /t/b (no publisher), '
                              '/t/c (no publisher); recording disabled: disk full')
    assert ('/t/a/publishers', '1') in report.values
    assert not any(key == '/t/b/publishers' for key, _ in report.values)
