"""Evidence recorder: ring buffer, event windows, file naming, pruning, failure handling."""

import errno
import os
import re

import pytest
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rclpy.serialization import serialize_message
from rosbags.highlevel import AnyReader
from std_msgs.msg import Header

from mati_monitor.bag import (
    EVENT_METADATA,
    VIOLATION_KEYS,
    VIOLATION_METADATA,
    BagWriter,
    EventRecorder,
    event_file_name,
    open_bag,
    prune_logs,
)
from mati_monitor.bag import _recorder as recorder_module
from mati_monitor.bag._cdr import header_stamp_ns
from mati_monitor.errors import ConfigError

T0 = 1_797_197_580_123_000_000  # 2026-12-13T21:33:00.123Z
MS = 1_000_000
TYPE = 'std_msgs/msg/Header'


def _data(stamp_ns: int, frame: str = 'base') -> bytes:
    sec, nanosec = divmod(stamp_ns, 10**9)
    return serialize_message(Header(stamp=Time(sec=sec, nanosec=nanosec), frame_id=frame))


def _status(level: bytes, message: str) -> bytes:
    return serialize_message(DiagnosticArray(status=[DiagnosticStatus(
        level=level, name='mati: arm', message=message,
        values=[KeyValue(key='interval_s', value='0.3')])]))


def _violation(stamp_ns: int, interval_s: float = 0.3) -> dict:
    return {'kind': 'interval', 'interval_s': interval_s, 'mati_s': 0.1, 'stamp_ns': stamp_ns,
            'prev_stamp_ns': stamp_ns - int(interval_s * 1e9), 'channel': '/arm/state',
            'prev_channel': '/arm/cmd'}


def _run(rec: EventRecorder, start_ns: int, stop_ns: int, step_ns: int = 10 * MS,
         topic: str = '/arm/state') -> list[int]:
    """Feed one message per step and poll like the node's timer; return the log times."""
    times = list(range(start_ns, stop_ns, step_ns))
    for now in times:
        rec.add(topic, TYPE, _data(now - MS), now, now - MS)
        rec.poll(now)
    return times


def test_event_file_name_and_location(tmp_path):
    assert event_file_name('arm', T0) == '20261213T213300.123Z_arm.mcap'
    rec = EventRecorder('arm/left', tmp_path, pre_trigger_ns=500 * MS, post_trigger_ns=500 * MS)
    _run(rec, T0, T0 + 1000 * MS)
    rec.trigger(_violation(T0 + 990 * MS), T0 + 1000 * MS)
    expected = tmp_path / 'arm_left' / '20261213T213301.123Z_arm_left.mcap'
    part = expected.with_name(expected.name + '.part')
    assert rec.recording and part.exists() and not expected.exists()
    _run(rec, T0 + 1000 * MS, T0 + 1600 * MS)
    assert not rec.recording
    assert expected.exists() and not part.exists()
    assert rec.finished_files == [expected]
    assert rec.error is None


def test_event_file_holds_pre_and_post_window(tmp_path):
    pre, post = 300 * MS, 200 * MS
    rec = EventRecorder('arm', tmp_path, pre_trigger_ns=pre, post_trigger_ns=post)
    times = _run(rec, T0, T0 + 1000 * MS)
    trigger_at = times[-1]
    rec.trigger(_violation(trigger_at - MS), trigger_at)
    rec.add_status(_status(DiagnosticStatus.ERROR, 'MATI exceeded'), trigger_at + MS)
    times += _run(rec, trigger_at + 10 * MS, T0 + 2000 * MS)
    (path,) = rec.finished_files
    with open_bag(path) as bag:
        logs = [m.log_time_ns for m in bag.messages(['/arm/state'])]
        stamps = bag.stamps(['/arm/state'])['/arm/state']
        violations = bag.metadata(VIOLATION_METADATA)
        event = bag.metadata(EVENT_METADATA)
        assert bag.topics == {'/arm/state': TYPE,
                              '/mati_status': 'diagnostic_msgs/msg/DiagnosticArray'}
    # Pre-window: everything within `pre` of the newest message at the trigger.
    assert logs[0] == trigger_at - pre
    # Post-window: up to the first poll at or after trigger + post.
    assert logs[-1] == trigger_at + post
    assert logs == [t for t in times if trigger_at - pre <= t <= trigger_at + post]
    assert stamps.tolist() == [t - MS for t in logs]
    assert len(violations) == 1
    name, record = violations[0]
    assert set(VIOLATION_KEYS) <= set(record)
    assert record['loop'] == 'arm' and record['kind'] == 'interval'
    assert float(record['interval_s']) == pytest.approx(0.3)
    assert int(record['stamp_ns']) == trigger_at - MS
    assert event[0][1]['violations'] == '1'
    # The status message decodes with the standard tools.
    with open(path, 'rb') as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        decoded = [msg for _, channel, _, msg in reader.iter_decoded_messages(
            topics=['/mati_status'])]
    assert decoded[0].status[0].level == 2
    assert decoded[0].status[0].message == 'MATI exceeded'
    with AnyReader([path]) as reader:
        assert reader.message_count == len(logs) + 1


def test_violations_in_an_open_window_join_one_file(tmp_path):
    rec = EventRecorder('arm', tmp_path, pre_trigger_ns=100 * MS, post_trigger_ns=300 * MS)
    _run(rec, T0, T0 + 200 * MS)
    rec.trigger(_violation(T0 + 200 * MS), T0 + 200 * MS)
    _run(rec, T0 + 200 * MS, T0 + 400 * MS)
    rec.trigger(_violation(T0 + 400 * MS, 0.5), T0 + 400 * MS)  # extends to 700 ms
    _run(rec, T0 + 400 * MS, T0 + 650 * MS)
    assert rec.recording  # the first window alone would have closed at 500 ms
    _run(rec, T0 + 650 * MS, T0 + 800 * MS)
    assert not rec.recording
    rec.trigger(_violation(T0 + 900 * MS), T0 + 900 * MS)  # after the window: a new file
    rec.close()
    first, second = rec.finished_files
    with open_bag(first) as bag:
        records = bag.metadata(VIOLATION_METADATA)
        logs = [m.log_time_ns for m in bag.messages()]
    assert [r['interval_s'] for _, r in records] == ['0.3', '0.5']
    # 100 ms back from the newest message before the trigger, to the poll at 700 ms.
    assert logs[0] == T0 + 90 * MS and logs[-1] == T0 + 700 * MS
    with open_bag(second) as bag:
        assert len(bag.metadata(VIOLATION_METADATA)) == 1
        assert bag.metadata(EVENT_METADATA)[0][1]['violations'] == '1'
    assert rec.violations == 3


def test_ring_buffer_bounds(tmp_path):
    rec = EventRecorder('arm', tmp_path, pre_trigger_ns=1000 * MS, max_buffer_bytes=10**9)
    _run(rec, T0, T0 + 5000 * MS, step_ns=MS)  # 1 kHz for 5 s
    count, _ = rec.buffered
    assert count == 1001  # [newest - 1 s, newest]
    small = EventRecorder('arm2', tmp_path, pre_trigger_ns=10**12, max_buffer_bytes=20_000)
    _run(small, T0, T0 + 2000 * MS, step_ns=MS)
    count, size = small.buffered
    assert size <= 20_000
    assert count == 20_000 // (len(_data(T0)) + recorder_module._ITEM_OVERHEAD)
    huge = EventRecorder('arm3', tmp_path, max_buffer_bytes=10)
    huge.add('/big', TYPE, _data(T0), T0, T0)
    assert huge.buffered[0] == 1  # the newest message always stays


def test_max_log_bytes_prunes_oldest_files_first(tmp_path):
    rec = EventRecorder('arm', tmp_path, pre_trigger_ns=50 * MS, post_trigger_ns=50 * MS,
                        max_log_bytes=12_000)
    other = tmp_path / 'other_loop'
    other.mkdir()
    old = other / '20200101T000000.000Z_other_loop.mcap'
    with BagWriter(old) as writer:
        writer.add_message('/x', TYPE, _data(T0), T0, T0)
    part = tmp_path / 'arm' / 'in_progress.mcap.part'
    part.write_bytes(b'x' * 50_000)  # being written by someone: never counted or touched
    for event in range(8):
        start = T0 + event * 1000 * MS
        _run(rec, start, start + 200 * MS)
        rec.trigger(_violation(start + 200 * MS), start + 200 * MS)
        _run(rec, start + 200 * MS, start + 400 * MS)
    files = rec.finished_files
    on_disk = sorted((tmp_path / 'arm').glob('*.mcap'))
    assert files == on_disk
    assert 1 <= len(files) < 8
    assert files[-1].name.startswith('20261213T21330')  # the newest file is kept
    assert not old.exists()  # the oldest file, of another loop, went first
    assert part.exists()
    assert sum(p.stat().st_size for p in files) <= 12_000
    assert prune_logs(tmp_path, 0, keep=(files[-1],)) == files[:-1]
    assert [p.exists() for p in files] == [False] * (len(files) - 1) + [True]


def test_pruning_touches_only_the_recorders_own_files(tmp_path):
    arm = tmp_path / 'arm'
    arm.mkdir()
    own = [arm / '20261213T213300.123Z_arm.mcap', arm / '20261213T213301.000Z_arm_1.mcap',
           arm / '20261213T213302.000Z_arm_all_0.mcap', arm / '20261213T213303.000Z_arm.mcap']
    # Foreign files: larger and older than every own file, so a size-driven prune of all
    # *.mcap would take them first.
    bag = tmp_path / 'run1'
    bag.mkdir()
    foreign = [bag / 'run1_0.mcap', arm / 'notes.mcap', arm / '20261213T213300.123Z_leg.mcap',
               arm / 'x20261213T213300.123Z_arm.mcap', tmp_path / 'top_level.mcap',
               tmp_path / 'arm.d' / '20261213T213300.123Z_arm.mcap']
    foreign[-1].parent.mkdir()
    for number, path in enumerate(foreign):
        path.write_bytes(b'f' * 100_000)
        os.utime(path, ns=(10**18 + number, 10**18 + number))
    for number, path in enumerate(own):
        path.write_bytes(b'o' * 1000)
        stamp = 2 * 10**18 + number * 10**9
        os.utime(path, ns=(stamp, stamp))
    deleted = prune_logs(tmp_path, 2500)
    assert deleted == own[:2]  # oldest first, until the own files fit
    assert [p.exists() for p in own] == [False, False, True, True]
    assert all(p.exists() and p.stat().st_size == 100_000 for p in foreign)
    assert prune_logs(tmp_path, 0, keep=(own[3],)) == [own[2]]
    assert all(p.exists() for p in foreign) and own[3].exists()


def test_empty_log_dir_is_refused(tmp_path):
    for empty in ('', '  '):
        with pytest.raises(ConfigError, match='log_dir is empty'):
            EventRecorder('arm', empty)


def test_unwritable_log_dir_disables_recording_without_raising(tmp_path):
    blocker = tmp_path / 'not_a_dir'
    blocker.write_text('a file where the log directory should be')
    rec = EventRecorder('arm', blocker / 'logs')
    assert rec.error is not None and not rec.enabled
    assert str(blocker) in rec.error
    rec.add('/arm/state', TYPE, _data(T0), T0, T0)
    rec.add_status(_status(DiagnosticStatus.OK, 'ok'), T0)
    rec.trigger(_violation(T0), T0)
    assert rec.poll(T0 + 10**10) == []
    assert rec.close() == []
    assert rec.buffered == (0, 0)


def test_disk_full_while_recording(tmp_path, monkeypatch):
    class FullDisk(BagWriter):
        budget = 30

        def add_message(self, *args, **kwargs):
            FullDisk.budget -= 1
            if FullDisk.budget < 0:
                raise OSError(errno.ENOSPC, 'No space left on device', str(self.temp_path))
            super().add_message(*args, **kwargs)

    monkeypatch.setattr(recorder_module, 'BagWriter', FullDisk)
    rec = EventRecorder('arm', tmp_path, pre_trigger_ns=100 * MS, post_trigger_ns=500 * MS)
    _run(rec, T0, T0 + 200 * MS)
    rec.trigger(_violation(T0 + 200 * MS), T0 + 200 * MS)
    assert rec.error is None
    _run(rec, T0 + 200 * MS, T0 + 1000 * MS)  # the disk fills up in the post window
    assert rec.error.startswith('No space left on device (')
    assert not rec.enabled and not rec.recording
    assert rec.finished_files == []
    (part,) = (tmp_path / 'arm').glob('*.mcap.part')  # left for recover()
    rec.trigger(_violation(T0 + 2000 * MS), T0 + 2000 * MS)
    assert rec.close() == []


def test_a_finish_cut_short_is_completed_by_close(tmp_path, monkeypatch):
    rec = EventRecorder('arm', tmp_path, pre_trigger_ns=100 * MS, post_trigger_ns=200 * MS)
    _run(rec, T0, T0 + 200 * MS)
    rec.trigger(_violation(T0 + 200 * MS), T0 + 200 * MS)
    _run(rec, T0 + 200 * MS, T0 + 300 * MS)
    assert rec.recording
    # Ctrl-C lands while poll() renames the finished file: close() must still complete it,
    # not leave a complete file behind as .part.
    real_replace = os.replace

    def interrupted(src, dst):
        raise KeyboardInterrupt

    monkeypatch.setattr(os, 'replace', interrupted)
    with pytest.raises(KeyboardInterrupt):
        rec.poll(T0 + 500 * MS)
    monkeypatch.setattr(os, 'replace', real_replace)
    (path,) = rec.close()
    assert path.exists() and list(path.parent.glob('*.part')) == []
    with open_bag(path) as bag:
        assert len(bag.metadata(EVENT_METADATA)) == 1
        assert len(bag.metadata(VIOLATION_METADATA)) == 1


def test_mode_all_records_everything_in_split_files(tmp_path):
    rec = EventRecorder('arm', tmp_path, mode='all', split_bytes=4000)
    times = _run(rec, T0, T0 + 2000 * MS)
    rec.add_status(_status(DiagnosticStatus.WARN, 'late'), T0 + 2000 * MS)
    rec.trigger(_violation(T0 + 1990 * MS), T0 + 2000 * MS)
    files = rec.close()
    assert len(files) > 2
    assert all(re.fullmatch(r'20261213T213300\.123Z_arm_all_\d+\.mcap', p.name) for p in files)
    with open_bag(tmp_path / 'arm') as bag:
        stamps = bag.stamps(['/arm/state'])['/arm/state']
        assert bag.metadata(VIOLATION_METADATA)[0][1]['kind'] == 'interval'
        assert '/mati_status' in bag.topics
    assert stamps.tolist() == [t - MS for t in times]


def test_close_finishes_open_file_and_is_idempotent(tmp_path):
    rec = EventRecorder('arm', tmp_path, post_trigger_ns=10**12)
    _run(rec, T0, T0 + 100 * MS)
    rec.trigger(_violation(T0 + 100 * MS), T0 + 100 * MS)
    rec.add('/arm/state', TYPE, _data(T0 + 150 * MS), T0 + 150 * MS, T0 + 150 * MS)
    (path,) = rec.close()
    assert rec.close() == [path]
    rec.add('/arm/state', TYPE, _data(T0), T0 + 200 * MS, T0)  # ignored after close
    with open_bag(path) as bag:
        assert [header_stamp_ns(m.data) for m in bag.messages()][-1] == T0 + 150 * MS


def test_mode_off_and_bad_settings(tmp_path):
    rec = EventRecorder('arm', tmp_path / 'off', mode='off')
    rec.add('/arm/state', TYPE, _data(T0), T0, T0)
    rec.trigger(_violation(T0), T0)
    assert rec.close() == [] and not (tmp_path / 'off').exists()
    with pytest.raises(ConfigError, match='record mode'):
        EventRecorder('arm', tmp_path, mode='sometimes')
    with pytest.raises(ConfigError, match='pre_trigger_ns'):
        EventRecorder('arm', tmp_path, pre_trigger_ns=-1)
    with pytest.raises(ConfigError, match='max_log_bytes'):
        EventRecorder('arm', tmp_path, max_log_bytes=0)
    with pytest.raises(ConfigError, match='loop name'):
        EventRecorder('..', tmp_path)
