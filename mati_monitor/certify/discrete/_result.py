"""The discrete certificate's results: one point per (MAD, h_min, merges), and the whole result.

A point is its hypotheses (NOTES 1.8): the interval range ``[h_min, mati]``, the protocol
constraint (``protocol``, with the RR order or the persistence N of the result), which merged
transmissions it covers (``merges``) and the delay bound ``0 <= d_k <= min(h_k, MAD)``.
"""

from dataclasses import dataclass, field
from typing import Any

from mati_monitor.certify._point import Verified

__all__ = ['DiscretePoint', 'DiscreteResult']


@dataclass(frozen=True)
class DiscretePoint:
    """One point of the discrete certificate: the MATI proven for one MAD, h_min and merges.

    Attributes
    ----------
    mad_s : float
        Largest delay certified (0: no delay).
    mati_s : float
        Largest interval h_max proven (0 when ``verified`` is failed).
    h_min_s : float
        Smallest interval of the certified range (0: none needed).
    verified : Verified
        ``NUMERIC`` (float recheck with proven margins) or ``FAILED``.
    grid_points : int
        Corner conditions (corners x edges) of the proof.
    rounds : int
        SDP solves of the final proof.
    seconds : float
        Wall time of this point's search.
    status : str
        Solver status of the proof, or why no proof was found.
    certificate : dict
        ``{'P': [...], 'cells': [[piece, h0, h1, s0, s1], ...], 'time_scale': omega}``
        (program time unit) for :func:`DiscreteProblem.recheck`; ``P`` has one matrix per
        state of the point's automaton.
    protocol : str
        ``'sampled-data'``, ``'RR'``, ``'persistent'`` or ``'TOD'``: the protocol constraint
        proven.
    merges : bool
        Whether merged transmissions (several nodes in one, the union reset) are covered: RR
        merges of nodes consecutive in the order, persistent N any non-empty node set. Sampled
        data: True (a merge of one node's channels is the same map).
    """

    mad_s: float
    mati_s: float
    h_min_s: float
    verified: Verified
    grid_points: int
    rounds: int
    seconds: float
    status: str
    certificate: dict = field(repr=False, compare=False, default_factory=dict)
    protocol: str = 'sampled-data'
    merges: bool = True

    def as_dict(self) -> dict[str, Any]:
        """Return the JSON point ``{'mad', 'mati', 'verified', 'h_min', 'protocol', 'merges'}``.

        ``h_min`` is the point's own (0 for sampled data without delay).
        """
        return {'mad': self.mad_s, 'mati': self.mati_s, 'verified': str(self.verified),
                'h_min': self.h_min_s, 'protocol': self.protocol, 'merges': self.merges}


@dataclass(frozen=True)
class DiscreteResult:
    """The discrete certificate of one loop (``method = 'discrete'``).

    Attributes
    ----------
    protocol : str
        ``'sampled-data'``, ``'RR'``, ``'persistent'`` or ``'TOD'``.
    rr_order : tuple of int or None
        The round-robin order certified.
    limit_s : float or None
        The constant-interval limit of single-sender schedules: the smallest over the admissible
        periodic schedules checked (an upper bound of every single-sender MATI; None if none
        was found below the scan's range).
    points : tuple of DiscretePoint
        One per (MAD, h_min, merges), in that nesting (``certify_discrete``).
    method : str
        ``'discrete'``.
    persistence : int or None
        N of ``{persistent: N}``.
    merge_limit_s : float or None
        The same limit over the periodic schedules with merges (bounds the merges points);
        None when no merges point was asked or none was found.
    """

    protocol: str
    rr_order: tuple[int, ...] | None
    limit_s: float | None
    points: tuple[DiscretePoint, ...]
    method: str = 'discrete'
    persistence: int | None = None
    merge_limit_s: float | None = None

    @property
    def h_min_s(self) -> float:
        """The h_min the monitor must check: the largest of the points' (safe for all)."""
        return max((p.h_min_s for p in self.points), default=0.0)

    def as_dict(self) -> dict[str, Any]:
        """Return the issue's ``"discrete"`` JSON: ``{'h_min': .., 'points': [...]}``."""
        return {'h_min': self.h_min_s, 'points': [p.as_dict() for p in self.points]}
