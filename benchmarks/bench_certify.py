"""Benchmark of ``mati certify`` on the paper's Table 1 (Example 2, TOD, five deltas).

Prints, for the whole table: LMI solves and seconds of the grid search (step 0.001, the
paper's procedure) and of the adaptive search, the gap between their best MATIs, and the
time per solve of the compiled-once program against a loop that rebuilds the cvxpy problem
for every k (the paper's YALMIP procedure). All figures come from one run on this machine;
compare the ratios, not the absolute times.

Run: ``.venv/bin/python benchmarks/bench_certify.py [--rebuild-solves N]``
"""

import argparse
import time
import warnings
from pathlib import Path

import cvxpy as cp
import numpy as np

from mati_monitor.certify._engine import certify
from mati_monitor.certify._lmi import LmiProgram
from mati_monitor.certify._model import load_model

MODEL = Path(__file__).resolve().parents[1] / 'config' / 'example2_tod.yaml'


def rebuild_solve(ncs, protocol, k: float, delta: float) -> float:
    """Build the LMI of eq_lmi from scratch for one (k, delta) and solve it (no reuse)."""
    n_x, n_e = ncs.n_x, ncs.n_e
    m2, a2 = protocol.M_W ** 2, protocol.alpha_W ** 2
    A, E, C, F = ncs.A, ncs.E, ncs.C, ncs.F
    P = cp.Variable((n_x, n_x), symmetric=True)
    g2 = cp.Variable()
    d2 = delta * delta
    lam = cp.bmat([[A.T @ P + P @ A + d2 * np.eye(n_x) + m2 * C.T @ C,
                    k * m2 * C.T @ F + P @ E],
                   [(k * m2 * C.T @ F + P @ E).T,
                    -a2 * (g2 - d2) * np.eye(n_e) + m2 * k * k * F.T @ F]])
    problem = cp.Problem(cp.Minimize(g2), [0.5 * (lam + lam.T) << -1e-6 * np.eye(n_x + n_e),
                                           P >> 1e-7 * np.eye(n_x)])
    with warnings.catch_warnings():
        warnings.simplefilter('ignore')
        problem.solve(solver='CLARABEL')
    return float(g2.value)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--rebuild-solves', type=int, default=200,
                        help='solves of the rebuild-every-k baseline (default 200)')
    args = parser.parse_args()
    model = load_model(MODEL)
    program = LmiProgram(model.loop, model.protocol)
    program.solve(0.0, 1.0)  # compile once, outside the timings

    runs = {}
    for method in ('grid', 'adaptive'):
        program.solve_seconds = 0.0
        start = time.perf_counter()
        cert = certify(model, method=method, backend=program)
        runs[method] = (cert, time.perf_counter() - start, program.solve_seconds)

    print(f'Table 1 (Example 2, TOD), {len(model.deltas)} deltas')
    print(f"{'delta':>6} {'grid tau':>10} {'grid k':>7} {'solves':>7} {'adapt tau':>10} "
          f"{'adapt k':>8} {'solves':>7} {'gap %':>7}")
    worst_gap, worst_solves = 0.0, 0
    for g, a in zip(runs['grid'][0].results, runs['adaptive'][0].results, strict=True):
        gap = 100.0 * (g.improved.mati_s - a.improved.mati_s) / g.improved.mati_s
        worst_gap, worst_solves = max(worst_gap, gap), max(worst_solves, a.solves)
        print(f'{g.delta:6g} {g.improved.mati_s:10.5f} {g.improved.k:7.3f} {g.solves:7d} '
              f'{a.improved.mati_s:10.5f} {a.improved.k:8.3f} {a.solves:7d} {gap:7.3f}')
    for method, (cert, wall, solving) in runs.items():
        solves = sum(r.solves for r in cert.results)
        print(f'{method:>8}: {solves} solves, {wall:.2f} s total, '
              f'{1e3 * wall / solves:.2f} ms per solve (check + proof included), '
              f'{1e3 * solving / solves:.2f} ms per solve in cvxpy')
    print(f'adaptive vs grid: worst gap {worst_gap:.4f} % (goal <= 0.1 %), '
          f'most solves per delta {worst_solves} (goal <= 60)')

    ks = np.linspace(0.0, 0.999, args.rebuild_solves)
    start = time.perf_counter()
    for k in ks:
        rebuild_solve(model.loop, model.protocol, float(k), 0.2)
    rebuild = (time.perf_counter() - start) / len(ks)
    program.solve_seconds = 0.0
    start = time.perf_counter()
    for k in ks:
        program.solve(float(k), 0.2)
    compiled_total = (time.perf_counter() - start) / len(ks)
    compiled_cvxpy = program.solve_seconds / len(ks)
    print(f'per solve over {len(ks)} k at delta=0.2: rebuild every k {1e3 * rebuild:.2f} ms, '
          f'compiled once {1e3 * compiled_cvxpy:.2f} ms in cvxpy '
          f'({1e3 * compiled_total:.2f} ms with the numeric check)')
    print(f'speed-up per solve: {rebuild / compiled_cvxpy:.1f}x in cvxpy, '
          f'{rebuild / compiled_total:.1f}x with the check (goal >= 3x)')


if __name__ == '__main__':
    main()
