"""The pure interval monitor of a loop (no ROS): events, settings, scalar and vectorised paths.

- :mod:`~mati_monitor.monitor._events`: levels, events, status and snapshot records;
- :mod:`~mati_monitor.monitor._settings`: :class:`MonitorSettings`, the channels;
- :mod:`~mati_monitor.monitor._rules`: the elementwise rules both paths call;
- :mod:`~mati_monitor.monitor._parts`: the parts a monitor is composed of, each owning its
  state (stamps, the sequence, the reorder buffer, the latches) and the rule objects with
  their counters (intervals, round robin, persistence, delays) both paths call;
- :mod:`~mati_monitor.monitor._core`: :class:`LoopMonitor` (composed of the parts) and its
  per-message path;
- :mod:`~mati_monitor.monitor._report`: its status and snapshot;
- :mod:`~mati_monitor.monitor._batch`: its vectorised path (``observe_many``), with
  :mod:`~mati_monitor.monitor._arrays` (transmissions and their checks over released
  operations, written once for both vectorised paths) and
  :mod:`~mati_monitor.monitor._window` (the reorder buffer);
- :mod:`~mati_monitor.monitor._text`: the status message;
- :mod:`~mati_monitor.monitor._quantiles`: the interval statistics in bounded memory.
"""

from mati_monitor.monitor._core import LoopMonitor
from mati_monitor.monitor._events import (
    ChannelSnapshot,
    ChannelStatus,
    DelayExceeded,
    Event,
    GapClosed,
    Level,
    LevelChange,
    LoopStatus,
    MonitorSnapshot,
    OrderError,
    PersistenceError,
    TimeReset,
    Violation,
    WarnInterval,
)
from mati_monitor.monitor._quantiles import QuantileSketch, SketchSnapshot
from mati_monitor.monitor._settings import ChannelLike, ChannelSpec, Hypotheses, MonitorSettings

__all__ = [
    'Level', 'MonitorSettings', 'Hypotheses', 'ChannelSpec', 'ChannelLike',
    'Violation', 'WarnInterval', 'GapClosed', 'TimeReset', 'OrderError',
    'PersistenceError', 'DelayExceeded', 'LevelChange', 'Event',
    'ChannelStatus', 'LoopStatus', 'LoopMonitor', 'MonitorSnapshot', 'ChannelSnapshot',
    'QuantileSketch', 'SketchSnapshot',
]
