r"""Model files: a networked loop as the linear NCS of eq. ``eq_sys_lin`` (or a polynomial one).

A model file (YAML, read with ``yaml.safe_load`` only) describes the loop either by plant
and controller or directly by the matrices of

.. math:: \dot x = A x + E e, \qquad \dot e = C x + F e        \qquad\text{(eq. eq\_sys\_lin)}

with :math:`x = (x_P, x_C)` and the network-induced error :math:`e = (\hat y - y, \hat u - u)`
restricted to the signals that cross the network.

Derivation under zero-order hold (paper eq. ``eq_def_fg``)
---------------------------------------------------------
Plant :math:`\dot x_P = A_P x_P + B_P \hat u`, :math:`y = C_P x_P`; controller
:math:`\dot x_C = A_C x_C + B_C \hat y`, :math:`u = C_C x_C + D_C \hat y`. A signal that does
not cross the network is received exactly (:math:`\hat u = u` or :math:`\hat y = y`).
Substituting :math:`\hat y = y + e_y`, :math:`\hat u = u + e_u` gives, in all three cases,

.. math::
   A = \begin{bmatrix} A_P + B_P D_C C_P & B_P C_C \\ B_C C_P & A_C \end{bmatrix},\quad
   E = \begin{bmatrix} B_P D_C & B_P \\ B_C & 0 \end{bmatrix} \text{(columns of the
   networked signals only: } e_y \text{ first, then } e_u).

Between transmissions :math:`\hat y` and :math:`\hat u` are held, so
:math:`\dot e_y = -\dot y = -[C_P\;0]\,\dot x` and
:math:`\dot e_u = -\dot u = -([0\;C_C] + D_C \dot{\hat y}\text{-term})\,\dot x`, where the
:math:`D_C` term is :math:`D_C [C_P\;0]` when the outputs are *not* networked
(:math:`\hat y = y` moves) and 0 when they are (:math:`\hat y` is held). Stacking these rows
as :math:`N` gives :math:`C = -N A` and :math:`F = -N E`. For the paper's Example 2
(:math:`C_P = I`, static :math:`D_C = -K`, outputs networked) this is
:math:`A = A_P - B_P K`, :math:`E = -B_P K`, :math:`C = -A`, :math:`F = -E`.

The matrices are kept twice: as floats for the solver and as exact rationals (each number
as the decimal written in the file) for the exact proof of :mod:`mati_monitor.certify._lmi`.
"""

import hashlib
import json
from dataclasses import dataclass, field, replace
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np

from mati_monitor.certify._methods import (
    DEFAULT_MAX_TRIALS,
    CertifyMethod,
    certify_inputs,
    with_certify_inputs,
)
from mati_monitor.certify._protocol import Protocol, is_sampled_data, make_protocol
from mati_monitor.errors import ModelError, finite_number, mapping, shown
from mati_monitor.yamlfile import read_yaml

__all__ = ['LinearNCS', 'Model', 'load_model', 'parse_model', 'ncs_from_plant_controller',
           'with_protocol', 'suggest_partition', 'NETWORKED_CHOICES', 'CertifyMethod',
           'with_certify_inputs']

NETWORKED_CHOICES = ('outputs', 'inputs', 'both')

_TOP_KEYS = {'name', 'plant', 'controller', 'ncs', 'polynomial', 'network', 'certify'}


@dataclass(frozen=True)
class LinearNCS:
    """The linear NCS of eq. ``eq_sys_lin`` with exact and float copies of its matrices.

    Attributes
    ----------
    A, E, C, F : numpy.ndarray
        Float matrices, shapes (n_x, n_x), (n_x, n_e), (n_e, n_x), (n_e, n_e).
    exact : dict
        The same four matrices as numpy object arrays of :class:`fractions.Fraction`.
    """

    A: np.ndarray
    E: np.ndarray
    C: np.ndarray
    F: np.ndarray
    exact: dict = field(repr=False, compare=False)

    @property
    def n_x(self) -> int:
        """Dimension of x = (x_P, x_C)."""
        return self.A.shape[0]

    @property
    def n_e(self) -> int:
        """Dimension of the network-induced error e."""
        return self.E.shape[1]

    def record(self) -> dict:
        """The loop as recorded in a certificate: the four matrices as float lists."""
        return {key: value.tolist() for key, value in
                (('A', self.A), ('E', self.E), ('C', self.C), ('F', self.F))}


@dataclass(frozen=True)
class Model:
    """A loaded model file: the loop, the network and the certificate settings.

    Attributes
    ----------
    name : str
        The model's name (the file stem when the file gives none).
    kind : str
        ``'linear'`` or ``'polynomial'``.
    loop : LinearNCS or mati_monitor.certify._polynomial_loop.PolynomialLoop
        The loop's dynamics.
    nodes : tuple of tuple of int
        Partition of the networked vector e into network nodes.
    protocol : Protocol
        Scheduling protocol constants for ``len(nodes)`` nodes.
    deltas : tuple of float
        The decay rates delta of rho(s) = delta^2 s^2 to certify.
    networked : str or None
        For plant/controller models: which signals cross the network.
    plant : dict or None
        For plant/controller models: the plant and controller matrices as floats (the demo
        simulates them).
    source : str
        Where the model came from (for messages).
    digest : str
        SHA-256 of the canonical model content (what a saved certificate is keyed on).
    method : CertifyMethod
        ``certify.method``: ``best`` (default: the larger verified MATI of the paper's method
        and the discrete one), ``paper`` or ``discrete`` (:mod:`mati_monitor.certify.discrete`).
    h_min_s : tuple of float or None
        ``certify.h_min``: the smallest intervals the discrete certificate covers where it
        needs one (RR, persistent N, delays), one point each; None: the default fractions
        of the constant-interval limit.
    mad_s : tuple of float
        ``certify.mad``: the maximum allowable delays of the discrete certificate, one MATI
        each (sampled data and round robin for MAD > 0); default ``(0.0,)``.
    max_trials : int
        ``certify.max_trials``: bisection trials per point of the discrete search (its limit
        of work, default 12).
    merges : bool
        ``certify.merges``: also prove a discrete certificate that covers merged
        transmissions (RR, persistent N; at the smallest h_min). Default False: merges are
        covered by the paper's certificate, and the merged maps cost 3-5 times the work.
    """

    name: str
    kind: str
    loop: Any
    nodes: tuple[tuple[int, ...], ...]
    protocol: Protocol
    deltas: tuple[float, ...]
    networked: str | None
    plant: dict | None
    source: str
    digest: str
    method: CertifyMethod = CertifyMethod.BEST
    h_min_s: tuple[float, ...] | None = None
    mad_s: tuple[float, ...] = (0.0,)
    max_trials: int = DEFAULT_MAX_TRIALS
    merges: bool = False

    def record(self) -> dict:
        """The model content a certificate records: the loop's own record and the nodes."""
        return self.loop.record() | {'nodes': [list(n) for n in self.nodes]}


def _fraction(value: Any, where: str) -> Fraction:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ModelError(f'{where}: entries must be numbers, found {shown(value)}')
    if finite_number(value) is None:
        raise ModelError(f'{where}: entries must be finite numbers, found {shown(value)}')
    # repr gives the shortest decimal that reads back as this float: what the file says.
    return Fraction(repr(value)) if isinstance(value, float) else Fraction(value)


def _matrix(value: Any, where: str) -> np.ndarray:
    """Parse a YAML matrix (list of rows) into an object array of Fractions."""
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        value = [[value]]
    if not isinstance(value, list) or not value:
        raise ModelError(f'{where}: expected a matrix as a list of rows, found {shown(value)}')
    if all(not isinstance(v, list) for v in value):
        value = [value]  # a single row written flat
    rows = []
    for i, row in enumerate(value):
        if not isinstance(row, list) or not row:
            raise ModelError(f'{where}: row {i} is not a non-empty list: {shown(row)}')
        rows.append([_fraction(v, where) for v in row])
    width = len(rows[0])
    for i, row in enumerate(rows):
        if len(row) != width:
            raise ModelError(f'{where}: ragged matrix, row 0 has {width} entries but row {i} '
                             f'has {len(row)}')
    out = np.empty((len(rows), width), dtype=object)
    for i, row in enumerate(rows):
        out[i, :] = row
    return out


def _check_shape(mat: np.ndarray, expected: tuple[int, int], where: str) -> None:
    if mat.shape != expected:
        raise ModelError(f'{where}: expected shape ({expected[0]}, {expected[1]}) but found '
                         f'({mat.shape[0]}, {mat.shape[1]})')


def _require(section: dict, keys: tuple[str, ...], where: str) -> None:
    for key in keys:
        if key not in section:
            raise ModelError(f'{where} lacks matrix {key}')


def _square(value: Any, where: str) -> np.ndarray:
    mat = _matrix(value, where)
    _check_shape(mat, (mat.shape[0], mat.shape[0]), where)
    return mat


def _zeros(rows: int, cols: int) -> np.ndarray:
    out = np.empty((rows, cols), dtype=object)
    out.fill(Fraction(0))
    return out


def _eye(n: int) -> np.ndarray:
    out = _zeros(n, n)
    for i in range(n):
        out[i, i] = Fraction(1)
    return out


def _floats(mat: np.ndarray) -> np.ndarray:
    return np.array([[float(v) for v in row] for row in mat], dtype=float).reshape(mat.shape)


def _mapping(value: Any, where: str, allowed: set[str]) -> dict:
    return mapping(value, where, allowed, ModelError)


def ncs_from_plant_controller(plant: dict, controller: dict, networked: str,
                              where: str = 'model') -> tuple[LinearNCS, dict]:
    """Derive (A, E, C, F) of eq. ``eq_sys_lin`` from plant and controller (module docs).

    Parameters
    ----------
    plant : dict
        ``{'A': .., 'B': .., 'C': ..}`` as YAML lists (C defaults to identity).
    controller : dict
        ``{'A', 'B', 'C', 'D'}``; only ``D`` given means a static controller u = D y-hat.
    networked : {'outputs', 'inputs', 'both'}
        Which signals cross the network.
    where : str
        Prefix of error messages.

    Returns
    -------
    (LinearNCS, dict)
        The NCS and the float plant/controller matrices (keys Ap, Bp, Cp, Ac, Bc, Cc, Dc).
    """
    plant = _mapping(plant, f'{where}: plant', {'A', 'B', 'C'})
    controller = _mapping(controller, f'{where}: controller', {'A', 'B', 'C', 'D'})
    _require(plant, ('A', 'B'), f'{where}: plant')
    Ap = _square(plant['A'], f'{where}: plant.A')
    n_p = Ap.shape[0]
    Bp = _matrix(plant['B'], f'{where}: plant.B')
    if Bp.shape[0] != n_p and Bp.shape == (1, n_p):
        # Documented leniency (docs/certify.md): a flat list is a column when that is the only
        # shape that fits (B of one input), so B: [0, 1, 0, 0] is the 4 x 1 column.
        Bp = Bp.T.copy()
    _check_shape(Bp, (n_p, Bp.shape[1]), f'{where}: plant.B')
    n_u = Bp.shape[1]
    Cp = _matrix(plant['C'], f'{where}: plant.C') if 'C' in plant else _eye(n_p)
    _check_shape(Cp, (Cp.shape[0], n_p), f'{where}: plant.C')
    n_y = Cp.shape[0]
    if 'D' not in controller and 'C' not in controller:
        raise ModelError(f'{where}: controller needs D (static) or A, B, C (dynamic)')
    dynamic = any(key in controller for key in ('A', 'B', 'C'))
    if dynamic:
        for key in ('A', 'B', 'C'):
            if key not in controller:
                raise ModelError(f'{where}: a dynamic controller needs A, B and C; '
                                 f'{key} is missing')
        Ac = _matrix(controller['A'], f'{where}: controller.A')
        n_c = Ac.shape[0]
        _check_shape(Ac, (n_c, n_c), f'{where}: controller.A')
        Bc = _matrix(controller['B'], f'{where}: controller.B')
        _check_shape(Bc, (n_c, n_y), f'{where}: controller.B')
        Cc = _matrix(controller['C'], f'{where}: controller.C')
        _check_shape(Cc, (n_u, n_c), f'{where}: controller.C')
    else:
        n_c = 0
        Ac, Bc, Cc = _zeros(0, 0), _zeros(0, n_y), _zeros(n_u, 0)
    Dc = _matrix(controller['D'], f'{where}: controller.D') if 'D' in controller \
        else _zeros(n_u, n_y)
    _check_shape(Dc, (n_u, n_y), f'{where}: controller.D')
    if networked not in NETWORKED_CHOICES:
        raise ModelError(f'{where}: network.networked must be one of '
                         f'{", ".join(NETWORKED_CHOICES)}, found {shown(networked)}')
    if networked == 'both' and any(v != 0 for v in Dc.flat):
        # With both signals networked, a y-node's transmission moves u = C_c x_c + D_c y_hat,
        # so e_u jumps by D_c e_y: the protocol's reset (eq. eq_w_jump) no longer holds.
        raise ModelError(f'{where}: networked: both needs a controller without feedthrough '
                         '(D = 0): with D != 0 a transmission of y changes u, and the '
                         "protocol's reset assumption fails; put D into the controller state "
                         'or network only outputs or inputs')

    A = np.block([[Ap + Bp @ Dc @ Cp, Bp @ Cc], [Bc @ Cp, Ac]]) if n_c else Ap + Bp @ Dc @ Cp
    A = np.asarray(A, dtype=object)
    e_y_cols = np.vstack([Bp @ Dc, Bc]) if n_c else Bp @ Dc
    e_u_cols = np.vstack([Bp, _zeros(n_c, n_u)]) if n_c else Bp
    y_rate = np.hstack([Cp, _zeros(n_y, n_c)])                  # d/dt y = y_rate @ xdot
    u_rate = np.hstack([_zeros(n_u, n_p), Cc])                  # d/dt u with y-hat held
    if networked == 'outputs':
        E, N = e_y_cols, y_rate
    elif networked == 'inputs':
        E, N = e_u_cols, u_rate + Dc @ y_rate                   # y-hat = y moves
    else:
        E, N = np.hstack([e_y_cols, e_u_cols]), np.vstack([y_rate, u_rate])
    E = np.asarray(E, dtype=object)
    C = np.asarray(-(N @ A), dtype=object)
    F = np.asarray(-(N @ E), dtype=object)
    exact = {'A': A, 'E': E, 'C': C, 'F': F}
    ncs = LinearNCS(_floats(A), _floats(E), _floats(C), _floats(F), exact)
    plant_data = {'Ap': _floats(Ap), 'Bp': _floats(Bp), 'Cp': _floats(Cp), 'Ac': _floats(Ac),
                  'Bc': _floats(Bc), 'Cc': _floats(Cc), 'Dc': _floats(Dc)}
    return ncs, plant_data


def _ncs_direct(section: Any, where: str) -> LinearNCS:
    section = _mapping(section, f'{where}: ncs', {'A', 'E', 'C', 'F'})
    _require(section, ('A', 'E', 'C', 'F'), f'{where}: ncs')
    A = _square(section['A'], f'{where}: ncs.A')
    n_x = A.shape[0]
    E = _matrix(section['E'], f'{where}: ncs.E')
    _check_shape(E, (n_x, E.shape[1]), f'{where}: ncs.E')
    n_e = E.shape[1]
    C = _matrix(section['C'], f'{where}: ncs.C')
    _check_shape(C, (n_e, n_x), f'{where}: ncs.C')
    F = _matrix(section['F'], f'{where}: ncs.F')
    _check_shape(F, (n_e, n_e), f'{where}: ncs.F')
    exact = {'A': A, 'E': E, 'C': C, 'F': F}
    return LinearNCS(_floats(A), _floats(E), _floats(C), _floats(F), exact)


def suggest_partition(count: int, n_e: int) -> str:
    """A valid partition of ``n_e`` signals into ``count`` nodes, as YAML (for messages)."""
    count = max(1, min(count, n_e))
    parts = [[i] for i in range(count - 1)] + [list(range(count - 1, n_e))]
    return '[' + ', '.join('[' + ', '.join(map(str, part)) + ']' for part in parts) + ']'


def _nodes(value: Any, n_e: int, where: str,
           sampled_data: bool = False) -> tuple[tuple[int, ...], ...]:
    if isinstance(value, int) and not isinstance(value, bool):
        if sampled_data and value == 1:
            return (tuple(range(n_e)),)   # one node sends everything
        if value != n_e:
            if 1 <= value < n_e:
                hint = (f'give a partition such as {suggest_partition(value, n_e)} '
                        f'({value} node(s))')
            else:
                hint = (f'at most {n_e} node(s): nodes: {n_e} (one signal per node) or a '
                        f'partition such as {suggest_partition(n_e - 1, n_e)}')
            raise ModelError(f'{where}: network.nodes: {value} means one signal per node, but '
                             f'the networked vector has {n_e} signal(s); {hint}')
        return tuple((i,) for i in range(n_e))
    if not isinstance(value, list) or not value:
        raise ModelError(f'{where}: network.nodes must be an integer or a list of lists of '
                         f'signal indices, found {shown(value)}')
    seen: list[int] = []
    parts = []
    for part in value:
        if isinstance(part, int) and not isinstance(part, bool):
            part = [part]
        if not isinstance(part, list) or not part or not all(
                isinstance(i, int) and not isinstance(i, bool) for i in part):
            raise ModelError(f'{where}: network.nodes: each node must be a non-empty list of '
                             f'signal indices, found {shown(part)}')
        parts.append(tuple(part))
        seen.extend(part)
    if sorted(seen) != list(range(n_e)):
        raise ModelError(f'{where}: network.nodes {shown(value)} is not a partition of the '
                         f'{n_e} networked signal(s) 0..{n_e - 1}: each index exactly once')
    return tuple(parts)


def _deltas(value: Any, where: str) -> tuple[float, ...]:
    values = value if isinstance(value, list) else [value]
    if not values:
        raise ModelError(f'{where}: certify.delta is an empty list')
    out = []
    for v in values:
        number = finite_number(v)
        if number is None or number <= 0:
            raise ModelError(f'{where}: certify.delta must be a number > 0 or a list of them, '
                             f'found {shown(v)}')
        out.append(number)
    return tuple(out)


def _check_hurwitz(ncs: LinearNCS, where: str, from_plant: bool) -> None:
    eig = np.linalg.eigvals(ncs.A)
    worst = eig[np.argmax(eig.real)]
    if worst.real >= 0.0:
        # Not plant.A: the matrix A of eq. eq_sys_lin is plant and controller connected
        # directly (e = 0).
        what = ('plant and controller connected directly' if from_plant else 'ncs.A')
        raise ModelError(f'{where}: the loop is not stable without the network: the closed '
                         f'loop (e = 0: {what}) has the eigenvalue {worst:.4g} with real part '
                         '>= 0 (design the controller for the plant first)')


def _canonical(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return [[str(v) for v in row] for row in obj]
    if isinstance(obj, dict):
        return {str(k): _canonical(v) for k, v in sorted(obj.items())}
    if isinstance(obj, (list, tuple)):
        return [_canonical(v) for v in obj]
    if isinstance(obj, Fraction):
        return str(obj)
    return obj


def _digest(content: dict) -> str:
    text = json.dumps(_canonical(content), sort_keys=True, separators=(',', ':'))
    return hashlib.sha256(text.encode()).hexdigest()


def _model_digest(kind: str, loop: Any, nodes: tuple[tuple[int, ...], ...],
                  protocol: Protocol) -> str:
    content: dict = ({'polynomial': loop.canonical()} if kind == 'polynomial'
                     else {'ncs': loop.exact})
    content['nodes'] = nodes
    content['protocol'] = protocol.as_dict()
    return _digest(content)


def with_protocol(model: Model, protocol: Protocol) -> Model:
    """The same loop and nodes under another protocol (its own digest, so its own cache).

    The plan uses it for the persistent-N variants of a loop (``LoopPlan.mati_by_n``).

    Raises
    ------
    ValueError
        If ``protocol`` is for another number of nodes.
    """
    if protocol.nodes != len(model.nodes):
        raise ValueError(f'protocol for {protocol.nodes} node(s), the model has '
                         f'{len(model.nodes)}')
    return replace(model, protocol=protocol,
                   digest=_model_digest(model.kind, model.loop, model.nodes, protocol))


def parse_model(data: Any, source: str = 'model', default_name: str = 'model') -> Model:
    """Validate a model document (the result of ``yaml.safe_load``) and build the loop.

    Parameters
    ----------
    data : Any
        The parsed YAML document.
    source : str
        Where it came from, for error messages.
    default_name : str
        Name used when the document has none.

    Returns
    -------
    Model

    Raises
    ------
    ModelError
        With one line naming the file and the offending part.
    """
    where = source
    data = _mapping(data, where, _TOP_KEYS)
    name = data.get('name', default_name)
    if not isinstance(name, str) or not name.strip():
        raise ModelError(f'{where}: name must be a non-empty string, found {shown(name)}')
    forms = [key for key in ('plant', 'ncs', 'polynomial') if key in data]
    if len(forms) != 1:
        raise ModelError(f'{where}: give exactly one of plant/controller, ncs or polynomial '
                         f'(found {", ".join(forms) if forms else "none"})')
    network = _mapping(data.get('network', {}), f'{where}: network',
                       {'networked', 'nodes', 'protocol'})
    certify = _mapping(data.get('certify', {}), f'{where}: certify',
                       {'delta', 'method', 'h_min', 'mad', 'max_trials', 'merges'})
    if 'delta' not in certify:
        raise ModelError(f'{where}: certify.delta is missing (one value or a list)')
    deltas = _deltas(certify['delta'], where)
    method, h_min, mads, trials, merges = certify_inputs(certify, where)
    if 'protocol' not in network:
        raise ModelError(f'{where}: network.protocol is missing (TOD, RR, sampled-data or '
                         '{lambda, M_W, alpha_W})')
    networked = None
    plant_data = None
    if forms[0] == 'polynomial':
        from mati_monitor.certify._polynomial_loop import parse_polynomial_section
        loop = parse_polynomial_section(data['polynomial'], where)
        n_e = len(loop.errors)
        kind = 'polynomial'
    else:
        if forms[0] == 'plant':
            if 'controller' not in data:
                raise ModelError(f'{where}: a plant needs a controller section')
            networked = network.get('networked', 'outputs')
            loop, plant_data = ncs_from_plant_controller(data['plant'], data['controller'],
                                                         networked, where)
        else:
            if 'controller' in data:
                raise ModelError(f'{where}: controller goes with plant, not with ncs')
            loop = _ncs_direct(data['ncs'], where)
        _check_hurwitz(loop, where, forms[0] == 'plant')
        n_e = loop.n_e
        kind = 'linear'
    sampled_data = is_sampled_data(network['protocol'])
    if 'nodes' not in network and not sampled_data:
        raise ModelError(f'{where}: network.nodes is missing (an integer or a partition)')
    # Sampled data is one node that sends every networked signal: nodes may be omitted or 1.
    nodes = _nodes(network.get('nodes', 1), n_e, where, sampled_data)
    try:
        protocol = make_protocol(network['protocol'], len(nodes))
    except ModelError as exc:
        raise ModelError(f'{where}: {exc}') from None
    model = Model(name=name, kind=kind, loop=loop, nodes=nodes, protocol=protocol,
                  deltas=deltas, networked=networked, plant=plant_data, source=source,
                  digest=_model_digest(kind, loop, nodes, protocol))
    return with_certify_inputs(model, method, h_min, mads, trials, merges)


def load_model(path: str | Path) -> Model:
    """Load and validate a model file (YAML, ``safe_load`` only).

    Raises
    ------
    ModelError
        For a missing or unreadable file, a YAML syntax error (with its line), an unsafe
        tag, or any content error of :func:`parse_model`.
    """
    path = Path(path)
    data = read_yaml(path, 'model file', ModelError)
    return parse_model(data, str(path), path.stem)
