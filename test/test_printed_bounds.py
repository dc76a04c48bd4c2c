"""A printed bound never claims more than the one checked (issue 21 item 9, in part).

The certified 0.005987747 s of the issue's probe printed as ``MATI 0.005988 s`` (status text)
and ``0.00598775`` (JUnit): bounds go through one formatter that rounds down, measured
durations and lower bounds (h_min) up, so a comparison reads true as printed.
"""

from mati_monitor.fleet._outputs import _failure_text
from mati_monitor.monitor import ChannelSpec, LoopMonitor, MonitorSettings
from mati_monitor.units import format_ns_down, format_ns_up

MATI_NS = 5_987_747
T0 = 1_000 * 1_000_000_000


def test_the_formatters_round_exactly_in_their_direction():
    assert format_ns_down(MATI_NS) == '0.005987' and format_ns_up(MATI_NS) == '0.005988'
    assert format_ns_down(MATI_NS, 6) == '0.00598774'
    assert format_ns_down(300_000_000) == format_ns_up(300_000_000) == '0.3'
    assert format_ns_up(100_000_001) == '0.1001' and format_ns_down(100_000_001) == '0.1'
    assert format_ns_down(None) == format_ns_up(None) == '-'


def test_status_text_shows_the_mati_down_and_the_interval_up():
    mon = LoopMonitor('lp', [ChannelSpec('/a', 0)], MonitorSettings(mati_ns=MATI_NS))
    for stamp in (T0, T0 + MATI_NS + 1):
        mon.observe(stamp, 0, stamp)
    message = mon.status(T0 + MATI_NS + 1).message
    assert message.startswith('ERROR: interval 0.005988 s > MATI 0.005987 s at '), message


def test_junit_failure_text_shows_the_mati_down():
    loop = {'mati_ns': MATI_NS, 'mati_s': MATI_NS / 1e9,
            'violations': [{'stamp_ns': T0, 'interval_ns': 2 * MATI_NS, 'topic': '/a',
                            'prev_topic': '/a'}]}
    message, _ = _failure_text(loop)
    assert 'violation(s) of the MATI 0.00598774 s' in message and '0.00598775' not in message
