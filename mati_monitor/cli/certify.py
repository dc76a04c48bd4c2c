"""Certify the MATI of a loop: baseline (Carnevale et al. 2007, k = 0) and improved
(Corollary 1, best k).

``mati certify MODEL.yaml`` prints a table per delta (or one JSON document with ``--json``),
can save the full certificate (``--save``) and plot tau(k) (``--plot``). Exit codes: 0 on
success, 2 for bad input or a delta without a certificate.
"""

import argparse
import json
import math
import sys
from pathlib import Path

from mati_monitor.certify.display import format_down, format_up
from mati_monitor.errors import EXIT_OK, EXIT_USAGE

__all__ = ['add_arguments', 'run', 'format_table', 'positive_float', 'step_float',
           'format_down', 'format_up']


def positive_float(text: str) -> float:
    """Argparse type: a finite number > 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'expected a number, found {text!r}') from None
    if not math.isfinite(value) or value <= 0.0:
        raise argparse.ArgumentTypeError(f'expected a number > 0, found {text!r}')
    return value


def step_float(text: str) -> float:
    """Argparse type: a grid step in [1e-6, 0.5] (finer would be a million solves per delta)."""
    value = positive_float(text)
    if not 1e-6 <= value <= 0.5:
        raise argparse.ArgumentTypeError(f'the step must be in [1e-6, 0.5], found {text!r}')
    return value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``mati certify``."""
    parser.add_argument('model', type=Path, help='model file (YAML, see README)')
    parser.add_argument('--delta', type=positive_float, nargs='+', metavar='D',
                        help="decay rate(s) delta to certify (default: the model's "
                             'certify.delta)')
    parser.add_argument('--search', choices=('adaptive', 'grid'), default='adaptive',
                        help='k search: adaptive (default, <= 60 solves per delta) or the '
                             "paper's uniform grid")
    parser.add_argument('--step', type=step_float, default=1e-3,
                        help='grid step of k, 1e-6 to 0.5 (default 0.001; the largest k is '
                             '1 - step)')
    parser.add_argument('--json', action='store_true',
                        help='print one JSON document on stdout instead of the table')
    parser.add_argument('--plot', type=Path, metavar='FILE.png',
                        help='plot tau(k) per delta with the baseline marked')
    parser.add_argument('--save', type=Path, metavar='CERT.json',
                        help='also write the full certificate (with its proofs) to this file')
    parser.add_argument('--no-cache', action='store_true',
                        help='neither read nor write the certificate cache')


def format_table(cert) -> str:
    """The text report of a certificate: a heading, one row per delta, the claim it makes.

    MATIs are rounded down for display, gamma and L up, the improvement down (it says
    "100 %" only when the improved MATI is at least twice the baseline).
    """
    from mati_monitor.certify.protocol import is_checked
    p = cert.protocol
    name = f"{p['name']} N={p['N']}" if 'N' in p else p['name']
    head = (f"{cert.model_name}: protocol {name}, {p['nodes']} node(s), "
            f"lambda={p['lambda']:.4g}, M_W={p['M_W']:.4g}, alpha_W={p['alpha_W']:.4g}; "
            f"{cert.search['method']} search of k")
    cols = ('delta', 'tau baseline', 'tau improved', 'k', 'gamma', 'L', 'improvement',
            'verified', 'solves', 'seconds')
    rows = []
    for r in cert.results:
        b, i = r.baseline, r.improved
        gain = r.improvement
        rows.append((f'{r.delta:g}', format_down(b.mati_s) if b is not None and b.ok
                     else 'none', format_down(i.mati_s), f'{i.k:.3f}', format_up(i.gamma),
                     format_up(i.L),
                     f'{math.floor(100 * gain):d} %' if gain is not None else '-', r.verified,
                     str(r.solves), f'{r.seconds:.2f}'))
    widths = [max(len(c), *(len(row[j]) for row in rows)) if rows else len(c)
              for j, c in enumerate(cols)]
    lines = [head, '  '.join(c.rjust(w) for c, w in zip(cols, widths, strict=True))]
    lines += ['  '.join(v.rjust(w) for v, w in zip(row, widths, strict=True)) for row in rows]
    # Only an SOS certificate has a storage function V to show.
    for r in cert.results:
        V = r.improved.certificate.get('V') if isinstance(r.improved.certificate,
                                                          dict) else None
        if V:
            lines.append(f'V(x) for delta={r.delta:g}: {V}')
    # The back end says what its certificate proves: UGES for the LMI (Corollary 1), UGAS
    # for SOS (Theorem 1 with a polynomial V, not bounded by a quadratic).
    stability = cert.stability
    bound = 'strictly below tau (sampled data)' if cert.protocol['lambda'] == 0 else 'up to tau'
    lines.append(f'MATI values are in seconds (for rates per second, rounded down); '
                 f'transmission intervals {bound} keep the loop {stability}.')
    if not is_checked(p['name']):
        what = ('assumed, not observable by a passive monitor' if p['name'] == 'TOD' else
                'its constants are assumed; a passive monitor checks only the intervals')
        lines.append(f"protocol {p['name']}: {what}")
    return '\n'.join(lines)


def run(args: argparse.Namespace) -> int:
    """Run ``mati certify``."""
    # The certification stack (solvers) and matplotlib load only when the verb runs, so that
    # ``mati --help`` and the other verbs start fast.
    from mati_monitor.certify.engine import DEFAULT_MAX_SOLVES, load_or_certify
    from mati_monitor.certify.model import load_model
    from mati_monitor.cli.plots import check_plot_path, plot_certify
    from mati_monitor.cli.progress import Progress

    model = load_model(args.model)
    if args.plot:
        check_plot_path(args.plot)
    deltas = tuple(args.delta) if args.delta else model.deltas
    per_delta = int(round(1.0 / args.step)) if args.search == 'grid' else DEFAULT_MAX_SOLVES
    bar = Progress(per_delta * len(deltas), label=f'certify {model.name}')
    done = {}

    def progress(delta: float, solves: int) -> None:
        done[delta] = solves
        bar.update(sum(done.values()), label=f'certify {model.name} delta={delta:g}')

    try:
        cert, origin = load_or_certify(model, deltas, method=args.search, step=args.step,
                                       use_cache=not args.no_cache, progress=progress)
    finally:
        bar.close()
    if args.save:
        cert.save(args.save)
    if args.plot:
        plot_certify(cert, args.plot)
    if args.json:
        from mati_monitor.certify.protocol import is_checked
        summary = cert.summary()
        summary['protocol_checked'] = is_checked(cert.protocol['name'])
        summary['source'] = origin
        json.dump(summary, sys.stdout, indent=1)
        sys.stdout.write('\n')
    elif cert.results:
        print(format_table(cert))
        if origin == 'cache':
            print('(certificate loaded from the cache and checked again; --no-cache '
                  'recomputes it)')
        if args.save:
            print(f'certificate written to {args.save}')
        if args.plot:
            print(f'plot written to {args.plot}')
    for _, message in cert.failures:
        print(f'mati certify: error: {message}', file=sys.stderr)
    return EXIT_USAGE if cert.failures else EXIT_OK
