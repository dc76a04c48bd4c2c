"""The per-event checks of a loop monitor, called by the per-message and the vectorised path.

:class:`Checks` is the part of :class:`~mati_monitor.monitor.LoopMonitor` that turns one
candidate into an event: it classifies, counts and latches. ``observe`` calls it for every
message and transmission, ``observe_many`` for each candidate its arrays found, so every rule
is written once (the elementwise conditions are in :mod:`mati_monitor.monitor._rules`).

- ``_interval_event``: an interval in the warning band, above the MATI, or the end of a gap
  already reported as a silence;
- ``_short_event``: an interval below the certificate's ``h_min`` (discrete method);
- ``_delay_events``: a delay above ``max_delay_ns`` or the certificate's MAD;
- ``_order_event`` / ``_persistence_event``: a transmission out of round-robin order, a node
  silent for N transmissions (persistent N), both checked when a transmission is *closed*
  (the next transmission, a time reset or ``flush``), since messages with its stamp may
  still join it;
- ``_close``: that closing step of the per-message path.
"""

from mati_monitor.monitor._events import (
    DelayExceeded,
    GapClosed,
    OrderError,
    PersistenceError,
    ShortInterval,
    Violation,
    WarnInterval,
)
from mati_monitor.monitor._rules import latch, persistence_broken, rr_turns
from mati_monitor.monitor._settings import ChannelState

__all__ = ['Checks', 'append_event']


def append_event(events: list | None, event) -> list:
    """``events`` with ``event`` appended (a new list for None: most calls have none)."""
    if events is None:
        return [event]
    events.append(event)
    return events


class Checks:
    """Mixin of :class:`~mati_monitor.monitor.LoopMonitor`: classify, count and latch events.

    It holds no state of its own; it updates the monitor's counters and latches.
    """

    __slots__ = ()

    def _warn_latch(self, event, stamp_ns: int) -> None:
        """Count a WARN event and hold WARN for ``error_hold_ns`` after ``stamp_ns``."""
        self._warnings += 1
        self._last_warn = event
        self._warn_until = latch(self._warn_until, stamp_ns, self._hold)

    def _interval_event(self, stamp_ns: int, prev_stamp_ns: int, interval_ns: int,
                        channel: str, prev_channel: str,
                        closes_gap: bool) -> Violation | WarnInterval | GapClosed | None:
        """Classify one interval; count and latch its event (None for a quiet interval)."""
        if closes_gap:
            # The end of a gap already reported as a silence: record it, do not count again.
            event = GapClosed(self.name, stamp_ns, prev_stamp_ns, interval_ns, self._mati,
                              channel, prev_channel)
        elif interval_ns > self._mati:
            self._violations += 1
            event = Violation('interval', self.name, stamp_ns, prev_stamp_ns, interval_ns,
                              self._mati, channel, prev_channel)
        elif interval_ns >= self._warn:
            self._warn_intervals += 1
            event = WarnInterval(self.name, stamp_ns, prev_stamp_ns, interval_ns, self._mati,
                                 self._warn, channel, prev_channel)
            self._warn_latch(event, stamp_ns)
            return event
        else:
            return None
        self._last_error = event
        self._error_until = latch(self._error_until, stamp_ns, self._hold)
        return event

    def _short_event(self, stamp_ns: int, prev_stamp_ns: int, interval_ns: int,
                     channel: str) -> ShortInterval | None:
        """An interval below ``h_min_ns``: count it and latch WARN (None otherwise)."""
        h_min = self._h_min
        if h_min is None or interval_ns >= h_min:
            return None
        self._short_intervals += 1
        event = ShortInterval(self.name, stamp_ns, prev_stamp_ns, interval_ns, h_min, channel)
        self._warn_latch(event, stamp_ns)
        return event

    def _delay_events(self, stamp_ns: int, delay_ns: int, channel: str,
                      events: list | None) -> list | None:
        """Check one message's delay against ``max_delay_ns`` and the MAD (each may latch)."""
        for limit, cause in self._delay_limits:
            if delay_ns > limit:
                self._delay_warnings += 1
                event = DelayExceeded(self.name, stamp_ns, delay_ns, limit, channel, cause)
                self._warn_latch(event, stamp_ns)
                events = append_event(events, event)
        return events

    def _order_event(self, stamp_ns: int, chan: ChannelState, expected_pos: int) -> OrderError:
        """A round-robin transmission out of order: count it and latch WARN."""
        self._order_errors += 1
        event = OrderError(self.name, stamp_ns, chan.node, self._rr[expected_pos], chan.name)
        self._warn_latch(event, stamp_ns)
        return event

    def _persistence_event(self, stamp_ns: int, slot: int, channel: str) -> PersistenceError:
        """The node of ``slot`` skipped N transmissions (persistent N): count, latch WARN."""
        self._persistence_errors += 1
        event = PersistenceError(self.name, stamp_ns, self._nodes[slot], self._pn, self._pn,
                                 channel)
        self._warn_latch(event, stamp_ns)
        return event

    def _rr_check(self, stamp_ns: int, nodes: int, chans: list[int],
                  events: list | None) -> list | None:
        """Check the closed transmission ``nodes`` (bit set) against the round-robin order."""
        broken, expected, offending, self._rr_pos = rr_turns(self._rr_pos, nodes, self._rr_next)
        if broken:
            chan = next(self._channels[index] for index in chans
                        if self._channels[index].slot == offending)
            events = append_event(events, self._order_event(stamp_ns, chan, expected))
        return events

    def _close(self, events: list | None) -> list | None:
        """Close the open transmission: its round-robin order and the persistence counts."""
        nodes = self._tx_mask
        if not nodes:
            return events
        stamp, chans = self._last, self._tx_chans
        self._tx_mask = 0
        self._sent_nodes |= nodes
        if self._rr is not None:
            events = self._rr_check(stamp, nodes, chans, events)
        since, n, run = self._since, self._pn, self._max_run
        slot = 0
        for count in since:
            if nodes >> slot & 1:
                since[slot] = 0
            else:
                count += 1
                since[slot] = count
                if count > run:
                    run = count
                if n is not None and persistence_broken(count, n):
                    events = append_event(events, self._persistence_event(
                        stamp, slot, self._channels[chans[0]].name))
            slot += 1
        self._max_run = run
        return events
