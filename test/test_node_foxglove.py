"""The shipped Foxglove layout names the node's topics and keys as the node publishes them."""

import json
import re
from pathlib import Path

from mati_monitor.diagnostics import INTERVAL_LAYOUT, STATUS_PREFIX
from mati_monitor.loops import load_loops

CONFIG = Path(__file__).resolve().parents[1] / 'config'
LAYOUT = CONFIG / 'mati_status.foxglove.json'


def _leaves(tree):
    if isinstance(tree, str):
        return [tree]
    return _leaves(tree['first']) + _leaves(tree['second'])


def test_layout_is_valid_json_with_every_panel_placed():
    layout = json.loads(LAYOUT.read_text())
    panels = layout['configById']
    assert sorted(_leaves(layout['layout'])) == sorted(panels)
    kinds = {name.split('!')[0] for name in panels}
    assert kinds == {'DiagnosticSummary', 'DiagnosticStatusPanel', 'Plot'}


def test_layout_names_the_status_topic_the_loop_and_the_companion_entries():
    layout = json.loads(LAYOUT.read_text())
    panels = layout['configById']
    loop = load_loops(CONFIG / 'loops_example2.yaml')[0].name  # the shipped loop config
    for name, panel in panels.items():
        if not name.startswith('Plot'):
            assert panel['topicToRender'] == '/mati_status', name
    detail = panels['DiagnosticStatusPanel!mati_detail']
    assert detail['selectedName'] == STATUS_PREFIX + loop
    assert detail['selectedHardwareId'] == loop
    paths = [path for name, panel in panels.items() if name.startswith('Plot')
             for path in panel['paths']]
    companion = re.compile(rf'^/mati_status/{loop}/interval\.data\[(\d+)\]$')
    labelled = {}
    for path in paths:
        match = companion.match(path['value'])
        if match:
            labelled[path['label']] = int(match.group(1))
        else:  # the level, straight from the DiagnosticStatus of the loop
            assert path['value'] == f'/mati_status.status[:]{{hardware_id=="{loop}"}}.level'
            assert path['label'] == 'level'
    # Each plotted entry sits where the node's documented layout puts it.
    assert {'last_interval_s', 'mati_s'} <= set(labelled)
    for label, index in labelled.items():
        assert INTERVAL_LAYOUT[index] == label
