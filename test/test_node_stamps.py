"""Issue 13's bad stamps end to end in the node: one node process with four loops.

Each loop has one topic of its own; the probe streams all of them at once and sends one bad
header stamp per loop, timed against the probe's clock (the node's receive clock is the
same system clock): (a) 2 s ahead, then a real 1 s silence; (b) 100 s in the past; (c) at
sec = 2**31 - 1. Loop (d) gets one stamp 25 ms old (within the tolerance, above its
``max_delay_s``): a WARN log line before (a)'s info line "silence ended", which once
crashed the node (rclpy refuses two severities from one logging call site). The loops have
a fixed MATI, so nothing is certified.
"""

import time

import pytest

from ros_harness import Probe, loop_status, next_domain_id, start_node, stop_node, values

pytestmark = pytest.mark.ros

MATI = 0.25                # reset threshold max(1 s, 10 MATI) = 2.5 s: (a) stays below it
STEP = 0.04
NS = 1_000_000_000
TOPICS = {f'/s/{name}': 'std_msgs/msg/Header' for name in 'abcd'}
LEVEL = {b'\x00': 'OK', b'\x01': 'WARN', b'\x02': 'ERROR', b'\x03': 'STALE'}
# The loops' stamp tolerance: the default (the MATI). Kept in one line so that a check of
# this test against the code before issue 13 can switch it off ('    stamp_tolerance_s: 1e9').
TOLERANCE = ''


def _config(tmp_path):
    extra = {'d': '    max_delay_s: 0.02\n'}
    loops = ''.join(f'  - name: {name}\n    mati: {MATI}\n    warn_ratio: 0.8\n{TOLERANCE}'
                    f'{extra.get(name, "")}    channels:\n      - {{topic: /s/{name}, node: 0, '
                    f'type: std_msgs/msg/Header}}\n' for name in 'abcd')
    path = tmp_path / 'loops.yaml'
    path.write_text('loops:\n' + loops)
    return path


def _statuses(probe, loop, before):
    """(arrival, level, values, message) of every /mati_status of ``loop`` arrived before
    ``before``."""
    with probe._lock:
        items = list(probe.statuses)
    out = []
    for arrival, msg in items:
        status = loop_status(msg, loop)
        if status is not None and arrival < before:
            out.append((arrival, LEVEL[status.level], values(status), status.message))
    return out


def _stream(probe, seconds, skip=()):
    """Publish on every topic not in ``skip`` every STEP for ``seconds``; the last stamp."""
    stamp = None
    end = time.time() + seconds
    while time.time() < end:
        for topic in TOPICS:
            if topic not in skip:
                stamp = probe.publish(topic)
        time.sleep(STEP)
    return stamp


def test_bad_stamps_are_rejected_and_cannot_hide_a_silence(tmp_path):
    domain = next_domain_id()
    proc = start_node(_config(tmp_path), domain, tmp_path / 'cache', record='off',
                      status_period=0.25)
    probe = Probe(domain, TOPICS)
    try:
        probe.wait_subscribed()
        _stream(probe, 1.0)
        last_real = probe.publish('/s/a')        # (a)'s last real stamp before its silence
        probe.publish('/s/b')
        probe.publish('/s/c')
        probe.publish('/s/d')
        time.sleep(STEP)
        now = probe.now_ns()
        probe.publish('/s/a', now + 2 * NS)      # (a) 2 s ahead
        probe.publish('/s/b', now - 100 * NS)    # (b) 100 s in the past
        probe.publish('/s/c', (2**31 - 1) * NS)  # (c) the end of int32 seconds
        probe.publish('/s/d', now - 25_000_000)  # (d) 25 ms old, still after its last stamp
        time.sleep(STEP)
        # (a) falls silent for 1 s; (b) and (c) go on with real stamps.
        _stream(probe, 1.0 - STEP, skip={'/s/a'})
        resume = time.time()
        _stream(probe, 1.2)
        # The figures are read from the statuses sent while the loops still streamed (a
        # silence after the end would be a violation of its own).
        final = time.time()
    finally:
        probe.close()
        out = stop_node(proc)
    assert proc.returncode == 0, out

    # (a) The real silence is a violation, found while it lasted (the bogus stamp cannot
    # postpone the deadline); the resumed real messages are used, not late.
    a = _statuses(probe, 'a', final)
    kv = a[-1][2]
    assert kv['future_stamps'] == '1' and kv['/s/a/future_stamps'] == '1', kv
    assert kv['stale_stamps'] == '0' and kv['resets'] == '0', kv
    assert kv['violations'] == '1' and kv['late'] == '0', kv
    assert 0.9 < float(kv['max_interval_s']) < 1.5, kv          # the real ~1.05 s, not 2 s
    first = next(item for item in a if int(item[2]['violations']) >= 1)
    arrival, level, _, message = first
    assert level == 'ERROR' and 'silence' in message.lower(), first
    assert last_real / NS + MATI < arrival < resume, (first, last_real / NS, resume)

    # (b) A stamp 100 s in the past is counted, not a reset, and no false violation follows.
    kv = _statuses(probe, 'b', final)[-1][2]
    assert kv['stale_stamps'] == '1' and kv['/s/b/stale_stamps'] == '1', kv
    assert kv['resets'] == '0' and kv['violations'] == '0' and kv['future_stamps'] == '0', kv
    assert float(kv['max_interval_s']) < MATI, kv

    # (c) sec = 2**31 - 1 is a future stamp; the statistics stay at the real intervals.
    kv = _statuses(probe, 'c', final)[-1][2]
    assert kv['future_stamps'] == '1' and kv['resets'] == '0' and kv['violations'] == '0', kv
    assert float(kv['max_interval_s']) < MATI and float(kv['worst_ratio']) < 1.0, kv

    # (d) The old stamp within the tolerance is used and its delay warned about; the node
    # logged that WARN and (a)'s info lines and kept running (exit 0 above).
    kv = _statuses(probe, 'd', final)[-1][2]
    assert kv['delay_warnings'] == '1' and kv['stale_stamps'] == '0', kv
    assert 'silence ended' in out and 'delay' in out, out
