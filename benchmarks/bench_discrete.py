"""Time the discrete certificate (issue 11: batch reactor RR < 60 s, Example 2 < 10 s).

Run: ``.venv/bin/python benchmarks/bench_discrete.py [--quick]``. Prints per loop the MATI,
how it was verified, h_min, the grid size of the proof and the wall time. ``--quick`` skips the
batch reactor. OpenBLAS is limited to one thread before numpy loads: on the shared 2-core
machine its worker threads made an 8x8 expm 400 times slower (18 ms instead of 0.04 ms).
"""

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from mati_monitor.certify.discrete import certify_discrete  # noqa: E402
from mati_monitor.certify.model import load_model  # noqa: E402

CASES = (
    ('example2_sd', (0.0,), None, None),
    ('example2_sd_inputs', (0.0,), None, None),
    ('example2_sd', (0.0, 0.2), None, None),
    ('batch_reactor_sd', (0.0,), None, None),
    ('batch_reactor_rr', (0.0,), 0.001, 30.0),
)


def main() -> int:
    """Run the cases and print one line per point."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--quick', action='store_true', help='Example 2 only')
    args = parser.parse_args()
    for name, mads, h_min, budget in CASES:
        if args.quick and not name.startswith('example2'):
            continue
        model = load_model(ROOT / 'config' / f'{name}.yaml')
        start = time.monotonic()
        result = certify_discrete(model, mad_s=mads, h_min_s=h_min, time_budget_s=budget)
        total = time.monotonic() - start
        for point in result.points:
            print(f'{name:20s} mad {point.mad_s:5.3f}  mati {point.mati_s:.6f} s  '
                  f'{point.verified!s:8s} h_min {point.h_min_s:.6f}  grid {point.grid_points:5d}'
                  f'  rounds {point.rounds:2d}  {point.seconds:6.1f} s  (limit '
                  f'{result.limit_s:.6f})')
        print(f'{name:20s} total {total:.1f} s')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
