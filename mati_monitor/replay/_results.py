"""The results of a replay: one :class:`LoopReplay` per loop, its violations, the live records.

Plain records, built by :func:`mati_monitor.replay.replay_bags` and read by the reports
(``_report``) and ``mati fleet``.
"""

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from mati_monitor.monitor import LoopStatus
from mati_monitor.plan import LoopPlan, hypotheses_of
from mati_monitor.units import NS_PER_S, seconds

__all__ = ['END_OF_BAG', 'ReplayViolation', 'LiveComparison', 'compare_live', 'LoopReplay']

@dataclass(frozen=True)
class LiveComparison:
    """The node's ``mati_violation`` records of a loop against the replay's violations.

    Attributes
    ----------
    recorded : int
        Records of the loop in the bags.
    confirmed : int
        Records matched by a replay violation (same stamp before the gap).
    before_bag : int
        Records whose gap starts before the loop's first message in the bags (an evidence
        file's pre-trigger window did not reach back to it): not checkable here.
    end_ignored : int
        Final silences the node reported that ``--end-of-bag ignore`` left unchecked.
    unexplained : int
        Other records not found by replay (the node saw another sequence: messages it
        missed or got late, a stamp it rejected, or the bags lack messages it received).
    replay_only : int
        Replay violations without a record (the node reported more than
        ``max_violations_per_file``, or the bags hold messages the node did not see).
    """

    recorded: int = 0
    confirmed: int = 0
    before_bag: int = 0
    end_ignored: int = 0
    unexplained: int = 0
    replay_only: int = 0

    @property
    def agrees(self) -> bool:
        """Every record confirmed and every replay violation recorded."""
        return self.confirmed == self.recorded and not self.replay_only

    def explain(self) -> str:
        """One phrase: what the records say and why replay differs (empty when they agree)."""
        if not self.recorded or self.agrees:
            return ''
        parts = [f'{self.confirmed} found by replay']
        for count, why in ((self.before_bag, 'start(s) before the first message in the bags'),
                           (self.end_ignored, 'final silence(s) not checked with '
                                              '--end-of-bag ignore'),
                           (self.unexplained, 'not in the recorded messages (the node saw '
                                              'another sequence)')):
            if count:
                parts.append(f'{count} {why}')
        text = (f'the bags record {self.recorded} violation(s) reported live: '
                + ', '.join(parts))
        if self.replay_only:
            text += f'; {self.replay_only} violation(s) found by replay only'
        return text

    def as_dict(self) -> dict[str, object]:
        """JSON-ready counts with ``agrees``."""
        return {'recorded': self.recorded, 'confirmed': self.confirmed,
                'before_bag': self.before_bag, 'end_ignored': self.end_ignored,
                'unexplained': self.unexplained, 'replay_only': self.replay_only,
                'agrees': self.agrees}


def compare_live(records: list, violations: Sequence['ReplayViolation'], first_ns: int | None,
                  last_ns: int | None, end_of_bag: str) -> LiveComparison:
    """Match the node's records to the replay's violations by the stamp before the gap."""
    found = {violation.prev_stamp_ns for violation in violations}
    confirmed = before = ignored = unexplained = 0
    matched = set()
    for record in records:
        try:
            prev = int(record.get('prev_stamp_ns', ''))
        except ValueError:
            prev = None
        if prev is not None and prev in found:
            confirmed += 1
            matched.add(prev)
        elif prev is not None and first_ns is not None and prev < first_ns:
            before += 1
        elif record.get('kind') == 'silence' and end_of_bag == 'ignore' and prev == last_ns:
            ignored += 1
        else:
            unexplained += 1
    replay_only = sum(1 for violation in violations if violation.prev_stamp_ns not in matched)
    return LiveComparison(recorded=len(records), confirmed=confirmed, before_bag=before,
                          end_ignored=ignored, unexplained=unexplained,
                          replay_only=replay_only if records else 0)



#: ``end_of_bag``: a loop silent for more than its MATI at the end of the bag is a
#: violation (``silence``, as the node's watchdog), or is not checked (``ignore``).
END_OF_BAG = ('silence', 'ignore')


@dataclass(frozen=True)
class ReplayViolation:
    """One transmission (or silence) outside every certificate that covered the loop.

    Attributes
    ----------
    stamp_ns : int
        The stamp of the transmission that ended the interval.
    prev_stamp_ns : int
        The transmission before it.
    interval_ns : int
        ``stamp_ns - prev_stamp_ns`` (the delay for ``'delay'``, 0 for ``'merge'``).
    topic, prev_topic : str
        The channels of the two transmissions (``topic`` is ``''`` for a silence).
    kind : {'interval', 'silence', 'short', 'merge', 'delay'}
        As :class:`~mati_monitor.monitor.Violation`: ``'silence'``: the loop was silent from
        ``prev_stamp_ns`` to the end of the bag for ``interval_ns`` (> the MATI);
        ``stamp_ns`` is then its deadline ``prev_stamp_ns + MATI``, as the node reports it.
    mati_ns : int or None
        The largest MATI of the certificates that covered the loop until then.
    limit_ns : int or None
        The bound broken when it is not the MATI (h_min, the delay bound).
    """

    stamp_ns: int
    prev_stamp_ns: int
    interval_ns: int
    topic: str
    prev_topic: str
    kind: str = 'interval'
    mati_ns: int | None = None
    limit_ns: int | None = None

    @property
    def stamp_s(self) -> float:
        """``stamp_ns`` in seconds."""
        return self.stamp_ns / NS_PER_S

    @property
    def interval_s(self) -> float:
        """``interval_ns`` in seconds."""
        return self.interval_ns / NS_PER_S

    def as_dict(self) -> dict[str, object]:
        """JSON-ready facts (``stamp_s``, ``interval_s``, ``topic`` and the exact ns)."""
        return {'stamp_s': self.stamp_s, 'interval_s': self.interval_s,
                'topic': self.topic or None, 'kind': self.kind,
                'stamp_ns': self.stamp_ns, 'interval_ns': self.interval_ns,
                'prev_stamp_ns': self.prev_stamp_ns, 'prev_topic': self.prev_topic,
                'mati_s': seconds(self.mati_ns), 'limit_s': seconds(self.limit_ns)}


@dataclass(frozen=True)
class LoopReplay:
    """The verdict of one loop over the replayed bags.

    Attributes
    ----------
    plan : LoopPlan
        The loop's config and its MATI with provenance (as the node uses it).
    stamp : {'header', 'receive'}
        Where the transmission times came from.
    messages : int
        Messages of the loop's topics fed to the monitor.
    malformed : int
        Messages skipped because no header stamp could be read (the node skips them too).
    status : LoopStatus
        The monitor's final status, at the newest stamp.
    violations : tuple of ReplayViolation
        Every interval above the MATI, in order.
    recorded_violations : int
        ``mati_violation`` records of this loop in the bags (the node's evidence files and
        ``record: all`` files carry one per violation it reported, silences included).
    live : LiveComparison
        Those records against this replay's violations.
    end_of_bag : {'silence', 'ignore'}
        How the end of the bag was treated.
    end_ns : int or None
        The end of the bag (largest log time of any message), None without messages.
    timeline_ns : numpy.ndarray
        Stamps of the merged transmissions, in order (for the plot; not compared).
    timeline_exact : bool
        False for loops with a reorder window, whose timeline is the sorted stamps.
    timeline_nodes : numpy.ndarray
        The network node of each timeline stamp (the node of its first message), for the
        plot.
    assumption_events : tuple of (str, int)
        ``(cause, stamp_ns)`` of each RR order (``'order'``), persistence and delay
        (``max_delay_s``) error, in order (for the plot).
    first_left : tuple of (int or None)
        Per certificate of the plan (:func:`~mati_monitor.plan.hypotheses_of`, best first),
        the stamp of the first transmission that left its hypotheses (None: it covered the
        whole bag).
    """

    plan: LoopPlan
    stamp: str
    messages: int
    malformed: int
    status: LoopStatus
    violations: tuple[ReplayViolation, ...]
    recorded_violations: int = 0
    timeline_ns: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64),
                                    compare=False, repr=False)
    timeline_exact: bool = True
    live: LiveComparison = field(default_factory=LiveComparison)
    end_of_bag: str = 'silence'
    end_ns: int | None = None
    timeline_nodes: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.intp),
                                       compare=False, repr=False)
    assumption_events: tuple[tuple[str, int], ...] = field(default=(), compare=False,
                                                           repr=False)
    first_left: tuple[int | None, ...] = ()

    def certificates(self) -> list[dict[str, object]]:
        """``certificates`` of ``--json``: each with ``covered`` and ``left_at_stamp``."""
        bounds = self.plan.certificates
        hyps = hypotheses_of(self.plan)
        out = []
        for number, hyp in enumerate(sorted(hyps, key=lambda h: -h.mati_ns)):
            # Sorted as the monitor holds them (largest MATI first).
            bound = next((b for b in bounds if b.hypotheses == hyp.label), None)
            left = self.first_left[number] if number < len(self.first_left) else None
            out.append({
                'method': 'fixed' if bound is None else str(bound.method),
                'mati_s': hyp.mati_ns / NS_PER_S,
                'h_min_s': hyp.h_min_ns / NS_PER_S if hyp.h_min_ns else None,
                'mad_s': seconds(hyp.mad_ns),
                'protocol': self.plan.protocol_name if bound is None else bound.protocol,
                'merges': hyp.merges, 'label': hyp.label,
                'covered': left is None, 'left_at_stamp': seconds(left),
                'left_at_stamp_ns': left})
        return out

    @property
    def name(self) -> str:
        """Loop name."""
        return self.plan.config.name

    @property
    def mati_ns(self) -> int:
        """The MATI checked against, in ns."""
        return self.plan.mati_ns

    @property
    def delays_measured(self) -> bool:
        """Whether delays exist: header stamps (with ``stamp: receive`` the delay is 0)."""
        return self.stamp == 'header'

    @property
    def mati_observed_s(self) -> float | None:
        """The certified MATI for the persistence observed in the bag (None: unknown)."""
        return seconds(self.status.mati_observed_ns)

    @property
    def assumption_errors(self) -> dict[str, int]:
        """Counts of events that break an assumption of the certificate (not near misses).

        RR order and persistence errors (the protocol, shared by every certificate), delays
        above ``max_delay_s``, and stamps rejected as future or stale (the clock assumption
        of ``stamp: header``). Intervals, merges and delays outside every covering
        certificate are violations.
        """
        status = self.status
        return {'order_errors': status.order_errors,
                'persistence_errors': status.persistence_errors,
                'delay_warnings': status.delay_warnings,
                'future_stamps': status.future_stamps, 'stale_stamps': status.stale_stamps}

    def as_dict(self) -> dict[str, object]:
        """JSON-ready summary: the keys of ``--json`` for one loop."""
        status = self.status
        delays = self.delays_measured
        return {
            'name': self.name,
            'mati_s': self.plan.mati_s,
            'transmissions': status.transmissions,
            'max_interval_s': seconds(status.max_interval_ns),
            'p99_interval_s': seconds(status.p99_interval_ns),
            'warnings': status.warnings,
            'violations': [violation.as_dict() for violation in self.violations],
            'mati_ns': self.plan.mati_ns,
            'warn_s': seconds(status.warn_ns),
            'method': self.plan.method,
            'verified': self.plan.verified,
            # The best certificate's range (null where it has none); every certificate is
            # in 'certificates', those covering the end of the bag in 'covered_by'.
            'h_min_s': self.plan.h_min_s,
            'mad_s': self.plan.mad_s,
            'delta': self.plan.delta,
            'stamp': self.stamp,
            'messages': self.messages,
            'malformed': self.malformed,
            'mean_interval_s': seconds(status.mean_interval_ns),
            'p50_interval_s': seconds(status.p50_interval_ns),
            'last_interval_s': seconds(status.last_interval_ns),
            'worst_ratio': status.worst_ratio,
            'violation_count': len(self.violations),
            'duplicates': status.duplicates,
            'late': status.late,
            'zero_stamps': status.zero_stamps,
            'resets': status.resets,
            'order_errors': status.order_errors,
            'recorded_violations': self.recorded_violations,
            'max_delay_s': seconds(status.max_delay_ns) if delays else None,
            'p99_delay_s': seconds(status.p99_delay_ns) if delays else None,
            'observed_N': status.observed_n,
            'mati_observed_s': self.mati_observed_s,
            'protocol_checked': self.plan.protocol_checked,
            'persistent_N': self.plan.persistent_n,
            'warn_intervals': status.warn_intervals,
            'persistence_errors': status.persistence_errors,
            'delay_warnings': status.delay_warnings,
            'short_intervals': status.short_intervals,
            'merge_violations': status.merge_violations,
            'delay_violations': status.delay_violations,
            'certificates': self.certificates(),
            'covered_by': list(status.covered_by),
            'future_stamps': status.future_stamps,
            'stale_stamps': status.stale_stamps,
            'end_of_bag': self.end_of_bag,
            'end_of_bag_s': seconds(self.end_ns),
            'live': self.live.as_dict(),
            'channels': [{'topic': chan.name, 'node': chan.node, 'messages': chan.messages,
                          'max_interval_s': seconds(chan.max_interval_ns),
                          'max_delay_s': seconds(chan.max_delay_ns) if delays else None,
                          'future_stamps': chan.future_stamps,
                          'stale_stamps': chan.stale_stamps}
                         for chan in status.channels],
        }
