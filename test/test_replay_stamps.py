"""Issue 13's bad stamps in ``mati replay``: the same rule as the node's, on generated bags.

Each bag has one loop topic whose log times are the receive times (the clock the stamps are
compared with) and one bad header stamp: (a) 2 s ahead, then a real 1 s silence; (b) 100 s
in the past; (c) at sec = 2**31 - 1. The loop has a fixed MATI of 0.25 s (reset threshold
2.5 s, so (a) stays below it) and the default stamp tolerance (the MATI).
"""

import pytest
from test_replay import BASE, MS, _config, _json, _write

from mati_monitor.units import NS_PER_S

MATI = 250 * MS
STEP = 10 * MS
TOPIC = '/t/x1'
EXTRA = ''   # the loop's stamp tolerance: the default


def _regular(start, count):
    """(topic, stamp, log time) of ``count`` messages every STEP, received at their stamp."""
    return [(TOPIC, start + i * STEP, start + i * STEP) for i in range(count)]


def _run(tmp_path, capsys, rows):
    bag = _write(tmp_path / 'run.mcap', [(topic, stamp) for topic, stamp, _ in rows],
                 log_of=[log for _, _, log in rows])
    config = _config(tmp_path, mati_s=MATI / NS_PER_S, topics=(TOPIC,), extra=EXTRA)
    code, doc, err = _json(capsys, bag, '--config', config)
    assert err == ''
    (loop,) = doc['loops']
    return code, doc, loop


def test_a_stamp_two_seconds_ahead_cannot_hide_the_real_silence(tmp_path, capsys):
    before = _regular(BASE, 50)
    now = before[-1][1] + STEP
    resume = now + NS_PER_S                    # a real 1 s silence after the bogus stamp
    after = _regular(resume, 100)
    code, doc, loop = _run(tmp_path, capsys, before + [(TOPIC, now + 2 * NS_PER_S, now)]
                           + after)
    assert loop['future_stamps'] == 1 and loop['stale_stamps'] == 0 and loop['resets'] == 0
    assert loop['channels'][0]['future_stamps'] == 1
    # The real silence, from the last real stamp, is the one violation; the next real
    # messages are used, not late.
    (violation,) = loop['violations']
    assert violation['prev_stamp_ns'] == before[-1][1]
    assert violation['interval_ns'] == resume - before[-1][1]
    assert loop['late'] == 0 and loop['transmissions'] == 150
    assert loop['max_interval_s'] == (resume - before[-1][1]) / NS_PER_S   # 1.01 s, not 2 s
    assert code == 1 and doc['verdict']['exit_code'] == 1


def test_a_stamp_100_s_in_the_past_is_stale_not_a_reset(tmp_path, capsys):
    before = _regular(BASE, 20)
    now = before[-1][1] + STEP
    after = _regular(now + STEP, 20)
    code, doc, loop = _run(tmp_path, capsys, before + [(TOPIC, now - 100 * NS_PER_S, now)]
                           + after)
    assert loop['stale_stamps'] == 1 and loop['future_stamps'] == 0
    assert loop['channels'][0]['stale_stamps'] == 1
    assert loop['resets'] == 0 and loop['violations'] == [] and loop['late'] == 0
    assert loop['max_interval_s'] == 2 * STEP / NS_PER_S
    # Not a violation, but a broken assumption of `stamp: header`: replay says NOT OK.
    assert code == 1 and doc['verdict']['exit_code'] == 1


def test_a_stamp_at_the_end_of_int32_seconds_leaves_the_statistics_alone(tmp_path, capsys):
    sec = 2**31 - 1
    before = _regular(BASE, 20)
    now = before[-1][1] + STEP
    after = _regular(now + STEP, 20)
    code, doc, loop = _run(tmp_path, capsys, before + [(TOPIC, sec * NS_PER_S, now)] + after)
    assert loop['future_stamps'] == 1 and loop['resets'] == 0 and loop['violations'] == []
    assert loop['max_interval_s'] == 2 * STEP / NS_PER_S
    assert loop['worst_ratio'] == pytest.approx(2 * STEP / MATI, rel=1e-12)
    assert loop['transmissions'] == 40
    assert code == 1 and doc['verdict']['exit_code'] == 1
