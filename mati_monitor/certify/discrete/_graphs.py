r"""Protocol automata of the discrete certificate: states, edges, and their periodic schedules.

A certificate over a graph has one :math:`P_c` per state :math:`c` and one condition per edge
:math:`(c, S, c')`: the node set :math:`S` sends after an interval :math:`h`, the state goes from
:math:`c` to :math:`c'`, and :math:`\xi \mapsto J_S e^{\bar A h}\xi`; the conditions
:math:`(M^\top P_{c'} M - P_c)/h \prec 0` on every edge certify every walk of the graph, i.e.
every admissible transmission sequence (path-complete Lyapunov functions: Ahmadi et al. 2014;
Philippe et al. 2016; NOTES 1.8). The graphs here are pure combinatorics (no matrices):

- :func:`cycle_graph`: round robin in an order, state :math:`i` = "the next sender is
  :math:`o_i`"; edge :math:`i \to i + 1` sending :math:`\{o_i\}` (Donkers et al. 2011);
- :func:`rr_merge_graph`: round robin that may send consecutive nodes of the cyclic order in
  one transmission: from :math:`i`, :math:`\{o_i, \dots, o_{i+m-1}\}` to :math:`i + m`,
  :math:`m = 1..l`;
- :func:`persistent_graph`: persistence N on the counter automaton, state
  :math:`c = (c_1..c_l)`, :math:`c_i` the transmissions since node :math:`i` last sent, valid
  while every :math:`c_i \le N - 1`; a node at :math:`c_i = N - 1` must be in the next set.

:func:`simple_cycles` lists a graph's elementary circuits (periodic admissible schedules), whose
constant-interval limits bound every certificate of the graph from above.

References
----------
.. [1] A. A. Ahmadi, R. M. Jungers, P. A. Parrilo and M. Roozbehani, "Joint spectral radius and
   path-complete graph Lyapunov functions", SIAM J. Control Optim. 52(1), 2014.
.. [2] M. Philippe, R. Essick, G. E. Dullerud and R. M. Jungers, "Stability of discrete-time
   switching systems with constrained switching sequences", Automatica 72, 2016.
"""

from dataclasses import dataclass
from itertools import combinations

__all__ = ['Edge', 'Graph', 'cycle_graph', 'rr_merge_graph', 'persistent_graph',
           'simple_cycles', 'MAX_CYCLE_LENGTH', 'MAX_CYCLES']

#: Elementary circuits longer than this are not listed by :func:`simple_cycles` (they only
#: tighten the search's upper bound, which is not part of the proof).
MAX_CYCLE_LENGTH = 12
#: At most this many circuits are listed (in a fixed order: deterministic).
MAX_CYCLES = 4000


@dataclass(frozen=True)
class Edge:
    """One allowed transmission: from state ``cur``, node set ``nodes`` sends, to ``nxt``."""

    cur: int
    nodes: tuple[int, ...]
    nxt: int


@dataclass(frozen=True)
class Graph:
    """A protocol automaton: the states (labels) and the allowed edges (indices into states).

    Attributes
    ----------
    kind : str
        ``'sampled-data'``, ``'RR'`` or ``'persistent'``.
    merges : bool
        Whether edges with several nodes (merged transmissions) are included.
    states : tuple
        State labels (RR: positions; persistent: the counters ``c``).
    edges : tuple of Edge
        In a fixed order (the order of the proof's conditions).
    """

    kind: str
    merges: bool
    states: tuple
    edges: tuple[Edge, ...]

    def describe(self) -> str:
        """``'6 states, 10 edges'``."""
        return f'{len(self.states)} states, {len(self.edges)} edges'


def single_node_graph() -> Graph:
    """Sampled data: one state, one edge (the whole error is reset; a merge is the same map)."""
    return Graph('sampled-data', True, (0,), (Edge(0, (0,), 0),))


def cycle_graph(order) -> Graph:
    """Round robin in ``order``: state i sends ``order[i]`` and goes to ``i + 1`` (mod l)."""
    order = tuple(order)
    count = len(order)
    edges = tuple(Edge(i, (order[i],), (i + 1) % count) for i in range(count))
    return Graph('RR', False, tuple(range(count)), edges)


def rr_merge_graph(order) -> Graph:
    """Round robin in ``order`` with merges of consecutive nodes (cyclically).

    From state i (next sender ``order[i]``) the set ``order[i], ..., order[i + m - 1]``
    (indices mod l, m = 1..l) sends and the state goes to ``i + m`` (mod l). m = 1 gives the
    edges of :func:`cycle_graph` first, in the same order, then the merges.
    """
    order = tuple(order)
    count = len(order)
    edges = []
    for m in range(1, count + 1):
        for i in range(count):
            nodes = tuple(sorted(order[(i + j) % count] for j in range(m)))
            edges.append(Edge(i, nodes, (i + m) % count))
    return Graph('RR', True, tuple(range(count)), tuple(edges))


def _step(c: tuple[int, ...], sent: tuple[int, ...]) -> tuple[int, ...]:
    return tuple(0 if i in sent else ci + 1 for i, ci in enumerate(c))


def _allowed(c: tuple[int, ...], n: int, merges: bool) -> list[tuple[int, ...]]:
    """The node sets that may send from ``c`` (every node at N - 1 must be in the set)."""
    must = tuple(i for i, ci in enumerate(c) if ci >= n - 1)
    nodes = range(len(c))
    if not merges:
        if len(must) > 1:
            return []
        return [must] if must else [(i,) for i in nodes]
    out = []
    for size in range(1, len(c) + 1):
        out.extend(s for s in combinations(nodes, size) if set(must) <= set(s))
    return out


def persistent_graph(n: int, nodes: int, merges: bool = False) -> Graph:
    """Persistence N on the counter automaton (module docs), single senders or with merges.

    The states are those of every admissible sequence after its first N transmissions: from
    every valid counter with a 0 (someone just sent), N steps of allowed edges, then closed
    under the edges (every later state of such a sequence is in the set; a prefix shorter than
    N is a finite product and does not change stability). Every state keeps an allowed edge
    (single senders have distinct counters, so at most one is at N - 1). Sorted labels give a
    fixed order.
    """
    if nodes < 1 or n < nodes:
        raise ValueError(f'persistent N = {n} needs N >= the number of nodes ({nodes})')
    frontier = set()
    for flat in range(n ** nodes):
        c = tuple((flat // n ** i) % n for i in range(nodes))
        if 0 in c:
            frontier.add(c)
    for _ in range(n):
        frontier = {_step(c, s) for c in frontier for s in _allowed(c, n, merges)}
    seen = set(frontier)
    todo = sorted(frontier)
    while todo:
        c = todo.pop()
        for s in _allowed(c, n, merges):
            nxt = _step(c, s)
            if nxt not in seen:
                seen.add(nxt)
                todo.append(nxt)
    states = tuple(sorted(seen))
    index = {c: i for i, c in enumerate(states)}
    edges = tuple(Edge(index[c], s, index[_step(c, s)])
                  for c in states for s in _allowed(c, n, merges))
    if any(not _allowed(c, n, merges) for c in states):
        raise ValueError('persistent automaton with a dead state')  # cannot happen (docs)
    return Graph('persistent', merges, states, edges)


def simple_cycles(graph: Graph, max_length: int = MAX_CYCLE_LENGTH,
                  max_count: int = MAX_CYCLES) -> list[tuple[int, ...]]:
    """The graph's elementary circuits as tuples of edge indices (each circuit once).

    A circuit is listed from its smallest state and visits only larger ones (so each appears
    once); depth-first in edge order, at most ``max_length`` edges and ``max_count`` circuits.
    Each is an admissible periodic schedule (repeat it forever).
    """
    out_edges: dict[int, list[int]] = {}
    for k, e in enumerate(graph.edges):
        out_edges.setdefault(e.cur, []).append(k)
    found: list[tuple[int, ...]] = []
    for start in range(len(graph.states)):
        stack = [(start, (), frozenset((start,)))]
        while stack and len(found) < max_count:
            state, path, visited = stack.pop()
            for k in reversed(out_edges.get(state, [])):
                nxt = graph.edges[k].nxt
                if nxt == start:
                    found.append(path + (k,))
                elif nxt > start and nxt not in visited and len(path) + 1 < max_length:
                    stack.append((nxt, path + (k,), visited | {nxt}))
        if len(found) >= max_count:
            break
    return found[:max_count]
