"""What a loop monitor reports: its status at a time and its complete snapshot."""

from mati_monitor.monitor._events import (
    ChannelSnapshot,
    ChannelStatus,
    LoopStatus,
    MonitorSnapshot,
)
from mati_monitor.monitor._rules import NEVER
from mati_monitor.monitor._text import status_message

__all__ = ['Report']


class Report:
    """Mixin of :class:`~mati_monitor.monitor.LoopMonitor`: :meth:`status`, :meth:`snapshot`.

    Both only read the monitor's state.
    """

    __slots__ = ()

    def observed_n(self) -> int | None:
        """1 + the most transmissions of other nodes between two of one node's, or None.

        Open runs (since each node's last transmission) are included; None until every
        node has sent once (the open transmission counts).
        """
        if (self._sent_nodes | self._tx_mask) != (1 << len(self._nodes)) - 1:
            return None
        return 1 + self._max_run

    def status(self, now_ns: int) -> LoopStatus:
        """Return a snapshot of the loop at ``now_ns`` (stamp clock); changes nothing.

        The level is the one :meth:`check_deadline` would report at ``now_ns``; a silence in
        progress that is not reported yet is already included in ``violations``.
        """
        level = self._level_at(now_ns)
        observed_n = self.observed_n()
        newest, base = self._newest, self._newest_base
        pending = (newest is not None and now_ns - base > self._mati
                   and self._silence_for != newest)
        sketch = self._intervals
        p50, p99 = sketch.quantiles((0.5, 0.99))
        channels = tuple(
            ChannelStatus(chan.name, chan.node, chan.messages, chan.duplicates,
                          chan.zero_stamps, chan.last_interval, chan.sketch.max,
                          chan.sketch.mean, chan.sketch.quantile(0.99), chan.future_stamps,
                          chan.stale_stamps, chan.max_delay)
            for chan in self._channels)
        waiting = () if self._started else tuple(
            chan.name for chan in self._channels if not chan.seen)
        message = status_message(
            level, now_ns, mati_ns=self._mati, warn_ns=self._warn,
            warn_ratio=self.settings.warn_ratio, newest_ns=newest, silence_from_ns=base,
            max_interval_ns=sketch.max, violations=self._violations,
            zero_stamps=self._zero_stamps, counts=self._warn_counts(),
            rejected=(self._future, self._stale), waiting_for=waiting,
            last_error=self._last_error, last_warn=self._last_warn)
        return LoopStatus(
            name=self.name, level=level, message=message,
            now_ns=now_ns, mati_ns=self._mati, warn_ns=self._warn,
            transmissions=self._transmissions, last_interval_ns=self._last_interval,
            max_interval_ns=sketch.max, mean_interval_ns=sketch.mean,
            p50_interval_ns=p50, p99_interval_ns=p99,
            violations=self._violations + pending, warnings=self._warnings,
            worst_ratio=None if sketch.max is None else sketch.max / self._mati,
            since_last_ns=None if newest is None else now_ns - newest,
            duplicates=self._duplicates, late=self._late, zero_stamps=self._zero_stamps,
            resets=self._resets, order_errors=self._order_errors, buffered=len(self._heap),
            channels=channels, started=self._started, waiting_for=waiting,
            future_stamps=self._future, stale_stamps=self._stale,
            warn_intervals=self._warn_intervals, persistence_errors=self._persistence_errors,
            delay_warnings=self._delay_warnings, short_intervals=self._short_intervals,
            observed_n=observed_n, last_delay_ns=self._last_delay,
            mati_observed_ns=self.settings.mati_for_n(observed_n),
            max_delay_ns=self._max_delay,
            p99_delay_ns=None if self._last_delay is None
            else self._drain_delays().quantile(0.99))

    def _warn_counts(self) -> dict[str, int]:
        """The WARN events by cause (their sum is ``warnings``)."""
        return {'warn_intervals': self._warn_intervals, 'order_errors': self._order_errors,
                'persistence_errors': self._persistence_errors,
                'delay_warnings': self._delay_warnings,
                'short_intervals': self._short_intervals}

    def snapshot(self) -> MonitorSnapshot:
        """Return the complete state of the monitor (counts, statistics, latches, level).

        Unlike :meth:`status` it includes the inner state (latches, the reorder buffer,
        the histograms, the open transmission); two monitors with equal snapshots behave
        alike from then on.
        """
        def when(ns: int) -> int | None:
            return None if ns == NEVER else ns

        return MonitorSnapshot(
            level=self._level, clock_ns=when(self._clock),
            transmissions=self._transmissions, violations=self._violations,
            warnings=self._warnings, duplicates=self._duplicates, late=self._late,
            zero_stamps=self._zero_stamps, resets=self._resets,
            order_errors=self._order_errors, last_ns=self._last, last_channel=self._last_ch,
            newest_ns=self._newest, newest_channel=self._newest_ch,
            last_interval_ns=self._last_interval, error_until_ns=when(self._error_until),
            warn_until_ns=when(self._warn_until), last_error=self._last_error,
            last_warn=self._last_warn, silence_reported_for_ns=self._silence_for,
            gaps_pending=tuple(self._gap_pending), rr_position=self._rr_pos,
            buffered=tuple(sorted(self._heap)), arrivals=tuple(self._arrivals),
            watermark_ns=self._watermark, arrival_count=self._seq,
            intervals=self._intervals.snapshot(),
            channels=tuple(
                ChannelSnapshot(chan.name, chan.node, chan.rr_pos, chan.last_stamp,
                                chan.last_interval, chan.messages, chan.duplicates,
                                chan.zero_stamps, chan.sketch.snapshot(), chan.slot,
                                chan.future_stamps, chan.stale_stamps, chan.max_delay,
                                chan.seen)
                for chan in self._channels),
            started=self._started, future_stamps=self._future, stale_stamps=self._stale,
            warn_intervals=self._warn_intervals, persistence_errors=self._persistence_errors,
            delay_warnings=self._delay_warnings, short_intervals=self._short_intervals,
            newest_base_ns=self._newest_base, open_nodes=self._tx_mask,
            open_channels=tuple(self._tx_chans) if self._tx_mask else (),
            since=None if self._since is None else tuple(self._since),
            max_run=self._max_run, sent_nodes=self._sent_nodes,
            last_delay_ns=self._last_delay, max_delay_ns=self._max_delay,
            delays=self._drain_delays().snapshot())
