"""Shared by the fleet tests and benchmarks/bench_fleet.py: generated bags and the network
namespace that a local Ray instance must run in on these machines.

A local Ray instance connects its processes over the machine's interface address even when
told ``_node_ip_address='127.0.0.1'``; inside a private network namespace with only loopback
up, every socket is on 127.0.0.1. So nothing here starts Ray except through
:func:`netns_argv` (``unshare -n`` then ``ip link set lo up``, which needs root).

Bags are written with the project's writer (:class:`mati_monitor.bag.BagWriter`) from CDR
bytes of ``std_msgs/msg/Header`` built with :mod:`struct` (what ``serialize_message`` gives,
checked in test_fleet.py), so that 50 k-message bags are quick to make.
"""

import functools
import os
import shutil
import struct
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

MS = 1_000_000
NS_PER_S = 1_000_000_000
#: First stamp of a generated bag.
BASE_NS = 1_765_000_000 * NS_PER_S + 123_456_789
TOPICS = ('/t/x1', '/t/x2')
HEADER = 'std_msgs/msg/Header'
LATENCY_NS = 2 * MS
_FRAME = b'base_link\x00'
_HEADER_CDR = struct.Struct(f'<4siII{len(_FRAME)}s')


def header_cdr(stamp_ns: int) -> bytes:
    """CDR (little endian) of a ``std_msgs/msg/Header`` with ``frame_id='base_link'``."""
    sec, nanosec = divmod(int(stamp_ns), NS_PER_S)
    return _HEADER_CDR.pack(b'\x00\x01\x00\x00', sec, nanosec, len(_FRAME), _FRAME)


def stamps_from_steps(steps_ns: Sequence[int], base_ns: int = BASE_NS) -> np.ndarray:
    """Stamps of a message plan: ``base_ns`` then the cumulative steps."""
    return base_ns + np.concatenate(([0], np.cumsum(np.asarray(steps_ns, dtype=np.int64))))


def write_bag(path: Path, steps_ns: Sequence[int], topics: Sequence[str] = TOPICS,
              base_ns: int = BASE_NS) -> Path:
    """Write a bag whose messages alternate over ``topics`` with the given stamp steps.

    The log (receive) time of each message is its stamp plus :data:`LATENCY_NS`.
    """
    from mati_monitor.bag import BagWriter

    stamps = stamps_from_steps(steps_ns, base_ns).tolist()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with BagWriter(path, fsync=False, chunk_size=1 << 20) as writer:
        for number, stamp in enumerate(stamps):
            writer.add_message(topics[number % len(topics)], HEADER, header_cdr(stamp),
                               stamp + LATENCY_NS, stamp)
    return path


def expected_violations(steps_ns: Sequence[int], mati_ns: int, topics: Sequence[str] = TOPICS,
                        base_ns: int = BASE_NS) -> list[dict]:
    """The violations replay must report for a plan of increasing stamps."""
    stamps = stamps_from_steps(steps_ns, base_ns).tolist()
    found = []
    for number in range(1, len(stamps)):
        interval = stamps[number] - stamps[number - 1]
        if interval > mati_ns:
            found.append({'stamp_ns': stamps[number], 'prev_stamp_ns': stamps[number - 1],
                          'interval_ns': interval, 'topic': topics[number % len(topics)],
                          'prev_topic': topics[(number - 1) % len(topics)]})
    return found


def write_config(path: Path, mati_s: float | None = None, model: Path | None = None,
                 delta: float | None = None, topics: Sequence[str] = TOPICS,
                 name: str = 'lp') -> Path:
    """A loop config with one loop over ``topics``: a fixed MATI, or a model to certify."""
    if (mati_s is None) == (model is None):
        raise ValueError('give mati_s or model')
    head = f'    mati: {mati_s!r}\n' if mati_s is not None else f'    model: {model}\n'
    if delta is not None:
        head += f'    delta: {delta!r}\n'
    chans = ''.join(f'      - {{topic: {topic}, type: {HEADER}, node: {number}}}\n'
                    for number, topic in enumerate(topics))
    path = Path(path)
    path.write_text(f'loops:\n  - name: {name}\n{head}    warn_ratio: 0.8\n'
                    f'    channels:\n{chans}')
    return path


def netns_argv(argv: Sequence[str]) -> list[str]:
    """``argv`` run in a private network namespace with only loopback up (needs root)."""
    return ['unshare', '-n', 'sh', '-c', 'ip link set lo up && exec "$@"', 'sh', *argv]


@functools.cache
def netns_problem() -> str | None:
    """None when :func:`netns_argv` works here, else why not (for a skip reason)."""
    if shutil.which('unshare') is None or shutil.which('ip') is None:
        return 'unshare or ip (util-linux, iproute2) is not installed'
    try:
        probe = subprocess.run(netns_argv(['ip', '-o', 'link', 'show', 'up']),
                               capture_output=True, text=True, timeout=20, check=False)
    except (OSError, subprocess.TimeoutExpired) as exc:
        return f'unshare -n failed: {exc}'
    if probe.returncode != 0:
        return f'unshare -n failed (root needed): {probe.stderr.strip()[:200]}'
    links = [line.split(':')[1].strip() for line in probe.stdout.splitlines() if ':' in line]
    if links != ['lo']:
        return f'the namespace has links up besides lo: {links}'
    return None


def mati_argv(*args: str) -> list[str]:
    """The ``mati`` command of this interpreter."""
    return [sys.executable, '-m', 'mati_monitor.cli', *map(str, args)]


def run_mati_in_netns(*args: str, env: dict | None = None, timeout: float = 300.0
                      ) -> subprocess.CompletedProcess:
    """Run ``mati ARGS`` inside the loopback-only namespace (the way to use a local Ray)."""
    problem = netns_problem()
    if problem is not None:
        raise RuntimeError(f'cannot run in a private network namespace: {problem}')
    return subprocess.run(netns_argv(mati_argv(*args)), capture_output=True, text=True,
                          timeout=timeout, env=env if env is not None else dict(os.environ),
                          check=False)
