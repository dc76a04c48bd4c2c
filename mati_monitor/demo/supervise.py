"""Run the paper's Example 2 as a networked control loop over ROS 2, watched by the monitor.

``mati demo`` certifies the MATI of Example 2 (Hertneck & Allgoewer, IFAC 2021, Table 1,
delta = 0.1) for the chosen protocol, then starts on loopback, each in its own process, the
plant, the network and the controller of :mod:`mati_monitor.demo.nodes` and the real
``mati_monitor`` node with event recording. The network draws its transmission intervals
from a seeded distribution, mostly 0.3-0.9 x MATI with occasional excursions to
1.1-1.5 x MATI; the terminal shows the monitor's verdicts on ``/mati_status`` live, and the run
ends (after ``--duration`` or on Ctrl-C) with a summary that compares the violations the
monitor reported with the intervals the network actually produced.

Files in ``--out``: ``demo.png`` (states and intervals against the MATI), ``summary.json``,
``schedule.csv`` (every transmission: stamp, node, interval, how late it was published),
``plant.csv`` (the state), ``plant_stats.json``, ``evidence/<loop>/*.mcap`` (the monitor's
evidence around violations) and ``logs/*.log`` (one per process).

Why the comparison is exact
---------------------------
- The monitor checks header stamps, and the network stamps each transmission with its
  scheduled instant, so both see the same integer-nanosecond intervals; no interval is drawn
  within ``BAND_NS`` of the MATI.
- The network waits until the monitor and the controller have subscribed, and the first
  ``WARMUP_S`` and the last ``QUIET_S`` of the run have no excursions. The monitor is stopped
  first, while the network still transmits, so the end of the run is no silence; every
  violation was published at once and is in the monitor's last status.
- Only gaps whose deadline (previous stamp + MATI) had passed at the monitor's last status are
  compared (this matters only for a run cut short by Ctrl-C).
- Real time can still intervene on a very busy machine. A transmission the network published
  after its gap's deadline is a silence longer than the MATI in real time (the monitor must
  flag it, and the controller held the old value that long): it is counted as produced and
  listed as a late delivery. A violation for a gap that was short and published in time means
  the monitor itself was stalled past the deadline: the summary says so, and it is a mismatch.

Exit codes: 0 when the monitor's verdicts match the produced intervals, 1 when they do not or a
process failed, 2 for bad input, 130 after Ctrl-C (the summary is printed all the same).
"""

import argparse
import csv
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from mati_monitor.errors import EXIT_INTERRUPTED, EXIT_OK, ConfigError
from mati_monitor.units import NS_PER_S

__all__ = ['add_arguments', 'run', 'ScheduleSettings', 'TransmissionSchedule', 'DemoResult',
           'demo_config', 'format_table', 'NS_PER_S']

DEFAULT_DURATION_S = 20.0
MIN_DURATION_S = 4.0
#: No excursions in the first and the last seconds of the run (see the module docstring).
WARMUP_S = 1.0
QUIET_S = 1.5
#: No drawn interval is within this of the MATI: the verdict of every interval is clear-cut.
BAND_NS = 2_000_000
#: The monitor's periodic status, fast enough for a live table.
STATUS_PERIOD_S = 0.25
#: Seconds to wait for the first transmission (certification, discovery, start-up).
START_TIMEOUT_S = 45.0
#: Live table refresh on a terminal, and the plain-line period otherwise.
TTY_REFRESH_S = 0.3
PLAIN_REFRESH_S = 2.0
EXIT_MISMATCH = 1

_CONFIGS = {'TOD': 'loops_example2.yaml', 'RR': 'loops_demo_rr.yaml'}
_LEVELS = {0: 'OK', 1: 'WARN', 2: 'ERROR', 3: 'STALE'}
_COLOURS = {'OK': '\x1b[32m', 'WARN': '\x1b[33m', 'ERROR': '\x1b[31;1m', 'STALE': '\x1b[2m'}
_PR_SET_PDEATHSIG = 1


# ---------------------------------------------------------------------- the schedule

@dataclass(frozen=True)
class ScheduleSettings:
    """The network's interval distribution (integer nanoseconds).

    Attributes
    ----------
    mati_ns : int
        The certified MATI the intervals are drawn around.
    seed : int
        Seed of the generator: equal settings give equal schedules.
    warmup_ns, excursion_end_ns : int
        Excursions only for intervals that start at or after ``warmup_ns`` and end by
        ``excursion_end_ns`` (offsets from the first transmission).
    safe_ratio, excursion_ratio : (float, float)
        Uniform ranges of an interval, as multiples of the MATI.
    excursion_probability : float
        Probability that an interval is drawn from the excursion range.
    band_ns : int
        No interval is within this of the MATI.

    Raises
    ------
    ConfigError
        If a range reaches into the band around the MATI, or a value is out of range.
    """

    mati_ns: int
    seed: int = 1
    warmup_ns: int = round(WARMUP_S * NS_PER_S)
    excursion_end_ns: int = round((DEFAULT_DURATION_S - QUIET_S) * NS_PER_S)
    safe_ratio: tuple[float, float] = (0.3, 0.9)
    excursion_ratio: tuple[float, float] = (1.1, 1.5)
    excursion_probability: float = 0.08
    band_ns: int = BAND_NS

    def __post_init__(self) -> None:
        if self.mati_ns <= 0:
            raise ConfigError(f'schedule mati_ns must be > 0, found {self.mati_ns}')
        low, high = self.safe_ratio
        if not 0.0 < low <= high or high * self.mati_ns >= self.mati_ns - self.band_ns:
            raise ConfigError(f'schedule safe_ratio {self.safe_ratio} must lie in (0, 1) and '
                              f'end {self.band_ns} ns below the MATI')
        low, high = self.excursion_ratio
        if not low <= high or low * self.mati_ns <= self.mati_ns + self.band_ns:
            raise ConfigError(f'schedule excursion_ratio {self.excursion_ratio} must start '
                              f'{self.band_ns} ns above the MATI')
        if not 0.0 <= self.excursion_probability <= 1.0:
            raise ConfigError('schedule excursion_probability must be in [0, 1], found '
                              f'{self.excursion_probability}')

    def phase(self, offset_ns: int) -> str:
        """``'warmup'``, ``'main'`` (excursions allowed) or ``'tail'`` at this offset."""
        if offset_ns < self.warmup_ns:
            return 'warmup'
        return 'main' if offset_ns < self.excursion_end_ns else 'tail'


class TransmissionSchedule:
    """Seeded transmission intervals: mostly safe, sometimes longer than the MATI.

    Every call of :meth:`next_interval_ns` draws the same random numbers whether or not an
    excursion is allowed at that time, so the schedule depends on the settings only.
    """

    def __init__(self, settings: ScheduleSettings) -> None:
        self.settings = settings
        self._rng = np.random.default_rng(settings.seed)
        self._elapsed_ns = 0

    def next_interval_ns(self) -> int:
        """The interval from the current transmission to the next one."""
        s = self.settings
        excursion = self._rng.random() < s.excursion_probability
        safe_ns = round(self._rng.uniform(*s.safe_ratio) * s.mati_ns)
        long_ns = round(self._rng.uniform(*s.excursion_ratio) * s.mati_ns)
        start = self._elapsed_ns
        interval = safe_ns
        if excursion and start >= s.warmup_ns and start + long_ns <= s.excursion_end_ns:
            interval = long_ns
        self._elapsed_ns += interval
        return interval

    def intervals(self, count: int) -> list[int]:
        """The next ``count`` intervals."""
        return [self.next_interval_ns() for _ in range(count)]


# ---------------------------------------------------------------------- command line

def _duration(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'expected seconds, found {text!r}') from None
    if not math.isfinite(value) or value < MIN_DURATION_S:
        raise argparse.ArgumentTypeError(f'the duration must be >= {MIN_DURATION_S:g} s, '
                                         f'found {text!r}')
    return value


def _integer(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'expected an integer, found {text!r}') from None


def _seed(text: str) -> int:
    value = _integer(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f'the seed must be >= 0, found {text!r}')
    return value


def _domain(text: str) -> int:
    value = _integer(text)
    if not 0 <= value <= 232:
        raise argparse.ArgumentTypeError(f'ROS_DOMAIN_ID must be in 0..232, found {text!r}')
    return value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``mati demo``."""
    parser.add_argument('--duration', type=_duration, default=DEFAULT_DURATION_S, metavar='S',
                        help=f'seconds of transmissions (default {DEFAULT_DURATION_S:g}, at '
                             f'least {MIN_DURATION_S:g})')
    parser.add_argument('--protocol', type=str.upper, choices=tuple(_CONFIGS), default='TOD',
                        help='scheduling protocol: TOD (try-once-discard, default) or RR '
                             '(round robin)')
    parser.add_argument('--seed', type=_seed, default=1, metavar='N',
                        help='seed of the transmission intervals (default 1)')
    parser.add_argument('--out', type=Path, default=Path('mati_demo'), metavar='DIR',
                        help='output directory (default ./mati_demo); must be empty or hold '
                             'an earlier demo, whose files are replaced')
    parser.add_argument('--domain-id', type=_domain, metavar='ID',
                        help='ROS_DOMAIN_ID of all demo processes (default: $ROS_DOMAIN_ID, '
                             'else 0)')


def config_dir() -> Path:
    """The shipped ``config/`` directory (source tree, or ``share/mati_monitor/config``)."""
    candidates = [Path(__file__).resolve().parents[2] / 'config',
                  Path(sys.prefix) / 'share' / 'mati_monitor' / 'config']
    try:
        from ament_index_python.packages import get_package_share_directory
        candidates.append(Path(get_package_share_directory('mati_monitor')) / 'config')
    except Exception:  # noqa: BLE001 - no ament index outside a ROS install
        pass
    for candidate in candidates:
        if (candidate / _CONFIGS['TOD']).is_file():
            return candidate
    raise ConfigError('the shipped config directory (with loops_example2.yaml) was not found '
                      'in ' + ', '.join(str(c) for c in candidates))


def demo_config(protocol: str) -> Path:
    """The loop config the demo's monitor runs with for ``protocol``."""
    return config_dir() / _CONFIGS[protocol]


_OUTPUTS = ('demo.png', 'summary.json', 'schedule.csv', 'plant.csv', 'plant_stats.json')
_MARKER = '.mati_demo'


def _prepare_out(out: Path) -> Path:
    """Create ``out``, or clear the files of an earlier demo in it; refuse anything else."""
    out = out.expanduser().absolute()
    if out.exists() and not out.is_dir():
        raise ConfigError(f'--out {out} exists and is not a directory')
    if out.is_dir() and any(out.iterdir()):
        if not (out / _MARKER).is_file():
            raise ConfigError(f'--out {out} is not empty and holds no earlier demo: choose '
                              'another directory')
        for name in _OUTPUTS:
            (out / name).unlink(missing_ok=True)
        for pattern in ('evidence/*/*.mcap', 'evidence/*/*.part', 'logs/*.log'):
            for path in out.glob(pattern):
                path.unlink()
    (out / 'logs').mkdir(parents=True, exist_ok=True)
    (out / 'evidence').mkdir(exist_ok=True)
    (out / _MARKER).write_text('written by mati demo; its files here are replaced by the next '
                               'run\n', encoding='utf-8')
    return out


# ---------------------------------------------------------------------- child processes

def _death_signal():
    """A preexec function that makes a child get SIGTERM when the demo dies (Linux)."""
    if not sys.platform.startswith('linux'):
        return None
    import ctypes

    try:
        prctl = ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None

    def preexec() -> None:
        prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)

    return preexec


class _Processes:
    """The demo's child processes, each in its own session (Ctrl-C reaches the demo only, which
    stops them in order), logging to ``logs/<name>.log``."""

    def __init__(self, log_dir: Path, env: dict[str, str]) -> None:
        self.log_dir = log_dir
        self.env = env
        self.procs: dict[str, subprocess.Popen] = {}
        self.codes: dict[str, int] = {}
        self._logs = {}
        self._preexec = _death_signal()

    def start(self, name: str, command: list[str]) -> None:
        log = open(self.log_dir / f'{name}.log', 'w', encoding='utf-8')  # noqa: SIM115
        self._logs[name] = log
        log.write('$ ' + ' '.join(command) + '\n')
        log.flush()
        self.procs[name] = subprocess.Popen(
            command, env=self.env, stdin=subprocess.DEVNULL, stdout=log,
            stderr=subprocess.STDOUT, start_new_session=True, preexec_fn=self._preexec)

    def exited(self) -> tuple[str, int] | None:
        """The first child that ended by itself, with its exit code."""
        for name, proc in self.procs.items():
            if name not in self.codes and proc.poll() is not None:
                return name, proc.returncode
        return None

    def stop(self, names: list[str], sigint_s: float) -> None:
        """SIGINT, then SIGTERM, then SIGKILL, each after its timeout."""
        live = [n for n in names if n in self.procs and n not in self.codes]
        for sig, timeout in ((signal.SIGINT, sigint_s), (signal.SIGTERM, 3.0),
                             (signal.SIGKILL, 3.0)):
            for name in live:
                if self.procs[name].poll() is None:
                    try:
                        self.procs[name].send_signal(sig)
                    except ProcessLookupError:
                        pass
            deadline = time.monotonic() + timeout
            for name in live:
                try:
                    self.procs[name].wait(max(0.0, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    pass
            if all(self.procs[n].poll() is not None for n in live):
                break
        for name in live:
            self.codes[name] = self.procs[name].wait()
            self._logs[name].close()

    def stop_all(self) -> None:
        """The monitor first (while the network still transmits: no final silence), then the
        network, the controller and the plant."""
        self.stop(['monitor'], sigint_s=10.0)
        self.stop(['network'], sigint_s=5.0)
        self.stop(list(self.procs), sigint_s=5.0)

    def log_tail(self, name: str, lines: int = 8) -> str:
        try:
            text = (self.log_dir / f'{name}.log').read_text(encoding='utf-8', errors='replace')
        except OSError:
            return ''
        return '\n'.join(text.splitlines()[-lines:])


# ---------------------------------------------------------------------- /mati_status

@dataclass(frozen=True)
class LoopView:
    """One loop's DiagnosticStatus as the demo received it."""

    level: str
    message: str
    values: dict
    stamp_ns: int
    arrival_s: float

    def number(self, key: str) -> float:
        try:
            return float(self.values.get(key, 'nan'))
        except ValueError:
            return math.nan

    def count(self, key: str) -> int:
        try:
            return int(self.values.get(key, '0'))
        except ValueError:
            return 0


class _StatusWatcher:
    """An rclpy node in the demo's own process that keeps the newest status of one loop."""

    def __init__(self, loop_name: str) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from rclpy.signals import SignalHandlerOptions

        self._name = f'mati_monitor: {loop_name}'
        self.latest: LoopView | None = None
        self.received = 0
        self.context = rclpy.context.Context()
        rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node('mati_demo', context=self.context)
        self.node.create_subscription(
            DiagnosticArray, '/mati_status', self._on_status,
            QoSProfile(depth=20, reliability=ReliabilityPolicy.RELIABLE))
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def _on_status(self, msg) -> None:
        for status in msg.status:
            if status.name == self._name:
                level = status.level[0] if isinstance(status.level, bytes) else status.level
                stamp = msg.header.stamp.sec * NS_PER_S + msg.header.stamp.nanosec
                self.latest = LoopView(_LEVELS.get(int(level), str(level)), status.message,
                                       {kv.key: kv.value for kv in status.values}, stamp,
                                       time.time())
                self.received += 1

    def spin(self, timeout_s: float) -> None:
        self.executor.spin_once(timeout_sec=timeout_s)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        self.context.try_shutdown()


def _secs(value: float, digits: int = 4) -> str:
    return '-' if value is None or not math.isfinite(value) else f'{value:.{digits}f}'


def format_table(view: LoopView | None, loop_name: str, elapsed_s: float | None,
                 duration_s: float, colour: bool = False, width: int = 100) -> list[str]:
    """The live table: one row per loop and the monitor's message.

    Parameters
    ----------
    view : LoopView or None
        The loop's newest status (None before the first one).
    elapsed_s : float or None
        Seconds since the first transmission (None before it).
    """
    head = (f'{"loop":<10} {"level":<6} {"MATI [s]":>9} {"last [s]":>9} {"max [s]":>9} '
            f'{"p99 [s]":>9} {"sent":>6} {"warn":>5} {"viol":>5} {"time [s]":>11}')
    clock = ('starting' if elapsed_s is None
             else f'{min(elapsed_s, duration_s):5.1f}/{duration_s:g}')
    if view is None:
        return [head, f'{loop_name:<10} {"-":<6}  waiting for the monitor ...', '']
    level = view.level
    shown = f'{level:<6}'
    if colour:
        shown = f'{_COLOURS.get(level, "")}{shown}\x1b[0m'
    row = (f'{loop_name:<10} {shown} {_secs(view.number("mati_s")):>9} '
           f'{_secs(view.number("last_interval_s")):>9} '
           f'{_secs(view.number("max_interval_s")):>9} '
           f'{_secs(view.number("p99_interval_s")):>9} {view.count("transmissions"):>6} '
           f'{view.count("warnings"):>5} {view.count("violations"):>5} {clock:>11}')
    message = view.message
    if len(message) > width - 2:
        message = message[:width - 5] + '...'
    return [head, row, '  ' + message]


class _Table:
    """Redraws the table in place on a terminal; prints plain lines at a lower rate else."""

    def __init__(self, stream, loop_name: str, duration_s: float) -> None:
        self.stream = stream
        self.tty = hasattr(stream, 'isatty') and stream.isatty()
        self.loop_name = loop_name
        self.duration_s = duration_s
        self._drawn = 0
        self._last = -math.inf
        self._line = None
        self._period = TTY_REFRESH_S if self.tty else PLAIN_REFRESH_S

    def update(self, view: LoopView | None, elapsed_s: float | None, force: bool = False):
        now = time.monotonic()
        if not force and now - self._last < self._period:
            return
        self._last = now
        if self.tty:
            width = shutil.get_terminal_size((100, 20)).columns
            lines = format_table(view, self.loop_name, elapsed_s, self.duration_s, True, width)
            if self._drawn:
                self.stream.write(f'\x1b[{self._drawn}F\x1b[J')
            self.stream.write('\n'.join(lines) + '\n')
            self._drawn = len(lines)
        elif view is not None and (elapsed_s is not None or force):
            clock = 0.0 if elapsed_s is None else min(elapsed_s, self.duration_s)
            line = (f'{self.loop_name} {view.level}: MATI {_secs(view.number("mati_s"))} s, '
                    f'last {_secs(view.number("last_interval_s"))} s, max '
                    f'{_secs(view.number("max_interval_s"))} s, '
                    f'{view.count("transmissions")} transmissions, {view.count("warnings")} '
                    f'warnings, {view.count("violations")} violations')
            if line != self._line:  # the final forced line repeats nothing
                self.stream.write(f'[{clock:5.1f} s] {line}\n')
                self._line = line
        self.stream.flush()


# ---------------------------------------------------------------------- the run

def _commands(config: Path, model_path: Path, topics: list[str], plan, args,
              out: Path) -> dict[str, list[str]]:
    python = sys.executable
    script = Path(python).with_name('mati_monitor')
    monitor = [str(script)] if script.exists() else [python, '-m', 'mati_monitor.ros.node']
    monitor += ['--ros-args', '-p', f'config:={config}', '-p', f'log_dir:={out / "evidence"}',
                '-p', 'record:=events', '-p', f'status_period:={STATUS_PERIOD_S}']
    nodes = [python, '-m', 'mati_monitor.demo.nodes']
    return {
        'monitor': monitor,
        'plant': [*nodes, 'plant', '--model', str(model_path), '--seed', str(args.seed),
                  '--log', str(out / 'plant.csv'), '--stats', str(out / 'plant_stats.json')],
        'controller': [*nodes, 'controller', '--model', str(model_path), '--topics', *topics],
        'network': [*nodes, 'network', '--model', str(model_path), '--protocol',
                    args.protocol, '--topics', *topics, '--mati-ns', str(plan.mati_ns),
                    '--seed', str(args.seed), '--duration', repr(args.duration), '--warmup',
                    repr(WARMUP_S), '--quiet', repr(QUIET_S),
                    '--schedule', str(out / 'schedule.csv')],
    }


def _topics(loop_cfg, model) -> list[str]:
    """The loop's topics in node order: exactly one channel per network node of the model."""
    by_node = {}
    for chan in loop_cfg.channels:
        if chan.node in by_node:
            raise ConfigError(f'loop {loop_cfg.name}: the demo needs one topic per node, node '
                              f'{chan.node} has two')
        by_node[chan.node] = chan.topic
    if sorted(by_node) != list(range(len(model.nodes))):
        raise ConfigError(f'loop {loop_cfg.name}: channels must cover nodes 0..'
                          f'{len(model.nodes) - 1} of {model.source}')
    return [by_node[i] for i in range(len(model.nodes))]


class _Interrupt:
    """SIGINT/SIGTERM during the run set a flag: the demo then stops its processes in order."""

    def __init__(self) -> None:
        self.requested = False
        self._previous = {}

    def __enter__(self):
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._previous[sig] = signal.signal(sig, self._handler)
        return self

    def _handler(self, signum, frame) -> None:
        self.requested = True

    def __exit__(self, *exc_info) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)


#: Settings that could point discovery or transports elsewhere than loopback (static peers,
#: discovery servers, vendor profiles): the demo's processes run without them.
_OFF_LOOPBACK = ('ROS_STATIC_PEERS', 'ROS_DISCOVERY_SERVER', 'ROS_SUPER_CLIENT',
                 'FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_DEFAULT_PROFILES_FILE',
                 'FASTDDS_ENVIRONMENT_FILE', 'CYCLONEDDS_URI')


def _loopback_env() -> list[str]:
    """Set ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, drop ``_OFF_LOOPBACK``; return those
    dropped."""
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    dropped = [name for name in _OFF_LOOPBACK if os.environ.get(name)]
    for name in _OFF_LOOPBACK:
        os.environ.pop(name, None)
    return dropped


def run(args: argparse.Namespace) -> int:
    """Run ``mati demo``; see the module docstring."""
    from mati_monitor.certify.model import load_model
    from mati_monitor.demo.nodes import static_feedback
    from mati_monitor.loops import load_loops
    from mati_monitor.plan import plan_loop

    # Discovery stays on loopback for this process and every child (they inherit it).
    dropped = _loopback_env()
    if args.domain_id is not None:
        os.environ['ROS_DOMAIN_ID'] = str(args.domain_id)
    os.environ['PYTHONUNBUFFERED'] = '1'
    config = demo_config(args.protocol)
    loop_cfg = load_loops(config)[0]
    model = load_model(loop_cfg.model_path)
    static_feedback(model)  # the demo simulates static output feedback only
    topics = _topics(loop_cfg, model)
    out = _prepare_out(args.out)
    print(f"mati demo: the paper's Example 2 as a networked loop over ROS 2 on loopback "
        f'(ROS_DOMAIN_ID {os.environ.get("ROS_DOMAIN_ID", "0")}), protocol {args.protocol}, '
        f'seed {args.seed}')
    plan = plan_loop(loop_cfg)
    print(f'certified MATI ({loop_cfg.model_path.name}, delta {plan.delta:g}): baseline '
        f'{_secs(plan.baseline_mati_s)} s (k = 0), improved {plan.mati_s:.4f} s '
        f'(k = {plan.k:.3f}, verified {plan.verified}; certificate {plan.origin})')
    print(f'network: intervals mostly 0.3-0.9 x MATI, excursions to 1.1-1.5 x MATI; loop config '
        f'{config}')
    if dropped:
        print(f'note: ignoring {", ".join(dropped)} (the demo keeps ROS traffic on loopback)')
    print(f'starting plant, controller, network and mati_monitor; files in {out}/')
    commands = _commands(config, loop_cfg.model_path, topics, plan, args, out)
    procs = _Processes(out / 'logs', dict(os.environ))
    failure = None
    final = None
    interrupted = False
    with _Interrupt() as interrupt:
        try:
            for name in ('monitor', 'plant', 'controller'):
                procs.start(name, commands[name])
            final, failure = _supervise(procs, loop_cfg.name, args.duration, interrupt,
                                        lambda: procs.start('network', commands['network']))
            interrupted = interrupt.requested
        finally:
            procs.stop_all()
    result = analyse(out, plan, final, procs.codes, failure, interrupted, args)
    if failure:
        print(f'mati demo: error: {failure}', file=sys.stderr)
        name = failure.split()[0]
        if name in procs.procs:
            print(procs.log_tail(name), file=sys.stderr)
    _print_summary(result, out)
    if interrupted:
        return EXIT_INTERRUPTED
    if failure or not result.match:
        return EXIT_MISMATCH
    return EXIT_OK


def _supervise(procs: _Processes, loop_name: str, duration_s: float, interrupt: _Interrupt,
               start_network) -> tuple[LoopView | None, str | None]:
    """Start the network once the monitor's status arrives here (so that the table sees the
    run from its first transmission), and show the live table until ``duration_s`` after
    that."""
    watcher = _StatusWatcher(loop_name)
    table = _Table(sys.stdout, loop_name, duration_s)
    started = time.monotonic()
    first = None
    failure = None
    try:
        while not interrupt.requested:
            watcher.spin(0.05)
            now = time.monotonic()
            view = watcher.latest
            if view is not None and 'network' not in procs.procs:
                start_network()
            ended = procs.exited()
            if ended is not None:
                failure = f'{ended[0]} exited with code {ended[1]} (see logs/{ended[0]}.log)'
                break
            if first is None and view is not None and view.count('transmissions') > 0:
                first = now
            if first is None and now - started > START_TIMEOUT_S:
                failure = (f'network sent nothing within {START_TIMEOUT_S:g} s (see '
                           'logs/network.log)' if 'network' in procs.procs else
                           f'monitor sent no status within {START_TIMEOUT_S:g} s (see '
                           'logs/monitor.log)')
                break
            elapsed = None if first is None else now - first
            if elapsed is not None and elapsed >= duration_s:
                break
            table.update(view, elapsed)
        view = watcher.latest
        table.update(view, None if first is None else time.monotonic() - first, force=True)
        return view, failure
    finally:
        watcher.close()


# ---------------------------------------------------------------------- analysis

@dataclass(frozen=True)
class DemoResult:
    """What the demo found (written to ``summary.json``); times in seconds."""

    protocol: str
    seed: int
    duration_s: float
    delta: float
    mati_s: float
    mati_ns: int
    baseline_mati_s: float | None
    k: float | None
    verified: str
    monitor_mati_s: float | None
    produced_transmissions: int
    produced_intervals: int
    compared_intervals: int
    interval_max_s: float | None
    interval_p99_s: float | None
    interval_mean_s: float | None
    produced_violations: int
    produced_violation_intervals_s: tuple[float, ...]
    produced_violation_starts_ns: tuple[int, ...]
    late_deliveries: int
    late_delivery_starts_ns: tuple[int, ...]
    expected_violations: int
    near_mati_intervals: int
    compared_transmissions: int
    monitor_transmissions: int | None
    monitor_violations: int | None
    monitor_warnings: int | None
    monitor_max_interval_s: float | None
    monitor_p99_interval_s: float | None
    monitor_order_errors: int | None
    monitor_level: str | None
    match: bool
    evidence_files: tuple[str, ...]
    evidence_violations: int | None
    evidence_match: bool
    evidence_unexplained: int | None
    evidence_error: str | None
    max_abs_x: float | None
    final_abs_x: float | None
    initial_abs_x: float | None
    max_publish_late_s: float | None
    max_input_delay_s: float | None
    exit_codes: dict
    interrupted: bool
    failure: str | None
    plot: str | None


def _read_schedule(path: Path) -> dict[str, np.ndarray]:
    stamps, nodes, late, values, phases = [], [], [], [], []
    try:
        with open(path, newline='', encoding='utf-8') as handle:
            for row in csv.DictReader(handle):
                stamps.append(int(row['stamp_ns']))
                nodes.append(int(row['node']))
                late.append(int(row['late_ns']))
                values.append(float(row['value'].split()[0]))
                phases.append(row['phase'])
    except (OSError, KeyError, ValueError):
        pass  # a network that never started wrote nothing useful
    return {'stamp_ns': np.array(stamps, dtype=np.int64), 'node': np.array(nodes, dtype=int),
            'late_ns': np.array(late, dtype=np.int64), 'value': np.array(values),
            'phase': np.array(phases, dtype=object)}


def _read_plant(path: Path) -> dict[str, np.ndarray]:
    try:
        with open(path, newline='', encoding='utf-8') as handle:
            reader = csv.reader(handle)
            header = next(reader)
            rows = [row for row in reader if len(row) == len(header)]
    except (OSError, StopIteration):
        return {'stamp_ns': np.zeros(0, dtype=np.int64), 'x': np.zeros((0, 2)),
                'kick': np.zeros(0, dtype=bool)}
    xs = [i for i, name in enumerate(header) if name.startswith('x')]
    return {'stamp_ns': np.array([int(r[0]) for r in rows], dtype=np.int64),
            'x': np.array([[float(r[i]) for i in xs] for r in rows]).reshape(len(rows),
                                                                                len(xs)),
            'kick': np.array([r[-1] == '1' for r in rows], dtype=bool)}


def _evidence(out: Path) -> tuple[list[Path], list[int] | None, str | None]:
    """The evidence files and the ``prev_stamp_ns`` of each violation record in them."""
    from mati_monitor.bag.mcap_io import open_bag
    from mati_monitor.bag.recorder import VIOLATION_METADATA

    files = sorted((out / 'evidence').rglob('*.mcap'))
    starts = []
    try:
        for path in files:
            with open_bag(path) as bag:
                starts += [int(record['prev_stamp_ns'])
                           for _, record in bag.metadata(VIOLATION_METADATA)]
    except Exception as exc:  # noqa: BLE001 - reported in the summary, not fatal
        return files, None, f'{type(exc).__name__}: {exc}'
    leftovers = sorted((out / 'evidence').rglob('*.part'))
    return files, starts, (f'{len(leftovers)} unfinished .part file(s)' if leftovers else None)


def _plant_stats(path: Path) -> dict:
    try:
        return json.loads(path.read_text(encoding='utf-8'))
    except (OSError, ValueError):
        return {}


def _opt(value) -> float | None:
    return None if value is None or not math.isfinite(value) else float(value)


def analyse(out: Path, plan, final: LoopView | None, codes: dict, failure: str | None,
            interrupted: bool, args) -> DemoResult:
    """Compare the monitor's last status with the schedule; plot; write ``summary.json``."""
    sched = _read_schedule(out / 'schedule.csv')
    stamps = sched['stamp_ns']
    intervals = np.diff(stamps)
    mati_ns = plan.mati_ns
    cut = final.stamp_ns if final is not None else (int(stamps[-1]) if stamps.size else 0)
    # Gaps the monitor could judge by its last status: closed by then, or a silence whose
    # deadline had passed (the status counts a silence in progress).
    judged = stamps[:-1] + mati_ns < cut
    closed = stamps[1:] <= cut
    compared = intervals[closed]
    over = intervals > mati_ns
    produced = int(np.count_nonzero(over & judged))
    over_s = tuple(float(v) / NS_PER_S for v in intervals[over & judged])
    over_starts = tuple(int(v) for v in stamps[:-1][over & judged])
    # A transmission that left the network node after the deadline of its gap is a silence
    # longer than the MATI in real time, whatever its stamp says: the monitor's clock must
    # flag it, and the controller held the old value that long (a delay the certificate does
    # not allow). With a safe interval <= 0.9 MATI it takes a very busy machine.
    published = stamps + sched['late_ns']
    late = ~over & judged & (published[1:] - stamps[:-1] > mati_ns)
    late_starts = tuple(int(v) for v in stamps[:-1][late])
    expected = produced + len(late_starts)
    near = int(np.count_nonzero(np.abs(intervals - mati_ns) <= BAND_NS))
    plant = _read_plant(out / 'plant.csv')
    norms = np.linalg.norm(plant['x'], axis=1) if plant['x'].size else np.zeros(0)
    files, evidence_starts, evidence_error = _evidence(out)
    reported = final.count('violations') if final is not None else None
    plot = None
    if stamps.size or norms.size:
        try:
            _plot(out / 'demo.png', sched, plant, plan, cut, final)
            plot = str(out / 'demo.png')
        except Exception as exc:  # noqa: BLE001 - a plot failure must not hide the verdicts
            print(f'mati demo: warning: no plot: {exc}', file=sys.stderr)
    result = DemoResult(
        protocol=args.protocol, seed=args.seed, duration_s=args.duration, delta=plan.delta,
        mati_s=plan.mati_s,
        mati_ns=mati_ns, baseline_mati_s=plan.baseline_mati_s, k=plan.k,
        verified=plan.verified,
        monitor_mati_s=None if final is None else _opt(final.number('mati_s')),
        produced_transmissions=int(stamps.size), produced_intervals=int(intervals.size),
        compared_intervals=int(compared.size),
        interval_max_s=float(compared.max()) / NS_PER_S if compared.size else None,
        interval_p99_s=float(np.percentile(compared, 99)) / NS_PER_S if compared.size else None,
        interval_mean_s=float(compared.mean()) / NS_PER_S if compared.size else None,
        produced_violations=produced, produced_violation_intervals_s=over_s,
        produced_violation_starts_ns=over_starts, late_deliveries=len(late_starts),
        late_delivery_starts_ns=late_starts, expected_violations=expected,
        near_mati_intervals=near,
        compared_transmissions=int(np.count_nonzero(stamps <= cut)),
        monitor_transmissions=None if final is None else final.count('transmissions'),
        monitor_violations=reported,
        monitor_warnings=None if final is None else final.count('warnings'),
        monitor_max_interval_s=None if final is None else _opt(final.number('max_interval_s')),
        monitor_p99_interval_s=None if final is None else _opt(final.number('p99_interval_s')),
        monitor_order_errors=None if final is None else final.count('order_errors'),
        monitor_level=None if final is None else final.level,
        match=reported is not None and reported == expected and stamps.size > 0
        and final.number('mati_s') == plan.mati_s,
        evidence_files=tuple(str(p) for p in files),
        evidence_violations=None if evidence_starts is None else len(evidence_starts),
        evidence_match=evidence_starts is not None
        and sorted(evidence_starts) == sorted(over_starts + late_starts),
        evidence_unexplained=None if evidence_starts is None else
        len(set(evidence_starts) - set(over_starts) - set(late_starts)),
        evidence_error=evidence_error,
        max_abs_x=float(norms.max()) if norms.size else None,
        final_abs_x=float(norms[-1]) if norms.size else None,
        initial_abs_x=float(norms[0]) if norms.size else None,
        max_publish_late_s=float(sched['late_ns'].max()) / NS_PER_S if stamps.size else None,
        max_input_delay_s=_plant_stats(out / 'plant_stats.json').get('max_input_delay_s'),
        exit_codes=dict(codes), interrupted=interrupted, failure=failure, plot=plot)
    (out / 'summary.json').write_text(json.dumps(asdict(result), indent=1) + '\n',
                                      encoding='utf-8')
    return result


def _plot(path: Path, sched: dict, plant: dict, plan, cut_ns: int,
          final: LoopView | None) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    stamps = sched['stamp_ns']
    origin = int(stamps[0]) if stamps.size else int(plant['stamp_ns'][0])
    mati = plan.mati_s
    fig, (top, bottom) = plt.subplots(2, 1, sharex=True, figsize=(9.5, 6.5),
                                      gridspec_kw={'height_ratios': [3, 2]})
    if plant['stamp_ns'].size:
        t = (plant['stamp_ns'] - origin) / NS_PER_S
        for i in range(plant['x'].shape[1]):
            line, = top.plot(t, plant['x'][:, i], lw=1.3, label=f'x{i + 1} (plant)')
            mask = sched['node'] == i
            if np.any(mask):
                top.step((stamps[mask] - origin) / NS_PER_S, sched['value'][mask], where='post',
                         color=line.get_color(), lw=0.8, ls='--', alpha=0.8,
                         label=f'x{i + 1} transmitted (held)')
        for kick in t[plant['kick']]:
            top.axvline(kick, color='0.6', ls=':', lw=0.8)
    top.set_ylabel('state')
    top.set_title(f'Example 2 over ROS 2 ({plan.protocol}): plant states; dotted lines = '
                  'impulsive disturbances')
    top.grid(alpha=0.3)
    top.legend(fontsize=8, ncol=2, loc='upper right')

    if stamps.size > 1:
        intervals = np.diff(stamps) / NS_PER_S
        t_end = (stamps[1:] - origin) / NS_PER_S
        over = intervals > mati
        warn = ~over & (intervals >= 0.8 * mati)
        fine = ~over & ~warn
        bottom.vlines(t_end, 0, intervals, color='0.75', lw=0.6)
        bottom.plot(t_end[fine], intervals[fine], '.', color='tab:blue', ms=4, label='interval')
        bottom.plot(t_end[warn], intervals[warn], '.', color='tab:orange', ms=5,
                    label='>= 0.8 MATI (warn)')
        bottom.plot(t_end[over], intervals[over], 'o', color='tab:red', ms=6,
                    label='> MATI (violation)')
    bottom.axhline(mati, color='tab:red', lw=1.2, label=f'MATI {mati:.4f} s (improved)')
    if plan.baseline_mati_s:
        bottom.axhline(plan.baseline_mati_s, color='0.3', ls=':', lw=1.0,
                       label=f'baseline {plan.baseline_mati_s:.4f} s (k = 0)')
    bottom.axvline((cut_ns - origin) / NS_PER_S, color='0.4', ls='--', lw=0.8)
    reported = '?' if final is None else final.count('violations')
    bottom.set_title(f'transmission intervals; the monitor reported {reported} violation(s); '
                     'dashed: its last status', fontsize=10)
    bottom.set_xlabel('time since the first transmission [s]')
    bottom.set_ylabel('interval [s]')
    bottom.set_ylim(0, max(2.1 * mati, bottom.get_ylim()[1]))  # room for the legend
    bottom.grid(alpha=0.3)
    bottom.legend(fontsize=7, ncol=3, loc='upper left')
    fig.tight_layout()
    tmp = path.with_name(path.name + '.part.png')
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(path)


def _print_summary(r: DemoResult, out: Path) -> None:
    def fmt(value, digits=4):
        return '-' if value is None else f'{value:.{digits}f}'

    lines = ['', '=== mati demo summary ===',
             f'certified MATI ({r.protocol}, delta {r.delta:g}): baseline '
             f'{fmt(r.baseline_mati_s)} s (k = 0), improved {r.mati_s:.4f} s '
             f'(k = {fmt(r.k, 3)}, verified {r.verified}); '
             f'the monitor checked against {fmt(r.monitor_mati_s)} s',
             f'network produced: {r.produced_transmissions} transmissions; of the '
             f"{r.compared_intervals} intervals up to the monitor's last status: max "
             f'{fmt(r.interval_max_s)} s, p99 {fmt(r.interval_p99_s)} s, mean '
             f'{fmt(r.interval_mean_s)} s; {r.produced_violations} > MATI'
             + (f' ({", ".join(f"{v:.4f}" for v in r.produced_violation_intervals_s)} s)'
                if r.produced_violation_intervals_s else ''),
             f'monitor reported: {r.monitor_transmissions} transmissions (of '
             f'{r.compared_transmissions} stamped up to its last status), max interval '
             f'{fmt(r.monitor_max_interval_s)} s, p99 {fmt(r.monitor_p99_interval_s)} s, '
             f'{r.monitor_warnings} warnings, {r.monitor_violations} violations'
             + (f', {r.monitor_order_errors} round-robin order errors'
                if r.protocol == 'RR' else '') + f' (last level {r.monitor_level})',
             f'verdicts: {r.produced_violations} violation(s) produced'
             + (f' + {r.late_deliveries} transmission(s) published after the deadline'
                if r.late_deliveries else '')
             + f', {r.monitor_violations} reported: ' + ('MATCH' if r.match else 'MISMATCH')]
    if r.late_deliveries:
        lines.append('  note: a transmission published after prev stamp + MATI is a silence '
                     '> MATI in real time (the machine was busy); the monitor must flag it')
    if r.evidence_unexplained:
        lines.append(f'  note: {r.evidence_unexplained} reported violation(s) for gaps the '
                     'network kept within the MATI and published in time: the monitor handled '
                     'its deadline before the message that had arrived (it was busy)')
    if r.near_mati_intervals:
        lines.append(f'  note: {r.near_mati_intervals} interval(s) within {BAND_NS / 1e6:g} ms '
                     'of the MATI')
    if r.max_publish_late_s is not None:
        delay = ('' if r.max_input_delay_s is None else
                 f', the plant had the control value at most {r.max_input_delay_s * 1e3:.1f} ms '
                 'after it (the certificate assumes no delay)')
        lines.append(f'  timing: the network published at most {r.max_publish_late_s * 1e3:.1f} '
                     f"ms after a transmission's stamp{delay}")
    evidence = f'evidence: {len(r.evidence_files)} MCAP file(s)'
    if r.evidence_violations is not None:
        evidence += (f' with {r.evidence_violations} violation record(s), '
                     + ('each naming a gap the network produced' if r.evidence_match else
                        'NOT the gaps the network produced'))
    if r.evidence_error:
        evidence += f' ({r.evidence_error})'
    lines.append(evidence + (':' if r.evidence_files else ''))
    lines += [f'  {path}' for path in r.evidence_files]
    lines.append(f'closed loop: max |x| = {fmt(r.max_abs_x, 3)} (|x(0)| = '
                 f'{fmt(r.initial_abs_x, 3)}), |x| at the end = {fmt(r.final_abs_x, 3)}')
    lines.append(f'plot: {r.plot or "none"}; schedule: {out / "schedule.csv"}; summary: '
                 f'{out / "summary.json"}; logs: {out / "logs"}/')
    bad = {name: code for name, code in r.exit_codes.items() if code != 0}
    if bad:
        lines.append('processes that did not exit 0: ' +
                     ', '.join(f'{name} ({code})' for name, code in bad.items()))
    if r.interrupted:
        lines.append("interrupted by Ctrl-C: the comparison covers the run up to the monitor's "
                     'last status')
    print('\n'.join(lines), flush=True)
