"""``mati demo``'s run: certify, start the loop's processes on loopback, watch /mati_status.

:func:`run_demo` starts the plant, the network and the controller of
:mod:`mati_monitor.demo.nodes` and the real ``mati_monitor`` node (``record: events``), each in
its own process and session, logging to ``logs/<name>.log``; it shows the monitor's verdicts on
``/mati_status`` live (:func:`format_table`) until ``--duration`` after the first transmission
or Ctrl-C, stops the processes in order (the monitor first, while the network still transmits)
and hands the files to :mod:`mati_monitor.demo._analysis`. Every process keeps ROS discovery on
loopback (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, off-host settings dropped).

The command line is :mod:`mati_monitor.cli._demo`.
"""

import argparse
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

from mati_monitor.certify import load_model
from mati_monitor.demo._analysis import LoopView, analyse, print_summary
from mati_monitor.demo._schedule import QUIET_S, WARMUP_S, static_feedback
from mati_monitor.errors import EXIT_INTERRUPTED, EXIT_OK, ConfigError
from mati_monitor.loops import load_loops
from mati_monitor.plan import plan_loop
from mati_monitor.units import NS_PER_S, format_down, format_fixed, format_up

__all__ = ['run_demo', 'PROTOCOLS', 'EXIT_MISMATCH', 'config_dir', 'demo_config',
           'format_table']

#: The monitor's periodic status, fast enough for a live table.
STATUS_PERIOD_S = 0.25
#: Seconds to wait for the first transmission (certification, discovery, start-up).
START_TIMEOUT_S = 45.0
#: Live table refresh on a terminal, and the plain-line period otherwise.
TTY_REFRESH_S = 0.3
PLAIN_REFRESH_S = 2.0
EXIT_MISMATCH = 1

_CONFIGS = {'TOD': 'loops_example2.yaml', 'RR': 'loops_demo_rr.yaml'}
#: The protocols the demo runs (one shipped loop config each).
PROTOCOLS = tuple(_CONFIGS)
_LEVELS = {0: 'OK', 1: 'WARN', 2: 'ERROR', 3: 'STALE'}
_COLOURS = {'OK': '\x1b[32m', 'WARN': '\x1b[33m', 'ERROR': '\x1b[31;1m', 'STALE': '\x1b[2m'}
_PR_SET_PDEATHSIG = 1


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


def _seconds(view: LoopView, *keys: str) -> list[str]:
    """The status values ``keys`` (in seconds) with four decimals, ``-`` when absent."""
    return [format_fixed(view.number(key)) for key in keys]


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
    mati, last, most, p99 = _seconds(view, 'mati_s', 'last_interval_s', 'max_interval_s',
                                     'p99_interval_s')
    row = (f'{loop_name:<10} {shown} {mati:>9} {last:>9} {most:>9} {p99:>9} '
           f'{view.count("transmissions"):>6} {view.count("warnings"):>5} '
           f'{view.count("violations"):>5} {clock:>11}')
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
            mati, last, most = _seconds(view, 'mati_s', 'last_interval_s', 'max_interval_s')
            line = (f'{self.loop_name} {view.level}: MATI {mati} s, last {last} s, max '
                    f'{most} s, {view.count("transmissions")} transmissions, '
                    f'{view.count("warnings")} warnings, {view.count("violations")} violations')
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
    return {
        'monitor': monitor,
        'plant': [*_node('plant'), '--model', str(model_path), '--seed', str(args.seed),
                  '--log', str(out / 'plant.csv'), '--stats', str(out / 'plant_stats.json')],
        'controller': [*_node('controller'), '--model', str(model_path), '--topics', *topics],
        'network': [*_node('network'), '--model', str(model_path), '--protocol',
                    args.protocol, '--topics', *topics, '--mati-ns', str(plan.mati_ns),
                    '--seed', str(args.seed), '--duration', repr(args.duration), '--warmup',
                    repr(WARMUP_S), '--quiet', repr(QUIET_S),
                    '--schedule', str(out / 'schedule.csv')],
    }


def _node(role: str) -> list[str]:
    # The role's console script beside the interpreter (mati_demo_plant, ...), as ros2 run
    # would start it; python -m where the package is not installed with its scripts.
    script = Path(sys.executable).with_name(f'mati_demo_{role}')
    return [str(script)] if script.exists() else \
        [sys.executable, '-m', 'mati_monitor.demo.nodes', role]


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


def run_demo(args: argparse.Namespace) -> int:
    """Run the demo and print its summary; return the exit code of ``mati demo``.

    Parameters
    ----------
    args : argparse.Namespace
        ``protocol``, ``seed``, ``duration`` (s), ``out`` and ``domain_id`` (None: keep
        ``$ROS_DOMAIN_ID``), as parsed by :func:`mati_monitor.cli._demo.add_arguments`.

    Returns
    -------
    int
        0 when the monitor's verdicts match the produced intervals, 1 when they do not or a
        process failed, 130 after Ctrl-C.
    """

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
    if plan.delta is None:
        # The discrete certificate (issue 11) was the larger one: no delta, no k.
        h_min = '' if plan.h_min_s is None else f', h_min {format_up(plan.h_min_s)} s'
        print(f'certified MATI ({loop_cfg.model_path.name}): {format_down(plan.mati_s)} s '
              f'({plan.method}{h_min}, verified {plan.verified}; certificate {plan.origin})')
    else:
        print(f'certified MATI ({loop_cfg.model_path.name}, delta {plan.delta:g}): baseline '
              f'{format_down(plan.baseline_mati_s) if plan.baseline_mati_s else "-"} s '
              f'(k = 0), improved {format_down(plan.mati_s)} s (k = {plan.k:.3f}, verified '
              f'{plan.verified}; certificate {plan.origin})')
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
    print_summary(result, out)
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
