"""The ``mati`` command: ``certify``, ``replay``, ``recover`` and ``demo``.

Each subcommand has a parser builder (``add_*_arguments``) kept apart from the code that runs
it (``run_*``), in the manner of ros2cli. ``main(argv) -> int`` returns the exit code:

======  ===============================================================
code    meaning
======  ===============================================================
0       success (``replay``: no violation)
1       ``replay`` found violations of the MATI
2       bad input: missing/malformed file or option, infeasible certificate
130     interrupted (SIGINT)
======  ===============================================================
"""

import argparse
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path

from mati_monitor.errors import EXIT_INTERRUPTED, EXIT_OK, EXIT_USAGE, ConfigError, MatiError

__all__ = ['build_parser', 'main']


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


class _Parser(argparse.ArgumentParser):
    """Argparse that exits with EXIT_USAGE (2) and one line, as the rest of the CLI does."""

    def error(self, message: str):  # noqa: D102 - argparse API
        self.exit(EXIT_USAGE, f'{self.prog}: error: {message}\n')


def add_certify_arguments(parser: argparse.ArgumentParser) -> None:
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


def _format_table(cert) -> str:
    p = cert.protocol
    head = (f"{cert.model_name}: protocol {p['name']}, {p['nodes']} node(s), "
            f"lambda={p['lambda']:.4g}, M_W={p['M_W']:.4g}, alpha_W={p['alpha_W']:.4g}; "
            f"{cert.search['method']} search of k")
    cols = ('delta', 'tau baseline', 'tau improved', 'k', 'gamma', 'L', 'improvement',
            'verified', 'solves', 'seconds')
    rows = []
    for r in cert.results:
        b, i = r.baseline, r.improved
        gain = r.improvement
        rows.append((f'{r.delta:g}', f'{b.mati_s:.4g}' if b is not None and b.ok else 'none',
                     f'{i.mati_s:.4g}', f'{i.k:.3f}', f'{i.gamma:.4g}', f'{i.L:.4g}',
                     f'{100 * gain:.0f} %' if gain is not None else '-', r.verified,
                     str(r.solves), f'{r.seconds:.2f}'))
    widths = [max(len(c), *(len(row[j]) for row in rows)) if rows else len(c)
              for j, c in enumerate(cols)]
    lines = [head, '  '.join(c.rjust(w) for c, w in zip(cols, widths, strict=True))]
    lines += ['  '.join(v.rjust(w) for v, w in zip(row, widths, strict=True)) for row in rows]
    if cert.kind == 'polynomial':
        for r in cert.results:
            V = r.improved.certificate.get('V') if isinstance(r.improved.certificate,
                                                              dict) else None
            if V:
                lines.append(f'V(x) for delta={r.delta:g}: {V}')
    # Corollary 1 gives UGES for linear loops; Theorem 1 with a polynomial V of degree > 2
    # gives UGAS only (V is not bounded by a quadratic).
    stability = 'UGES' if cert.kind == 'linear' else 'UGAS'
    bound = 'strictly below tau (sampled data)' if cert.protocol['lambda'] == 0 else 'up to tau'
    lines.append(f'MATI values are in seconds (for rates per second); transmission intervals '
                 f'{bound} keep the loop {stability}.')
    return '\n'.join(lines)


def _plot_certify(cert, path: Path) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    for r in cert.results:
        ks = [k for k, _ in r.curve]
        taus = [t for _, t in r.curve]
        line, = ax.plot(ks, taus, '.-', ms=3, lw=1, label=f'delta={r.delta:g}')
        if r.baseline is not None and r.baseline.ok:
            ax.axhline(r.baseline.mati_s, color=line.get_color(), ls=':', lw=1)
            ax.plot([0.0], [r.baseline.mati_s], 'o', color=line.get_color(), mfc='none')
        ax.plot([r.improved.k], [r.improved.mati_s], '*', color=line.get_color(), ms=10)
    ax.set_xlabel('k')
    ax.set_ylabel('certified MATI tau(k) [s]')
    ax.set_title(f'{cert.model_name}: tau(k); dotted = baseline (k = 0), star = best')
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    tmp = path.with_name(path.name + '.part' + (path.suffix or '.png'))
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(tmp, dpi=120)
        tmp.replace(path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        reason = exc.strerror or exc
        raise ConfigError(f'--plot {path}: cannot write the image: {reason}') from None
    finally:
        plt.close(fig)


def run_certify(args: argparse.Namespace) -> int:
    """Run ``mati certify``."""
    from mati_monitor.certify.engine import DEFAULT_MAX_SOLVES, load_or_certify
    from mati_monitor.certify.model import load_model
    from mati_monitor.cli.progress import Progress

    model = load_model(args.model)
    if args.plot:
        from mati_monitor.cli.plotfile import check_plot_path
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
        _plot_certify(cert, args.plot)
    if args.json:
        summary = cert.summary()
        summary['source'] = origin
        json.dump(summary, sys.stdout, indent=1)
        sys.stdout.write('\n')
    elif cert.results:
        print(_format_table(cert))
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


def build_parser() -> argparse.ArgumentParser:
    """Build the ``mati`` argument parser with all subcommands."""
    parser = _Parser(prog='mati', description='Certified MATI for networked control loops '
                     '(Hertneck & Allgoewer, IFAC 2021) and offline checks of recorded bags.')
    sub = parser.add_subparsers(dest='command', metavar='COMMAND', parser_class=_Parser)
    sub.required = True
    certify = sub.add_parser('certify', help='certify the MATI of a model file',
                             description='Certify the MATI of a loop: baseline (Carnevale et '
                             'al. 2007, k = 0) and improved (Corollary 1, best k).')
    add_certify_arguments(certify)
    certify.set_defaults(run=run_certify)
    for name, module, summary in _SUBCOMMANDS:
        _add_module_command(sub, name, module, summary)
    return parser


# Subcommands that live in their own module: each has add_arguments(parser) and
# run(args) -> int. Their modules are imported only to build their parser.
_SUBCOMMANDS = (
    ('replay', 'mati_monitor.replay', 'check recorded bags against the certified MATI'),
    ('recover', 'mati_monitor.cli.recover', 'repair an MCAP file left without a footer'),
    ('demo', 'mati_monitor.demo.supervise', 'run a networked loop over ROS 2 with the monitor'),
)


def _add_module_command(sub, name: str, module_name: str, summary: str) -> None:
    import importlib

    module = importlib.import_module(module_name)
    parser = sub.add_parser(name, help=summary, description=module.__doc__.split('\n\n')[0])
    module.add_arguments(parser)
    parser.set_defaults(run=module.run)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``mati`` console script; returns the exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.run(args)
    except MatiError as exc:
        print(f'mati {args.command}: error: {exc}', file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(f'mati {args.command}: interrupted', file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:
        return EXIT_OK


if __name__ == '__main__':
    sys.exit(main())
