"""Fleet replay: many bags checked one by one, in parallel, with CI reports (``mati fleet``).

The driver certifies each loop once (:func:`mati_monitor.plan.plan_loop`), ships the plans to
the workers (a local process pool or Ray), replays every bag on its own through
:func:`mati_monitor.replay.replay_bags` and merges the small per-bag summaries.
"""

from mati_monitor.fleet._collect import FleetCollector, FleetTotals, LoopRow, row_key
from mati_monitor.fleet._discover import FleetBag, discover_bags
from mati_monitor.fleet._engines import Engine, default_jobs, run_engine
from mati_monitor.fleet._outputs import check_output_path, format_table, write_json, write_junit
from mati_monitor.fleet._report import REPORT_WORST, write_report
from mati_monitor.fleet._task import BagOutcome, FleetContext, LoopTrace, check_bag

__all__ = ['FleetBag', 'discover_bags', 'FleetContext', 'BagOutcome', 'LoopTrace',
           'check_bag', 'Engine', 'run_engine', 'default_jobs', 'FleetCollector',
           'FleetTotals', 'LoopRow', 'row_key', 'format_table', 'write_json', 'write_junit',
           'write_report', 'check_output_path', 'REPORT_WORST']
