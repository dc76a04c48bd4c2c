r"""Scheduling protocols and their constants :math:`(\lambda, M_W, \underline{\alpha}_W)`.

A protocol enters the certificate only through three numbers (paper, Assumption 1 and
Section 4.1): the contraction :math:`\lambda` of :math:`W` at a transmission (eq.
``eq_w_jump``), the bound :math:`M_W \ge \|\partial W/\partial e\|` and the lower sector
constant :math:`\underline{\alpha}_W` of eq. ``eq_w_bound``.

References
----------
.. [1] M. Hertneck and F. Allgoewer, "A simple approach to increase the maximum allowable
   transmission interval", IFAC 2021, Section 4.
.. [2] W. P. M. H. Heemels et al., "Networked control systems with communication
   constraints", IEEE TAC 55(8), 2010, Section V.
"""

import math
from dataclasses import dataclass
from enum import StrEnum
from fractions import Fraction
from typing import Any

from mati_monitor.errors import ModelError, finite_number, shown

__all__ = ['Protocol', 'ProtocolName', 'make_protocol', 'persistent', 'lambda_upper',
           'is_checked', 'is_sampled_data', 'PROTOCOL_NAMES']


class ProtocolName(StrEnum):
    """The scheduling protocols (a closed set; the values are the JSON/text words)."""

    TOD = 'TOD'
    RR = 'RR'
    PERSISTENT = 'persistent'
    SAMPLED_DATA = 'sampled-data'
    CUSTOM = 'custom'


PROTOCOL_NAMES = ('TOD', 'RR', 'persistent', 'sampled-data')

#: Protocols whose assumption a passive monitor can see in the stamps.
_CHECKED = (ProtocolName.RR, ProtocolName.PERSISTENT, ProtocolName.SAMPLED_DATA)


def is_sampled_data(spec: Any) -> bool:
    """Whether a model file's ``protocol`` value names sampled data (case-insensitive)."""
    return isinstance(spec, str) and _key(spec) in _SAMPLED_DATA_NAMES


def _key(spec: str) -> str:
    return spec.strip().lower().replace('_', '-')


_SAMPLED_DATA_NAMES = ('sampled-data', 'sd', 'sampled')


def is_checked(name: str) -> bool:
    """Whether a passive monitor can check protocol ``name`` (see :attr:`Protocol.checked`)."""
    return name in _CHECKED


def lambda_upper(n: int) -> float:
    r"""The smallest double :math:`\ge \sqrt{(n-1)/n}`, decided exactly.

    :math:`\tau` of eq. ``eq_bound`` decreases in :math:`\lambda`, so a :math:`\lambda` rounded
    below its true value would round the MATI up. ``math.sqrt((n - 1) / n)`` is below the
    true value for n = 4, 5, 7, 8, ...: the float is raised by ulps until its exact square
    is at least :math:`(n-1)/n`.
    """
    target = Fraction(n - 1, n)
    lam = math.sqrt((n - 1) / n)
    while Fraction(lam) ** 2 < target:
        lam = math.nextafter(lam, 1.0)
    return lam


@dataclass(frozen=True)
class Protocol:
    r"""Constants of a scheduling protocol for ``nodes`` network nodes.

    Attributes
    ----------
    name : ProtocolName
        TOD, RR, persistent, sampled-data or custom (a ``str`` enum: compares equal to the
        words).
    nodes : int
        Number of nodes :math:`l` the networked vector is split into.
    lam : float
        (rounded up to a double: see :func:`lambda_upper`)
        :math:`\lambda \in [0, 1)` of eq. ``eq_w_jump``; 0 means sampled data, for which the
        bound ``eq_bound_sd`` applies and is strict.
    M_W : float
        Bound on :math:`\|\partial W / \partial e\|`.
    alpha_W : float
        :math:`\underline{\tilde\alpha}_W` with :math:`W \ge \underline{\tilde\alpha}_W \|e\|`.
    N : int or None
        For ``'persistent'``: every node transmits at least once in any N consecutive
        transmissions of the loop (N >= nodes); None otherwise.
    M_W2_exact : Fraction or None
        :math:`M_W^2` as an exact number when it is one the float cannot hold (RR: l,
        persistent: N); None means the float ``M_W`` as written.
    """

    name: ProtocolName
    nodes: int
    lam: float
    M_W: float
    alpha_W: float
    N: int | None = None
    M_W2_exact: Fraction | None = None

    @property
    def checked(self) -> bool:
        """Whether a passive monitor can check the protocol's assumption on the topics.

        RR (the cyclic order), persistent N (every node within N) and sampled data (one
        node) can be seen in the stamps; TOD cannot (which node has the largest error is
        not visible on the topics), nor can the constants of a custom protocol.
        """
        return is_checked(self.name)

    @property
    def round_robin(self) -> bool:
        """Whether the nodes send in a fixed cyclic order (the monitor checks the order)."""
        return self.name is ProtocolName.RR

    @property
    def sampled_data(self) -> bool:
        """Whether the whole error is reset at each transmission (``eq_bound_sd``)."""
        return self.lam == 0.0

    def as_dict(self) -> dict[str, Any]:
        """Return the JSON form used in certificates and ``--json`` output."""
        out = {'name': self.name, 'nodes': self.nodes, 'lambda': self.lam,
               'M_W': self.M_W, 'alpha_W': self.alpha_W}
        if self.N is not None:
            out['N'] = self.N
        return out


def persistent(n: int, nodes: int) -> Protocol:
    r"""The protocol ``{persistent: N}`` for ``nodes`` nodes (docs/theory.md, persistent N).

    With :math:`c_i` the loop transmissions since node i last sent and
    :math:`W^2 = \sum_i (N - c_i)|e_i|^2`: :math:`\lambda = \sqrt{(N-1)/N}`,
    :math:`M_W = \sqrt N`, :math:`\underline\alpha_W = 1` (RR is N = l).

    Raises
    ------
    ModelError
        If N is not an integer >= nodes.
    """
    if isinstance(n, bool) or not isinstance(n, int) or n < nodes:
        raise ModelError(f'protocol persistent N must be an integer >= the number of nodes '
                         f'({nodes}), found {shown(n)}: every node must get a turn within N '
                         'transmissions')
    return Protocol(ProtocolName.PERSISTENT, nodes, lambda_upper(n), math.sqrt(n), 1.0, N=n,
                    M_W2_exact=Fraction(n))


def _positive(value: Any, what: str) -> float:
    number = finite_number(value)
    if number is None or number <= 0.0:
        raise ModelError(f'protocol {what} must be a finite number > 0, found {shown(value)}')
    return number


def make_protocol(spec: Any, nodes: int) -> Protocol:
    r"""Build the protocol constants for ``nodes`` nodes from a model file's ``protocol``.

    Parameters
    ----------
    spec : str or dict
        ``'TOD'``, ``'RR'``, ``'sampled-data'`` (case-insensitive: ``rr`` is RR; also
        ``round-robin``, ``sd``), ``{persistent: N}``, or a mapping
        ``{lambda: .., M_W: .., alpha_W: ..}`` for a custom protocol.
    nodes : int
        Number of nodes :math:`l \ge 1`.

    Returns
    -------
    Protocol
        TOD: :math:`\lambda = \sqrt{(l-1)/l}`, :math:`M_W = 1`; RR: the same
        :math:`\lambda`, :math:`M_W = \sqrt{l}`; both with :math:`\underline{\alpha}_W = 1`
        ([2]_, Section V). Persistent N: :func:`persistent`. Sampled data:
        :math:`\lambda = 0`, :math:`M_W = 1`. Every :math:`\lambda` is rounded up.

    Raises
    ------
    ModelError
        For an unknown name, bad custom constants, or sampled data with more than one node.
    """
    if isinstance(nodes, bool) or not isinstance(nodes, int) or nodes < 1:
        raise ModelError(f'the number of nodes must be an integer >= 1, found {shown(nodes)}')
    if isinstance(spec, dict) and 'persistent' in spec:
        if len(spec) != 1:
            raise ModelError('protocol {persistent: N} takes no other key, found '
                             f'{", ".join(sorted(str(k) for k in spec))}')
        return persistent(spec['persistent'], nodes)
    if isinstance(spec, dict):
        unknown = sorted(str(key) for key in set(spec) - {'lambda', 'M_W', 'alpha_W'})
        if unknown:
            raise ModelError(f'unknown key(s) in custom protocol: {", ".join(unknown)} '
                             '(expected lambda, M_W, alpha_W)')
        missing = [key for key in ('lambda', 'M_W', 'alpha_W') if key not in spec]
        if missing:
            raise ModelError(f'custom protocol lacks {", ".join(missing)}')
        lam = finite_number(spec['lambda'])
        if lam is None or not 0.0 <= lam < 1.0:
            raise ModelError(f'protocol lambda must be a number in [0, 1), found '
                             f'{shown(spec["lambda"])}')
        m_w, alpha_w = _positive(spec['M_W'], 'M_W'), _positive(spec['alpha_W'], 'alpha_W')
        if alpha_w > m_w:
            # W(0) = 0 and |dW/de| <= M_W give W <= M_W |e|: alpha_W > M_W is impossible.
            raise ModelError(f'protocol alpha_W = {alpha_w:g} exceeds M_W = {m_w:g}: no W '
                             'has both bounds (W(0) = 0 and |dW/de| <= M_W give W <= M_W |e|)')
        return Protocol(ProtocolName.CUSTOM, nodes, lam, m_w, alpha_w)
    if not isinstance(spec, str):
        raise ModelError(f'unknown protocol {shown(spec)}: expected TOD, RR, sampled-data, '
                         '{persistent: N} or a mapping {lambda, M_W, alpha_W}')
    key = _key(spec)
    lam = lambda_upper(nodes)
    if key == 'tod':
        return Protocol(ProtocolName.TOD, nodes, lam, 1.0, 1.0)
    if key in ('rr', 'round-robin'):
        return Protocol(ProtocolName.RR, nodes, lam, math.sqrt(nodes), 1.0,
                        M_W2_exact=Fraction(nodes))
    if key in _SAMPLED_DATA_NAMES:
        if nodes != 1:
            raise ModelError(f'protocol sampled-data needs exactly one node, found {nodes}: '
                             'with several nodes use TOD or RR')
        return Protocol(ProtocolName.SAMPLED_DATA, 1, 0.0, 1.0, 1.0)
    raise ModelError(f'unknown protocol {shown(spec)}: expected TOD, RR, sampled-data, '
                     '{persistent: N} or a mapping {lambda, M_W, alpha_W}')
