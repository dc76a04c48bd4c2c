"""Time units and their text forms: integer nanoseconds inside, seconds at the edges.

Every module converts with these, so a duration reads the same in a log line, a status value
and a report.
"""

import math
import time
from decimal import ROUND_CEILING, ROUND_FLOOR, Decimal
from fractions import Fraction

__all__ = ['NS_PER_S', 'seconds', 'ns_floor', 'ns_ceil', 'format_seconds', 'format_fixed',
           'format_stamp', 'format_stamp_exact', 'format_interval_exact', 'format_down',
           'format_up', 'format_si', 'format_ns_down', 'format_ns_up']

NS_PER_S = 1_000_000_000

# Stamps from 2001 on are wall-clock time: shown as UTC; smaller ones (sim time) as seconds.
_EPOCH_LIKE_NS = 1_000_000_000 * NS_PER_S


def seconds(ns: int | float | None) -> float | None:
    """Return ``ns`` in seconds (None stays None)."""
    return None if ns is None else ns / NS_PER_S


def ns_floor(value_s: float) -> int:
    """Whole ns at or below ``value_s`` seconds, exactly (``value_s * 1e9`` in floats may
    round up past an integer: a certified upper bound must never grow)."""
    return math.floor(Fraction(value_s) * NS_PER_S)


def ns_ceil(value_s: float) -> int:
    """Whole ns at or above ``value_s`` seconds, exactly (for certified lower bounds)."""
    return math.ceil(Fraction(value_s) * NS_PER_S)


def format_seconds(ns: int | float | None, digits: int = 4, missing: str = '-') -> str:
    """Format a duration in ns as seconds with ``digits`` significant digits.

    ``missing`` stands for None and non-finite values.
    """
    if ns is None or (isinstance(ns, float) and not math.isfinite(ns)):
        return missing
    return f'{ns / NS_PER_S:.{digits}g}'


def format_fixed(value: float | None, digits: int = 4, missing: str = '-') -> str:
    """Format a value already in seconds (or any float) with ``digits`` decimals.

    ``missing`` stands for None and non-finite values.
    """
    if value is None or not math.isfinite(value):
        return missing
    return f'{value:.{digits}f}'


def format_stamp(ns: int) -> str:
    """Format an absolute stamp in ns: UTC with ms resolution, or seconds for sim time."""
    if ns >= _EPOCH_LIKE_NS:
        whole, rest = divmod(ns, NS_PER_S)
        text = time.strftime('%Y-%m-%dT%H:%M:%S', time.gmtime(whole))
        return f'{text}.{rest // 1_000_000:03d}Z'
    return f'{ns / NS_PER_S:.3f} s'


def format_stamp_exact(ns: int) -> str:
    """An absolute stamp in seconds with all nine digits of its nanoseconds."""
    sign = '-' if ns < 0 else ''
    whole, rest = divmod(abs(int(ns)), NS_PER_S)
    return f'{sign}{whole}.{rest:09d}'


def format_interval_exact(ns: int) -> str:
    """A duration in seconds, exact to the nanosecond, without trailing zeros."""
    text = format_stamp_exact(ns).rstrip('0')
    return text + '0' if text.endswith('.') else text


def _format_directed(value: float | Decimal, digits: int, rounding: str) -> str:
    if not isinstance(value, Decimal) and not math.isfinite(value):
        return str(value)
    exact = Decimal(value)    # the double's exact value: no rounding before ours
    if exact == 0:
        return '0'
    quantum = Decimal(1).scaleb(exact.adjusted() - digits + 1)
    rounded = exact.quantize(quantum, rounding=rounding).normalize()
    text = str(rounded)
    # normalize() writes 100 as 1E+2: plain digits read better up to 1e16.
    if 'E' in text and 0 <= rounded.adjusted() < 16:
        return format(rounded, 'f')
    return text.replace('E', 'e')


def format_down(value: float, digits: int = 4) -> str:
    """``value`` to ``digits`` significant digits, rounded towards minus infinity (MATIs)."""
    return _format_directed(value, digits, ROUND_FLOOR)


def format_up(value: float, digits: int = 4) -> str:
    """``value`` to ``digits`` significant digits, rounded towards plus infinity (for gamma
    and L: a smaller printed value would read as a better certificate)."""
    return _format_directed(value, digits, ROUND_CEILING)


def format_si(value: float, unit: str = '') -> str:
    """A count or rate with three significant digits and a k/M/G prefix where it has one.

    ``format_si(850, 'msgs/s')`` is ``'850 msgs/s'``, ``format_si(12_345, 'msgs/s')`` is
    ``'12.3 k msgs/s'``, ``format_si(1.52e6)`` is ``'1.52 M'``: readable for a handful of small
    bags and for a fleet of millions alike.
    """
    magnitude = abs(value)
    for prefix, scale in (('G', 1e9), ('M', 1e6), ('k', 1e3)):
        if magnitude >= scale * 0.9995:   # what would round to 1000 of the next prefix down
            return f'{value / scale:.3g} {prefix} {unit}'.rstrip()
    text = f'{value:.0f}' if magnitude >= 100 or value == int(value) else f'{value:.3g}'
    return f'{text} {unit}'.rstrip()


def format_ns_down(ns: int | None, digits: int = 4, missing: str = '-') -> str:
    """A bound in ns (a MATI, a MAD, a limit) as seconds, rounded down, exactly.

    The one formatter of printed upper bounds: a printed bound never claims more than the
    one checked (``.4g`` would show a certified 0.005987747 s as 0.005988).
    """
    if ns is None:
        return missing
    return _format_directed(Decimal(int(ns)).scaleb(-9), digits, ROUND_FLOOR)


def format_ns_up(ns: int | float | None, digits: int = 4, missing: str = '-') -> str:
    """A measured duration or a lower bound (h_min) in ns as seconds, rounded up, exactly.

    Beside :func:`format_ns_down` a comparison reads true as printed: an interval
    ``> MATI`` never prints as equal to or below it.
    """
    if ns is None or (isinstance(ns, float) and not math.isfinite(ns)):
        return missing
    return _format_directed(Decimal(ns).scaleb(-9), digits, ROUND_CEILING)
