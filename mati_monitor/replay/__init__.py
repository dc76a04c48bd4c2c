"""Replay recorded bags through the monitor core: the live node's verdict, offline.

- ``_replay``: :func:`replay_bags` (bags in, one :class:`LoopReplay` per loop out) and
  :func:`check_coverage`;
- ``_results``: the records of a replay (:class:`LoopReplay`, :class:`ReplayViolation`,
  :class:`LiveComparison`);
- ``_annotate``: ``mati replay --annotate``, the verdict on the bag's own time axis (MCAP);
- ``_report``: the text and JSON reports, the :class:`Verdict` and its exit code, the
  comparison with the node's own ``mati_violation`` records.

The command line is ``mati replay`` (:mod:`mati_monitor.cli`); ``mati fleet`` replays many
bags through the same :func:`replay_bags`.
"""

from mati_monitor.replay._annotate import Annotation, check_annotate_path, write_annotation
from mati_monitor.replay._replay import check_coverage, json_safe, replay_bags
from mati_monitor.replay._report import (
    TABLE_VIOLATIONS,
    Verdict,
    format_report,
    report_json,
    verdict,
)
from mati_monitor.replay._results import (
    END_OF_BAG,
    LiveComparison,
    LoopReplay,
    ReplayViolation,
    compare_live,
)

__all__ = ['ReplayViolation', 'LoopReplay', 'LiveComparison', 'Verdict', 'replay_bags',
           'check_coverage', 'verdict', 'format_report', 'report_json', 'json_safe',
           'compare_live', 'TABLE_VIOLATIONS', 'END_OF_BAG', 'Annotation',
           'check_annotate_path', 'write_annotation']
