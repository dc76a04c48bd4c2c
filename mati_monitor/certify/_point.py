r"""One certificate solve at a fixed :math:`k`: :class:`KPoint` and how it was checked.

Every back end (:mod:`mati_monitor.certify._backend`) returns a :class:`KPoint` per
:math:`(k, \delta)`; the search over :math:`k` (:mod:`mati_monitor.certify._search`), the
certificate file and the monitor's plan only read these fields. ``verified`` is a
:class:`Verified` member, a ``str`` enum, so that its JSON and text forms are the bare
words ``'exact'``, ``'numeric'``, ``'failed'`` (and ``'fixed'`` for a configured MATI).
"""

import enum
from dataclasses import dataclass
from typing import Any

__all__ = ['Verified', 'KPoint']


class Verified(enum.StrEnum):
    """How a MATI was established (a closed set; the values are the JSON/text words).

    Attributes
    ----------
    EXACT
        Every condition was decided in exact rational arithmetic.
    NUMERIC
        The conditions were recomputed in floating point from the returned matrices and
        held with a margin (not yet, or not possibly, proved exactly).
    FAILED
        No certificate, or it did not pass its check: such a point carries no MATI.
    FIXED
        A MATI given in the loop configuration, not certified here (plans only; a back end
        never returns it).
    """

    EXACT = 'exact'
    NUMERIC = 'numeric'
    FAILED = 'failed'
    FIXED = 'fixed'


@dataclass(frozen=True)
class KPoint:
    r"""The outcome of one certificate solve at a fixed :math:`k`.

    Attributes
    ----------
    k : float
        The tuning parameter.
    mati_s : float
        Bound of eq. ``eq_bound`` for the *checked* ``gamma`` and ``L``; 0 when no
        certificate was found or it failed the check.
    gamma : float or None
        Checked gain :math:`\gamma_k` (the solver's value, slightly inflated until the
        conditions held with a margin); None when infeasible.
    L : float
        :math:`L_k` (eq. ``eq_L_lin`` or its polynomial analogue).
    status : str
        Solver status (``'optimal'``, ``'infeasible'``, ...).
    verified : Verified
        :attr:`Verified.EXACT`, :attr:`Verified.NUMERIC` or :attr:`Verified.FAILED`.
    certificate : Any
        What proves it, JSON-ready: ``{'P': [[..]], ...}`` for the LMI, the keys of
        :class:`mati_monitor.certify.sos._exact.SosCertificate` for SOS.
    """

    k: float
    mati_s: float
    gamma: float | None
    L: float
    status: str
    verified: Verified
    certificate: Any = None

    @property
    def ok(self) -> bool:
        """Whether this point holds a checked certificate."""
        return self.verified in (Verified.EXACT, Verified.NUMERIC) and self.mati_s > 0.0
