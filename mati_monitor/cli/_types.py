"""Argparse types of the verbs: small validators that raise ``ArgumentTypeError`` (ros2cli's
pattern), so a bad value is one line naming the option, exit 2."""

import argparse
import math
from collections.abc import Callable

__all__ = ['integer_at_least', 'positive_float', 'nonnegative_float']


def integer_at_least(low: int) -> Callable[[str], int]:
    """Argparse type: an integer >= ``low``."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f'expected an integer, found {text!r}') from None
        if value < low:
            raise argparse.ArgumentTypeError(f'expected an integer >= {low}, found {text!r}')
        return value

    return parse


def _number(text: str, low_open: bool) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'expected a number, found {text!r}') from None
    if not math.isfinite(value) or value < 0.0 or (low_open and value == 0.0):
        bound = '> 0' if low_open else '>= 0'
        raise argparse.ArgumentTypeError(f'expected a number {bound}, found {text!r}')
    return value


def positive_float(text: str) -> float:
    """Argparse type: a finite number > 0."""
    return _number(text, low_open=True)


def nonnegative_float(text: str) -> float:
    """Argparse type: a finite number >= 0."""
    return _number(text, low_open=False)
