"""Benchmark ``mati fleet``: scaling with --jobs, Ray against the local pool, driver memory.

Generates ``--bags`` bags of ``--messages`` messages each (a few distinct bags written with
the project's writer, copied to the full count), then times, each as its own ``mati fleet``
process with ``--json`` and ``--junit``:

- the local engine with ``--jobs 1`` and ``--jobs 2`` (target: at least 1.7x faster with 2);
- the Ray engine on a local instance with ``--jobs 2``, inside a loopback-only network namespace
  (test/fleet_helpers.py; never outside one on these machines); target: within 30 % of the
  local engine. Ray's start-up is reported apart: it is measured by a run on two bags, and the
  time without it is given too;
- the CPU the workers got (``worker_cpu_s`` of the totals over the time from the first to
  the last result): on a shared machine it shows how many cores there were to use;
- the driver's peak RSS (``ru_maxrss`` of the driver process alone: pool workers are other
  processes) at ``--bags`` / 4 and ``--bags`` bags (target: flat in the number of bags).

Usage: ``.venv/bin/python benchmarks/bench_fleet.py [--bags 200] [--messages 50000]
[--no-ray] [--keep DIR]``. The machine may be shared: the load average is printed with the
figures.
"""

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / 'test'))

from fleet_helpers import MS, netns_argv, netns_problem, write_bag, write_config  # noqa: E402

# The driver in-process, so that its own peak RSS can be read at the end.
_DRIVER = """
import resource, sys
from mati_monitor.cli.main import main
code = main(sys.argv[1:])
print(f'DRIVER_MAXRSS_KB {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss}',
      file=sys.stderr)
sys.exit(code)
"""
VARIANTS = 4


def make_variants(root: Path, messages: int) -> list[Path]:
    """Write VARIANTS distinct bags (variant 1 with one violation of the 0.3 s MATI)."""
    sources = []
    for variant in range(VARIANTS):
        path = root / f'variant_{variant}.mcap'
        if not path.exists():
            steps = [10 * MS + variant * MS] * (messages - 1)
            if variant == 1:
                steps[messages // 2] = 400 * MS
            write_bag(path, steps)
        sources.append(path)
    return sources


def make_bags(folder: Path, sources: list[Path], bags: int) -> Path:
    """Copy the variants to ``bags`` files (real copies: each bag is read from its own pages)."""
    folder.mkdir(parents=True, exist_ok=True)
    for number in range(bags):
        target = folder / f'bag_{number:05d}.mcap'
        if not target.exists():
            shutil.copyfile(sources[number % len(sources)], target)
    return folder


def run_fleet(bags: Path, config: Path, out: Path, *extra: str, netns: bool = False
              ) -> dict:
    """One ``mati fleet`` process; return its wall time, exit code, totals and driver RSS."""
    argv = [sys.executable, '-c', _DRIVER, 'fleet', str(bags), '--config', str(config),
            '--json', str(out / 'fleet.json'), '--junit', str(out / 'junit.xml'), *extra]
    if netns:
        argv = netns_argv(argv)
    start = time.perf_counter()
    proc = subprocess.run(argv, capture_output=True, text=True, check=False)
    wall = time.perf_counter() - start
    if proc.returncode not in (0, 1):
        raise SystemExit(f'mati fleet failed ({proc.returncode}): {proc.stderr[-2000:]}')
    rss = [int(line.split()[1]) for line in proc.stderr.splitlines()
           if line.startswith('DRIVER_MAXRSS_KB')]
    totals = json.loads((out / 'fleet.json').read_text())['totals']
    return {'wall_s': wall, 'code': proc.returncode, 'totals': totals,
            'driver_maxrss_mib': rss[0] / 1024 if rss else None}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--bags', type=int, default=200)
    parser.add_argument('--messages', type=int, default=50_000)
    parser.add_argument('--no-ray', action='store_true')
    parser.add_argument('--keep', type=Path, help='generate into (and reuse) this directory')
    args = parser.parse_args()
    root = args.keep or Path(tempfile.mkdtemp(prefix='bench_fleet_'))
    try:
        return _bench(args, root)
    finally:
        if args.keep is None:
            shutil.rmtree(root, ignore_errors=True)


def _bench(args, root: Path) -> int:
    load_before = os.getloadavg()
    start = time.perf_counter()
    sources = make_variants(root, args.messages)
    bags = make_bags(root / 'bags', sources, args.bags)
    small = make_bags(root / 'small', sources, args.bags // 4)
    tiny = make_bags(root / 'tiny', sources, 2)
    print(f'generated {args.bags} + {args.bags // 4} bags of {args.messages} messages in '
          f'{time.perf_counter() - start:.1f} s', flush=True)
    config = write_config(root / 'loops.yaml', mati_s=0.3)
    out = root / 'out'
    out.mkdir(exist_ok=True)
    env_cache = root / 'cache'
    os.environ['MATI_CACHE_DIR'] = str(env_cache)
    results = {}
    for label, folder, extra, netns in (
            ('local jobs 1', bags, ('--jobs', '1'), False),
            ('local jobs 2', bags, ('--jobs', '2'), False),
            ('local jobs 2, 1/4 of the bags', small, ('--jobs', '2'), False),
            ('local jobs 2, 2 bags (start-up)', tiny, ('--jobs', '2'), False)):
        results[label] = run_fleet(folder, config, out, *extra, netns=netns)
        print(f'{label}: {results[label]["wall_s"]:.2f} s', flush=True)
    ray_ok = not args.no_ray
    if ray_ok:
        problem = netns_problem()
        try:
            import ray  # noqa: F401
        except ImportError:
            problem = "ray is not installed (pip install -e '.[fleet]')"
        if problem:
            print(f'Ray skipped: {problem}')
            ray_ok = False
    if ray_ok:
        for label, folder in (('ray jobs 2', bags), ('ray jobs 2, 2 bags (start-up)', tiny)):
            results[label] = run_fleet(folder, config, out, '--engine', 'ray', '--jobs', '2',
                                       netns=True)
            print(f'{label}: {results[label]["wall_s"]:.2f} s', flush=True)
    messages = results['local jobs 1']['totals']['messages']
    print()
    print(f'{args.bags} bags x {args.messages} messages = {messages} messages; load average '
          f'before {load_before[0]:.2f}, after {os.getloadavg()[0]:.2f} (2 cores, shared)')
    print(f'{"run":36s} {"wall [s]":>9s} {"engine [s]":>10s} {"1st result [s]":>14s} '
          f'{"M msgs/s":>9s} {"cores used":>10s} {"driver RSS [MiB]":>17s}')
    for label, result in results.items():
        totals = result['totals']
        rate = totals['messages'] / result['wall_s'] / 1e6
        rss = result['driver_maxrss_mib']
        # CPU the workers got per second of the engine's steady state: 2 means two free cores.
        steady = totals['seconds'] - totals['first_result_s']
        cores = totals['worker_cpu_s'] / steady if steady > 0 else float('nan')
        print(f'{label:36s} {result["wall_s"]:9.2f} {totals["seconds"]:10.2f} '
              f'{totals["first_result_s"]:14.2f} {rate:9.2f} '
              f'{cores:10.2f} '
              f'{rss if rss is None else round(rss, 1)!s:>17s}')
    one, two = results['local jobs 1']['wall_s'], results['local jobs 2']['wall_s']
    startup = results['local jobs 2, 2 bags (start-up)']['wall_s']
    print(f'speed-up jobs 2 / jobs 1: {one / two:.2f}x (target >= 1.7x); without the start-up '
          f'of a 2-bag run ({startup:.2f} s): {(one - startup) / (two - startup):.2f}x')
    if ray_ok:
        ray_wall = results['ray jobs 2']['wall_s']
        ray_startup = results['ray jobs 2, 2 bags (start-up)']['wall_s']
        print(f'ray / local (jobs 2): {ray_wall / two:.2f} (target <= 1.30); without each '
              f"engine's start-up ({ray_startup:.2f} s, {startup:.2f} s): "
              f'{(ray_wall - ray_startup) / (two - startup):.2f}')
        # From the first result to the last: the engines' steady state, start-up excluded.
        steady = [results[key]['totals']['seconds'] - results[key]['totals']['first_result_s']
                  for key in ('ray jobs 2', 'local jobs 2')]
        print(f'ray / local (jobs 2), first to last result: {steady[0]:.2f} s / '
              f'{steady[1]:.2f} s = {steady[0] / steady[1]:.2f}')
    small_rss = results['local jobs 2, 1/4 of the bags']['driver_maxrss_mib']
    full_rss = results['local jobs 2']['driver_maxrss_mib']
    print(f'driver peak RSS: {small_rss:.1f} MiB at {args.bags // 4} bags, {full_rss:.1f} MiB '
          f'at {args.bags} bags ({full_rss - small_rss:+.1f} MiB)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
