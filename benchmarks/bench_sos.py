"""Benchmark of the SOS certificate on the paper's Example 1 (sampled data, delta = 0.1).

Prints, for the adaptive search of k (coarse grid + golden section, what ``mati certify``
does) and for a uniform grid of k (step 0.01 by default; the paper's 0.001 with
``--step 0.001``): solves, seconds per solve (all, and inside the solver), total seconds,
the baseline (k = 0) and the best k with gamma, L, tau, the verification and V. The program
is built and compiled once, before the timings; a solve includes the exact rational check
and the grid check of eq_V_bound. Figures come from one run on this machine.

Run: ``.venv/bin/python benchmarks/bench_sos.py [--step 0.01]``
"""

import argparse
import time
from pathlib import Path

import yaml

from mati_monitor.certify._polynomial_loop import parse_polynomial_section
from mati_monitor.certify._protocol import make_protocol
from mati_monitor.certify._search import search_k
from mati_monitor.certify.sos._program import SosProgram

MODEL = Path(__file__).resolve().parents[1] / 'config' / 'example1.yaml'
DELTA = 0.1


def describe(name: str, result, seconds: float, solver_seconds: float) -> None:
    best = result.best
    base = next((p for p in result.points if p.k == 0.0), None)
    per = seconds / max(result.solves, 1)
    print(f'{name}: {result.solves} solves, {seconds:.2f} s total, {1e3 * per:.1f} ms per solve '
          f'({1e3 * solver_seconds / max(result.solves, 1):.1f} ms in cvxpy/Clarabel)')
    if base is not None and base.ok:
        print(f'  baseline k=0:      gamma={base.gamma:.4f}  L={base.L:.4f}  '
              f'tau={base.mati_s:.4f}  verified={base.verified}  V={base.certificate["V"]}')
    if best is None:
        print('  no checked certificate')
        return
    print(f'  best k={best.k:.4f}:  gamma={best.gamma:.4f}  L={best.L:.4f}  '
          f'tau={best.mati_s:.4f}  verified={best.verified}  V={best.certificate["V"]}')
    if base is not None and base.ok:
        print(f'  improvement: {100 * (best.mati_s / base.mati_s - 1):.1f} % '
              '(paper: 0.4762 -> 0.7909, +66 %)')


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--step', type=float, default=0.01,
                        help='step of the uniform k grid (default 0.01)')
    args = parser.parse_args()
    doc = yaml.safe_load(MODEL.read_text())
    protocol = make_protocol(doc['network']['protocol'], doc['network']['nodes'])

    start = time.perf_counter()
    loop = parse_polynomial_section(doc['polynomial'], MODEL.name)
    program = SosProgram(loop, protocol)
    built = time.perf_counter() - start
    start = time.perf_counter()
    program.solve(0.5, DELTA)  # compiles the cvxpy problem for this delta
    first = time.perf_counter() - start
    print(f'{MODEL.name}: Gram basis {program.basis}, {len(program.vertices)} vertices, '
          f'V monomials {program.V_monomials}')
    print(f'parse + structure {1e3 * built:.1f} ms; first solve (compiles) {1e3 * first:.1f} ms')

    total = 0.0
    for name, kwargs in (('adaptive', {'method': 'adaptive'}),
                         (f'grid step {args.step:g}', {'method': 'grid', 'step': args.step})):
        program.solve_seconds = 0.0
        start = time.perf_counter()
        result = search_k(lambda k: program.solve(k, DELTA), **kwargs)
        seconds = time.perf_counter() - start
        total += seconds
        describe(name, result, seconds, program.solve_seconds)
    print(f'both searches: {total:.2f} s')


if __name__ == '__main__':
    main()
