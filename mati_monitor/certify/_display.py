"""The discrete certificate's lines in ``mati certify``'s table.

Numbers through :func:`mati_monitor.units.format_down` (MATIs) and
:func:`~mati_monitor.units.format_up` (h_min): a printed bound never claims more than checked.
"""

from mati_monitor.units import format_down, format_up

__all__ = ['discrete_lines']


def discrete_lines(result, origin: str | None = None) -> list[str]:
    """Lines of the discrete certificate in ``mati certify``'s table: one per point.

    A point is one (MAD, h_min, merges).

    ``result`` is a :class:`~mati_monitor.certify.discrete.DiscreteResult`. MATIs and the
    limit are rounded down, h_min up (a printed h_min never allows more than checked).
    """
    order = '' if result.rr_order is None else \
        ' order ' + ' '.join(str(n) for n in result.rr_order)
    if result.persistence is not None:
        order = f' N={result.persistence}'
    limit = 'none below the scan' if result.limit_s is None else \
        f'{format_down(result.limit_s, 6)} s'
    src = f'; certificate {origin}' if origin else ''
    # TOD has no constant-interval limit: its search bound is a constant interval with a
    # TOD orbit that does not decay (discrete._tod).
    what = 'upper bound (a non-decaying TOD orbit at a constant interval)' \
        if result.protocol == 'TOD' else 'constant-interval limit'
    if getattr(result, 'merge_limit_s', None) is not None:
        limit += f' (with merges {format_down(result.merge_limit_s, 6)} s)'
    lines = [f'discrete method (exact discretisation, {result.protocol}{order}): '
             f'{what} {limit}{src}']
    cols = ('MAD', 'tau discrete', 'h_min', 'merges', 'verified', 'grid', 'seconds')
    rows = [(format_down(p.mad_s) if p.mad_s else '0',
             format_down(p.mati_s) if p.mati_s > 0.0 else 'none',
             format_up(p.h_min_s) if p.h_min_s else '0', 'yes' if p.merges else 'no',
             str(p.verified), str(p.grid_points), f'{p.seconds:.2f}') for p in result.points]
    widths = [max(len(c), *(len(r[j]) for r in rows)) for j, c in enumerate(cols)]
    lines.append('  '.join(c.rjust(w) for c, w in zip(cols, widths, strict=True)))
    lines += ['  '.join(v.rjust(w) for v, w in zip(r, widths, strict=True)) for r in rows]
    # Round robin is proven with one P per position in the order (a periodic function);
    # sampled data (with or without delay) with one common P.
    lyapunov = {'RR': 'a periodic quadratic Lyapunov function of the sampled loop, one P per '
                      'position in the order',
                'persistent': 'a quadratic Lyapunov function per state of the counter '
                              'automaton',
                'TOD': 'a common quadratic Lyapunov function of the sampled loop, S-procedure '
                       'on the node with the largest error sending'}.get(
        result.protocol, 'a common quadratic Lyapunov function of the sampled loop')
    lines.append('discrete: every interval sequence with h_min <= h_k <= tau and delays '
                 '0 <= d_k <= min(h_k, MAD) (merged transmissions only where merges says yes) '
                 'keeps the loop exponentially stable '
                 f'({lyapunov}, proven over the continuum of intervals).')
    return lines
