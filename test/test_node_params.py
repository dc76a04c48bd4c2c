"""Parameters of the mati_monitor node: checked at once, before certification."""

import json
import subprocess
import sys
import time

import pytest

from ros_harness import Probe, loop_status, next_domain_id, node_env, start_node, stop_node

pytestmark = pytest.mark.ros

TOPICS = {'/t/x1': 'std_msgs/msg/Header'}


def _config(tmp_path):
    path = tmp_path / 'loops.yaml'
    path.write_text('loops:\n  - name: lp\n    mati: 0.2\n    channels:\n'
                    '      - {topic: /t/x1, node: 0, type: std_msgs/msg/Header}\n')
    return path


@pytest.mark.parametrize('name, value, match', [
    ('status_period', '0', 'status_period must be > 0'),
    ('status_period', '-1.5', 'status_period must be > 0'),
    ('status_period', '.nan', 'status_period must be a finite number'),
    ('error_hold_s', '-1', 'error_hold_s must be >= 0'),
    ('pre_trigger_s', '-0.5', 'pre_trigger_s must be >= 0'),
    ('post_trigger_s', 'abc', "post_trigger_s must be a finite number, found 'abc'"),
    ('max_log_bytes', '0', 'max_log_bytes must be > 0'),
    ('max_log_bytes', '-1e9', 'max_log_bytes must be > 0'),
    ('split_bytes', '0', 'split_bytes must be > 0'),
    ('split_bytes', '0.5', 'split_bytes must be >= 1'),
    ('record', 'sometimes', "record must be 'events', 'all' or 'off', found 'sometimes'"),
    # Issue 21 item 8: beyond the range, one line (was an OverflowError traceback).
    ('post_trigger_s', '1e308', 'post_trigger_s must be between 0 and 3600, found 1e+308'),
    ('error_hold_s', '1e308', 'error_hold_s must be between 0 and 3600, found 1e+308'),
    ('status_period', '1e-9', 'status_period must be between 0.01 and 3600, found 1e-09'),
    ('max_log_bytes', '1e300', 'max_log_bytes must be between 1 and 4.61169e+18'),
    ('log_dir', "''", 'log_dir is empty'),
    ('config', "''", 'config is empty'),
])
def test_bad_parameter_exits_2_naming_it(tmp_path, name, value, match):
    params = {'record': 'off', name: value}
    if name == 'log_dir':
        params['record'] = 'events'
    config = params.pop('config') if name == 'config' else _config(tmp_path)
    proc = start_node(config, next_domain_id(), tmp_path / 'cache', **params)
    out, _ = proc.communicate(timeout=30)
    assert proc.returncode == 2, out
    assert match in out and 'Traceback' not in out, out
    assert len([line for line in out.splitlines() if 'error' in line.lower()]) == 1, out


def test_readme_defaults_and_integer_numbers_are_accepted(tmp_path):
    domain = next_domain_id()
    proc = start_node(_config(tmp_path), domain, tmp_path / 'cache', status_period=2,
                      error_hold_s=1, max_log_bytes='1e9', pre_trigger_s=1, post_trigger_s=0,
                      record='false', staus_period=3)
    probe = Probe(domain, TOPICS)
    try:
        probe.wait_subscribed()
        probe.publish('/t/x1')
        _, msg = probe.wait_status(lambda m: loop_status(m, 'lp') is not None)
    finally:
        probe.close()
    out = stop_node(proc)
    assert proc.returncode == 0, out
    warnings = [line for line in out.splitlines() if 'does not have' in line]
    assert len(warnings) == 1 and 'staus_period' in warnings[0], out


def _set_at_runtime(env, name, value) -> dict:
    """Set ``name`` through the node's real parameter service, from another process (the
    ``ros2 param set`` path); return the service's verdict and the value read back."""
    done = subprocess.run([sys.executable, '-c', _SET, name, json.dumps(value)], env=env,
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stdout + done.stderr
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_status_period_set_at_runtime_takes_effect(tmp_path):
    domain = next_domain_id()
    proc = start_node(_config(tmp_path), domain, tmp_path / 'cache', record='off',
                      status_period=5)
    probe = Probe(domain, TOPICS)
    try:
        probe.wait_subscribed()
        env = node_env(domain, tmp_path / 'cache')
        bad = _set_at_runtime(env, 'status_period', 'string')
        assert bad['successful'] is False and bad['value'] == 5, bad
        assert 'status_period must be a finite number' in bad['reason'], bad
        done = _set_at_runtime(env, 'status_period', 1)
        assert done['successful'] is True and done['value'] == 1, done
        start = time.time()
        time.sleep(2.2)
        with probe._lock:
            arrivals = [t for t, _ in probe.statuses if t > start]
        # An integer period of 1 s, counted from the change: 2 ticks in 2.2 s (not 0 at 5 s).
        assert 2 <= len(arrivals) <= 3, arrivals
    finally:
        probe.close()
    out = stop_node(proc)
    assert proc.returncode == 0, out


def test_split_bytes_is_read_only_and_refused_at_runtime(tmp_path):
    # `ros2 param set /mati_monitor split_bytes 1000` used to report success and change
    # nothing: the split size of the evidence files is fixed at start, like the other
    # recording parameters, so the change is refused and the value stays.
    domain = next_domain_id()
    proc = start_node(_config(tmp_path), domain, tmp_path / 'cache', record='all',
                      log_dir=tmp_path / 'evidence', split_bytes=5_000_000)
    probe = Probe(domain, TOPICS)
    try:
        probe.wait_subscribed()
        env = node_env(domain, tmp_path / 'cache')
        refused = _set_at_runtime(env, 'split_bytes', 1000)
        assert refused['successful'] is False, refused
        assert 'read-only' in refused['reason'] and 'split_bytes' in refused['reason'], refused
        assert refused['value'] == 5_000_000, refused
        # Refused by rclpy from the descriptor, which says why.
        assert refused['read_only'] is True and 'new file' in refused['description'], refused
        # status_period stays settable: the refusal is per parameter, not a blanket one.
        assert _set_at_runtime(env, 'status_period', 0.5)['successful'] is True
    finally:
        probe.close()
    out = stop_node(proc)
    assert proc.returncode == 0, out


_SET = """
import json
import sys
import rclpy
from rcl_interfaces.srv import DescribeParameters, GetParameters, SetParameters
from rclpy.parameter import Parameter, parameter_value_to_python
rclpy.init()
node = rclpy.create_node('setter')


def call(srv, name, request):
    client = node.create_client(srv, '/mati_monitor/' + name)
    assert client.wait_for_service(timeout_sec=20)
    future = client.call_async(request)
    rclpy.spin_until_future_complete(node, future, timeout_sec=20)
    return future.result()


name, value = sys.argv[1], json.loads(sys.argv[2])
result = call(SetParameters, 'set_parameters', SetParameters.Request(
    parameters=[Parameter(name, value=value).to_parameter_msg()])).results[0]
after = call(GetParameters, 'get_parameters', GetParameters.Request(names=[name])).values[0]
described = call(DescribeParameters, 'describe_parameters',
                 DescribeParameters.Request(names=[name])).descriptors[0]
print(json.dumps({'successful': result.successful, 'reason': result.reason,
                  'value': parameter_value_to_python(after), 'read_only': described.read_only,
                  'description': described.description}))
"""
