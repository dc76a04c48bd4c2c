"""How a loop is certified: ``certify.method``, ``h_min`` and ``mad`` of a model file (issue 11).

``method: best`` (default) certifies with both the paper's method (Hertneck & Allgower 2021,
:mod:`mati_monitor.certify._engine`) and, where it applies, the exact discretisation
(:mod:`mati_monitor.certify.discrete._problem`), and uses the larger verified MATI; ``paper`` and
``discrete`` use one. ``h_min`` is the smallest interval the discrete certificate covers where
it needs one (round robin, persistent N, TOD, delays): a number or a list, one point each
(default: the two ``discrete.H_MIN_FRACTIONS`` of the constant-interval limit); ``mad`` lists
maximum allowable delays, one discrete MATI each (a MATI-MAD trade-off curve; sampled data and
round robin, the cases the discrete method lifts delays for). Kept free of numpy/scipy
imports: the model parser uses it.
"""

from dataclasses import replace
from enum import StrEnum

from mati_monitor.errors import ModelError, finite_number, shown

__all__ = ['CertifyMethod', 'certify_inputs', 'discrete_support', 'with_certify_inputs',
           'DEFAULT_MAX_TRIALS']

#: ``certify.max_trials`` default: bisection trials per point of the discrete search after its
#: ladder, a limit of work, not of seconds (the same model gives the same certificate on any
#: machine). From the widest bracket of the ladder (0.1 .. 0.25 of the limit) eight halvings
#: reach the search's 1 % tolerance.
DEFAULT_MAX_TRIALS = 12


class CertifyMethod(StrEnum):
    """``certify.method`` of a model file (issue 11)."""

    BEST = 'best'
    PAPER = 'paper'
    DISCRETE = 'discrete'


def certify_inputs(certify: dict, where: str) -> tuple[CertifyMethod, tuple[float, ...] | None,
                                                        tuple[float, ...], int, bool]:
    """Parse ``certify.method``, ``h_min``, ``mad``, ``max_trials`` and ``merges``
    (one-line errors).

    ``h_min`` is a number or a list of distinct numbers > 0 (returned as a tuple), or None.
    """
    method = certify.get('method', 'best')
    try:
        method = CertifyMethod(method)
    except ValueError:
        raise ModelError(f'{where}: certify.method must be best, paper or discrete, found '
                         f'{shown(method)}') from None
    h_min = certify.get('h_min')
    if h_min is not None:
        h_min = _h_min_values(h_min, where)
    raw = certify.get('mad', [0.0])
    values = raw if isinstance(raw, list) else [raw]
    mads = []
    for v in values:
        number = finite_number(v)
        if number is None or number < 0:
            raise ModelError(f'{where}: certify.mad must be a number >= 0 (seconds) or a list '
                             f'of them, found {shown(v)}')
        mads.append(number)
    if not mads or len(set(mads)) != len(mads):
        raise ModelError(f'{where}: certify.mad must list distinct delays, found {shown(raw)}')
    trials = certify.get('max_trials', DEFAULT_MAX_TRIALS)
    if isinstance(trials, bool) or not isinstance(trials, int) or not 0 <= trials <= 1000:
        raise ModelError(f'{where}: certify.max_trials must be an integer 0..1000 (bisection '
                         f'trials of the discrete search), found {shown(trials)}')
    merges = certify.get('merges', False)
    if not isinstance(merges, bool):
        raise ModelError(f'{where}: certify.merges must be true or false (also certify merged '
                         f'transmissions discretely), found {shown(merges)}')
    return method, h_min, tuple(mads), trials, merges


def _h_min_values(raw, where: str) -> tuple[float, ...]:
    values = raw if isinstance(raw, list) else [raw]
    out = []
    for v in values:
        number = finite_number(v)
        if number is None or number <= 0:
            raise ModelError(f'{where}: certify.h_min must be a number > 0 (seconds), a list '
                             f'of them or null, found {shown(v)}')
        out.append(number)
    if not out or len(set(out)) != len(out):
        raise ModelError(f'{where}: certify.h_min must list distinct intervals, found '
                         f'{shown(raw)}')
    return tuple(out)


def discrete_support(model, method: 'CertifyMethod | None' = None) -> str | None:
    """Why the discrete method does not apply to a model (None: it applies).

    It covers linear loops under sampled data, round robin, persistent N (the counter
    automaton) and TOD (the S-procedure, one P; :class:`mati_monitor.certify.discrete.
    DiscreteProblem`). Its certificates need an h_min the paper's does not; the monitor holds
    both and judges every transmission against all of them (NOTES 1.8), so ``best`` computes
    both. ``method`` (default the model's ``certify.method``) is kept for the callers. Custom
    protocols and polynomial loops keep the paper's method.
    """
    if model.kind != 'linear':
        return "polynomial loops keep the paper's method (SOS)"
    name = model.protocol.name
    if name in ('sampled-data', 'RR', 'TOD', 'persistent'):
        return None
    return (f'protocol {name} is not covered by the discrete method (sampled-data, RR, '
            'persistent N and TOD are)')


def with_certify_inputs(model, method: 'CertifyMethod | str | None' = None,
                        h_min_s: 'float | tuple[float, ...] | None' = None,
                        mad_s: 'tuple[float, ...] | None' = None,
                        max_trials: int | None = None, merges: bool | None = None):
    """The model with other ``certify.method``/``h_min``/``mad``/``max_trials``/``merges``
    (the CLI's overrides), checked.

    Raises
    ------
    ModelError
        ``method: discrete`` where the discrete method does not apply, or a MAD > 0 where no
        method certifies delays (only the discrete one does, for sampled data and round robin).
    """
    method = model.method if method is None else CertifyMethod(method)
    if h_min_s is None:
        h_min_s = model.h_min_s
    else:
        h_min_s = _h_min_values(list(h_min_s) if isinstance(h_min_s, (list, tuple))
                                else h_min_s, model.source)
    mad_s = model.mad_s if mad_s is None else tuple(float(d) for d in mad_s)
    reason = discrete_support(model, method)
    where = model.source
    if method is CertifyMethod.DISCRETE and reason is not None:
        raise ModelError(f'{where}: certify.method discrete does not apply: {reason}')
    if any(d > 0.0 for d in mad_s):
        if method is CertifyMethod.PAPER:
            raise ModelError(f"{where}: certify.mad > 0 needs the discrete method (the paper's "
                             'method certifies no delay); use method best or discrete')
        if reason is not None or model.protocol.name in ('TOD', 'persistent') and \
                len(model.nodes) > 1:
            raise ModelError(f'{where}: certify.mad > 0: delays are certified by the discrete '
                             'method for linear sampled-data and round-robin loops only')
    max_trials = model.max_trials if max_trials is None else int(max_trials)
    merges = model.merges if merges is None else bool(merges)
    return replace(model, method=method, h_min_s=h_min_s, mad_s=mad_s, max_trials=max_trials,
                   merges=merges)

