"""End-to-end tests of the node's evidence recorder: the real node process, real publishers.

The node runs as its console script (``record: events`` or ``all``); an in-process probe
publishes messages built here, so the bytes the node wrote can be compared with
``serialize_message`` of what was sent. Files are read back with ``mcap`` +
``mcap_ros2`` and, independently, with ``rosbags``.
"""

import re
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

import pytest
import yaml

from ros_harness import Probe, loop_status, next_domain_id, start_node, stop_node, values

pytestmark = pytest.mark.ros

MATI = 0.2
LOOP = 'lp'
TOPICS = {'/t/x1': 'std_msgs/msg/Header', '/t/x2': 'geometry_msgs/msg/PointStamped'}
STATUS = '/mati_status'
NS = 1_000_000_000
MS = 1_000_000
PERIOD = 0.05  # seconds between the probe's messages
EVENT_NAME = re.compile(r'^(\d{8}T\d{6}\.\d{3}Z)_lp\.mcap$')
ALL_NAME = re.compile(r'^(\d{8}T\d{6}\.\d{3}Z)_lp_all_(\d+)\.mcap$')
LEVEL_ERROR = b'\x02'


def _config(tmp_path: Path) -> Path:
    # Some tests stamp messages 300 ms ahead of their send time (lead_ns) to make an interval
    # > MATI without a real silence; the default stamp tolerance (the MATI) would reject such
    # stamps as future ones, so the tolerance is widened here.
    path = tmp_path / 'loops.yaml'
    path.write_text(f'loops:\n  - name: {LOOP}\n    mati: {MATI}\n    warn_ratio: 0.8\n'
                    '    stamp_tolerance_s: 1.0\n'
                    '    channels:\n'
                    '      - {topic: /t/x1, node: 0, type: std_msgs/msg/Header}\n'
                    '      - {topic: /t/x2, node: 1, type: geometry_msgs/msg/PointStamped}\n')
    return path


def _header(msg):
    """The ``std_msgs/Header`` of a message (the message itself for a Header)."""
    return msg.header if hasattr(msg, 'header') else msg


@dataclass(frozen=True)
class Sent:
    """One message the probe published: its bytes and the wall clock around ``publish``."""

    topic: str
    data: bytes
    stamp_ns: int
    frame: str
    before_ns: int
    after_ns: int


class Sender:
    """Publishes stamped messages it builds itself and remembers their serialized bytes."""

    def __init__(self, probe: Probe) -> None:
        self.probe = probe
        self.sent: list[Sent] = []

    def send(self, topic: str, lead_ns: int = 0) -> Sent:
        from rclpy.serialization import serialize_message

        pub, cls = self.probe.publishers[topic]
        number = len(self.sent)
        msg = cls()
        header = _header(msg)
        # Seven characters: the CDR payloads (24 and 52 bytes) are whole multiples of 4. Fast
        # DDS pads other lengths with zero bytes up to a multiple of 4 on the wire (and the
        # node records what it received).
        header.frame_id = f'f{number:06d}'
        if hasattr(msg, 'point'):
            msg.point.x, msg.point.y, msg.point.z = float(number), -0.5, 1e-3 * number
        stamp = time.time_ns() + lead_ns
        header.stamp.sec, header.stamp.nanosec = divmod(stamp, NS)
        # Serialize once and publish those bytes: CDR alignment padding is not zeroed, so a
        # second serialization of the same message may differ in its padding bytes.
        data = bytes(serialize_message(msg))
        before = time.time_ns()
        pub.publish(data)
        after = time.time_ns()
        item = Sent(topic, data, stamp, header.frame_id, before, after)
        self.sent.append(item)
        return item

    def stream(self, seconds: float, lead_ns: int = 0, until=None) -> None:
        """Alternate the loop's topics every PERIOD for ``seconds`` (or until ``until()``)."""
        topics = list(TOPICS)
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.send(topics[len(self.sent) % len(topics)], lead_ns)
            if until is not None and until():
                return
            time.sleep(PERIOD)

    def by_frame(self) -> dict[str, Sent]:
        return {item.frame: item for item in self.sent}


@pytest.fixture
def session(tmp_path):
    """Start node + probe with recording parameters; stop both at the end."""
    started = []

    def start(log_dir: Path | None = None, probe_qos=None, **params):
        domain = next_domain_id()
        log_dir = log_dir or tmp_path / 'logs'
        params.setdefault('status_period', 0.25)
        params.setdefault('error_hold_s', 0.5)
        params.setdefault('record', 'events')
        proc = start_node(_config(tmp_path), domain, tmp_path / 'cache', log_dir=log_dir,
                          **params)
        probe = Probe(domain, TOPICS)
        started.append((proc, probe))
        for topic, qos in (probe_qos or {}).items():
            cls = probe.publishers[topic][1]
            probe.node.destroy_publisher(probe.publishers[topic][0])
            probe.publishers[topic] = (probe.node.create_publisher(cls, topic, qos), cls)
        probe.wait_subscribed()
        # Both sides must have matched before the first message counts: wait for the node's
        # first status (it is published at start and every status_period).
        probe.wait_status(lambda m: loop_status(m, LOOP) is not None, timeout=15)
        return proc, probe, Sender(probe), log_dir / LOOP

    yield start
    for proc, probe in started:
        probe.close()
        if proc.poll() is None:
            out = stop_node(proc)
            assert proc.returncode == 0, out


# ------------------------------------------------------------------------------ reading


@dataclass(frozen=True)
class Record:
    topic: str
    schema: str
    log_ns: int
    publish_ns: int
    data: bytes
    decoded: object


@dataclass(frozen=True)
class McapFile:
    profile: str
    schemas: dict      # name -> (encoding, text)
    channels: dict     # topic -> (message encoding, schema name, metadata)
    records: list      # Record, in file order
    metadata: list     # (name, dict)


def read_mcap(path: Path) -> McapFile:
    """Read a finished file with the normal ``mcap`` reader (summary, footer and all)."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    with open(path, 'rb') as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        profile = reader.get_header().profile
        summary = reader.get_summary()
        assert summary is not None, f'{path}: no summary'
        schemas = {s.name: (s.encoding, s.data.decode()) for s in summary.schemas.values()}
        channels = {c.topic: (c.message_encoding, summary.schemas[c.schema_id].name,
                              dict(c.metadata)) for c in summary.channels.values()}
        records = [Record(channel.topic, schema.name, message.log_time, message.publish_time,
                          bytes(message.data), decoded)
                   for schema, channel, message, decoded in reader.iter_decoded_messages(
                       log_time_order=False)]
        metadata = [(m.name, dict(m.metadata)) for m in reader.iter_metadata()]
    assert summary.statistics.message_count == len(records)
    return McapFile(profile, schemas, channels, records, metadata)


def read_rosbags(path: Path) -> list[tuple[str, str, int, bytes, object]]:
    """Read a file with ``rosbags`` (its own MCAP reader and CDR deserializer)."""
    from rosbags.highlevel import AnyReader

    out = []
    with AnyReader([path]) as reader:
        for conn, timestamp, raw in reader.messages():
            out.append((conn.topic, conn.msgtype, timestamp, bytes(raw),
                        reader.deserialize(raw, conn.msgtype)))
    return out


def finished_files(directory: Path, pattern=EVENT_NAME) -> list[Path]:
    if not directory.is_dir():
        return []
    return sorted(p for p in directory.iterdir() if pattern.match(p.name))


def part_files(directory: Path) -> list[Path]:
    return sorted(directory.glob('*.part')) if directory.is_dir() else []


def wait_for(predicate, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        result = predicate()
        if result:
            return result
        time.sleep(0.05)
    raise TimeoutError(what)


def check_round_trip(path: Path, sender: Sender, require_loop: bool = True) -> McapFile:
    """Check a file against what was sent: bytes, rosbag2 format, times, both readers.

    Returns the parsed file; every loop message in it must be one the probe sent, and there
    must be some unless ``require_loop`` is false (a split file may hold statuses only).
    """
    bag = read_mcap(path)
    sent = sender.by_frame()
    # rosbag2 format (NOTES.md section 3).
    assert bag.profile == 'ros2'
    for name, (encoding, text) in bag.schemas.items():
        assert encoding == 'ros2msg' and text.strip(), name
        assert re.fullmatch(r'[a-z_]+/msg/[A-Za-z0-9]+', name), name
    if 'std_msgs/msg/Header' in bag.schemas:  # (a split file may hold statuses only)
        assert 'builtin_interfaces/Time' in bag.schemas['std_msgs/msg/Header'][1]
    if 'geometry_msgs/msg/PointStamped' in bag.schemas:
        text = bag.schemas['geometry_msgs/msg/PointStamped'][1]
        assert 'MSG: std_msgs/Header' in text and 'MSG: geometry_msgs/Point' in text
        assert '=' * 80 in text
    for topic, (encoding, schema, metadata) in bag.channels.items():
        assert encoding == 'cdr', topic
        assert schema == (TOPICS.get(topic) or 'diagnostic_msgs/msg/DiagnosticArray'), topic
        profiles = yaml.safe_load(metadata['offered_qos_profiles'])
        assert isinstance(profiles, list) and profiles, topic
        for profile in profiles:
            assert profile['history'] in ('keep_last', 'keep_all', 'unknown')
            assert profile['reliability'] in ('reliable', 'best_effort')
            assert profile['durability'] in ('volatile', 'transient_local')
    loop_records = [r for r in bag.records if r.topic in TOPICS]
    assert loop_records or not require_loop, f'{path}: no loop messages'
    for record in loop_records:
        item = sent[_header(record.decoded).frame_id]
        # Byte-identical to what was published, and decoded to the same field values.
        assert record.data == item.data, item.frame
        assert record.topic == item.topic and record.schema == TOPICS[item.topic]
        stamp = _header(record.decoded).stamp
        assert stamp.sec * NS + stamp.nanosec == item.stamp_ns
        if item.topic == '/t/x2':
            number = int(item.frame.removeprefix('f'))
            assert record.decoded.point.x == float(number)
        # Publish time = source time (stamped inside publish); log time = receive time.
        assert item.before_ns - 5 * MS <= record.publish_ns <= item.after_ns + 5 * MS
        assert record.publish_ns <= record.log_ns + 5 * MS
        assert record.log_ns - item.after_ns < 2 * NS
    for topic in [*TOPICS, STATUS]:
        logs = [r.log_ns for r in bag.records if r.topic == topic]
        assert logs == sorted(logs), f'{topic}: log times not in receive order'
    # rosbags: an independent reader and deserializer sees the same messages.
    other = read_rosbags(path)
    assert len(other) == len(bag.records)
    by_log = sorted((r.topic, r.log_ns, r.data) for r in bag.records)
    assert sorted((topic, log, raw) for topic, _, log, raw, _ in other) == by_log
    for topic, msgtype, _, raw, msg in other:
        if topic in TOPICS:
            assert msgtype == TOPICS[topic]
            header = _header(msg)
            item = sent[header.frame_id]
            assert raw == item.data
            assert header.stamp.sec * NS + header.stamp.nanosec == item.stamp_ns
        else:
            assert msgtype == 'diagnostic_msgs/msg/DiagnosticArray'
            assert msg.status[0].name == f'mati_monitor: {LOOP}'
    return bag


def _utc_ns(text: str) -> int:
    when = datetime.strptime(text, '%Y%m%dT%H%M%S.%fZ').replace(tzinfo=UTC)
    return round(when.timestamp() * 1000) * MS


def _sent_index(sender: Sender, records) -> list[int]:
    order = {item.frame: index for index, item in enumerate(sender.sent)}
    return [order[_header(r.decoded).frame_id] for r in records]


# ------------------------------------------------------------------------------ tests


def test_event_file_around_violations(session):
    pre_s, post_s = 1.0, 1.5
    proc, probe, sender, directory = session(pre_trigger_s=pre_s, post_trigger_s=post_s)
    sender.stream(1.6)                         # regular, older than the pre-window at its start
    last_before_gap = sender.sent[-1]
    time.sleep(0.6)                            # silence > MATI: the watchdog's violation
    gap_end = time.time_ns()
    sender.stream(0.4)
    prev = sender.sent[-1]
    jump = sender.send('/t/x1' if prev.topic == '/t/x2' else '/t/x2', lead_ns=300 * MS)
    time.sleep(PERIOD)                         # keep the order across the two topics
    # An interval > MATI in the stamps (no silence): a second violation inside the window.
    sender.stream(8.0, lead_ns=300 * MS, until=lambda: finished_files(directory))
    sender.stream(0.6, lead_ns=300 * MS)       # messages after the window: not in the file
    files = finished_files(directory)
    assert len(files) == 1, files
    assert part_files(directory) == []
    path = files[0]
    assert path.parent == directory and path.parent.parent.name == 'logs'

    bag = check_round_trip(path, sender)
    violations = [data for name, data in bag.metadata if name == 'mati_violation']
    events = [data for name, data in bag.metadata if name == 'mati_event']
    assert len(violations) == 2 and len(events) == 1, bag.metadata
    silence, interval = violations
    assert silence['loop'] == LOOP and silence['kind'] == 'silence'
    assert float(silence['mati_s']) == MATI
    assert int(silence['prev_stamp_ns']) == last_before_gap.stamp_ns
    assert int(silence['stamp_ns']) == last_before_gap.stamp_ns + round(MATI * NS)
    assert silence['prev_channel'] == last_before_gap.topic and silence['channel'] == ''
    assert MATI < float(silence['interval_s']) < 0.6
    assert interval['loop'] == LOOP and interval['kind'] == 'interval'
    assert float(interval['mati_s']) == MATI
    assert int(interval['stamp_ns']) == jump.stamp_ns
    assert int(interval['prev_stamp_ns']) == prev.stamp_ns
    assert interval['channel'] == jump.topic and interval['prev_channel'] == prev.topic
    assert float(interval['interval_s']) == pytest.approx((jump.stamp_ns - prev.stamp_ns) / NS,
                                                          abs=1e-9)
    event = events[0]
    assert event['loop'] == LOOP and event['violations'] == '2'
    assert int(event['messages']) == len(bag.records)
    start_ns, end_ns = int(event['window_start_ns']), int(event['window_end_ns'])
    # The window opened at the silence and was extended by the interval violation.
    assert last_before_gap.stamp_ns + MATI * NS < start_ns < gap_end
    assert end_ns - start_ns > post_s * NS
    assert end_ns >= jump.before_ns + post_s * NS - 50 * MS
    # File name: the UTC time of the first violation (ms), in <log_dir>/<loop>/.
    named = _utc_ns(EVENT_NAME.match(path.name).group(1))
    assert abs(named - start_ns) < 2 * MS

    # The loop's messages form one unbroken run: the pre-window, the gap, the post-window.
    loop_records = [r for r in bag.records if r.topic in TOPICS]
    index = _sent_index(sender, loop_records)
    assert index == list(range(index[0], index[-1] + 1)), 'messages missing in the window'
    first, last = loop_records[0], loop_records[-1]
    assert start_ns - pre_s * NS - 700 * MS <= first.log_ns <= start_ns - pre_s * NS + 200 * MS
    assert index[0] > 0, 'the pre-window kept everything'
    assert end_ns - 300 * MS <= last.log_ns <= end_ns + 700 * MS
    assert index[-1] < len(sender.sent) - 1, 'messages after the window were recorded'
    assert sender.sent.index(last_before_gap) in index and sender.sent.index(jump) in index

    # The loop's /mati_status over the span: byte-identical to what subscribers got, ERROR
    # while the violations are held.
    statuses = [r for r in bag.records if r.topic == STATUS]
    assert len(statuses) >= (end_ns - start_ns) / NS / 0.25 / 2   # every 0.25 s and on changes
    assert statuses[0].log_ns <= start_ns + 300 * MS and statuses[-1].log_ns >= end_ns - 500 * MS
    # mcap_ros2 decodes the byte field as an int.
    assert any(r.decoded.status[0].level == LEVEL_ERROR[0] for r in statuses)
    assert any(r.decoded.status[0].level != LEVEL_ERROR[0] for r in statuses)
    # The node serializes its status twice (for the file, for the publisher) and CDR
    # alignment padding is not zeroed: compare content, not bytes.
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.serialization import deserialize_message
    received = [msg for _, msg in probe.statuses]
    assert all(deserialize_message(r.data, DiagnosticArray) in received for r in statuses)
    assert int(values(statuses[-1].decoded.status[0])['violations']) == 2
    print(f'event file {path.name}: {path.stat().st_size} bytes, '
          f'{len(loop_records)} loop messages, {len(statuses)} statuses')


def test_record_all_round_trip(session):
    proc, probe, sender, directory = session(record='all')
    sender.stream(1.0)
    last_before_gap = sender.sent[-1]
    time.sleep(0.45)                           # a violation: metadata in the open file
    sender.stream(1.0)
    last = sender.sent[-1]
    time.sleep(0.45)                           # a second one: the stream stopped
    out = stop_node(proc)
    assert proc.returncode == 0, out
    files = finished_files(directory, ALL_NAME)
    assert [ALL_NAME.match(p.name).group(2) for p in files] == ['0'], files
    assert part_files(directory) == []
    assert finished_files(directory) == []     # no event files in this mode
    bag = check_round_trip(files[0], sender)
    loop_records = [r for r in bag.records if r.topic in TOPICS]
    # Everything, from the first message to the last.
    assert _sent_index(sender, loop_records) == list(range(len(sender.sent)))
    violations = [data for name, data in bag.metadata if name == 'mati_violation']
    assert [v['kind'] for v in violations] == ['silence', 'silence']
    assert [int(v['prev_stamp_ns']) for v in violations] == [last_before_gap.stamp_ns,
                                                             last.stamp_ns]
    assert all(v['loop'] == LOOP and float(v['mati_s']) == MATI for v in violations)
    statuses = [r for r in bag.records if r.topic == STATUS]
    assert len(statuses) >= 5
    named = _utc_ns(ALL_NAME.match(files[0].name).group(1))
    assert abs(named - min(r.log_ns for r in bag.records)) < 2 * MS
    print(f'all-mode file {files[0].name}: {files[0].stat().st_size} bytes, '
          f'{len(loop_records)} loop messages, {len(statuses)} statuses')


def test_record_all_splits_at_split_bytes(session):
    proc, probe, sender, directory = session(record='all', split_bytes=2000)
    sender.stream(1.5)
    out = stop_node(proc)
    assert proc.returncode == 0, out
    files = finished_files(directory, ALL_NAME)
    assert len(files) >= 3 and part_files(directory) == [], files
    names = [ALL_NAME.match(p.name) for p in files]
    assert len({m.group(1) for m in names}) == 1   # one recording, numbered files
    assert sorted(int(m.group(2)) for m in names) == list(range(len(files)))
    files.sort(key=lambda p: int(ALL_NAME.match(p.name).group(2)))
    # Every message in exactly one file, in order, none lost at a split.
    records = [r for path in files for r in check_round_trip(path, sender, False).records
               if r.topic in TOPICS]
    assert _sent_index(sender, records) == list(range(len(sender.sent)))


def test_unfinished_files_of_an_earlier_run_are_reported_and_kept(session, tmp_path):
    log_dir = tmp_path / 'logs'
    (log_dir / LOOP).mkdir(parents=True)
    stale = log_dir / LOOP / '20261201T101010.000Z_lp.mcap.part'
    stale.write_bytes(b'\x89MCAP0\r\n')
    foreign = log_dir / LOOP / 'mine.mcap.part'      # not the recorder's: not named
    foreign.write_bytes(b'')
    proc, probe, sender, directory = session(log_dir=log_dir)
    out = stop_node(proc)
    assert proc.returncode == 0, out
    lines = [line for line in out.splitlines() if 'unfinished evidence file' in line]
    assert len(lines) == 1 and '1 unfinished' in lines[0], out
    assert f'mati recover {stale}' in lines[0] and 'mine.mcap.part' not in lines[0]
    assert stale.read_bytes() == b'\x89MCAP0\r\n' and foreign.exists()


def test_offered_qos_of_the_publishers_in_channel_metadata(session):
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    best_effort = QoSProfile(depth=7, reliability=ReliabilityPolicy.BEST_EFFORT,
                             durability=DurabilityPolicy.VOLATILE)
    proc, probe, sender, directory = session(record='all', probe_qos={'/t/x2': best_effort})
    sender.stream(0.6)
    stop_node(proc)
    assert proc.returncode == 0
    bag = read_mcap(finished_files(directory, ALL_NAME)[0])
    offered = {topic: [(p['reliability'], p['durability'], p['history'], p['depth'])
                       for p in yaml.safe_load(metadata['offered_qos_profiles'])]
               for topic, (_, _, metadata) in bag.channels.items()}
    # As ros2 bag record writes them: one entry per publisher; history and depth are not
    # part of DDS discovery.
    assert offered == {'/t/x1': [('reliable', 'volatile', 'unknown', 0)],
                       '/t/x2': [('best_effort', 'volatile', 'unknown', 0)],
                       STATUS: [('reliable', 'volatile', 'unknown', 0)]}
    deadline = yaml.safe_load(bag.channels['/t/x2'][2]['offered_qos_profiles'])[0]['deadline']
    assert deadline == {'sec': 9223372036, 'nsec': 854775807}  # infinite
    assert len(read_rosbags(finished_files(directory, ALL_NAME)[0])) == len(bag.records)


@pytest.mark.parametrize('sig', [signal.SIGTERM, signal.SIGINT, signal.SIGHUP])
def test_stop_in_a_post_window_finishes_the_file(session, sig):
    proc, probe, sender, directory = session(pre_trigger_s=0.5, post_trigger_s=20.0)
    sender.stream(0.6)
    time.sleep(0.4)
    sender.stream(0.6)
    wait_for(lambda: part_files(directory), 5, 'no event file was opened')
    sender.stream(0.3)                         # still streaming when the signal comes
    assert finished_files(directory) == []     # the window is still open
    out = stop_node(proc, sig=sig)
    assert proc.returncode == 0, out
    assert 'Traceback' not in out
    files = finished_files(directory)
    assert len(files) == 1 and part_files(directory) == [], out
    assert f'evidence written: {files[0]}' in out
    bag = check_round_trip(files[0], sender)
    events = [data for name, data in bag.metadata if name == 'mati_event']
    # One planned gap; a loaded machine may stall this process past the MATI once more,
    # and such a gap (it is in the stamps) is a violation too.
    stamps = [item.stamp_ns for item in sender.sent]
    gaps = sum(b - a > MATI * NS for a, b in zip(stamps, stamps[1:], strict=False))
    assert gaps >= 1 and len(events) == 1 and events[0]['violations'] == str(gaps)
    loop_records = [r for r in bag.records if r.topic in TOPICS]
    # Up to the messages just before the signal (the last one left 50 ms before it).
    assert _sent_index(sender, loop_records)[-1] >= len(sender.sent) - 3


def _recover(part: Path) -> subprocess.CompletedProcess:
    script = Path(sys.executable).with_name('mati')
    command = [str(script)] if script.exists() else [sys.executable, '-m', 'mati_monitor.cli']
    return subprocess.run([*command, 'recover', str(part)], capture_output=True, text=True,
                          timeout=60)


@pytest.mark.parametrize('mode', ['events', 'all'])
def test_sigkill_leaves_a_part_file_that_mati_recover_restores(session, mode):
    proc, probe, sender, directory = session(pre_trigger_s=0.5, post_trigger_s=20.0,
                                             record=mode)
    sender.stream(0.6)
    time.sleep(0.4)                            # a violation: opens the event file
    sender.stream(1.5)
    killed_ns = time.time_ns()
    proc.kill()                                # in the middle of the stream
    proc.communicate(timeout=15)
    # The writer flushes every 0.2 s: what arrived well before the kill is on disk.
    flushed = sum(item.after_ns < killed_ns - 800 * MS for item in sender.sent)
    assert proc.returncode == -signal.SIGKILL
    assert finished_files(directory, EVENT_NAME if mode == 'events' else ALL_NAME) == []
    parts = part_files(directory)
    assert len(parts) == 1, parts
    size = parts[0].stat().st_size
    from mcap.exceptions import McapError
    from mcap.reader import make_reader
    with open(parts[0], 'rb') as stream, pytest.raises(McapError):
        make_reader(stream).get_summary()    # no footer: the normal reader refuses it
    result = _recover(parts[0])
    assert result.returncode == 0, result.stderr
    match = re.search(r'recovered (\d+) message\(s\) into (\S+)', result.stdout)
    assert match, result.stdout
    saved, target = int(match.group(1)), Path(match.group(2))
    assert target == parts[0].with_name(parts[0].name.removesuffix('.part'))
    # The input keeps its bytes, renamed so that the node no longer lists it at start.
    kept = parts[0].with_name(parts[0].name + '.recovered')
    assert not parts[0].exists() and kept.stat().st_size == size
    bag = check_round_trip(target, sender)
    assert len(bag.records) == saved
    loop_records = [r for r in bag.records if r.topic in TOPICS]
    index = _sent_index(sender, loop_records)
    assert index == list(range(index[0], index[-1] + 1))
    assert index[-1] >= flushed - 1, (index[-1], flushed, len(sender.sent))
    if mode == 'all':
        assert index[0] == 0
    assert [name for name, _ in bag.metadata] == ['mati_violation']
    print(f'{mode}: .part {size} bytes, recovered {saved} messages '
          f'({len(loop_records)} of the loop)')


def test_unwritable_log_dir_disables_recording_only(session, tmp_path):
    blocker = tmp_path / 'not_a_dir'
    blocker.write_text('a regular file where the log directory should be\n')
    proc, probe, sender, _ = session(log_dir=blocker / 'logs')
    sender.stream(0.5)
    time.sleep(0.45)
    sender.stream(0.5)
    _, msg = probe.wait_status(
        lambda m: int(values(loop_status(m, LOOP))['violations']) >= 1, timeout=10)
    status = loop_status(msg, LOOP)
    assert status.level == LEVEL_ERROR
    assert 'recording disabled' in status.message and 'Not a directory' in status.message
    kv = values(status)
    assert int(kv['transmissions']) >= 8
    out = stop_node(proc)
    assert proc.returncode == 0, out
    errors = [line for line in out.splitlines() if 'ERROR' in line or 'Traceback' in line]
    assert len(errors) == 1 and 'recording disabled' in errors[0], out
    assert blocker.read_text().startswith('a regular file')


def test_log_dir_lost_while_running_disables_recording_once(session, tmp_path):
    proc, probe, sender, directory = session(pre_trigger_s=0.3, post_trigger_s=0.3)
    sender.stream(0.4)
    assert directory.is_dir() and not any(directory.iterdir())
    directory.rmdir()
    directory.write_text('the loop directory became a file\n')
    for _ in range(2):                         # two violations, one error in the log
        time.sleep(0.45)
        sender.stream(0.4)
    _, msg = probe.wait_status(
        lambda m: int(values(loop_status(m, LOOP))['violations']) >= 2
        and 'recording disabled' in loop_status(m, LOOP).message, timeout=10)
    sender.stream(0.3)
    out = stop_node(proc)
    assert proc.returncode == 0, out
    errors = [line for line in out.splitlines() if 'ERROR' in line or 'Traceback' in line]
    assert len(errors) == 1 and 'recording disabled' in errors[0], out


def test_disk_use_is_bounded(session, tmp_path):
    budget = 40_000  # about two event files of this length
    proc, probe, sender, directory = session(pre_trigger_s=0.3, post_trigger_s=0.3,
                                             max_log_bytes=budget)
    seen: dict[str, int] = {}
    for number in range(5):
        sender.stream(0.4)
        time.sleep(0.45)                       # violation number+1
        sender.stream(0.2)
        wait_for(lambda n=number: _note(directory, seen) > n, 5,
                 f'event file {number + 1} did not appear')
        # Pruned right after the rename of the new file.
        wait_for(lambda: _total(directory) <= budget, 3, f'{_total(directory)} > {budget} bytes')
    files = finished_files(directory)
    sizes = sorted(seen.values())
    assert len(seen) == 5 and len(files) < 5, (seen, files)
    # The newest survive, the oldest went first.
    assert [p.name for p in files] == sorted(seen)[-len(files):]
    total = _total(directory)
    assert total <= budget
    print(f'event files of {sizes[0]}..{sizes[-1]} bytes; {len(files)} of 5 kept, '
          f'{total} bytes <= {budget}')


def _total(directory: Path) -> int:
    total = 0
    for path in finished_files(directory):
        try:
            total += path.stat().st_size
        except FileNotFoundError:
            pass  # pruned meanwhile
    return total


def _note(directory: Path, seen: dict) -> int:
    """Remember the size of every finished event file seen; return how many were seen."""
    for path in finished_files(directory):
        if path.name not in seen:
            seen[path.name] = path.stat().st_size
    return len(seen)
