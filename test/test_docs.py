"""The docs agree with the code: the node's parameters and status keys, links, the README.

``docs/node.md`` lists the node's parameters between ``<!-- parameters:begin -->`` and
``<!-- parameters:end -->`` and its status keys between ``<!-- status-keys:begin -->`` and
``<!-- status-keys:end -->``, each as a Markdown table. The parameter table is checked row by
row against the declarative table the node declares its parameters from (``PARAMETERS``:
name, default, read-only), the status keys against the keys of a real status report, so a
parameter or key added to the code without its row here fails (and the other way round).
"""

import importlib
import os
import re
from pathlib import Path

import pytest
import yaml

from mati_monitor.diagnostics import status_report
from mati_monitor.loops import load_loops
from mati_monitor.monitor import ChannelSpec, LoopMonitor, MonitorSettings
from mati_monitor.plan import plan_loop

REPO = Path(__file__).resolve().parents[1]
DOCS = REPO / 'docs'
NODE_DOC = DOCS / 'node.md'
MS = 1_000_000
T0 = 1_000 * 1_000_000_000
TOPICS = ('/t/a', '/t/b')
#: How docs/node.md writes a per-channel key (``/t/a/messages`` is ``<topic>/messages``).
TOPIC = '<topic>'


def _parameters():
    # The node's declarative parameter table (an internal module of ros/).
    return importlib.import_module('mati_monitor.ros._params').PARAMETERS


def _block(text: str, name: str) -> str:
    begin, end = f'<!-- {name}:begin -->', f'<!-- {name}:end -->'
    assert text.count(begin) == 1 and text.count(end) == 1, \
        f'{NODE_DOC.name} needs exactly one {begin} ... {end} block'
    block = text.split(begin, 1)[1]
    assert end in block, f'{end} comes before {begin} in {NODE_DOC.name}'
    return block.split(end, 1)[0]


def _table(block: str) -> tuple[list[str], list[list[str]]]:
    """Header and body rows (cells stripped) of the one Markdown table in ``block``."""
    rows = []
    for line in block.strip().splitlines():
        line = line.strip()
        assert line.startswith('|') and line.endswith('|'), \
            f'not a table row between the markers: {line!r}'
        rows.append([cell.strip() for cell in line[1:-1].split('|')])
    assert len(rows) >= 2, 'the table between the markers has no header'
    header, rule, *body = rows
    assert all(cell and set(cell) <= set('-:') for cell in rule), f'not a header rule: {rule}'
    for row in body:
        assert len(row) == len(header), f'row {row} has {len(row)} cells, not {len(header)}'
    return header, body


def _spans(cell: str) -> list[str]:
    return re.findall(r'`([^`]*)`', cell)


def _name(cell: str) -> str:
    spans = _spans(cell)
    assert len(spans) == 1 and cell == f'`{spans[0]}`', \
        f'a name cell holds one code span and nothing else, found {cell!r}'
    return spans[0]


_VARIABLE = re.compile(r'\$([A-Za-z_][A-Za-z0-9_]*)')


def _documented_default(cell: str):
    """The default a cell documents, read as YAML (as in a params file).

    A default that depends on the environment is written as alternatives, e.g.
    ```$ROS_HOME/mati_monitor`, else `~/.ros/mati_monitor```: the first code span whose
    variables are all set (non-blank) is the default, with the variables expanded (and the
    path normalised).
    """
    spans = _spans(cell)
    assert spans, f'a default cell holds the value as a code span, found {cell!r}'
    for index, span in enumerate(spans):
        names = _VARIABLE.findall(span)
        assert names or index == len(spans) - 1, \
            f'only the last alternative of a default may be free of $VARIABLES: {cell!r}'
        if not names:
            return yaml.safe_load(span)
        if all(os.environ.get(var, '').strip() for var in names):
            return os.path.normpath(os.path.expandvars(yaml.safe_load(span)))
    raise AssertionError(f'no alternative of {cell!r} applies')  # pragma: no cover


def _shown(value) -> str:
    """A default as it is written in the table (YAML)."""
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if value == '':
        return "''"
    return str(value)


def _row_for(spec) -> str:
    return (f'| `{spec.name}` | `{_shown(spec.default)}` | '
            f'{"yes" if spec.read_only else "no"} | {spec.description} |')


def _documented_parameters() -> dict[str, tuple[object, bool, bool]]:
    header, body = _table(_block(NODE_DOC.read_text(encoding='utf-8'), 'parameters'))
    assert header == ['parameter', 'default', 'read-only', 'meaning'], header
    documented = {}
    for name_cell, default_cell, read_only, meaning in body:
        name = _name(name_cell)
        assert name not in documented, f'parameter {name} is listed twice in {NODE_DOC.name}'
        assert read_only in ('yes', 'no'), f'{name}: read-only is yes or no, found {read_only!r}'
        assert meaning, f'{name}: the meaning is empty'
        from_env = bool(_VARIABLE.search(default_cell))
        documented[name] = (_documented_default(default_cell), read_only == 'yes', from_env)
    return documented


def test_every_node_parameter_is_documented_with_its_default_and_read_only_flag():
    specs = _parameters()
    documented = _documented_parameters()
    missing = [spec for spec in specs if spec.name not in documented]
    assert not missing, (f'{NODE_DOC.relative_to(REPO)} lacks the parameter(s) '
                         f'{", ".join(spec.name for spec in missing)}: add the row(s)\n'
                         + '\n'.join(_row_for(spec) for spec in missing))
    extra = sorted(set(documented) - {spec.name for spec in specs})
    assert not extra, (f'{NODE_DOC.relative_to(REPO)} lists parameter(s) the node does not '
                       f'declare: {", ".join(extra)}')
    for spec in specs:
        default, read_only, from_env = documented[spec.name]
        expected = spec.default
        if from_env:  # a path written with $VARIABLES: compared as a normalised path
            default, expected = os.path.normpath(default), os.path.normpath(expected)
        assert type(default) is type(expected) and default == expected, \
            (f'{spec.name}: {NODE_DOC.name} says the default is {default!r}, the node '
             f'declares {spec.default!r} (write `{_shown(spec.default)}`)')
        assert read_only == spec.read_only, \
            (f'{spec.name}: {NODE_DOC.name} says read-only '
             f'{"yes" if read_only else "no"}, the node declares '
             f'{"yes" if spec.read_only else "no"}')


def test_the_default_parser_reads_the_table_as_a_params_file_would():
    assert _documented_default("`''`") == ''
    assert _documented_default('`1.0`') == 1.0 and type(_documented_default('`1`')) is int
    assert _documented_default('`true`') is True
    assert _documented_default('`/mati_status`') == '/mati_status'


def test_an_environment_default_takes_the_first_alternative_whose_variables_are_set(
        monkeypatch):
    cell = '`$ROS_HOME/mati_monitor`, else `~/.ros/mati_monitor`'
    monkeypatch.delenv('ROS_HOME', raising=False)
    assert _documented_default(cell) == '~/.ros/mati_monitor'
    monkeypatch.setenv('ROS_HOME', '/var/ros/')
    assert _documented_default(cell) == '/var/ros/mati_monitor'
    with pytest.raises(AssertionError, match='only the last alternative'):
        _documented_default('`1.0`, else `2.0`')


@pytest.fixture(scope='module')
def fixed_plan(tmp_path_factory):
    """A loop with a fixed MATI: no certification, the same keys as a certified one."""
    path = tmp_path_factory.mktemp('docs') / 'loops.yaml'
    path.write_text('loops:\n  - name: lp\n    mati: 0.1\n    channels:\n'
                    + ''.join(f'      - {{topic: {t}, node: {i}}}\n'
                              for i, t in enumerate(TOPICS)), encoding='utf-8')
    return plan_loop(load_loops(path)[0], use_cache=False)


def _monitor() -> LoopMonitor:
    return LoopMonitor('lp', [ChannelSpec(topic, i) for i, topic in enumerate(TOPICS)],
                       MonitorSettings(mati_ns=100 * MS))


def _keys_of(report) -> set[str]:
    """The keys of a status report, per-channel keys written as ``<topic>/...``."""
    keys = set()
    for key, _ in report.values:
        for topic in TOPICS:
            if key.startswith(topic + '/'):
                key = TOPIC + key[len(topic):]
        keys.add(key)
    return keys


def _published_keys(plan) -> set[str]:
    """The keys of a real /mati_status report of a running loop with subscribed channels."""
    mon = _monitor()
    for k in range(6):
        stamp = T0 + k * 30 * MS
        mon.observe(stamp, k % 2, stamp + MS)
    return _keys_of(status_report(mon.status(T0 + 200 * MS), plan, None,
                                  publishers={0: 1, 1: 1}, lost={0: 0, 1: 2}))


def _documented_keys() -> list[str]:
    header, body = _table(_block(NODE_DOC.read_text(encoding='utf-8'), 'status-keys'))
    assert header == ['key', 'value'], header
    keys = [_name(row[0]) for row in body]
    twice = sorted({key for key in keys if keys.count(key) > 1})
    assert not twice, f'status key(s) listed twice in {NODE_DOC.name}: {", ".join(twice)}'
    assert all(row[1] for row in body), 'a status key without its meaning'
    return keys


def test_the_status_keys_listed_are_the_keys_the_node_publishes(fixed_plan):
    published = _published_keys(fixed_plan)
    documented = set(_documented_keys())
    missing = sorted(published - documented)
    assert not missing, (f'{NODE_DOC.relative_to(REPO)} lacks the status key(s) '
                         f'{", ".join(missing)}: add a row for each')
    extra = sorted(documented - published)
    assert not extra, (f'{NODE_DOC.relative_to(REPO)} lists status key(s) the node does not '
                       f'publish: {", ".join(extra)}')


def test_only_the_publishers_key_waits_for_a_subscription(fixed_plan):
    # docs/node.md: every key is always present except <topic>/publishers, also before
    # the first message.
    bare = _keys_of(status_report(_monitor().status(T0), fixed_plan))
    assert _published_keys(fixed_plan) - bare == {f'{TOPIC}/publishers'}


# ---------------------------------------------------------------- README and links

QUICKSTART = ('bash scripts/setup.sh && .venv/bin/mati demo',
              'bash scripts/setup.sh && bash scripts/test.sh')


def test_the_readme_is_short_and_keeps_the_quickstart_commands():
    text = (REPO / 'README.md').read_text(encoding='utf-8')
    assert len(text.splitlines()) <= 300
    for command in QUICKSTART:  # .ci/run runs the second one
        assert command in text, command
    assert QUICKSTART[1] in (REPO / '.ci' / 'run').read_text(encoding='utf-8')


def _pages() -> list[Path]:
    return [REPO / 'README.md', *sorted(DOCS.glob('*.md'))]


def _anchors(path: Path) -> set[str]:
    # GitHub's heading ids: lower case, punctuation but - and _ dropped, spaces to -.
    anchors = set()
    in_code = False
    for line in path.read_text(encoding='utf-8').splitlines():
        if line.startswith('```'):
            in_code = not in_code
        elif not in_code and re.match(r'#{1,6} ', line):
            title = line.lstrip('#').strip().lower()
            anchors.add(re.sub(r'[^\w\- ]', '', title).replace(' ', '-'))
    return anchors


def test_the_readme_links_every_docs_page():
    text = (REPO / 'README.md').read_text(encoding='utf-8')
    linked = set(re.findall(r'\]\((docs/[^)#]+\.md)', text))
    assert linked == {f'docs/{page.name}' for page in DOCS.glob('*.md')}


def test_every_relative_link_resolves():
    broken = []
    for page in _pages():
        text = re.sub(r'```.*?```', '', page.read_text(encoding='utf-8'), flags=re.S)
        for target in re.findall(r'\]\(([^)\s]+)\)', text):
            if re.match(r'[a-z]+:', target):
                continue
            file_part, _, anchor = target.partition('#')
            dest = (page.parent / file_part).resolve() if file_part else page
            if not dest.exists():
                broken.append(f'{page.relative_to(REPO)}: {target} (no such file)')
            elif anchor and dest.suffix == '.md' and anchor not in _anchors(dest):
                broken.append(f'{page.relative_to(REPO)}: {target} (no such heading)')
    assert not broken, '\n'.join(broken)
