"""Time the discrete certificate (issue 11: batch reactor RR < 60 s, Example 2 < 10 s).

Run: ``.venv/bin/python benchmarks/bench_discrete.py [--quick] [--no-cli]``. Prints per loop the
MATI, how it was verified, h_min, the grid size of the proof and the wall time; then the user's
view: ``mati certify`` end to end (paper's method and the discrete one, default time budget)
with an empty cache and again from the cache. ``--quick`` skips the batch reactor. OpenBLAS is
limited to one thread before numpy loads: on the shared 2-core
machine its worker threads made an 8x8 expm 400 times slower (18 ms instead of 0.04 ms).
"""

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from mati_monitor.certify import load_model  # noqa: E402
from mati_monitor.certify.discrete import SEARCH_MAX_TRIALS, certify_discrete  # noqa: E402

#: (model, MADs, h_min, bisection trials): the search is limited by work, not seconds.
CASES = (
    ('example2_sd', (0.0,), None, SEARCH_MAX_TRIALS),
    ('example2_sd_inputs', (0.0,), None, SEARCH_MAX_TRIALS),
    ('example2_sd', (0.0, 0.2), None, SEARCH_MAX_TRIALS),
    ('batch_reactor_sd', (0.0,), None, SEARCH_MAX_TRIALS),
    ('batch_reactor_rr', (0.0,), 0.001, SEARCH_MAX_TRIALS),
    ('example2_rr', (0.0,), None, SEARCH_MAX_TRIALS),
)


def main() -> int:
    """Run the cases and print one line per point."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--quick', action='store_true', help='Example 2 only')
    parser.add_argument('--no-cli', action='store_true', help='skip the mati certify timings')
    args = parser.parse_args()
    for name, mads, h_min, trials in CASES:
        if args.quick and not name.startswith('example2'):
            continue
        model = load_model(ROOT / 'config' / f'{name}.yaml')
        start = time.monotonic()
        result = certify_discrete(model, mad_s=mads, h_min_s=h_min, max_trials=trials)
        total = time.monotonic() - start
        for point in result.points:
            print(f'{name:20s} mad {point.mad_s:5.3f}  mati {point.mati_s:.6f} s  '
                  f'{point.verified!s:8s} h_min {point.h_min_s:.6f}  grid {point.grid_points:5d}'
                  f'  rounds {point.rounds:2d}  {point.seconds:6.1f} s  (limit '
                  f'{result.limit_s:.6f})')
        print(f'{name:20s} total {total:.1f} s')
    if not args.no_cli:
        cli_timings(args.quick)
    return 0


#: ``mati certify`` runs timed end to end (issue 11: batch reactor RR < 60 s, Example 2 < 10 s).
CLI_CASES = (('example2_sd', ()), ('example2_sd', ('--mad', '0', '0.2')),
             ('example2_rr', ()), ('batch_reactor_sd', ()), ('batch_reactor_rr', ()))


def cli_timings(quick: bool) -> None:
    """Time ``mati certify MODEL`` with an empty cache, then again from the cache."""
    for name, extra in CLI_CASES:
        if quick and not name.startswith('example2'):
            continue
        with tempfile.TemporaryDirectory() as cache:
            env = dict(os.environ, MATI_CACHE_DIR=cache)
            times = []
            for _ in range(2):
                start = time.monotonic()
                proc = subprocess.run([sys.executable, '-m', 'mati_monitor.cli', 'certify',
                                       str(ROOT / 'config' / f'{name}.yaml'), *extra],
                                      capture_output=True, text=True, env=env, check=False)
                times.append(time.monotonic() - start)
                if proc.returncode != 0:
                    print(f'mati certify {name}: exit {proc.returncode}: {proc.stderr.strip()}')
                    break
            best = next((line for line in proc.stdout.splitlines()
                         if line.strip().startswith('0.1 ')), '')
            print(f'mati certify {name} {" ".join(extra):14s} cold {times[0]:5.1f} s, cached '
                  f'{times[-1]:4.1f} s | {" ".join(best.split()[:5])}')


if __name__ == '__main__':
    raise SystemExit(main())
