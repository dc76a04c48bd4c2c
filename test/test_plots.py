"""The replay and demo pictures (issue 12, "Pictures"): what is drawn, checked on the figure.

The figures are built by :func:`mati_monitor.plots.replay_figure` and
:func:`~mati_monitor.plots.demo_figure` (what ``--plot`` and ``demo.png`` save), so the
tests look at their artists, not at pixels.
"""

import numpy as np
from matplotlib.collections import LineCollection
from matplotlib.patches import Rectangle
from test_replay import BASE, MS, TOPICS, _config
from test_replay_verdict import _with_status

from mati_monitor.loops import load_loops
from mati_monitor.plan import plan_loop
from mati_monitor.plots import demo_figure, replay_figure
from mati_monitor.replay import replay_bags


def _rr_bag(tmp_path):
    # Round robin [0, 1]: node 0 four times in a row once (order errors, and node 1 alone
    # silent for 0.15 s), a 300 ms gap, and a recording that goes on after the last message.
    nodes = [0, 1] * 20 + [0, 0, 0, 0, 1] + [0, 1] * 20
    stamps, stamp = [], BASE
    for number in range(len(nodes)):
        stamp += 300 * MS if number == 60 else 30 * MS
        stamps.append(stamp)
    messages = [(TOPICS[node], value) for node, value in zip(nodes, stamps, strict=True)]
    bag = _with_status(tmp_path / 'rr.mcap', messages, stamps[-1] + 400 * MS)
    loops = load_loops(_config(tmp_path, extra='    rr_order: [0, 1]\n'))
    return bag, replay_bags([bag], loops)


def _lines(ax):
    return [line for line in ax.get_lines() if len(line.get_xdata()) > 2]


def test_replay_plot_stems_marks_title_and_node_gaps(tmp_path):
    bag, results = _rr_bag(tmp_path)
    (result,) = results
    assert result.status.order_errors == 3 and len(result.violations) == 2
    fig = replay_figure(results, [bag])
    timeline, histogram, per_node, node_hist = fig.axes
    # The bag and the verdict line in the title.
    title = fig._suptitle.get_text().replace('\n', ' ')
    assert title.startswith('rr.mcap: verdict: VIOLATED: 2 violation(s)')
    assert '3 RR order error(s)' in title
    # No line joins two intervals: every line with more than two points is markers only.
    for ax in (timeline, per_node):
        for line in _lines(ax):
            assert line.get_linestyle() == 'None', line.get_label()
    # One stem per interval (and per violation), as vertical segments.
    stems = sum(len(c.get_segments()) for c in timeline.collections
                if isinstance(c, LineCollection))
    assert stems >= result.status.transmissions - 1
    labels = [line.get_label() for line in timeline.get_lines()]
    assert '1 interval(s) > MATI' in labels
    assert '3 RR order error(s)' in labels
    assert any(label.startswith('silence to the end of the bag') for label in labels)
    # Per-node gaps: node 1 alone silent for 5 loop transmissions (0.15 s) shows.
    node_one = next(line for line in per_node.get_lines()
                    if line.get_label().startswith('node 1'))
    assert np.isclose(np.asarray(node_one.get_ydata()), 0.15).any()
    for ax in fig.axes:
        assert ax.get_xlabel() and ax.get_ylabel(), ax.get_title()


def test_demo_plot_marks_violations_on_the_states_and_labels_every_axis(tmp_path):
    config = tmp_path / 'loops.yaml'
    config.write_text('loops:\n  - name: example2\n    mati: 0.1\n    channels:\n'
                      '      - {topic: /a, node: 0}\n      - {topic: /b, node: 1}\n')
    plan = plan_loop(load_loops(config)[0])
    steps = np.array([50, 50, 150, 50, 50, 120, 50], dtype=np.int64) * MS
    stamps = BASE + np.concatenate(([0], np.cumsum(steps)))
    sched = {'stamp_ns': stamps, 'node': np.arange(stamps.size) % 2,
             'value': np.linspace(1.0, 0.2, stamps.size)}
    times = BASE + np.arange(0, 600, 10, dtype=np.int64) * MS
    kick = np.zeros(times.size, dtype=bool)
    kick[30] = True
    plant = {'stamp_ns': times, 'x': np.column_stack([np.cos(np.arange(times.size) / 9),
                                                      np.sin(np.arange(times.size) / 9)]),
             'kick': kick}
    fig = demo_figure(sched, plant, plan, int(stamps[-1]), 2)
    top, bottom = fig.axes
    spans = [patch for patch in top.patches if isinstance(patch, Rectangle)]
    assert len(spans) == 2  # the 150 ms and 120 ms gaps, on the state panel
    widths = sorted(round(abs(patch.get_width()), 6) for patch in spans)
    assert widths == [0.12, 0.15]
    labels = [handle.get_label() for handle in top.get_legend().legend_handles]
    assert 'interval > MATI (violation)' in labels and 'impulsive disturbance' in labels
    for ax in (top, bottom):
        assert ax.get_xlabel() and ax.get_ylabel()
