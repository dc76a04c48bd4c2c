"""Start-up of the node through its console script: errors, paths, the log directory."""

import subprocess
import sys
import time
from pathlib import Path

import pytest

from ros_harness import Probe, loop_status, next_domain_id, node_env, stop_node, values

pytestmark = pytest.mark.ros

REPO = Path(__file__).resolve().parents[1]


def _script() -> list[str]:
    script = Path(sys.executable).with_name('mati_monitor')
    return [str(script)] if script.exists() else [sys.executable, '-m', 'mati_monitor.ros.node']


def _loops(path: Path, topic: str = '/t/x1') -> Path:
    path.write_text('loops:\n  - name: lp\n    mati: 0.2\n    channels:\n'
                    f'      - {{topic: {topic}, node: 0, type: std_msgs/msg/Header}}\n')
    return path


def _run(args, tmp_path, cwd=None, extra_env=None, timeout=60) -> subprocess.CompletedProcess:
    env = node_env(next_domain_id(), tmp_path / 'cache')
    env.update(extra_env or {})
    return subprocess.run([*_script(), *args], env=env, cwd=cwd, capture_output=True,
                          text=True, timeout=timeout)


@pytest.mark.parametrize('args, match', [
    (['-p', 'status_topic:=bad topic!'], "'bad topic!' is not a valid topic name"),
    (['-p', 'config:='], "parameter config has no value ('-p config:=')"),
    (['--params-file', '/nonexistent'], 'params file /nonexistent not found'),
    (['-p', 'status_topic:=bad', 'topic!'], 'unknown ROS argument(s)'),
])
def test_start_up_errors_are_one_line_and_exit_2(tmp_path, args, match):
    config = _loops(tmp_path / 'loops.yaml')
    done = _run(['--ros-args', '-p', f'config:={config}', '-p', 'record:=off', *args],
                tmp_path)
    out = done.stdout + done.stderr
    assert done.returncode == 2, out
    assert 'Traceback' not in out and 'RCLError' not in out, out
    lines = [line for line in out.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith('mati_monitor: error: '), out
    assert match in lines[0], out
    assert '.c:' not in lines[0]  # no rcl source location


def _first_status(proc, domain, topic='/t/x1', loop='lp', type_name='std_msgs/msg/Header',
                  timeout=40.0):
    probe = Probe(domain, {topic: type_name})
    try:
        probe.wait_subscribed(timeout=timeout)
        probe.publish(topic)
        _, msg = probe.wait_status(lambda m: loop_status(m, loop) is not None)
        return loop_status(msg, loop)
    finally:
        probe.close()


def test_relative_paths_in_a_params_file_are_relative_to_that_file(tmp_path):
    # The node starts in another directory: config and log_dir still come from next to the
    # params file (issue 12: the installed params.yaml failed from any other directory).
    here = tmp_path / 'share'
    here.mkdir()
    _loops(here / 'loops.yaml')
    (here / 'params.yaml').write_text(
        'mati_monitor:\n  ros__parameters:\n    config: loops.yaml\n'
        '    log_dir: evidence\n    record: events\n    status_period: 0.25\n')
    elsewhere = tmp_path / 'elsewhere'
    elsewhere.mkdir()
    domain = next_domain_id()
    proc = subprocess.Popen([*_script(), '--ros-args', '--params-file',
                             str(here / 'params.yaml')], cwd=elsewhere,
                            env=node_env(domain, tmp_path / 'cache'), stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    try:
        status = _first_status(proc, domain)
    finally:
        out = stop_node(proc)
    assert proc.returncode == 0, out
    assert values(status)['mati_s'] == '0.200000'
    assert (here / 'evidence' / 'lp').is_dir(), out
    assert not (elsewhere / 'evidence').exists() and not (elsewhere / 'loops.yaml').exists()


def test_shipped_params_file_works_from_another_directory(tmp_path):
    # config/params.yaml names loops_example2.yaml (next to it) and the certified model.
    domain = next_domain_id()
    proc = subprocess.Popen([*_script(), '--ros-args', '--params-file',
                             str(REPO / 'config' / 'params.yaml'), '-p', 'record:=off'],
                            cwd=tmp_path, env=node_env(domain, tmp_path / 'cache'),
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        status = _first_status(proc, domain, topic='/ncs/x1', loop='example2',
                               type_name='geometry_msgs/msg/PointStamped', timeout=120)
    finally:
        out = stop_node(proc)
    assert proc.returncode == 0, out
    kv = values(status)
    assert kv['protocol'] == 'TOD' and kv['protocol_checked'] == 'false'
    assert 'assumed, not observable' in out, out


def test_log_dir_follows_ros_home(tmp_path):
    ros_home = tmp_path / 'ros_home'
    domain = next_domain_id()
    env = node_env(domain, tmp_path / 'cache')
    env['ROS_HOME'] = str(ros_home)
    proc = subprocess.Popen([*_script(), '--ros-args', '-p',
                             f'config:={_loops(tmp_path / "loops.yaml")}', '-p',
                             'record:=events'], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    try:
        _first_status(proc, domain)
        deadline = time.time() + 5
        while not (ros_home / 'mati_monitor' / 'lp').is_dir() and time.time() < deadline:
            time.sleep(0.05)
    finally:
        out = stop_node(proc)
    assert proc.returncode == 0, out
    assert (ros_home / 'mati_monitor' / 'lp').is_dir(), out
