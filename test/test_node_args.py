"""The node's command line and paths, in-process (no node started)."""

import importlib
from pathlib import Path

import pytest

from mati_monitor.errors import ConfigError
from mati_monitor.ros._args import (
    check_arguments,
    one_line,
    param_source,
    resolve_path,
    ros_arguments,
)


def test_ros_arguments_only_inside_ros_args_sections():
    argv = ['mati_monitor', '-p', 'x:=1', '--ros-args', '-p', 'config:=a.yaml',
            '--params-file', 'p.yaml', '--', '-p', 'not:=ros', '--ros-args', '--param', 'y:=2']
    assert ros_arguments(argv) == [('-p', 'config:=a.yaml'), ('--params-file', 'p.yaml'),
                                   ('--param', 'y:=2')]


@pytest.mark.parametrize('args, match', [
    (['-p', 'config:='], "parameter config has no value ('-p config:=')"),
    (['-p', 'status_period:= '], 'parameter status_period has no value'),
    (['-p', 'config'], 'is not of the form name:=value'),
    (['-p'], 'is not of the form name:=value'),
    (['--params-file', '/nonexistent'], 'params file /nonexistent not found'),
    (['--params-file'], '--params-file needs a file'),
])
def test_check_arguments_refuses_in_one_line(args, match):
    with pytest.raises(ConfigError, match=match.replace('(', r'\(').replace(')', r'\)')):
        check_arguments(['mati_monitor', '--ros-args', *args])


def test_check_arguments_passes_an_explicit_empty_string():
    # -p config:='' is rcl's empty string: the parameter table then names it ("is empty").
    check_arguments(['mati_monitor', '--ros-args', '-p', "config:=''"])


def _params(path: Path, body: str, node: str = 'mati_monitor') -> Path:
    path.write_text(f'{node}:\n  ros__parameters:\n{body}')
    return path


def test_param_source_is_the_last_argument_that_set_it(tmp_path):
    first = _params(tmp_path / 'a.yaml', '    config: loops.yaml\n')
    other = _params(tmp_path / 'b.yaml', '    status_period: 2.0\n')
    wild = _params(tmp_path / 'c.yaml', '    config: w.yaml\n', node='/**')
    base = ['mati_monitor', '--ros-args']
    assert param_source([*base, '--params-file', str(first)], 'config') == first.resolve()
    # A file that does not set it changes nothing; a later -p rule wins over the file.
    assert param_source([*base, '--params-file', str(first), '--params-file', str(other)],
                        'config') == first.resolve()
    assert param_source([*base, '--params-file', str(first), '-p', 'config:=x.yaml'],
                        'config') is None
    assert param_source([*base, '-p', 'config:=x.yaml', '--params-file', str(wild)],
                        'config') == wild.resolve()
    assert param_source([*base, '--params-file', str(first)], 'log_dir') is None


def test_relative_path_from_a_params_file_resolves_next_to_it(tmp_path, monkeypatch):
    (tmp_path / 'conf').mkdir()
    (tmp_path / 'conf' / 'loops.yaml').write_text('loops: []\n')
    source = _params(tmp_path / 'conf' / 'params.yaml', '    config: loops.yaml\n')
    monkeypatch.chdir(tmp_path)  # another directory than the file's
    assert resolve_path('loops.yaml', source) == str(tmp_path / 'conf' / 'loops.yaml')
    # From -p: relative to the working directory.
    (tmp_path / 'here.yaml').write_text('loops: []\n')
    assert resolve_path('here.yaml', None) == str(tmp_path / 'here.yaml')
    assert resolve_path('/abs/loops.yaml', source) == '/abs/loops.yaml'
    # Not found anywhere: named relative to the file, for the not-found error.
    assert resolve_path('nope.yaml', source) == str(tmp_path / 'conf' / 'nope.yaml')


def test_shipped_defaults_resolve_against_the_package_share(tmp_path, monkeypatch):
    # An installed package: <prefix>/share/mati_monitor/config/... found through ament_index.
    prefix = tmp_path / 'install'
    index = prefix / 'share' / 'ament_index' / 'resource_index' / 'packages'
    index.mkdir(parents=True)
    (index / 'mati_monitor').write_text('')
    shipped = prefix / 'share' / 'mati_monitor' / 'config'
    shipped.mkdir(parents=True)
    (shipped / 'only_installed.yaml').write_text('loops: []\n')
    monkeypatch.setenv('AMENT_PREFIX_PATH', str(prefix))
    work = tmp_path / 'work'
    work.mkdir()
    monkeypatch.chdir(work)
    expected = str(shipped / 'only_installed.yaml')
    assert resolve_path('config/only_installed.yaml', None) == expected
    assert resolve_path('only_installed.yaml', None) == expected
    # The installed params.yaml form: relative to the file, which is in the share.
    assert resolve_path('only_installed.yaml', shipped / 'params.yaml') == expected


def test_log_dir_default_follows_ros_home(monkeypatch):
    import mati_monitor.ros._params as params

    monkeypatch.setenv('ROS_HOME', '/data/ros')
    assert params.default_log_dir() == '/data/ros/mati_monitor'
    monkeypatch.delenv('ROS_HOME')
    assert params.default_log_dir() == '~/.ros/mati_monitor'
    monkeypatch.setenv('ROS_HOME', '/data/ros')
    reloaded = importlib.reload(params)  # the declared default is read at start
    try:
        spec = next(spec for spec in reloaded.PARAMETERS if spec.name == 'log_dir')
        assert spec.default == '/data/ros/mati_monitor'
    finally:
        monkeypatch.delenv('ROS_HOME')
        importlib.reload(params)


def test_one_line_drops_rcl_source_locations():
    exc = RuntimeError("failed to initialize rcl: Couldn't parse params file: '--params-file "
                       "x'. Error: Error opening YAML file, at /project/src/parser.c:271, at "
                       '/project/src/rcl/arguments.c:415')
    assert one_line(exc) == ("failed to initialize rcl: Couldn't parse params file: "
                             "'--params-file x'. Error: Error opening YAML file")


def test_test_domain_ids_come_from_the_environment(monkeypatch):
    import ros_harness

    monkeypatch.setenv('MATI_TEST_DOMAIN_BASE', '40')
    monkeypatch.setenv('MATI_TEST_DOMAIN_COUNT', '5')
    assert ros_harness._domain_range() == (40, 5)
    monkeypatch.setenv('MATI_TEST_DOMAIN_BASE', '230')
    with pytest.raises(ValueError, match='within 0..232'):
        ros_harness._domain_range()
    # The ids handed out stay within this session's range, whatever it is.
    base, count = ros_harness._BASE, ros_harness._COUNT
    ids = [ros_harness.next_domain_id() for _ in range(2 * count)]
    assert all(base <= i < base + count for i in ids) and len(set(ids)) == count


def test_log_lines_and_status_show_the_same_numbers(tmp_path):
    # The case: the log printed 0.0693854, the status 0.06939. Now both 6 decimals.
    from mati_monitor.diagnostics import status_report
    from mati_monitor.eventlog import violation_line
    from mati_monitor.loops import load_loops
    from mati_monitor.monitor import ChannelSpec, LoopMonitor, MonitorSettings, Violation
    from mati_monitor.plan import plan_loop

    path = tmp_path / 'loops.yaml'
    path.write_text('loops:\n  - name: lp\n    mati: 0.0693854\n    channels:\n'
                    '      - {topic: /a, node: 0}\n')
    plan = plan_loop(load_loops(path)[0], use_cache=False)
    mon = LoopMonitor('lp', [ChannelSpec('/a', 0)], MonitorSettings(mati_ns=plan.mati_ns))
    t0 = 10**12
    events = ()
    for stamp in (t0, t0 + 10_000_000, t0 + 10_000_000 + 80_123_456):
        events += mon.observe(stamp, 0, stamp)
    violation = next(e for e in events if isinstance(e, Violation))
    kv = dict(status_report(mon.status(t0 + 90_123_456), plan).values)
    line = violation_line('lp', violation)
    assert f'interval {kv["last_interval_s"]} s > MATI {kv["mati_s"]} s' in line, (line, kv)
    assert kv['mati_s'] == '0.069385' and kv['last_interval_s'] == '0.080124'
