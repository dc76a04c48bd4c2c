"""Tests of the loop configuration loader and of monitor_for."""

import textwrap
from dataclasses import replace
from pathlib import Path

import pytest

from mati_monitor.certify import make_protocol
from mati_monitor.errors import ConfigError, MatiError
from mati_monitor.loops import (
    ChannelConfig,
    LoopConfig,
    decimal_ns,
    is_valid_msg_type,
    is_valid_topic_name,
    load_loops,
    resolve_topics,
    root_topic_name,
)
from mati_monitor.monitor import Level, OrderError
from mati_monitor.plan import LoopPlan, monitor_for, rr_order_for
from mati_monitor.units import NS_PER_S

REPO = Path(__file__).resolve().parent.parent

EXAMPLE = """\
loops:
  - name: example2
    model: example2_tod.yaml        # model file, path relative to this config file
    delta: 0.1
    mati: null
    warn_ratio: 0.8
    channels:
      - {topic: /plant/x1, type: std_msgs/msg/Header, node: 0, stamp: header}
      - {topic: /plant/x2, node: 1}
"""


def _write(tmp_path: Path, text: str, name: str = 'loops.yaml') -> Path:
    path = tmp_path / name
    path.write_text(textwrap.dedent(text), encoding='utf-8')
    return path


@pytest.fixture
def cfg_dir(tmp_path):
    (tmp_path / 'example2_tod.yaml').write_text(
        (REPO / 'config' / 'example2_tod.yaml').read_text(encoding='utf-8'), encoding='utf-8')
    return tmp_path


def test_example_loads_with_defaults(cfg_dir, tmp_path, monkeypatch):
    path = _write(cfg_dir, EXAMPLE)
    monkeypatch.chdir(tmp_path.parent)       # model paths follow the file, not the cwd
    (loop,) = load_loops(path)
    assert loop == LoopConfig(
        name='example2', model_path=cfg_dir / 'example2_tod.yaml', delta=0.1, mati_ns=None,
        warn_ratio=0.8,
        channels=(ChannelConfig('/plant/x1', 'std_msgs/msg/Header', 0, 'header'),
                  ChannelConfig('/plant/x2', None, 1, 'header')),
        reorder_window_ns=2_000_000)
    assert loop.model_path.is_file()
    assert loop.nodes == (0, 1)


def test_fixed_mati_without_model_and_all_options(tmp_path):
    path = _write(tmp_path, """\
        loops:
          - name: fixed.loop-1
            mati: 0.25
            warn_ratio: 1
            reorder_window: 0.005
            channels:
              - {topic: relative/name, node: 2, stamp: receive}
              - {topic: '~/private', node: 0, type: sensor_msgs/msg/JointState, stamp: receive}
          - name: second
            mati: 1
            channels: [{topic: /relative/name, node: 0}]
        """)
    first, second = load_loops(str(path))
    assert first.model_path is None and first.delta is None
    assert first.mati_s == 0.25 and first.warn_ratio == 1.0
    assert first.reorder_window_s == 0.005 and first.stamp == 'receive'
    assert first.mati_ns == 250_000_000 and first.reorder_window_ns == 5_000_000
    assert first.channels[0] == ChannelConfig('relative/name', None, 2, 'receive')
    assert first.nodes == (0, 2)
    assert second.mati_s == 1.0 and second.warn_ratio == 0.8


@pytest.mark.parametrize('name', ['/a', 'a', '~', '~/x', '/plant/x1', 'a_b/c9', '/_hidden',
                                  '/' + 'a' * 200])
def test_valid_topic_names(name):
    assert is_valid_topic_name(name)


@pytest.mark.parametrize('name', ['', '/', '1abc', '/a//b', '/a/', '/a/1b', 'a b', '~a', '/~/a',
                                  '/a{b}', '{node}/a', 'a-b', '/a.b', 'ä', '/' + 'a' * 300, 5,
                                  None])
def test_invalid_topic_names(name):
    assert not is_valid_topic_name(name)


@pytest.mark.parametrize('name,valid', [
    ('std_msgs/msg/Header', True), ('sensor_msgs/msg/JointState', True),
    ('my_pkg2/msg/Foo2', True), ('std_msgs/Header', False), ('std_msgs/srv/Empty', False),
    ('Std_msgs/msg/Header', False), ('std_msgs/msg/header', False), ('std_msgs/msg/', False),
    ('/std_msgs/msg/Header', False), ('std_msgs/msg/Header/x', False)])
def test_msg_types(name, valid):
    assert is_valid_msg_type(name) is valid


def _loop(body: str) -> str:
    """A config with one loop 'L' whose body (indented by 4) is given."""
    return 'loops:\n  - name: L\n' + textwrap.indent(textwrap.dedent(body), '    ')


CHANNELS = 'channels: [{topic: /a, node: 0}]\n'

BAD = [
    # (id, text, expected part of the message after "<file>: ")
    ('empty', '', 'empty file'),
    ('not-mapping', '- 1\n', 'expected a mapping, found list'),
    ('top-unknown', 'loops: []\nextra: 1\n', 'unknown key(s) extra'),
    ('no-loops', '{}\n', 'loops is missing'),
    ('loops-empty', 'loops: []\n', 'loops must be a non-empty list'),
    ('loop-unknown', _loop('mati: 0.1\nmatti: 2\n' + CHANNELS),
     "loop 'L': unknown key(s) matti"),
    ('no-name', 'loops:\n  - {mati: 0.1, channels: [{topic: /a, node: 0}]}\n',
     'loops[0]: name is missing'),
    ('bad-name', 'loops:\n  - {name: a b, mati: 0.1, channels: [{topic: /a, node: 0}]}\n',
     "loop 'a b': name must be"),
    ('dup-loop', _loop('mati: 0.1\n' + CHANNELS) + '  - name: L\n    mati: 0.2\n    '
     + CHANNELS, "loop 'L': name is used by two loops"),
    ('neither', _loop(CHANNELS), "loop 'L': neither model nor mati"),
    ('mati-zero', _loop('mati: 0\n' + CHANNELS), "loop 'L': mati must be > 0"),
    ('mati-negative', _loop('mati: -0.1\n' + CHANNELS), "loop 'L': mati must be > 0"),
    ('mati-string', _loop("mati: '0.1'\n" + CHANNELS), "loop 'L': mati must be a number"),
    ('mati-inf', _loop('mati: .inf\n' + CHANNELS), "loop 'L': mati must be a number"),
    ('model-missing', _loop('model: nowhere.yaml\n' + CHANNELS),
     "loop 'L': model file not found: "),
    ('delta-no-model', _loop('mati: 0.1\ndelta: 0.1\n' + CHANNELS),
     "loop 'L': delta selects a certificate of the model, but no model"),
    ('warn-zero', _loop('mati: 0.1\nwarn_ratio: 0\n' + CHANNELS),
     "loop 'L': warn_ratio must be in (0, 1]"),
    ('warn-big', _loop('mati: 0.1\nwarn_ratio: 1.5\n' + CHANNELS),
     "loop 'L': warn_ratio must be in (0, 1]"),
    ('warn-bool', _loop('mati: 0.1\nwarn_ratio: true\n' + CHANNELS),
     "loop 'L': warn_ratio must be a number"),
    ('window-negative', _loop('mati: 0.1\nreorder_window: -1\n' + CHANNELS),
     "loop 'L': reorder_window must be >= 0"),
    ('no-channels', _loop('mati: 0.1\n'), "loop 'L': channels is missing"),
    ('channels-empty', _loop('mati: 0.1\nchannels: []\n'),
     "loop 'L': channels must be a non-empty list"),
    ('channel-unknown', _loop('mati: 0.1\nchannels: [{topic: /a, node: 0, qos: x}]\n'),
     "loop 'L': channels[0]: unknown key(s) qos"),
    ('channel-not-map', _loop('mati: 0.1\nchannels: [/a]\n'),
     "loop 'L': channels[0]: expected a mapping, found str"),
    ('no-topic', _loop('mati: 0.1\nchannels: [{node: 0}]\n'),
     "loop 'L': channels[0]: topic is missing"),
    ('bad-topic', _loop('mati: 0.1\nchannels: [{topic: /a, node: 0}, {topic: /x//y, node: 1}]\n'),
     "loop 'L': channels[1].topic: '/x//y' is not a valid ROS topic name"),
    ('topic-number', _loop('mati: 0.1\nchannels: [{topic: 5, node: 0}]\n'),
     "loop 'L': channels[0].topic: 5 is not a valid ROS topic name"),
    ('bad-type', _loop('mati: 0.1\nchannels: [{topic: /a, node: 0, type: std_msgs/Header}]\n'),
     "loop 'L': channels[0].type: 'std_msgs/Header' is not of the form pkg/msg/Type"),
    ('no-node', _loop('mati: 0.1\nchannels: [{topic: /a}]\n'),
     "loop 'L': channels[0]: node is missing"),
    ('node-negative', _loop('mati: 0.1\nchannels: [{topic: /a, node: -1}]\n'),
     "loop 'L': channels[0].node must be an integer >= 0"),
    ('node-bool', _loop('mati: 0.1\nchannels: [{topic: /a, node: true}]\n'),
     "loop 'L': channels[0].node must be an integer >= 0"),
    ('bad-stamp', _loop('mati: 0.1\nchannels: [{topic: /a, node: 0, stamp: source}]\n'),
     "loop 'L': channels[0].stamp must be header or receive, found 'source'"),
    ('dup-topic', _loop('mati: 0.1\nchannels: [{topic: /a, node: 0}, {topic: /a, node: 1}]\n'),
     "loop 'L': channels[1].topic: '/a' is listed twice"),
]


@pytest.mark.parametrize('text,expected', [b[1:] for b in BAD], ids=[b[0] for b in BAD])
def test_config_errors_are_one_line_and_name_file_loop_field(tmp_path, text, expected):
    path = _write(tmp_path, text)
    with pytest.raises(ConfigError) as info:
        load_loops(path)
    message = str(info.value)
    assert '\n' not in message
    assert message.startswith(f'{path}: ')
    assert expected in message, message
    assert isinstance(info.value, (MatiError, ValueError))


def test_missing_file(tmp_path):
    with pytest.raises(ConfigError, match=r'^loop config file not found: .*nope\.yaml$'):
        load_loops(tmp_path / 'nope.yaml')


def test_directory_instead_of_file(tmp_path):
    with pytest.raises(ConfigError, match='cannot read loop config file'):
        load_loops(tmp_path)


def test_yaml_syntax_error_gives_its_line(tmp_path):
    path = _write(tmp_path, 'loops:\n  - name: L\n    mati: [0.1\n    channels: x\n')
    with pytest.raises(ConfigError) as info:
        load_loops(path)
    message = str(info.value)
    assert message.startswith(f'{path}: YAML syntax error at line ')
    assert '\n' not in message
    assert 'line 4' in message


def test_unsafe_tag_is_refused(tmp_path):
    marker = tmp_path / 'pwned'
    path = _write(tmp_path, f'loops: !!python/object/apply:os.system ["touch {marker}"]\n')
    with pytest.raises(ConfigError, match=r'unsafe or unknown YAML tag at line 1.*python/object'):
        load_loops(path)
    assert not marker.exists()


def test_duplicate_channel_key_is_refused(tmp_path):
    path = _write(tmp_path, """\
        loops:
          - name: lp
            mati: 0.2
            channels:
              - {topic: /a, node: 0, topic: /b}
        """)
    with pytest.raises(ConfigError, match=r"duplicate key 'topic' at line 5"):
        load_loops(path)


def _monitor(loop, protocol=None, **kwargs):
    """The monitor of a configured-MATI loop (100 ms) under ``protocol`` (a name or None)."""
    proto = None
    if protocol == 'custom':
        proto = make_protocol({'lambda': 0.5, 'M_W': 1.0, 'alpha_W': 1.0}, len(loop.nodes))
    elif protocol is not None:
        proto = make_protocol(protocol, len(loop.nodes))
    plan = replace(LoopPlan.fixed(loop, 100_000_000), protocol=proto,
                   rr_order=rr_order_for(loop, proto))
    return monitor_for(plan, **kwargs)


def test_monitor_for_round_robin_checks_sorted_nodes(tmp_path):
    path = _write(tmp_path, """\
        loops:
          - name: rr
            mati: 0.1
            warn_ratio: 0.5
            reorder_window: 0.002
            channels:
              - {topic: /n2, node: 2}
              - {topic: /n0, node: 0}
              - {topic: /n1, node: 1}
        """)
    (loop,) = load_loops(path)
    mon = _monitor(loop, 'round_robin', error_hold_ns=5)
    assert mon.settings.rr_order == (0, 1, 2)
    assert mon.settings.warn_ratio == 0.5 and mon.settings.error_hold_ns == 5
    assert mon.settings.reorder_window_ns == 2_000_000
    assert [c.name for c in mon.channels] == ['/n2', '/n0', '/n1']
    assert [c.node for c in mon.channels] == [2, 0, 1]
    events = []
    # node order 0 1 2 0 2: the last one is out of turn (1 was due)
    for i, index in enumerate([1, 2, 0, 1, 0]):
        stamp = NS_PER_S + i * 10_000_000
        events += mon.observe(stamp, index, stamp)
    events += mon.flush()
    errors = [e for e in events if isinstance(e, OrderError)]
    assert [(e.node, e.expected_node, e.channel) for e in errors] == [(2, 1, '/n2')]
    # WARN while the order error is latched (error_hold_ns = 5), OK after.
    late = NS_PER_S + 40_000_000
    assert mon.status(late).level is Level.WARN
    assert mon.status(late + 5).level is Level.OK


def test_root_topic_names():
    assert root_topic_name('/a/b') == '/a/b'
    assert root_topic_name('a/b') == '/a/b'
    assert root_topic_name('~/x') == '/mati_monitor/x'
    assert root_topic_name('~') == '/mati_monitor'


def test_resolve_topics_keeps_the_rest_and_refuses_a_topic_named_twice(tmp_path):
    path = _write(tmp_path, 'loops:\n  - name: lp\n    mati: 0.1\n    channels:\n'
                            '      - {topic: x, node: 0, type: std_msgs/msg/Header, '
                            'stamp: receive}\n'
                            '      - {topic: ~/y, node: 1, stamp: receive}\n')
    (loop,) = load_loops(path)
    resolved = resolve_topics(loop, lambda name: '/robot/' + name.lstrip('~/'))
    assert [c.topic for c in resolved.channels] == ['/robot/x', '/robot/y']
    assert [(c.msg_type, c.node, c.stamp) for c in resolved.channels] == \
        [(c.msg_type, c.node, c.stamp) for c in loop.channels]
    assert resolved.name == loop.name and resolved.mati_s == loop.mati_s
    with pytest.raises(ConfigError, match=r"loop lp: channels 'x' and '~/y' are both the "
                                          r'topic /same'):
        resolve_topics(loop, lambda name: '/same')


def test_rr_order_sets_the_turn_and_is_validated(tmp_path):
    text = ('loops:\n  - name: rr\n    mati: 0.1\n    rr_order: {order}\n    channels:\n'
            '      - {{topic: /a, node: 0}}\n      - {{topic: /b, node: 1}}\n'
            '      - {{topic: /c, node: 2}}\n')
    (loop,) = load_loops(_write(tmp_path, text.format(order='[2, 0, 1]')))
    assert loop.rr_order == (2, 0, 1)
    for protocol in ('RR', None, 'custom'):    # explicit: checked without a model too
        mon = _monitor(loop, protocol)
        assert mon.settings.rr_order == (2, 0, 1)
        events = []
        for i, index in enumerate([2, 0, 1, 2, 0, 1, 0]):   # the last: 2 was due
            stamp = NS_PER_S + i * 1_000_000
            events += mon.observe(stamp, index, stamp)
        events += mon.flush()  # a transmission's order is checked when it is closed
        assert [(e.node, e.expected_node) for e in events if isinstance(e, OrderError)] \
            == [(0, 2)]
    with pytest.raises(ConfigError, match='rr_order is given, but the protocol of its model '
                                          'is TOD'):
        _monitor(loop, 'TOD')
    for bad in ('[0, 1]', '[0, 1, 1, 2]', '[0, 1, 3]', '2', '[0, true, 2]'):
        with pytest.raises(ConfigError, match=r"loop 'rr': rr_order must list each node of "
                                              r'the channels \[0, 1, 2\] once'):
            load_loops(_write(tmp_path, text.format(order=bad)))


def test_monitor_for_other_protocols_skip_the_order_check(tmp_path):
    path = _write(tmp_path, 'loops:\n  - {name: t, mati: 0.1, channels: '
                            '[{topic: /a, node: 0}, {topic: /b, node: 1}]}\n')
    (loop,) = load_loops(path)
    for protocol in (None, 'TOD', {'persistent': 3}):
        mon = _monitor(loop, protocol)
        assert mon.settings.rr_order is None
        assert mon.settings.error_hold_ns == NS_PER_S
    assert _monitor(loop, ' RR ').settings.rr_order == (0, 1)
    with pytest.raises(ConfigError, match='mati_ns'):
        monitor_for(LoopPlan.fixed(loop, 0))


# --------------------------------------------------------------------------------------------
# Issue 10 §6: channels and model nodes must match; issue 10/13 config keys


def _node_config(cfg_dir, nodes):
    chans = ''.join(f'      - {{topic: /plant/x{i + 1}, node: {node}}}\n'
                    for i, node in enumerate(nodes))
    return _write(cfg_dir, 'loops:\n  - name: lp\n    model: example2_tod.yaml\n'
                  f'    delta: 0.1\n    channels:\n{chans}')


def test_check_nodes_refuses_a_channel_outside_the_model(cfg_dir):
    from mati_monitor.loops import check_nodes
    from mati_monitor.plan import plan_loop

    (loop,) = load_loops(_node_config(cfg_dir, [0, 2]))
    with pytest.raises(ConfigError) as info:
        check_nodes(loop, 2)
    assert str(info.value) == ('loop lp: channel /plant/x2 has node 2, but the model has 2 '
                               'node(s) (0..1)')
    # plan_loop, which the node and replay both call, runs the same check.
    with pytest.raises(ConfigError, match='channel /plant/x2 has node 2'):
        plan_loop(loop)


def test_check_nodes_refuses_a_model_node_without_channel(cfg_dir):
    from mati_monitor.loops import check_nodes
    from mati_monitor.plan import plan_loop

    (loop,) = load_loops(_node_config(cfg_dir, [1, 1]))
    with pytest.raises(ConfigError) as info:
        check_nodes(loop, 2)
    assert '\n' not in str(info.value)
    assert str(info.value).startswith('loop lp: node 0 of the model has no channel')
    with pytest.raises(ConfigError, match='node 0 of the model has no channel'):
        plan_loop(loop)
    (good,) = load_loops(_node_config(cfg_dir, [1, 0]))
    check_nodes(good, 2)  # every node has a channel, every channel a node: accepted


def test_delay_and_tolerance_keys(tmp_path):
    text = ('loops:\n  - name: lp\n    mati: 0.1\n    max_delay_s: 0.005\n'
            '    stamp_tolerance_s: 0.02\n    channels:\n      - {topic: /a, node: 0}\n')
    (loop,) = load_loops(_write(tmp_path, text))
    assert (loop.max_delay_s, loop.stamp_tolerance_s) == (0.005, 0.02)
    (plain,) = load_loops(_write(tmp_path, text.replace('    max_delay_s: 0.005\n', '')
                                 .replace('    stamp_tolerance_s: 0.02\n', ''), 'b.yaml'))
    assert (plain.max_delay_s, plain.stamp_tolerance_s) == (None, None)
    for bad in ('0', '-1', 'fast', '.nan'):
        with pytest.raises(ConfigError, match='max_delay_s'):
            load_loops(_write(tmp_path, text.replace('0.005', bad), 'c.yaml'))


def test_select_loops():
    from mati_monitor.loops import select_loops

    loops = [LoopConfig(name, None, None, 100_000_000, 0.8, (ChannelConfig('/a', None, 0),))
             for name in ('a', 'b', 'c')]
    assert [loop.name for loop in select_loops(loops, ['c', 'a'])] == ['a', 'c']
    assert select_loops(loops, None) == tuple(loops)
    with pytest.raises(ConfigError, match=r'no loop x \(the loops are a, b, c\)'):
        select_loops(loops, ['x'])


def test_monitor_for_a_plan_passes_every_check(tmp_path):
    # One place builds the monitor for the node and replay: the plan's MATI, protocol and
    # certificate checks, the config's delay limit and stamp tolerance.
    from mati_monitor.plan import plan_loop

    text = ('loops:\n  - name: lp\n    mati: 0.1\n    max_delay_s: 0.005\n'
            '    stamp_tolerance_s: 0.02\n    channels:\n      - {topic: /a, node: 0}\n'
            '      - {topic: /b, node: 1}\n')
    plan = plan_loop(load_loops(_write(tmp_path, text))[0])
    settings = monitor_for(plan, error_hold_ns=7).settings
    assert (settings.mati_ns, settings.error_hold_ns) == (100_000_000, 7)
    assert (settings.max_delay_ns, settings.stamp_tolerance_ns) == (5_000_000, 20_000_000)
    assert (settings.persistent_n, settings.h_min_ns, settings.mad_ns) == (None, None, None)
    certified = replace(plan, protocol=make_protocol({'persistent': 3}, 2),
                        h_min_ns=1_000_000, mad_ns=4_000_000)
    settings = monitor_for(certified).settings
    assert (settings.persistent_n, settings.h_min_ns, settings.mad_ns) == (3, 1_000_000,
                                                                          4_000_000)
    # A configured mati is the decimal written: 0.1 is 100 000 000 ns, 0.3 is 300 000 000.
    assert LoopPlan.fixed(replace(plan.config, mati_ns=decimal_ns(0.3))).mati_ns == \
        300_000_000
    with pytest.raises(ConfigError, match='no MATI configured'):
        LoopPlan.fixed(replace(plan.config, mati_ns=None))


def test_a_configured_mati_is_the_decimal_written(tmp_path):
    # mati: 0.3 is 300 000 000 ns exactly (floor(0.3 * 1e9) in floats is 299 999 999): an
    # interval of exactly 0.3 s is within it, one ns more is a violation.
    (loop,) = load_loops(_write(tmp_path, 'loops:\n  - name: lp\n    mati: 0.3\n'
                                          '    reorder_window: 0\n'
                                          '    channels:\n      - {topic: /a, node: 0}\n'))
    assert loop.mati_ns == 300_000_000 and decimal_ns(0.3) == 300_000_000
    assert decimal_ns(1e-9) == 1 and decimal_ns(2) == 2 * NS_PER_S
    plan = LoopPlan.fixed(loop)
    assert plan.mati_ns == 300_000_000 and plan.mati_s == 0.3
    mon = monitor_for(plan)
    stamps = [NS_PER_S, NS_PER_S + 300_000_000, NS_PER_S + 600_000_001]
    events = [event for stamp in stamps for event in mon.observe(stamp, 0, stamp)]
    violations = [e for e in events if type(e).__name__ == 'Violation']
    assert [v.interval_ns for v in violations] == [300_000_001]


@pytest.mark.parametrize('key, value', [
    ('max_delay_s', '1e308'), ('stamp_tolerance_s', '1e308'), ('reorder_window', '1e308'),
    ('mati', '1e300'), ('mati', '1e12'), ('reorder_window', '1e9'), ('mati', '1e-10')])
def test_durations_out_of_range_are_one_line(tmp_path, key, value):
    # Issue 21 item 8: an OverflowError traceback (1e308) or accepted nonsense (1e12) before.
    text = (f'loops:\n  - name: lp\n    mati: 0.1\n    {key}: {value}\n'
            '    channels:\n      - {topic: /a, node: 0}\n')
    if key == 'mati':
        text = text.replace('    mati: 0.1\n', '')
    with pytest.raises(ConfigError) as info:
        load_loops(_write(tmp_path, text))
    message = str(info.value)
    assert '\n' not in message and key in message
    assert 'at most 1e+06 seconds' in message or 'at least one nanosecond' in message
