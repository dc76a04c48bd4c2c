"""The mati_monitor node in its own process, driven by real rclpy publishers on loopback."""

import shutil
import signal
import threading
import time

import pytest

from ros_harness import Probe, loop_status, next_domain_id, start_node, stop_node, values

pytestmark = pytest.mark.ros

MATI = 0.2
TOPICS = {'/t/x1': 'std_msgs/msg/Header', '/t/x2': 'geometry_msgs/msg/PointStamped'}
LEVEL = {b'\x00': 'OK', b'\x01': 'WARN', b'\x02': 'ERROR', b'\x03': 'STALE'}


def _config(tmp_path, mati=MATI, with_types=True, extra=''):
    types = [', type: std_msgs/msg/Header', ', type: geometry_msgs/msg/PointStamped']
    if not with_types:
        types = ['', '']
    chan = [f'{{topic: /t/x1, node: 0{types[0]}}}', f'{{topic: /t/x2, node: 1{types[1]}}}']
    path = tmp_path / 'loops.yaml'
    path.write_text(f'loops:\n  - name: lp\n    mati: {mati}\n    warn_ratio: 0.8\n{extra}'
                    f'    channels:\n      - {chan[0]}\n      - {chan[1]}\n')
    return path


@pytest.fixture
def running(tmp_path):
    """Start node + probe; yield them; stop both (the node must exit 0 on SIGINT)."""
    started = []

    def start(config=None, status_reliable=True, **params):
        domain = next_domain_id()
        config = config or _config(tmp_path)
        params.setdefault('record', 'off')
        params.setdefault('status_period', 0.25)
        proc = start_node(config, domain, tmp_path / 'cache', **params)
        probe = Probe(domain, TOPICS, status_reliable=status_reliable)
        started.append((proc, probe))
        probe.wait_subscribed()
        return proc, probe

    yield start
    for proc, probe in started:
        probe.close()
        out = stop_node(proc)
        assert proc.returncode == 0, out


def _level(msg):
    status = loop_status(msg, 'lp')
    return None if status is None else LEVEL[status.level]


def _stream(probe, count, period, topics=('/t/x1', '/t/x2')):
    stamp = None
    for i in range(count):
        stamp = probe.publish(topics[i % len(topics)])
        time.sleep(period)
    return stamp


def _keep_streaming(probe, stop, period=0.1):
    topics = ('/t/x1', '/t/x2')
    i = 0
    while not stop.wait(period):
        probe.publish(topics[i % 2])
        i += 1


def test_regular_stream_is_ok(running):
    _, probe = running()
    _stream(probe, 20, 0.05)
    _, msg = probe.wait_status(lambda m: _level(m) == 'OK'
                               and int(values(loop_status(m, 'lp'))['transmissions']) >= 15)
    status = loop_status(msg, 'lp')
    kv = values(status)
    for key in ('mati_s', 'last_interval_s', 'max_interval_s', 'p99_interval_s',
                'transmissions', 'violations', 'warnings', 'since_last_s', 'worst_ratio',
                'delta', 'method', 'verified'):
        assert key in kv, key
    assert float(kv['mati_s']) == MATI
    assert kv['violations'] == '0' and kv['method'] == 'fixed'
    assert 0.03 < float(kv['max_interval_s']) < 0.8 * MATI
    assert kv['/t/x1/publishers'] == '1' and kv['/t/x2/publishers'] == '1'  # the probe's
    assert status.hardware_id == 'lp'


def test_warn_band_gives_warn(running):
    _, probe = running()
    _stream(probe, 6, 0.03)
    probe.publish('/t/x1')
    time.sleep(0.85 * MATI)  # inside [0.8, 1) MATI
    probe.publish('/t/x2')
    _stream(probe, 5, 0.03)  # no silence at the end while the status is read
    # A silence in the warn band is WARN already; the interval itself counts when x2 arrives.
    _, msg = probe.wait_status(lambda m: loop_status(m, 'lp') is not None
                               and int(values(loop_status(m, 'lp'))['warnings']) >= 1)
    kv = values(loop_status(msg, 'lp'))
    assert _level(msg) == 'WARN'
    assert kv['warnings'] == '1' and kv['violations'] == '0'
    assert 0.8 * MATI <= float(kv['max_interval_s']) < MATI


def test_silence_gives_error_at_the_deadline(running):
    _, probe = running()
    _stream(probe, 6, 0.03)
    last = probe.publish('/t/x1')
    arrival, msg = probe.wait_status(lambda m: _level(m) == 'ERROR', timeout=5)
    latency = arrival - (last / 1e9 + MATI)
    # Found by the node's watchdog, not by a next message (none is sent).
    assert 0.0 <= latency < 0.1, latency
    kv = values(loop_status(msg, 'lp'))
    assert kv['violations'] == '1'
    assert 'silence' in loop_status(msg, 'lp').message.lower()


def test_diagnostics_carries_the_status_best_effort_subscriber(running):
    _, probe = running(status_reliable=False)
    _stream(probe, 5, 0.03)
    _, msg = probe.wait_status(lambda m: loop_status(m, 'lp') is not None,
                               source='diagnostics')
    assert loop_status(msg, 'lp').name == 'mati_monitor: lp'
    probe.wait_status(lambda m: loop_status(m, 'lp') is not None)


def test_type_discovery(running, tmp_path):
    _, probe = running(config=_config(tmp_path, with_types=False))
    _stream(probe, 10, 0.03)
    _, msg = probe.wait_status(
        lambda m: _level(m) in ('OK', 'WARN')
        and int(values(loop_status(m, 'lp'))['/t/x2/messages']) > 0)
    assert 'waiting for the type' not in loop_status(msg, 'lp').message


def test_certified_mati_from_model(running, tmp_path, config_dir):
    shutil.copy(config_dir / 'example2_tod.yaml', tmp_path / 'example2_tod.yaml')
    path = tmp_path / 'cert_loops.yaml'
    path.write_text('loops:\n  - name: lp\n    model: example2_tod.yaml\n    delta: 0.1\n'
                    '    channels:\n      - {topic: /t/x1, node: 0, type: std_msgs/msg/Header}\n'
                    '      - {topic: /t/x2, node: 1, type: geometry_msgs/msg/PointStamped}\n')
    _, probe = running(config=path)
    _stream(probe, 4, 0.03)
    _, msg = probe.wait_status(lambda m: loop_status(m, 'lp') is not None)
    kv = values(loop_status(msg, 'lp'))
    # TOD's discrete certificate (0.5046 s, S-procedure) and the paper's (0.2817 s) are both
    # held; the stream's 30 ms intervals keep both, the status shows the larger.
    assert float(kv['mati_s']) == pytest.approx(0.5046, rel=5e-3)
    assert kv['verified'] == 'numeric' and kv['protocol'] == 'TOD'
    assert kv['method'] == 'discrete'
    assert kv['covered_by'].startswith('discrete h_min=') and 'paper tau=0.2817 s' in \
        kv['covered_by']


def test_sigterm_exits_cleanly(tmp_path):
    domain = next_domain_id()
    proc = start_node(_config(tmp_path), domain, tmp_path / 'cache', record='off')
    probe = Probe(domain, TOPICS)
    try:
        probe.wait_subscribed()
    finally:
        probe.close()
    out = stop_node(proc, sig=signal.SIGTERM)
    assert proc.returncode == 0, out
    assert 'Traceback' not in out


@pytest.mark.parametrize('content, match', [
    ('loops:\n  - name: lp\n    model: missing.yaml\n    channels:\n'
     '      - {topic: /a, node: 0}\n',
     'missing.yaml'),
    ('loops:\n  - name: lp\n    mati: 0.1\n    channels:\n'
     '      - {topic: /a, node: 0, type: nosuch_msgs/msg/Thing}\n', 'unknown message type'),
    ('loops:\n  - name: lp\n    mati: 0.1\n    channels:\n'
     '      - {topic: /a, node: 0, type: std_msgs/msg/Float64, stamp: header}\n',
     'without a header'),
    ('loops: [\n', 'YAML'),
])
def test_bad_config_exits_nonzero(tmp_path, content, match):
    path = tmp_path / 'bad.yaml'
    path.write_text(content)
    proc = start_node(path, next_domain_id(), tmp_path / 'cache', record='off')
    out, _ = proc.communicate(timeout=30)
    assert proc.returncode == 2, out
    assert match in out and 'Traceback' not in out
    error_lines = [line for line in out.splitlines() if 'error' in line.lower()]
    assert len(error_lines) == 1, out


def test_missing_config_file(tmp_path):
    proc = start_node(tmp_path / 'nope.yaml', next_domain_id(), tmp_path / 'cache')
    out, _ = proc.communicate(timeout=30)
    assert proc.returncode == 2 and 'Traceback' not in out and 'nope.yaml' in out


def test_use_sim_time_measures_silence_on_the_clock_topic(running):
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rosgraph_msgs.msg import Clock
    _, probe = running(use_sim_time='true')
    clock_pub = probe.node.create_publisher(
        Clock, '/clock', QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))

    def set_clock(ns):
        msg = Clock()
        msg.clock.sec, msg.clock.nanosec = divmod(ns, 1_000_000_000)
        clock_pub.publish(msg)

    sim = 1_000 * 1_000_000_000  # sim time 1000 s, far from wall time
    deadline = time.time() + 10
    while clock_pub.get_subscription_count() == 0 and time.time() < deadline:
        time.sleep(0.05)
    for i in range(6):
        set_clock(sim)
        probe.publish('/t/x1' if i % 2 else '/t/x2', stamp_ns=sim)
        sim += 50_000_000
        time.sleep(0.05)
    # Wall time runs on, sim time stands still: no silence on the sim clock.
    time.sleep(3 * MATI)
    _, msg = probe.wait_status(lambda m: _level(m) is not None, after=time.time())
    assert _level(msg) in ('OK', 'WARN'), loop_status(msg, 'lp').message
    assert values(loop_status(msg, 'lp'))['violations'] == '0'
    # Advance the sim clock past last stamp + MATI: ERROR from the watchdog.
    for _ in range(10):
        sim += 50_000_000
        set_clock(sim)
        time.sleep(0.02)
    _, msg = probe.wait_status(lambda m: _level(m) == 'ERROR', timeout=5)
    assert values(loop_status(msg, 'lp'))['violations'] == '1'


def _flood(probe, stop):
    # As fast as rclpy publishes: the node is busy in its callbacks when the signal comes.
    while not stop.is_set():
        try:
            probe.publish('/t/x1')
            probe.publish('/t/x2')
        except Exception:  # the probe is closing
            return


@pytest.mark.parametrize('run', range(3))
def test_repeated_sigint_under_load_exits_cleanly(tmp_path, run):
    domain = next_domain_id()
    proc = start_node(_config(tmp_path), domain, tmp_path / 'cache', record='events',
                      log_dir=tmp_path / 'logs', status_period=0.01)
    probe = Probe(domain, TOPICS)
    stop = threading.Event()
    flood = threading.Thread(target=_flood, args=(probe, stop), daemon=True)
    try:
        probe.wait_subscribed()
        flood.start()
        time.sleep(0.3 + 0.1 * run)
        for _ in range(3):
            proc.send_signal(signal.SIGINT)
            time.sleep(0.005 * run)
        out = stop_node(proc)
    finally:
        stop.set()
        flood.join(timeout=5)
        probe.close()
    assert proc.returncode == 0, out
    assert 'Traceback' not in out and 'RCLError' not in out, out


@pytest.mark.parametrize('delay', [0.6, 0.9, 1.2])  # start-up takes ~1.4 s
def test_sigint_during_certification_exits_cleanly(tmp_path, config_dir, delay):
    shutil.copy(config_dir / 'example2_tod.yaml', tmp_path / 'example2_tod.yaml')
    path = tmp_path / 'cert_loops.yaml'
    path.write_text('loops:\n  - name: lp\n    model: example2_tod.yaml\n    delta: 0.1\n'
                    '    channels:\n      - {topic: /t/x1, node: 0, type: std_msgs/msg/Header}\n'
                    '      - {topic: /t/x2, node: 1, type: std_msgs/msg/Header}\n')
    proc = start_node(path, next_domain_id(), tmp_path / 'cache', record='off',
                      use_certificate_cache='false')
    time.sleep(delay)
    proc.send_signal(signal.SIGINT)
    time.sleep(0.01)
    proc.send_signal(signal.SIGINT)
    out = stop_node(proc)
    assert proc.returncode == 0, out
    assert 'Traceback' not in out, out


def test_discovered_headerless_type_fails_only_that_channel(tmp_path):
    domain = next_domain_id()
    proc = start_node(_config(tmp_path, with_types=False), domain, tmp_path / 'cache',
                      record='off', status_period=0.1)
    # /t/x2 carries a type without a header although the loop stamps from the header.
    probe = Probe(domain, {'/t/x1': 'std_msgs/msg/Header', '/t/x2': 'std_msgs/msg/Float64'})
    try:
        stray, cls = probe.publishers['/t/x2']
        deadline = time.time() + 20
        while probe.publishers['/t/x1'][0].get_subscription_count() == 0:
            assert time.time() < deadline, 'the node did not subscribe to /t/x1'
            stray.publish(cls())
            time.sleep(0.05)
        for _ in range(10):
            stray.publish(cls())
            probe.publish('/t/x1')
            time.sleep(0.03)
        _, msg = probe.wait_status(
            lambda m: loop_status(m, 'lp') is not None
            and int(values(loop_status(m, 'lp'))['/t/x1/messages']) >= 5
            and 'channel /t/x2:' in loop_status(m, 'lp').message)
        status = loop_status(msg, 'lp')
        assert 'without a header' in status.message
        assert values(status)['/t/x2/messages'] == '0'
        assert stray.get_subscription_count() == 0
        assert 'no message yet' not in status.message  # the failed channel says why instead
        assert proc.poll() is None  # still monitoring
    finally:
        probe.close()
    out = stop_node(proc)
    assert proc.returncode == 0, out
    assert 'Traceback' not in out
    errors = [line for line in out.splitlines() if '[ERROR]' in line]
    assert len(errors) == 1 and '/t/x2' in errors[0], out


def test_silent_channel_warns_and_is_named_while_the_loop_is_measured(running):
    # The first message starts the loop (issue 18): its intervals count; until every
    # channel has delivered the loop is WARN and the status names the silent channel.
    _, probe = running()
    _stream(probe, 10, 0.03, topics=('/t/x1',))
    _, msg = probe.wait_status(lambda m: loop_status(m, 'lp') is not None
                               and int(values(loop_status(m, 'lp'))['/t/x1/messages']) >= 5)
    status = loop_status(msg, 'lp')
    assert _level(msg) in ('WARN', 'ERROR')    # ERROR once the stream's end is a silence
    assert 'waiting for a first message on /t/x2' in status.message
    # The probe publishes /t/x2, it just sends nothing.
    assert '(no publisher)' not in status.message
    kv = values(status)
    assert int(kv['transmissions']) >= 5 and kv['started'] == 'false'
    assert kv['last_interval_s'] != 'n/a'


def test_channel_without_publisher_is_named_so(running, tmp_path):
    config = tmp_path / 'three.yaml'
    config.write_text('loops:\n  - name: lp\n    mati: 0.2\n    channels:\n'
                      '      - {topic: /t/x1, node: 0, type: std_msgs/msg/Header}\n'
                      '      - {topic: /t/x2, node: 1, type: geometry_msgs/msg/PointStamped}\n'
                      '      - {topic: /t/none, node: 2, type: std_msgs/msg/Header}\n')
    _, probe = running(config)
    _stream(probe, 10, 0.03)
    _, msg = probe.wait_status(lambda m: loop_status(m, 'lp') is not None
                               and int(values(loop_status(m, 'lp'))['/t/x1/messages']) >= 5)
    status = loop_status(msg, 'lp')
    assert 'waiting for a first message on /t/none (no publisher)' in status.message
    assert values(status)['/t/none/publishers'] == '0'
    assert _level(msg) in ('WARN', 'ERROR')


def test_status_shows_the_length_of_an_ended_silence(running):
    _, probe = running()
    _stream(probe, 6, 0.03)
    probe.publish('/t/x1')
    time.sleep(0.35)                       # a silence of 0.35 s > MATI 0.2 s
    probe.publish('/t/x2')
    # Keep transmitting: a silence at the end would be a second violation by the time a
    # slow (loaded) machine delivers the status.
    stop = threading.Event()
    keep = threading.Thread(target=_keep_streaming, args=(probe, stop), daemon=True)
    keep.start()
    try:
        _, msg = probe.wait_status(
            lambda m: loop_status(m, 'lp') is not None
            and values(loop_status(m, 'lp'))['last_interval_s'] != 'n/a'
            and float(values(loop_status(m, 'lp'))['last_interval_s']) > MATI, timeout=5)
    finally:
        stop.set()
        keep.join()
    kv = values(loop_status(msg, 'lp'))
    assert 0.33 < float(kv['last_interval_s']) < 0.6
    assert kv['violations'] == '1'         # one gap, one violation


def test_relative_topics_are_named_as_resolved_in_the_namespace(tmp_path):
    config = tmp_path / 'relative.yaml'
    config.write_text('loops:\n  - name: lp\n    mati: 0.2\n    channels:\n'
                      '      - {topic: x1, node: 0, type: std_msgs/msg/Header}\n'
                      '      - {topic: ~/x2, node: 1, type: geometry_msgs/msg/PointStamped}\n')
    domain = next_domain_id()
    proc = start_node(config, domain, tmp_path / 'cache', ros_args=('-r', '__ns:=/robot'),
                      record='off', status_period=0.25)
    probe = Probe(domain, {'/robot/x1': 'std_msgs/msg/Header',
                           '/robot/mati_monitor/x2': 'geometry_msgs/msg/PointStamped'})
    try:
        probe.wait_subscribed()     # also: the node names them so in its status
        _stream(probe, 6, 0.03, topics=('/robot/x1', '/robot/mati_monitor/x2'))
        _, msg = probe.wait_status(
            lambda m: loop_status(m, 'lp') is not None
            # Measuring starts with the second message (both channels delivered).
            and int(values(loop_status(m, 'lp'))['transmissions']) >= 5)
    finally:
        probe.close()
        out = stop_node(proc)
    kv = values(loop_status(msg, 'lp'))
    assert kv['/robot/x1/messages'] == '3' and kv['/robot/mati_monitor/x2/messages'] == '3'
    assert proc.returncode == 0, out
    assert 'subscribed to /robot/x1' in out

