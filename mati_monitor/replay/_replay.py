"""Replay recorded bags through the monitor core: the live node's verdict, offline.

Offline, a bag gets the verdict the live node would have given: for each loop of the config,
:func:`mati_monitor.plan.plan_loop` gives the MATI (the same number the node checks), the
loop's topics are read without deserialising a message (:meth:`Bag.arrivals
<mati_monitor.bag._reader.Bag.arrivals>`: header stamps straight from the CDR bytes, or the
receive time), merged in receive order as the node's callbacks saw them, and fed to the same
core, :class:`~mati_monitor.monitor.LoopMonitor`, through its vectorised
:meth:`~mati_monitor.monitor.LoopMonitor.observe_many`. No rclpy is needed.

A BAG is a ``.mcap`` file or a rosbag2 directory (``metadata.yaml`` plus ``.mcap`` files, or
just ``.mcap`` files such as the node's ``record: all`` split files), a rosbag2 sqlite3 bag
(``.db3`` file or directory) or a ROS 1 ``.bag`` file (read with ``rosbags``,
:mod:`mati_monitor.bag._rosbags_reader`); several BAGs are read one after the other as one
stream. The node's own evidence files are bags like any other.

The end of the bag
------------------
The node's watchdog reports a silence as soon as it exceeds the MATI, without waiting for the
next message. Replay does the same at the end of the recording: the end of the bag is the
largest log time of any message in the bags (any topic, e.g. the node's own ``/mati_status``
in an evidence file), and a loop whose newest transmission is more than its MATI before it
gets a final *silence* violation (``end_of_bag='silence'``, the default, as the node).
``end_of_bag='ignore'`` leaves it out (a bag cut short on purpose). A silence inside the bag
is one violation here as in the node, where it is found by the clock and the closing message
then only records its length.

Live records
------------
The node's evidence files (and ``record: all`` files) carry one ``mati_violation`` record per
violation it reported. Replay matches them to its own violations by the stamp of the
transmission before the gap (the same in both) and explains each one it does not find
(:meth:`LoopReplay.live_comparison`); the verdict (:func:`verdict`) is not OK while a live
record is unexplained by the bag.

The results are the records of ``_results``; the report, the verdict and the exit-code
policy are in ``_report``; the command line is ``mati replay``; its plot is
:func:`mati_monitor.plots.plot_replay`.
"""

import math
import os
import struct
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from mati_monitor.bag import VIOLATION_METADATA, open_bag
from mati_monitor.errors import BagError, ConfigError, MatiError
from mati_monitor.loops import STAMP_SOURCES, LoopConfig
from mati_monitor.monitor import (
    DelayExceeded,
    OrderError,
    PersistenceError,
    Violation,
)
from mati_monitor.plan import LoopPlan, monitor_for, plan_loop
from mati_monitor.replay._results import END_OF_BAG, LoopReplay, ReplayViolation, compare_live

__all__ = ['replay_bags', 'check_coverage', 'json_safe']

# --------------------------------------------------------------------------------------------
# Reading and checking


def _stamp_source(loop: LoopConfig, override: str | None) -> str:
    # The loop config holds one stamp source per loop (checked when it was parsed).
    return loop.stamp if override is None else override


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
    progress: Callable[[int, int, str], None] | None = None, end_of_bag: str = 'silence',
    on_skip: Callable[[str], None] | None = None,
    observe: Callable[..., None] | None = None,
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
    end_of_bag : {'silence', 'ignore'}
        ``'silence'`` (default, as the node's watchdog): a loop whose newest transmission is
        more than its MATI before the end of the bag (the largest log time of any message
        in the bags) gets a final silence violation; ``'ignore'``: not checked.
    on_skip : callable, optional
        When given, a loop none of whose topics is in any bag (e.g. the other loop of the
        node's config, replaying an evidence file of one loop) is skipped and
        ``on_skip(note)`` called with one line; without it such a loop is an error. A loop
        with only some of its topics in the bags is always an error.
    observe : callable, optional
        ``observe(loop, plan, stamps, channels, receive, end_ns)`` per loop checked, with
        the merged arrays the monitor is fed (``mati replay --annotate`` replays them again
        on the bag's time axis, :mod:`mati_monitor.replay._annotate`).

    Returns
    -------
    tuple of LoopReplay
        One per loop checked, in config order.

    Raises
    ------
    BagError
        For a missing, corrupt or truncated bag, a topic of a loop that no bag has (see
        ``on_skip``), no loop left to check, or a header stamp asked of a type without a
        header.
    ConfigError
        For a bad stamp source, ``end_of_bag`` or loop setting.
    """
    if stamp is not None and stamp not in STAMP_SOURCES:
        raise ConfigError(f'stamp must be header or receive, found {stamp!r}')
    if end_of_bag not in END_OF_BAG:
        raise ConfigError(f'end_of_bag must be silence or ignore, found {end_of_bag!r}')
    paths = [Path(path) for path in bag_paths]
    if not paths:
        raise ConfigError('no bag given')
    if plans is None:
        plans = [plan_loop(loop, use_cache=use_cache) for loop in loops]
    bags = _open_bags(paths)
    try:
        loops, plans = _present_loops(bags, paths, list(loops), list(plans), on_skip)
        sources = [_stamp_source(loop, stamp) for loop in loops]
        # One pass per bag and stamp source over the topics of all loops that use it.
        wanted = {source: list(dict.fromkeys(chan.topic for loop, src in zip(loops, sources,
                                                                               strict=True)
                                             if src == source for chan in loop.channels))
                  for source in set(sources)}
        total = sum(_count(bag, topics) for bag in bags for topics in wanted.values())
        # Topics whose header stamp the user asked for (--stamp header, or stamp: header in
        # the config): read even where the bag cannot tell whether the type has a header.
        assumed = frozenset(chan.topic for loop in loops for chan in loop.channels
                            if stamp == 'header' or (stamp is None and chan.stamp_given
                                                     and chan.stamp == 'header'))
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
                                    b.arrivals(t, s, on_malformed='drop', progress=r,
                                               assume_header=assumed))
                done += len(arrivals) + sum(arrivals.malformed)
                _check_counts(bag, path, arrivals)
                reads[source].append(arrivals)
        recorded = _recorded_violations(bags, paths)
        ends = [_guarded(path, bag.end_time_ns) for bag, path in zip(bags, paths, strict=True)]
    finally:
        for bag in bags:
            bag.close()
    ends = [end for end in ends if end is not None]
    end_ns = max(ends) if ends else None
    results = []
    for loop, plan, source in zip(loops, plans, sources, strict=True):
        if progress is not None:
            progress(total, total, f'replay: checking {loop.name}')
        results.append(_check_loop(loop, plan, source, reads[source],
                                   recorded.get(loop.name, []), end_of_bag, end_ns, observe))
    return tuple(results)


def _present_loops(bags: Sequence, paths: Sequence[Path], loops: list, plans: list,
                   on_skip: Callable[[str], None] | None) -> tuple[list, list]:
    """The loops (and plans) to check: refuse a missing topic, or skip an absent loop."""
    present = sorted({name for bag in bags for name in bag.topics})
    kept_loops, kept_plans = [], []
    for loop, plan in zip(loops, plans, strict=True):
        missing = [chan.topic for chan in loop.channels
                   if not any(chan.topic in bag.topics for bag in bags)]
        if missing and on_skip is not None and len(missing) == len(loop.channels):
            on_skip(f'loop {loop.name} skipped: none of its topics '
                    f'({", ".join(missing)}) is in {_describe(paths)}')
            continue
        if missing:
            raise BagError(f'{_describe(paths)}: no topic {missing[0]} of loop {loop.name} '
                           f'(the bag has {", ".join(present) or "no topics"})')
        kept_loops.append(loop)
        kept_plans.append(plan)
    if not kept_loops:
        raise BagError(f'{_describe(paths)}: no topic of any loop of the config (the bag has '
                       f'{", ".join(present) or "no topics"})')
    return kept_loops, kept_plans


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


def _recorded_violations(bags: Sequence, paths: Sequence[Path]) -> dict[str, list]:
    """Per loop, the ``mati_violation`` records of the bags (key-value mappings)."""
    records: dict[str, list] = {}
    for bag, path in zip(bags, paths, strict=True):
        for _, record in _guarded(path, lambda b=bag: b.metadata(VIOLATION_METADATA)):
            records.setdefault(record.get('loop', ''), []).append(record)
    return records


def _check_loop(loop: LoopConfig, plan: LoopPlan, source: str, reads: list,
                recorded: list, end_of_bag: str, end_ns: int | None,
                observe: Callable[..., None] | None = None) -> LoopReplay:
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
    if observe is not None:
        observe(loop, plan, stamps, chans, recv, end_ns)
    monitor = monitor_for(plan)
    exact = monitor.settings.reorder_window_ns == 0
    used = np.zeros(stamps.size, dtype=bool) if exact else None
    events = monitor.observe_many(stamps, chans, recv, used=used) + monitor.flush()
    newest = monitor.newest_ns
    now = newest if newest is not None else 0
    if end_of_bag == 'silence' and end_ns is not None:
        # As the node's watchdog at the last moment the recording saw (the receive clock,
        # which is the stamp clock of the loop).
        events += monitor.check_deadline(end_ns)
        now = max(now, end_ns)
    violations = tuple(
        ReplayViolation(event.stamp_ns, event.prev_stamp_ns, event.interval_ns,
                        event.channel or '', event.prev_channel, event.kind, event.mati_ns,
                        event.limit_ns)
        for event in events if isinstance(event, Violation))
    status = monitor.status(now)
    causes = {OrderError: 'order', PersistenceError: 'persistence', DelayExceeded: 'delay'}
    marks = tuple((causes[type(event)], event.stamp_ns) for event in events
                  if type(event) in causes)
    if exact:
        timeline = stamps[used]
        node_of = np.array([chan.node for chan in loop.channels], dtype=np.intp)
        timeline_nodes = node_of[chans[used]] if chans.size else np.zeros(0, dtype=np.intp)
    else:
        # Released in stamp order: the sorted distinct stamps the monitor could use (not
        # zero, within the stamp tolerance, from the start of measuring on), each for the
        # node of its first message (for the plot only; the verdict is the monitor's).
        settings = monitor.settings
        tolerance = settings.stamp_tolerance_ns
        tolerance = plan.mati_ns if tolerance is None else tolerance
        usable = (stamps > 0) & (np.abs(stamps - recv) <= tolerance)
        if settings.start_when_all_channels and usable.any():
            firsts = [np.flatnonzero(usable & (chans == index))[:1]
                      for index in range(len(loop.channels))]
            start = max(int(first[0]) for first in firsts) if all(f.size for f in firsts) \
                else stamps.size
            usable[:start] = False
        valid = np.flatnonzero(usable)
        timeline, first = np.unique(stamps[valid], return_index=True)
        node_of = np.array([chan.node for chan in loop.channels], dtype=np.intp)
        timeline_nodes = node_of[chans[valid[first]]] if timeline.size else \
            np.zeros(0, dtype=np.intp)
    live = compare_live(recorded, violations, int(timeline[0]) if timeline.size else None,
                         newest, end_of_bag)
    return LoopReplay(plan=plan, stamp=source, messages=int(stamps.size), malformed=malformed,
                      status=status, violations=violations, recorded_violations=len(recorded),
                      timeline_ns=timeline, timeline_exact=exact, live=live,
                      end_of_bag=end_of_bag, end_ns=end_ns, timeline_nodes=timeline_nodes,
                      assumption_events=marks,
                      first_left=tuple(monitor.intervals.cover.first_left))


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


def json_safe(value):
    """NaN and infinities are not JSON: None instead."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {key: json_safe(item) for key, item in value.items()}
    if isinstance(value, list):
        return [json_safe(item) for item in value]
    return value
