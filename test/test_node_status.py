"""The node's status content with real processes: persistence, lost messages, the numeric
companion topic, a wrong type replaced by a correct one, a publisher's Deadline QoS."""

import threading
import time

import pytest
from diagnostic_msgs.msg import DiagnosticStatus

from ros_harness import Probe, loop_status, next_domain_id, start_node, stop_node, values

pytestmark = pytest.mark.ros

TOPICS = {'/t/x1': 'std_msgs/msg/Header', '/t/x2': 'geometry_msgs/msg/PointStamped'}


def _fixed(tmp_path, with_types=True, mati=0.2):
    types = (', type: std_msgs/msg/Header', ', type: geometry_msgs/msg/PointStamped') \
        if with_types else ('', '')
    path = tmp_path / 'loops.yaml'
    path.write_text(f'loops:\n  - name: lp\n    mati: {mati}\n    channels:\n'
                    f'      - {{topic: /t/x1, node: 0{types[0]}}}\n'
                    f'      - {{topic: /t/x2, node: 1{types[1]}}}\n')
    return path


def _stop(proc, probe):
    probe.close()
    out = stop_node(proc)
    assert proc.returncode == 0, out
    assert 'Traceback' not in out, out
    return out


def _has(key, predicate=lambda value: True):
    def check(msg):
        status = loop_status(msg, 'lp')
        return status is not None and key in values(status) and \
            predicate(values(status)[key])
    return check


def test_persistence_error_and_observed_n_on_mati_status(tmp_path, config_dir):
    # Example 2 with {persistent: 2}: node 0 sends twice in a row, node 1 skips its turn.
    model = (config_dir / 'example2_rr.yaml').read_text().replace('protocol: RR',
                                                                  'protocol: {persistent: 2}')
    (tmp_path / 'example2_p2.yaml').write_text(model)
    path = tmp_path / 'loops.yaml'
    path.write_text('loops:\n  - name: lp\n    model: example2_p2.yaml\n    delta: 0.1\n'
                    '    channels:\n      - {topic: /t/x1, node: 0, type: std_msgs/msg/Header}\n'
                    '      - {topic: /t/x2, node: 1, type: geometry_msgs/msg/PointStamped}\n')
    domain = next_domain_id()
    proc = start_node(path, domain, tmp_path / 'cache', record='off', status_period=0.25)
    probe = Probe(domain, TOPICS)
    try:
        probe.wait_subscribed(timeout=120)
        for topic in ('/t/x1', '/t/x2', '/t/x1', '/t/x2', '/t/x1', '/t/x1', '/t/x1', '/t/x2',
                      '/t/x1', '/t/x2'):
            probe.publish(topic)
            time.sleep(0.01)
        # All of them seen (measuring starts at the first /t/x2: 9 transmissions).
        _, msg = probe.wait_status(_has('transmissions', lambda v: int(v) >= 9))
    finally:
        out = _stop(proc, probe)
    status = loop_status(msg, 'lp')
    kv = values(status)
    # x1 x1 x1 between two x2: node 1 skipped 3 transmissions; 1 + 3 = 4 observed.
    assert kv['observed_N'] == '4', kv
    assert kv['persistence_errors'] == '1' and int(kv['warnings']) >= 1
    assert kv['protocol'] == 'persistent' and kv['protocol_checked'] == 'true'
    assert kv['mati_observed_s'] not in ('n/a', kv['mati_s'])  # N = 4 has its own MATI
    assert float(kv['mati_observed_s']) < float(kv['mati_s'])
    assert 'persistence 2 broken' in out, out


def test_companion_topic_and_lost_messages(tmp_path):
    from std_msgs.msg import Float64MultiArray

    domain = next_domain_id()
    proc = start_node(_fixed(tmp_path), domain, tmp_path / 'cache', record='off',
                      status_period=0.1)
    probe = Probe(domain, TOPICS)
    got = []
    probe.node.create_subscription(Float64MultiArray, '/mati_status/lp/interval',
                                   lambda msg: got.append(msg), 10)
    try:
        probe.wait_subscribed()
        for i in range(8):
            probe.publish('/t/x1' if i % 2 == 0 else '/t/x2')
            time.sleep(0.02)
        _, msg = probe.wait_status(_has('transmissions', lambda v: int(v) >= 7))
        deadline = time.time() + 5
        while time.time() < deadline and not any(m.data[0] == m.data[0] for m in got):
            time.sleep(0.05)  # NaN != NaN: wait for an interval
    finally:
        _stop(proc, probe)
    kv = values(loop_status(msg, 'lp'))
    assert kv['/t/x1/lost_messages'] == '0' and kv['/t/x2/lost_messages'] == '0'
    assert 'no message-lost events' not in loop_status(msg, 'lp').message
    last = [m for m in got if m.data[0] == m.data[0]][-1]
    labels = last.layout.dim[0].label.split(',')
    assert labels[:4] == ['last_interval_s', 'mati_s', 'max_interval_s', 'level']
    numbers = dict(zip(labels, last.data, strict=True))
    assert numbers['mati_s'] == 0.2
    assert 0.01 < numbers['last_interval_s'] < 0.2
    assert numbers['level'] in (0.0, 1.0)  # OK (or WARN on a loaded machine)


def test_wrong_type_from_the_graph_is_replaced_by_a_correct_publisher(tmp_path):
    from std_msgs.msg import Float64

    domain = next_domain_id()
    proc = start_node(_fixed(tmp_path, with_types=False), domain, tmp_path / 'cache',
                      record='off', status_period=0.1)
    probe = Probe(domain, {'/t/x1': 'std_msgs/msg/Header'})
    stray = probe.node.create_publisher(Float64, '/t/x2', 10)
    good = None
    try:
        probe.wait_subscribed()
        probe.wait_status(lambda m: loop_status(m, 'lp') is not None
                          and 'without a header' in loop_status(m, 'lp').message, timeout=20)
        # A correct publisher appears (its own participant: DDS allows one type per topic
        # and participant); the stray one stays.
        good = Probe(domain, {'/t/x2': 'geometry_msgs/msg/PointStamped'})
        good.wait_subscribed()
        stop = threading.Event()

        def stream():
            i = 0
            while not stop.wait(0.02):
                if i % 2:
                    good.publish('/t/x2')
                else:
                    probe.publish('/t/x1')
                stray.publish(Float64())
                i += 1

        sender = threading.Thread(target=stream, daemon=True)
        sender.start()
        try:
            _, msg = probe.wait_status(_has('/t/x2/messages', lambda v: int(v) >= 3),
                                       timeout=20)
        finally:
            stop.set()
            sender.join()
    finally:
        if good is not None:
            good.close()
        out = _stop(proc, probe)
    status = loop_status(msg, 'lp')
    assert 'without a header' not in status.message
    assert values(status)['started'] == 'true'
    assert 'channel /t/x2 monitored as geometry_msgs/msg/PointStamped' in out, out


def test_publisher_deadline_longer_than_the_mati_is_warned_and_noted(tmp_path):
    from rclpy.duration import Duration
    from rclpy.qos import QoSProfile
    from std_msgs.msg import Header

    domain = next_domain_id()
    proc = start_node(_fixed(tmp_path), domain, tmp_path / 'cache', record='off',
                      status_period=0.1)
    probe = Probe(domain, {'/t/x2': 'geometry_msgs/msg/PointStamped'})
    slow = probe.node.create_publisher(Header, '/t/x1',
                                       QoSProfile(depth=10, deadline=Duration(seconds=0.5)))
    probe.publishers['/t/x1'] = (slow, Header)
    try:
        probe.wait_subscribed()
        _, msg = probe.wait_status(
            lambda m: loop_status(m, 'lp') is not None
            and 'offers deadline' in loop_status(m, 'lp').message, timeout=10)
    finally:
        out = _stop(proc, probe)
    message = loop_status(msg, 'lp').message
    assert 'a publisher of /t/x1 offers deadline 0.500000 s > MATI 0.200000 s' in message
    assert '/t/x2 offers' not in message
    assert 'a publisher of /t/x1 offers deadline 0.500000 s > MATI 0.200000 s' in out, out


def test_a_silence_after_the_first_message_is_an_error_while_the_loop_waits(tmp_path):
    # Issue 18 item 4, live: /t/x1 sends once and then nothing for 0.4 s (MATI 0.2 s) while
    # /t/x2 has not spoken yet; the node reports the silence (it does not wait for /t/x2).
    path = _fixed(tmp_path, mati=0.2)
    domain = next_domain_id()
    proc = start_node(path, domain, tmp_path / 'cache', record='off', status_period=0.05)
    probe = Probe(domain, TOPICS)
    try:
        probe.wait_subscribed()
        sent = probe.publish('/t/x1')
        arrival, msg = probe.wait_status(_has('violations', lambda v: int(v) >= 1), timeout=5)
        kv = values(loop_status(msg, 'lp'))
        assert loop_status(msg, 'lp').level == DiagnosticStatus.ERROR
        assert kv['started'] == 'false' and kv['transmissions'] == '1'
        assert 'silence' in loop_status(msg, 'lp').message
        # Not before the deadline (on the node's clock it can only come later).
        assert arrival * 1e9 - sent > 200_000_000
        probe.publish('/t/x2')
        probe.wait_status(_has('started', lambda v: v == 'true'), timeout=5)
    finally:
        out = _stop(proc, probe)
    assert 'MATI violated on loop lp: silence' in out, out
