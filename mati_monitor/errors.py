"""Exceptions of mati_monitor.

Every error a user can cause derives from :class:`MatiError`; the command line turns it into
one line on stderr and exit code 2 (:data:`EXIT_USAGE`). The subclasses also derive from the
matching built-in so that callers may catch ``ValueError`` or ``OSError`` as usual.
"""

import math

__all__ = [
    'shown', 'finite_number', 'kind_of', 'mapping',
    'EXIT_OK', 'EXIT_VIOLATIONS', 'EXIT_USAGE', 'EXIT_INTERRUPTED',
    'MatiError', 'ModelError', 'ExpressionError', 'ConfigError', 'CertificationError',
    'VerificationError', 'BagError', 'BagNotFoundError', 'UnreadableBagError', 'TruncatedBagError',
    'UnsupportedBagError', 'MalformedRecordError', 'TopicNotFoundError', 'RecorderError',
]

#: Success (``mati replay``: no violation found).
EXIT_OK = 0
#: ``mati replay`` found at least one violation of the MATI.
EXIT_VIOLATIONS = 1
#: Bad input: a missing or malformed file, a bad option, an infeasible certificate.
EXIT_USAGE = 2
#: Stopped by SIGINT before the work was done (the shell convention 128 + 2).
EXIT_INTERRUPTED = 130


def shown(value) -> str:
    """A short ``repr`` of a user's value for a one-line message (never the whole of a huge
    or deeply nested YAML structure)."""
    import reprlib

    short = reprlib.Repr()
    short.maxlevel, short.maxlist, short.maxdict, short.maxstring, short.maxother = 3, 6, 6, 60, 60
    return short.repr(value)


def finite_number(value) -> float | None:
    """``float(value)`` for an int or float that is finite as a float, else None."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return None
    try:
        number = float(value)
    except OverflowError:  # an int beyond the float range
        return None
    return number if math.isfinite(number) else None


def kind_of(value) -> str:
    """What a user's value is, for a message: ``'nothing'`` for None, else its type name."""
    return 'nothing' if value is None else type(value).__name__


def mapping(value, where: str, allowed: set[str], error: type) -> dict:
    """``value`` when it is a mapping with keys from ``allowed``; else ``error`` (one line).

    The one check of a YAML section's shape, for model files and loop configs alike.
    """
    if not isinstance(value, dict):
        raise error(f'{where}: expected a mapping, found {kind_of(value)}')
    unknown = sorted(str(key) for key in value if key not in allowed)
    if unknown:
        raise error(f'{where}: unknown key(s) {", ".join(unknown)} '
                    f'(expected {", ".join(sorted(allowed))})')
    return value


class MatiError(Exception):
    """Base class of all errors raised by mati_monitor on bad input or failed certificates."""


class ModelError(MatiError, ValueError):
    """A model file is missing, malformed, or describes a loop that cannot be certified."""


class ExpressionError(ModelError):
    """A polynomial expression string uses something other than the allowed grammar."""


class ConfigError(MatiError, ValueError):
    """A loop configuration or node parameter is missing or malformed."""


class CertificationError(MatiError, RuntimeError):
    """No MATI can be certified: the LMI or SOS program is infeasible or the solver failed."""


class VerificationError(CertificationError):
    """A solver returned a certificate that did not survive the independent check."""


class BagError(MatiError, OSError):
    """A recorded bag is missing, corrupt, or lacks a topic the configuration names."""


class BagNotFoundError(BagError):
    """A bag path, or a file a rosbag2 directory lists, does not exist."""


class UnreadableBagError(BagError):
    """A bag file cannot be opened, or is not an MCAP file at all (no magic, no header)."""


class TruncatedBagError(BagError):
    """An MCAP file ends early, without its footer (writer killed): ``mati recover`` it."""


class UnsupportedBagError(BagError):
    """A bag uses what this reader does not handle: another storage, chunk compression or
    message encoding, or a topic whose header stamp cannot be read."""


class MalformedRecordError(BagError):
    """An MCAP record is corrupt (it runs past its region, fails its CRC or does not parse), or a
    message in it has no readable header stamp."""


class TopicNotFoundError(BagError):
    """A bag lacks a topic that was asked for."""


class RecorderError(MatiError, OSError):
    """Evidence files cannot be written (unwritable or full log directory)."""
