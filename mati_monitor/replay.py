"""Replay recorded bags through the monitor core: the live node's verdict, offline.

Offline, a bag gets the verdict the live node would have given: for each loop of the config,
:func:`mati_monitor.plan.plan_loop` gives the MATI (the same number the node checks), the
loop's topics are read without deserialising a message (:meth:`Bag.arrivals
<mati_monitor.bag.reader.Bag.arrivals>`: header stamps straight from the CDR bytes, or the
receive time), merged in receive order as the node's callbacks saw them, and fed to the same
core, :class:`~mati_monitor.monitor.core.LoopMonitor`, through its vectorised
:meth:`~mati_monitor.monitor.core.LoopMonitor.observe_many`. No rclpy is needed.

A BAG is a ``.mcap`` file or a rosbag2 directory (``metadata.yaml`` plus ``.mcap`` files, or
just ``.mcap`` files such as the node's ``record: all`` split files); several BAGs are read
one after the other as one stream. The node's own evidence files are bags like any other.

What replay cannot see
----------------------
A bag holds messages, not the clock between them: a silence after the last message of a bag
is not reported (the node's watchdog reports it once it exceeds the MATI). A silence inside
the bag is one violation here as in the node, where it is found by the clock and the closing
message then only records its length.

The command line (``mati replay``) is :mod:`mati_monitor.cli.replay`; its plot is
:func:`mati_monitor.cli.plots.plot_replay`.
"""

import math
import os
import struct
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mati_monitor.bag import VIOLATION_METADATA, open_bag
from mati_monitor.errors import BagError, ConfigError, MatiError
from mati_monitor.loops import STAMP_SOURCES, LoopConfig, monitor_for
from mati_monitor.monitor import LoopStatus, Violation
from mati_monitor.plan import LoopPlan, plan_loop
from mati_monitor.units import (
    NS_PER_S,
    format_interval_exact,
    format_seconds,
    format_stamp_exact,
    seconds,
)

__all__ = ['ReplayViolation', 'LoopReplay', 'replay_bags', 'check_coverage', 'format_report',
           'report_json', 'json_safe', 'TABLE_VIOLATIONS']

#: Violations listed per loop in the table (all of them are in ``--json``).
TABLE_VIOLATIONS = 20


@dataclass(frozen=True)
class ReplayViolation:
    """One interval longer than the MATI.

    Attributes
    ----------
    stamp_ns : int
        The stamp of the transmission that ended the interval.
    prev_stamp_ns : int
        The transmission before it.
    interval_ns : int
        ``stamp_ns - prev_stamp_ns`` (> the MATI).
    topic, prev_topic : str
        The channels of the two transmissions.
    """

    stamp_ns: int
    prev_stamp_ns: int
    interval_ns: int
    topic: str
    prev_topic: str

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
        return {'stamp_s': self.stamp_s, 'interval_s': self.interval_s, 'topic': self.topic,
                'stamp_ns': self.stamp_ns, 'interval_ns': self.interval_ns,
                'prev_stamp_ns': self.prev_stamp_ns, 'prev_topic': self.prev_topic}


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
    timeline_ns : numpy.ndarray
        Stamps of the merged transmissions, in order (for the plot; not compared).
    timeline_exact : bool
        False for loops with a reorder window, whose timeline is the sorted stamps.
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

    @property
    def name(self) -> str:
        """Loop name."""
        return self.plan.config.name

    @property
    def mati_ns(self) -> int:
        """The MATI checked against, in ns."""
        return self.plan.mati_ns

    def as_dict(self) -> dict[str, object]:
        """JSON-ready summary: the keys of ``--json`` for one loop."""
        status = self.status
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
            'channels': [{'topic': chan.name, 'node': chan.node, 'messages': chan.messages,
                          'max_interval_s': seconds(chan.max_interval_ns)}
                         for chan in status.channels],
        }


# --------------------------------------------------------------------------------------------
# Reading and checking


def _stamp_source(loop: LoopConfig, override: str | None) -> str:
    if override is not None:
        return override
    sources = {chan.stamp for chan in loop.channels}
    if len(sources) > 1:
        # As the node: one loop, one clock.
        raise ConfigError(f'loop {loop.name}: all channels of a loop must use the same stamp '
                          'source (header or receive); or give --stamp')
    return sources.pop()


def _open_bags(paths: Sequence[Path]) -> list:
    bags = []
    try:
        for path in paths:
            bags.append(_guarded(path, lambda p=path: open_bag(p)))
    except BaseException:
        for bag in bags:
            bag.close()
        raise
    return bags


def _guarded(path: Path, action: Callable):
    """Run a bag operation; a low-level failure on damaged input becomes a BagError."""
    try:
        return action()
    except MatiError:
        raise
    except (OSError, ValueError, IndexError, KeyError, struct.error, OverflowError) as exc:
        text = ' '.join(str(exc).split()) or type(exc).__name__
        raise BagError(f'{path}: corrupt or unreadable bag: {text}') from None


def _describe(paths: Sequence[Path]) -> str:
    return str(paths[0]) if len(paths) == 1 else f'none of {", ".join(map(str, paths))}'


def replay_bags(
    bag_paths: Sequence[str | os.PathLike], loops: Sequence[LoopConfig], *,
    stamp: str | None = None, use_cache: bool = True, plans: Sequence[LoopPlan] | None = None,
    progress: Callable[[int, int, str], None] | None = None,
) -> tuple[LoopReplay, ...]:
    """Replay bags through the monitor core, loop by loop.

    Parameters
    ----------
    bag_paths : sequence of path
        ``.mcap`` files or rosbag2 directories, read in this order as one stream.
    loops : sequence of LoopConfig
        From :func:`mati_monitor.loops.load_loops`.
    stamp : {'header', 'receive'}, optional
        Override the channels' stamp source.
    use_cache : bool
        Use the certificate cache in :func:`mati_monitor.plan.plan_loop`.
    plans : sequence of LoopPlan, optional
        The loops' plans when already made (one per loop, same order).
    progress : callable, optional
        ``progress(done, total, label)`` in messages, while reading.

    Returns
    -------
    tuple of LoopReplay
        One per loop, in config order.

    Raises
    ------
    BagError
        For a missing, corrupt or truncated bag, a topic of a loop that no bag has, or a
        header stamp asked of a type without a header.
    ConfigError
        For a bad stamp source or loop setting.
    """
    if stamp is not None and stamp not in STAMP_SOURCES:
        raise ConfigError(f'stamp must be header or receive, found {stamp!r}')
    paths = [Path(path) for path in bag_paths]
    if not paths:
        raise ConfigError('no bag given')
    if plans is None:
        plans = [plan_loop(loop, use_cache=use_cache) for loop in loops]
    sources = [_stamp_source(loop, stamp) for loop in loops]
    bags = _open_bags(paths)
    try:
        for loop in loops:
            for chan in loop.channels:
                if not any(chan.topic in bag.topics for bag in bags):
                    present = sorted({name for bag in bags for name in bag.topics})
                    raise BagError(f'{_describe(paths)}: no topic {chan.topic} of loop '
                                   f'{loop.name} (the bag has '
                                   f'{", ".join(present) or "no topics"})')
        # One pass per bag and stamp source over the topics of all loops that use it.
        wanted = {source: list(dict.fromkeys(chan.topic for loop, src in zip(loops, sources,
                                                                               strict=True)
                                             if src == source for chan in loop.channels))
                  for source in set(sources)}
        total = sum(_count(bag, topics) for bag in bags for topics in wanted.values())
        reads: dict[str, list] = {source: [] for source in wanted}
        done = 0
        for bag, path in zip(bags, paths, strict=True):
            for source, topics in wanted.items():
                present = [topic for topic in topics if topic in bag.topics]
                if not present:
                    continue
                offset = done

                def report(count: int, offset: int = offset, path: Path = path) -> None:
                    if progress is not None:
                        progress(offset + count, total, f'replay: reading {path.name}')

                arrivals = _guarded(path, lambda b=bag, t=present, s=source, r=report:
                                    b.arrivals(t, s, on_malformed='drop', progress=r))
                done += len(arrivals) + sum(arrivals.malformed)
                _check_counts(bag, path, arrivals)
                reads[source].append(arrivals)
        recorded = _recorded_violations(bags, paths)
    finally:
        for bag in bags:
            bag.close()
    results = []
    for loop, plan, source in zip(loops, plans, sources, strict=True):
        if progress is not None:
            progress(total, total, f'replay: checking {loop.name}')
        results.append(_check_loop(loop, plan, source, reads[source],
                                   recorded.get(loop.name, 0)))
    return tuple(results)


def _check_counts(bag, path: Path, arrivals) -> None:
    """Messages read per topic must match the bag's statistics record, when it has one.

    A damaged opcode makes a whole chunk look like an unknown record, which MCAP readers
    skip: without this check its messages would be silently missing from the verdict.
    """
    read = np.bincount(arrivals.topic_index, minlength=len(arrivals.topics))
    for topic, count, dropped in zip(arrivals.topics, read.tolist(), arrivals.malformed,
                                     strict=True):
        expected = bag.topic_info(topic).message_count
        if expected is not None and expected != count + dropped:
            raise BagError(f'{path}: {count + dropped} message(s) of {topic} found but the '
                           f'statistics record {expected} (corrupt file)')


def _count(bag, topics: Sequence[str]) -> int:
    counts = [bag.topic_info(topic).message_count for topic in topics if topic in bag.topics]
    return sum(count or 0 for count in counts)


def _recorded_violations(bags: Sequence, paths: Sequence[Path]) -> dict[str, int]:
    counts: dict[str, int] = {}
    for bag, path in zip(bags, paths, strict=True):
        for _, record in _guarded(path, lambda b=bag: b.metadata(VIOLATION_METADATA)):
            loop = record.get('loop', '')
            counts[loop] = counts.get(loop, 0) + 1
    return counts


def _check_loop(loop: LoopConfig, plan: LoopPlan, source: str, reads: list,
                recorded: int) -> LoopReplay:
    """Merge the loop's channels from every read (in bag order) and run the monitor."""
    channel_of = {chan.topic: index for index, chan in enumerate(loop.channels)}
    stamps, chans, recv = [], [], []
    malformed = 0
    for arrivals in reads:
        table = np.array([channel_of.get(topic, -1) for topic in arrivals.topics],
                         dtype=np.intp)
        malformed += sum(count for topic, count in zip(arrivals.topics, arrivals.malformed,
                                                       strict=True) if topic in channel_of)
        index = table[arrivals.topic_index]
        keep = index >= 0
        if keep.all():
            stamps.append(arrivals.stamp_ns)
            chans.append(index)
            recv.append(arrivals.log_time_ns)
        else:
            stamps.append(arrivals.stamp_ns[keep])
            chans.append(index[keep])
            recv.append(arrivals.log_time_ns[keep])
    empty = np.zeros(0, dtype=np.int64)
    stamps = np.concatenate(stamps) if stamps else empty
    chans = np.concatenate(chans) if chans else empty
    recv = np.concatenate(recv) if recv else empty
    monitor = monitor_for(loop, plan.mati_ns, plan.protocol)
    exact = monitor.settings.reorder_window_ns == 0
    used = np.zeros(stamps.size, dtype=bool) if exact else None
    events = monitor.observe_many(stamps, chans, recv, used=used) + monitor.flush()
    violations = tuple(
        ReplayViolation(event.stamp_ns, event.prev_stamp_ns, event.interval_ns,
                        event.channel, event.prev_channel)
        for event in events if isinstance(event, Violation))
    newest = monitor.newest_ns
    status = monitor.status(newest if newest is not None else 0)
    if exact:
        timeline = stamps[used]
    else:
        timeline = np.unique(stamps[stamps > 0])
    return LoopReplay(plan=plan, stamp=source, messages=int(stamps.size), malformed=malformed,
                      status=status, violations=violations, recorded_violations=recorded,
                      timeline_ns=timeline, timeline_exact=exact)


def check_coverage(results: Sequence[LoopReplay]) -> list[str]:
    """Refuse a verdict that checked nothing; return warnings about weak coverage.

    A loop with fewer than two transmissions has no interval that could be checked, so "no
    violation" would be a pass by default (e.g. every message malformed or zero-stamped).

    Returns
    -------
    list of str
        One line per loop more than half of whose messages were malformed (skipped).

    Raises
    ------
    BagError
        Naming every loop with fewer than two transmissions, with why its messages did not
        count.
    """
    empty, warnings = [], []
    for result in results:
        status = result.status
        total = result.messages + result.malformed
        if status.transmissions < 2:
            empty.append(f'loop {result.name}: no interval could be checked: '
                         f'{status.transmissions} transmissions ({result.malformed} '
                         f'malformed, {status.zero_stamps} zero stamps) in the bag(s)')
        elif 2 * result.malformed > total:
            warnings.append(f'loop {result.name}: {result.malformed} of {total} message(s) '
                            'malformed (no readable header stamp), skipped; the verdict '
                            'covers the rest only')
    if empty:
        raise BagError('; '.join(empty))
    return warnings


# --------------------------------------------------------------------------------------------
# Output


def _provenance(plan: LoopPlan) -> str:
    if plan.method == 'fixed':
        return 'fixed in the config, not certified here'
    delta = f'delta {plan.delta:g}, ' if plan.delta is not None else ''
    return f'{delta}{plan.method}, verified {plan.verified}, certificate {plan.origin}'


def format_report(results: Sequence[LoopReplay], bag_paths: Sequence[str | os.PathLike],
                  limit: int = TABLE_VIOLATIONS) -> str:
    """Return the text report: a block per loop and a verdict line.

    Parameters
    ----------
    results : sequence of LoopReplay
    bag_paths : sequence of path
        The bags, named in the heading.
    limit : int
        Violations listed per loop; the rest are counted in a ``... and N more`` line.
    """
    names = ', '.join(str(path) for path in bag_paths)
    lines = [f'replay of {names}']
    total = 0
    for result in results:
        status = result.status
        mati = result.plan.mati_s
        total += len(result.violations)
        topics = ', '.join(chan.topic for chan in result.plan.config.channels)
        lines.append('')
        lines.append(f'loop {result.name}: MATI {mati:.6g} s ({_provenance(result.plan)})')
        lines.append(f'  topics {topics}; stamp {result.stamp}')
        extras = [f'{value} {label}' for value, label in (
            (status.duplicates, 'duplicate(s)'), (status.late, 'late'),
            (status.zero_stamps, 'zero stamp(s)'), (result.malformed, 'malformed'),
            (status.resets, 'clock reset(s)'), (status.order_errors, 'order error(s)'))
            if value]
        lines.append(f'  messages {result.messages}, transmissions {status.transmissions}'
                     + (f' ({", ".join(extras)})' if extras else ''))
        ratio = '' if status.worst_ratio is None else f' = {status.worst_ratio:.3g} x MATI'
        lines.append(f'  interval max {format_seconds(status.max_interval_ns, 6)} s{ratio}, '
                     f'p99 {format_seconds(status.p99_interval_ns, 6)} s, '
                     f'mean {format_seconds(status.mean_interval_ns, 6)} s')
        warn = format_seconds(status.warn_ns, 6)
        lines.append(f'  warnings {status.warnings} (interval >= {warn} s = '
                     f'{result.plan.config.warn_ratio:g} x MATI)')
        if result.recorded_violations:
            lines.append(f'  the bags record {result.recorded_violations} violation(s) '
                         'reported live (mati_violation records)')
        if not result.violations:
            lines.append('  violations 0: OK')
            continue
        lines.append(f'  violations {len(result.violations)}: VIOLATED')
        rows = [('stamp [s]', 'interval [s]', 'x MATI', 'topic', 'after')]
        for violation in result.violations[:limit]:
            rows.append((format_stamp_exact(violation.stamp_ns),
                         format_interval_exact(violation.interval_ns),
                         f'{violation.interval_ns / result.mati_ns:.3f}', violation.topic,
                         violation.prev_topic))
        widths = [max(len(row[col]) for row in rows) for col in range(len(rows[0]))]
        for row in rows:
            lines.append('    ' + '  '.join(cell.ljust(width) for cell, width
                                            in zip(row, widths, strict=True)).rstrip())
        if len(result.violations) > limit:
            lines.append(f'    ... and {len(result.violations) - limit} more')
    bad = sum(1 for result in results if result.violations)
    lines.append('')
    if total:
        lines.append(f'verdict: {total} violation(s) of the MATI in {bad} of {len(results)} '
                     'loop(s)')
    else:
        lines.append(f'verdict: no violation of the MATI in {len(results)} loop(s)')
    return '\n'.join(lines)


def report_json(results: Sequence[LoopReplay],
                bag_paths: Sequence[str | os.PathLike]) -> dict[str, object]:
    """Return the ``--json`` document: ``{"loops": [...], ...}``."""
    return {'loops': [result.as_dict() for result in results],
            'bags': [str(path) for path in bag_paths],
            'violations': sum(len(result.violations) for result in results)}


def json_safe(value):
    """NaN and infinities are not JSON: None instead."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {key: json_safe(item) for key, item in value.items()}
    if isinstance(value, list):
        return [json_safe(item) for item in value]
    return value
