"""Certify the MATI of a loop: baseline (Carnevale et al. 2007, k = 0) and improved
(Corollary 1, best k), and for linear sampled-data and RR loops the discrete certificate
(issue 11, :mod:`mati_monitor.certify.discrete._problem`), with the best of the two marked.

``mati certify MODEL.yaml`` prints a table per delta (or one JSON document with ``--json``),
can save the full certificate (``--save``) and plot tau(k) (``--plot``). ``--method``,
``--h-min`` and ``--mad`` override the model's ``certify:`` section. Exit codes: 0 on
success, 2 for bad input, a delta without a certificate, or ``--method discrete`` without a
verified discrete MATI.
"""

import argparse
import json
import math
import sys
from pathlib import Path

from mati_monitor.certify import DEFAULT_MAX_TRIALS, discrete_lines
from mati_monitor.cli._types import integer_at_least, nonnegative_float, positive_float
from mati_monitor.errors import EXIT_OK, EXIT_USAGE, MatiError
from mati_monitor.units import format_down, format_up

__all__ = ['add_arguments', 'run', 'format_table', 'positive_float', 'nonnegative_float',
           'step_float', 'format_down', 'format_up']


class _Removed(argparse.Action):
    """``--time-budget`` (removed): one line that says what replaced it."""

    def __call__(self, parser, namespace, values, option_string=None):
        parser.error(f'{option_string} was removed: the discrete search is limited by work, '
                     '--max-trials N, so that a model gives the same certificate on any '
                     'machine, idle or loaded')


def step_float(text: str) -> float:
    """Argparse type: a grid step in [1e-6, 0.5] (finer would be a million solves per delta)."""
    value = positive_float(text)
    if not 1e-6 <= value <= 0.5:
        raise argparse.ArgumentTypeError(f'the step must be in [1e-6, 0.5], found {text!r}')
    return value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``mati certify``."""
    parser.add_argument('model', type=Path, help='model file (YAML, see docs/certify.md)')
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
    parser.add_argument('--method', choices=('best', 'paper', 'discrete'),
                        help="certificate method (default: the model's certify.method, else "
                             "best: the larger verified MATI of the paper's method and the "
                             'discrete one)')
    parser.add_argument('--h-min', type=positive_float, nargs='+', metavar='S', dest='h_min',
                        help='smallest interval(s) of the discrete certificate for RR, '
                             'persistent N and delays, one point each (default: the '
                             "model's certify.h_min, else 1/64 and 1/1024 of the "
                             'constant-interval limit)')
    parser.add_argument('--mad', type=nonnegative_float, nargs='+', metavar='D',
                        help='maximum allowable delay(s) of the discrete certificate, one MATI '
                             "each (sampled data, RR; default: the model's certify.mad, else 0)")
    parser.add_argument('--max-trials', type=integer_at_least(0), metavar='N',
                        help='bisection trials per MAD after which the discrete search reports '
                             "the largest value proven so far (default: the model's "
                             f'certify.max_trials, else {DEFAULT_MAX_TRIALS}; a limit of work, '
                             'not of seconds: the same model gives the same certificate on any '
                             'machine)')
    parser.add_argument('--merges', action=argparse.BooleanOptionalAction, default=None,
                        help='also prove a discrete certificate that covers merged '
                             'transmissions (several nodes at one stamp; RR and persistent N, '
                             "at the smallest h_min; 3-5 times the work; default: the model's "
                             "certify.merges, else no: the paper's certificate covers merges)")
    parser.add_argument('--time-budget', action=_Removed, nargs='?', help=argparse.SUPPRESS)


def _selection(model, cert, discrete):
    """The certificates a monitor of this loop holds (at the first delta), best first, and
    the paper's result at that delta (None without one)."""
    from mati_monitor.certify import bounds_of, require
    paper = None
    if cert.results:
        try:
            paper = require(cert, cert.results[0].delta)
        except MatiError:
            paper = None
    return bounds_of(model, paper, discrete), paper


def _selection_lines(model, cert, discrete) -> list[str]:
    if model is None:
        return []
    bounds, paper = _selection(model, cert, discrete)
    if not bounds:
        return []
    at = f' (delta {cert.results[0].delta:g})' if paper is not None else ''
    lines = [f'certificates a monitor of this loop holds{at}, each checked on its own '
             'hypotheses (a transmission is a violation only outside all that cover it):']
    lines += [f'  {bound.hypotheses} ({bound.verified})' for bound in bounds]
    return lines


def format_table(cert, discrete=None, discrete_origin: str | None = None,
                 model=None) -> str:
    """The text report of a certificate: a heading, one row per delta, the claim it makes.

    MATIs are rounded down for display, gamma and L up, the improvement down (it says
    "100 %" only when the improved MATI is at least twice the baseline). With a discrete
    result (:class:`~mati_monitor.certify.discrete.DiscreteResult`) the rows get the columns
    ``discrete`` (its best verified MATI) and ``best`` (which method gives the larger one),
    followed by the discrete method's lines (one per MAD).
    """
    from mati_monitor.certify import best_of, best_point, is_checked
    p = cert.protocol
    name = f"{p['name']} N={p['N']}" if 'N' in p else p['name']
    head = (f"{cert.model_name}: protocol {name}, {p['nodes']} node(s), "
            f"lambda={p['lambda']:.4g}, M_W={p['M_W']:.4g}, alpha_W={p['alpha_W']:.4g}")
    if cert.results:
        head += f"; {cert.search['method']} search of k"
    lines = [head]
    top = best_point(discrete)
    if cert.results:
        lines += _paper_rows(cert, discrete, top, best_of)
    # Only an SOS certificate has a storage function V to show.
    for r in cert.results:
        V = r.improved.certificate.get('V') if isinstance(r.improved.certificate,
                                                          dict) else None
        if V:
            lines.append(f'V(x) for delta={r.delta:g}: {V}')
    if discrete is not None:
        lines += discrete_lines(discrete, discrete_origin)
    lines += _selection_lines(model, cert, discrete)
    # The back end says what its certificate proves: UGES for the LMI (Corollary 1), UGAS
    # for SOS (Theorem 1 with a polynomial V, not bounded by a quadratic).
    if cert.results:
        bound = 'strictly below tau (sampled data)' if cert.protocol['lambda'] == 0 \
            else 'up to tau'
        which = "paper's method: " if discrete is not None else ''
        lines.append(f'MATI values are in seconds (for rates per second, rounded down); '
                     f'{which}transmission intervals {bound} keep the loop {cert.stability}.')
    if not is_checked(p['name']):
        what = ('assumed, not observable by a passive monitor' if p['name'] == 'TOD' else
                'its constants are assumed; a passive monitor checks only the intervals')
        lines.append(f"protocol {p['name']}: {what}")
    return '\n'.join(lines)


def _paper_rows(cert, discrete, top, best_of) -> list[str]:
    cols = ['delta', 'tau baseline', 'tau improved', 'k', 'gamma', 'L', 'improvement',
            'verified', 'solves', 'seconds']
    if discrete is not None:
        cols[3:3] = ['discrete', 'best']
    rows = []
    for r in cert.results:
        b, i = r.baseline, r.improved
        gain = r.improvement
        row = [f'{r.delta:g}', format_down(b.mati_s) if b is not None and b.ok else 'none',
               format_down(i.mati_s), f'{i.k:.3f}', format_up(i.gamma), format_up(i.L),
               f'{math.floor(100 * gain):d} %' if gain is not None else '-', str(r.verified),
               str(r.solves), f'{r.seconds:.2f}']
        if discrete is not None:
            best = best_of(i.mati_s if i.ok else None, discrete)
            row[3:3] = [format_down(top.mati_s) if top is not None else 'none',
                        'none' if best is None else
                        ('discrete' if best.method == 'discrete' else 'paper')]
        rows.append(tuple(row))
    widths = [max(len(c), *(len(row[j]) for row in rows)) if rows else len(c)
              for j, c in enumerate(cols)]
    lines = ['  '.join(c.rjust(w) for c, w in zip(cols, widths, strict=True))]
    lines += ['  '.join(v.rjust(w) for v, w in zip(row, widths, strict=True)) for row in rows]
    return lines


def _json_document(model, cert, origin, discrete, discrete_origin) -> dict:
    from mati_monitor.certify import best_of, best_point, is_checked
    summary = cert.summary()
    summary['protocol_checked'] = is_checked(cert.protocol['name'])
    summary['source'] = origin
    summary['method'] = str(model.method)
    if discrete is not None:
        # Present only where the discrete method ran (absent for polynomial loops, TOD,
        # persistent N, custom protocols and --method paper).
        summary['discrete'] = discrete.as_dict() | {
            'limit': discrete.limit_s, 'protocol': discrete.protocol,
            'rr_order': None if discrete.rr_order is None else list(discrete.rr_order),
            'source': discrete_origin}
    for entry, r in zip(summary['results'], cert.results, strict=True):
        best = best_of(r.improved.mati_s if r.improved.ok else None, discrete)
        entry['best'] = None if best is None else best.as_dict()
    if not cert.results and discrete is not None:
        top = best_point(discrete)
        summary['best'] = None if top is None else best_of(None, discrete).as_dict()
    # What a monitor of the loop holds (at the first delta), best first.
    summary['certificates'] = [bound.as_dict() for bound in _selection(model, cert,
                                                                       discrete)[0]]
    return summary


def run(args: argparse.Namespace) -> int:
    """Run ``mati certify``."""
    # The certification stack (solvers) and matplotlib load only when the verb runs, so that
    # ``mati --help`` and the other verbs start fast.
    from mati_monitor.certify import (
        DEFAULT_MAX_SOLVES,
        best_point,
        load_model,
        load_or_certify,
        load_or_certify_discrete,
        wanted,
        with_certify_inputs,
    )
    from mati_monitor.cli._progress import Progress
    from mati_monitor.errors import CertificationError
    from mati_monitor.plots import check_plot_path, plot_certify

    model = with_certify_inputs(load_model(args.model), args.method, args.h_min,
                                None if args.mad is None else tuple(args.mad),
                                args.max_trials, args.merges)
    use_paper, use_discrete = wanted(model.method)
    if args.plot:
        if not use_paper:
            raise CertificationError("--plot shows tau(k) of the paper's method; it needs "
                                     '--method best or paper')
        check_plot_path(args.plot)
    deltas = tuple(args.delta) if args.delta else model.deltas
    discrete, discrete_origin = None, None
    if use_discrete:
        discrete, discrete_origin = load_or_certify_discrete(
            model, use_cache=not args.no_cache)
        if discrete is None:
            discrete_origin = None  # the method does not apply (best keeps the paper's)
        if not use_paper and best_point(discrete) is None:
            raise CertificationError(f'{model.name}: the discrete method proved no MATI '
                                     f'(statuses: {", ".join(p.status for p in discrete.points)})')
    if use_paper:
        cert, origin = _paper(model, deltas, args, load_or_certify, DEFAULT_MAX_SOLVES,
                              Progress)
    else:
        cert, origin = _no_paper(model, args), None
    if args.save:
        cert.save(args.save)
    if args.plot:
        plot_certify(cert, args.plot)
    if args.json:
        json.dump(_json_document(model, cert, origin, discrete, discrete_origin), sys.stdout,
                  indent=1)
        sys.stdout.write('\n')
    elif cert.results or discrete is not None:
        print(format_table(cert, discrete, discrete_origin, model))
        if origin == 'cache' or discrete_origin == 'cache':
            print('(certificate loaded from the cache and checked again; --no-cache '
                  'recomputes it)')
        if args.save:
            print(f'certificate written to {args.save}')
        if args.plot:
            print(f'plot written to {args.plot}')
    for _, message in cert.failures:
        print(f'mati certify: error: {message}', file=sys.stderr)
    return EXIT_USAGE if cert.failures else EXIT_OK


def _paper(model, deltas, args, load_or_certify, max_solves, progress_class):
    per_delta = int(round(1.0 / args.step)) if args.search == 'grid' else max_solves
    bar = progress_class(per_delta * len(deltas), label=f'certify {model.name}')
    done = {}

    def progress(delta: float, solves: int) -> None:
        done[delta] = solves
        bar.update(sum(done.values()), label=f'certify {model.name} delta={delta:g}')

    try:
        return load_or_certify(model, deltas, method=args.search, step=args.step,
                               use_cache=not args.no_cache, progress=progress)
    finally:
        bar.close()


def _no_paper(model, args):
    from mati_monitor.certify import Certificate, versions
    return Certificate(model_name=model.name, model_digest=model.digest, kind=model.kind,
                       model=model.record(), protocol=model.protocol.as_dict(),
                       search={'method': 'none', 'step': args.step},
                       results=(), versions=versions())
