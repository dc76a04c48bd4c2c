"""The node's Foxglove WebSocket server, with the real node and a WebSocket client on loopback.

With ``foxglove_port`` set, a client speaking the Foxglove WebSocket protocol sees the status,
interval and events channels advertised with their ``ros2msg`` schemas, subscribes, and gets
CDR messages that decode with the ROS message classes; without it the node listens on no TCP
port at all (read from the process's own sockets in ``/proc``).
"""

import json
import os
import socket
import struct
import time
from pathlib import Path

import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.serialization import deserialize_message
from std_msgs.msg import Float64MultiArray

from mati_monitor.bag._msgdefs import definition_text
from ros_harness import Probe, next_domain_id, start_node, stop_node

pytestmark = pytest.mark.ros

TOPICS = {'/t/x1': 'std_msgs/msg/Header', '/t/x2': 'geometry_msgs/msg/PointStamped'}
# foxglove-sdk 0.30 names the protocol foxglove.sdk.v1 (the messages of foxglove.websocket.v1,
# which it refuses alone: HTTP 400); the client offers both, as the Foxglove app does.
SUBPROTOCOLS = ['foxglove.websocket.v1', 'foxglove.sdk.v1']
SUBPROTOCOL = 'foxglove.sdk.v1'
CHANNELS = {'/mati_status': 'diagnostic_msgs/msg/DiagnosticArray',
            '/mati_status/lp/interval': 'std_msgs/msg/Float64MultiArray',
            '/mati_status/lp/events': 'diagnostic_msgs/msg/DiagnosticStatus'}
CLASSES = {'/mati_status': DiagnosticArray, '/mati_status/lp/interval': Float64MultiArray,
           '/mati_status/lp/events': DiagnosticStatus}


def _config(tmp_path):
    path = tmp_path / 'loops.yaml'
    path.write_text('loops:\n  - name: lp\n    mati: 0.2\n    channels:\n'
                    '      - {topic: /t/x1, node: 0, type: std_msgs/msg/Header}\n'
                    '      - {topic: /t/x2, node: 1, type: geometry_msgs/msg/PointStamped}\n')
    return path


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(('127.0.0.1', 0))
        return probe.getsockname()[1]


def _listening_ports(pid: int) -> set[int]:
    """TCP ports in LISTEN state whose socket the process ``pid`` holds."""
    inodes = set()
    for fd in Path(f'/proc/{pid}/fd').iterdir():
        try:
            target = os.readlink(fd)
        except OSError:
            continue
        if target.startswith('socket:['):
            inodes.add(target[8:-1])
    ports = set()
    for table in ('tcp', 'tcp6'):
        lines = Path(f'/proc/{pid}/net/{table}').read_text().splitlines()[1:]
        for line in lines:
            fields = line.split()
            if fields[3] == '0A' and fields[9] in inodes:   # 0A: LISTEN
                ports.add(int(fields[1].rsplit(':', 1)[1], 16))
    return ports


def _connect(port: int, proc, timeout: float = 60.0):
    from websockets.sync.client import connect

    deadline = time.time() + timeout
    while True:
        assert proc.poll() is None, 'the node ended'
        try:
            return connect(f'ws://127.0.0.1:{port}', subprotocols=SUBPROTOCOLS,
                           open_timeout=5)
        except OSError:
            if time.time() > deadline:
                raise
            time.sleep(0.2)


def _advertised(ws, timeout: float = 20.0) -> dict[str, dict]:
    channels: dict[str, dict] = {}
    deadline = time.time() + timeout
    while not set(CHANNELS) <= set(channels):
        text = ws.recv(timeout=max(0.1, deadline - time.time()))
        if isinstance(text, str):
            message = json.loads(text)
            if message.get('op') == 'advertise':
                channels.update({item['topic']: item for item in message['channels']})
    return channels


def test_live_websocket_serves_status_interval_and_events(tmp_path):
    port = _free_port()
    domain = next_domain_id()
    proc = start_node(_config(tmp_path), domain, tmp_path / 'cache', record='off',
                      status_period=0.1, foxglove_port=port)
    probe = None
    received: dict[str, list] = {topic: [] for topic in CHANNELS}
    try:
        ws = _connect(port, proc)
        with ws:
            assert ws.subprotocol == SUBPROTOCOL
            channels = _advertised(ws)
            for topic, msg_type in CHANNELS.items():
                item = channels[topic]
                assert item['encoding'] == 'cdr' and item['schemaEncoding'] == 'ros2msg'
                assert item['schemaName'] == msg_type
                assert item['schema'] == definition_text(msg_type)
            subscription = {number: topic for number, topic in enumerate(CHANNELS, 1)}
            ws.send(json.dumps({'op': 'subscribe', 'subscriptions': [
                {'id': number, 'channelId': channels[topic]['id']}
                for number, topic in subscription.items()]}))
            probe = Probe(domain, TOPICS)
            probe.wait_subscribed()
            for number in range(8):   # transmissions 30 ms apart, then a silence
                probe.publish('/t/x1' if number % 2 == 0 else '/t/x2')
                time.sleep(0.03)
            deadline = time.time() + 30
            while time.time() < deadline and not (
                    received['/mati_status/lp/events'] and received['/mati_status']
                    and received['/mati_status/lp/interval']):
                try:
                    data = ws.recv(timeout=1)
                except TimeoutError:
                    continue
                if isinstance(data, bytes) and data[0] == 0x01:   # Message Data
                    number, _ = struct.unpack_from('<IQ', data, 1)
                    topic = subscription[number]
                    received[topic].append(deserialize_message(data[13:], CLASSES[topic]))
    finally:
        if probe is not None:
            probe.close()
        out = stop_node(proc)
    assert proc.returncode == 0, out
    assert f'Foxglove WebSocket server on ws://127.0.0.1:{port}' in out
    statuses = [msg.status[0] for msg in received['/mati_status']]
    assert statuses and all(s.name == 'mati_monitor: lp' for s in statuses)
    counts = [int({kv.key: kv.value for kv in s.values}['transmissions']) for s in statuses]
    assert max(counts) >= 1
    interval = received['/mati_status/lp/interval'][-1]
    assert interval.layout.dim[0].label.startswith('last_interval_s,mati_s,max_interval_s')
    assert interval.data[1] == 0.2
    event = received['/mati_status/lp/events'][0]
    facts = {kv.key: kv.value for kv in event.values}
    assert facts['event'] == 'violation' and facts['kind'] == 'silence'
    assert event.level == DiagnosticStatus.ERROR and event.hardware_id == 'lp'
    assert int(facts['interval_ns']) > 200_000_000


def test_without_foxglove_port_no_port_is_opened(tmp_path):
    idle_domain, served_domain = next_domain_id(), next_domain_id()
    idle = start_node(_config(tmp_path), idle_domain, tmp_path / 'cache', record='off',
                      status_period=0.1)
    port = _free_port()
    served = start_node(_config(tmp_path), served_domain, tmp_path / 'cache2', record='off',
                        foxglove_port=port)
    probe = Probe(idle_domain, TOPICS)
    try:
        # The node with the port listens on it (the check sees a listening server)...
        deadline = time.time() + 60
        while port not in _listening_ports(served.pid) and time.time() < deadline:
            assert served.poll() is None, stop_node(served)
            time.sleep(0.2)
        assert _listening_ports(served.pid) == {port}
        # ... the one without it, up and publishing its statuses, listens on none.
        probe.wait_status(lambda msg: True, timeout=60)
        assert idle.poll() is None
        assert _listening_ports(idle.pid) == set()
    finally:
        probe.close()
        out_idle, out_served = stop_node(idle), stop_node(served)
    assert idle.returncode == 0 and served.returncode == 0, (out_idle, out_served)
    assert 'Foxglove' not in out_idle


def test_port_in_use_is_one_line_exit_2(tmp_path):
    with socket.socket() as taken:
        taken.bind(('127.0.0.1', 0))
        taken.listen()
        port = taken.getsockname()[1]
        proc = start_node(_config(tmp_path), next_domain_id(), tmp_path / 'cache',
                          record='off', foxglove_port=port)
        out, _ = proc.communicate(timeout=60)
    assert proc.returncode == 2, out
    assert 'Traceback' not in out
    lines = [line for line in out.splitlines() if f'127.0.0.1:{port}' in line]
    assert len(lines) == 1 and 'cannot start' in lines[0], out
