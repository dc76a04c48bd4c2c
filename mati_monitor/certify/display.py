"""Numbers of a certificate for display: rounded in the direction that claims less.

A printed MATI must never exceed the certified one (``.4g`` rounds to nearest: 0.477571 would
print as 0.4776), so MATIs are printed rounded down and gains (gamma, L) rounded up.
"""

import math
from decimal import ROUND_CEILING, ROUND_FLOOR, Decimal

__all__ = ['format_down', 'format_up']


def _format_directed(value: float, digits: int, rounding: str) -> str:
    if not math.isfinite(value):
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
