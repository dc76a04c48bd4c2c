"""What a loop monitor reports: its status at a time and its complete snapshot."""

from mati_monitor.monitor._events import (
    ChannelSnapshot,
    ChannelStatus,
    LoopStatus,
    MonitorSnapshot,
)
from mati_monitor.monitor._rules import NEVER
from mati_monitor.monitor._text import status_message

__all__ = ['status', 'snapshot']



def status(mon, now_ns: int) -> LoopStatus:
    """Return a snapshot of the loop at ``now_ns`` (stamp clock); changes nothing.

    The level is the one :meth:`check_deadline` would report at ``now_ns``; a silence in
    progress that is not reported yet is already included in ``violations``.
    """
    level = mon.level_at(now_ns)
    observed_n = mon.persistence.observed_n(mon.seq.tx_mask)
    newest, base = mon.seq.newest, mon.seq.newest_base
    pending = (newest is not None and now_ns - base > mon.intervals.mati
               and mon.intervals.silence_for != newest)
    sketch = mon.intervals.sketch
    p50, p99 = sketch.quantiles((0.5, 0.99))
    channels = tuple(
        ChannelStatus(chan.name, chan.node, chan.messages, chan.duplicates,
                      chan.zero_stamps, chan.last_interval, chan.sketch.max,
                      chan.sketch.mean, chan.sketch.quantile(0.99), chan.future_stamps,
                      chan.stale_stamps, chan.max_delay)
        for chan in mon.chans)
    waiting = () if mon.stamps.started else tuple(
        chan.name for chan in mon.chans if not chan.seen)
    message = status_message(
        level, now_ns, mati_ns=mon.intervals.mati, warn_ns=mon.intervals.warn,
        warn_ratio=mon.settings.warn_ratio, newest_ns=newest, silence_from_ns=base,
        max_interval_ns=sketch.max, violations=mon.intervals.violations,
        zero_stamps=mon.stamps.zero, counts=_warn_counts(mon),
        rejected=(mon.stamps.future, mon.stamps.stale), waiting_for=waiting,
        last_error=mon.latches.last_error, last_warn=mon.latches.last_warn,
        # The text names the covering certificate when there is a choice.
        covered_by=mon.intervals.cover.labels() if mon.intervals.cover.all > 1 else ())
    return LoopStatus(
        name=mon.name, level=level, message=message,
        now_ns=now_ns, mati_ns=mon.intervals.mati, warn_ns=mon.intervals.warn,
        transmissions=mon.seq.transmissions, last_interval_ns=mon.intervals.last,
        max_interval_ns=sketch.max, mean_interval_ns=sketch.mean,
        p50_interval_ns=p50, p99_interval_ns=p99,
        violations=mon.intervals.violations + pending, warnings=mon.latches.warnings,
        worst_ratio=None if sketch.max is None else sketch.max / mon.intervals.mati,
        since_last_ns=None if newest is None else now_ns - newest,
        duplicates=mon.stamps.duplicates, late=mon.stamps.late, zero_stamps=mon.stamps.zero,
        resets=mon.stamps.resets, order_errors=mon.order.errors, buffered=len(mon.buffer.heap),
        channels=channels, started=mon.stamps.started, waiting_for=waiting,
        future_stamps=mon.stamps.future, stale_stamps=mon.stamps.stale,
        warn_intervals=mon.intervals.warn_intervals, persistence_errors=mon.persistence.errors,
        delay_warnings=mon.delays.warnings, short_intervals=mon.intervals.short,
        merge_violations=mon.intervals.merges, delay_violations=mon.intervals.delays,
        covered_by=mon.intervals.cover.labels(), observed_n=observed_n,
        last_delay_ns=mon.delays.last,
        mati_observed_ns=mon.settings.mati_for_n(observed_n),
        max_delay_ns=mon.delays.max,
        p99_delay_ns=None if mon.delays.last is None
        else mon.delays.drain().quantile(0.99))

def _warn_counts(mon) -> dict[str, int]:
    """The WARN events by cause (their sum is ``warnings``)."""
    return {'warn_intervals': mon.intervals.warn_intervals, 'order_errors': mon.order.errors,
            'persistence_errors': mon.persistence.errors,
            'delay_warnings': mon.delays.warnings}

def snapshot(mon) -> MonitorSnapshot:
    """Return the complete state of the monitor (counts, statistics, latches, level).

    Unlike :meth:`status` it includes the inner state (latches, the reorder buffer,
    the histograms, the open transmission); two monitors with equal snapshots behave
    alike from then on.
    """
    def when(ns: int) -> int | None:
        return None if ns == NEVER else ns

    return MonitorSnapshot(
        level=mon.seq.level, clock_ns=when(mon.seq.clock),
        transmissions=mon.seq.transmissions, violations=mon.intervals.violations,
        warnings=mon.latches.warnings, duplicates=mon.stamps.duplicates, late=mon.stamps.late,
        zero_stamps=mon.stamps.zero, resets=mon.stamps.resets,
        order_errors=mon.order.errors, last_ns=mon.seq.last, last_channel=mon.seq.last_ch,
        newest_ns=mon.seq.newest, newest_channel=mon.seq.newest_ch,
        last_interval_ns=mon.intervals.last, error_until_ns=when(mon.latches.error_until),
        warn_until_ns=when(mon.latches.warn_until), last_error=mon.latches.last_error,
        last_warn=mon.latches.last_warn, silence_reported_for_ns=mon.intervals.silence_for,
        gaps_pending=tuple(mon.intervals.gap_pending), rr_position=mon.order.pos,
        buffered=tuple(sorted(mon.buffer.heap)), arrivals=tuple(mon.buffer.arrivals),
        watermark_ns=mon.buffer.watermark, arrival_count=mon.buffer.count,
        intervals=mon.intervals.sketch.snapshot(),
        channels=tuple(
            ChannelSnapshot(chan.name, chan.node, chan.rr_pos, chan.last_stamp,
                            chan.last_interval, chan.messages, chan.duplicates,
                            chan.zero_stamps, chan.sketch.snapshot(), chan.slot,
                            chan.future_stamps, chan.stale_stamps, chan.max_delay,
                            chan.seen)
            for chan in mon.chans),
        started=mon.stamps.started, future_stamps=mon.stamps.future, stale_stamps=mon.stamps.stale,
        warn_intervals=mon.intervals.warn_intervals, persistence_errors=mon.persistence.errors,
        delay_warnings=mon.delays.warnings, short_intervals=mon.intervals.short,
        merge_violations=mon.intervals.merges, delay_violations=mon.intervals.delays,
        covering=mon.intervals.cover.cur,
        first_left=tuple(mon.intervals.cover.first_left), newest_base_ns=mon.seq.newest_base,
        open_nodes=mon.seq.tx_mask,
        open_channels=tuple(mon.seq.tx_chans) if mon.seq.tx_mask else (),
        since=None if mon.persistence.since is None else tuple(mon.persistence.since),
        max_run=mon.persistence.max_run, sent_nodes=mon.persistence.sent_nodes,
        last_delay_ns=mon.delays.last, max_delay_ns=mon.delays.max,
        delays=mon.delays.drain().snapshot())
