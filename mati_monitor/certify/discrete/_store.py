"""The discrete certificate's cache: stored with its proof, rechecked on load.

:func:`load_or_certify_discrete` keeps the result of
:func:`mati_monitor.certify.discrete.certify_discrete` in the certificate cache, keyed by the
model digest (which holds the protocol, e.g. persistence N) and the method's inputs (the
``h_min`` list, the ``mad`` list, the round-robin order, which merges certificates, the work
limit). A cached file is used only after every claimed point passed
:meth:`~mati_monitor.certify.discrete.DiscreteProblem.recheck` from its stored P and cells
(the cells must cover the claimed region; TOD's multipliers are stored with P and rechecked
too); a damaged file, another model or inputs, or a
failed recheck recomputes the whole result. Which certificate a loop is monitored against is
decided in :mod:`mati_monitor.certify._select`, not here.
"""

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mati_monitor.certify._certificate import cache_dir, versions
from mati_monitor.certify._methods import discrete_support
from mati_monitor.certify._model import Model
from mati_monitor.certify._point import Verified
from mati_monitor.certify.discrete._problem import (
    SEARCH_MAX_TRIALS,
    DiscreteNotSupportedError,
    DiscretePoint,
    DiscreteProblem,
    DiscreteResult,
    certify_discrete,
)
from mati_monitor.errors import CertificationError
from mati_monitor.files import write_json_atomic

__all__ = ['DiscreteInputs', 'inputs_for', 'load_or_certify_discrete', 'discrete_cache_path',
           'result_to_json', 'result_from_json', 'recheck_result', 'FORMAT']

FORMAT = 'mati_monitor/discrete-certificate'
FORMAT_VERSION = 2      # 2: points with protocol and merges (issue 18)


@dataclass(frozen=True)
class DiscreteInputs:
    """What a discrete certificate depends on besides the model (its cache key).

    Attributes
    ----------
    h_min_s : tuple of float or None
        ``certify.h_min`` (None: the default fractions of the constant-interval limit).
    mad_s : tuple of float
        ``certify.mad``.
    rr_order : tuple of int or None
        The round-robin order (None: ascending); ignored unless the protocol is RR.
    max_trials : int
        Bisection trials per point (the search's limit of work, part of the key: another
        limit may prove another value).
    merges : tuple of bool or None
        Which certificates per (MAD, h_min): False single senders, True merges covered
        (None: :func:`~mati_monitor.certify.discrete.certify_discrete`'s default, both for
        RR and persistent N with several nodes). The graph a point is rechecked on follows
        from the model's protocol, the order and the point's ``merges``.
    """

    h_min_s: tuple[float, ...] | None
    mad_s: tuple[float, ...]
    rr_order: tuple[int, ...] | None = None
    max_trials: int = SEARCH_MAX_TRIALS
    merges: tuple[bool, ...] | None = None

    def as_dict(self) -> dict[str, Any]:
        """The inputs as JSON (also what the cache key hashes)."""
        return {'h_min': None if self.h_min_s is None else list(self.h_min_s),
                'mad': list(self.mad_s),
                'rr_order': None if self.rr_order is None else list(self.rr_order),
                'max_trials': self.max_trials,
                'merges': None if self.merges is None else list(self.merges)}


def inputs_for(model: Model, rr_order=None, max_trials: int | None = None) -> DiscreteInputs:
    """The discrete inputs of a model's ``certify`` section (and a loop's ``rr_order``);
    ``max_trials`` overrides the model's ``certify.max_trials``."""
    order = None
    if model.protocol.name == 'RR' and len(model.nodes) > 1 and rr_order is not None:
        order = tuple(int(n) for n in rr_order)
        if order == tuple(range(len(model.nodes))):
            order = None    # the default order: one cache entry
    trials = model.max_trials if max_trials is None else max_trials
    h_min = model.h_min_s
    if h_min is not None:
        h_min = (float(h_min),) if isinstance(h_min, (int, float)) else tuple(h_min)
    # certify.merges: the merges certificate too (None: certify_discrete's default, which
    # includes it at the smallest h_min), else single senders only.
    merges = None if getattr(model, 'merges', False) else (False,)
    return DiscreteInputs(h_min, tuple(model.mad_s), order, trials, merges)


def discrete_cache_path(model: Model, inputs: DiscreteInputs,
                        directory: Path | None = None) -> Path:
    """Where the discrete certificate of a model and inputs is cached."""
    directory = cache_dir() if directory is None else Path(directory)
    safe = ''.join(c if c.isalnum() or c in '-_' else '_' for c in model.name)[:64]
    key = hashlib.sha256(json.dumps(inputs.as_dict(), sort_keys=True).encode()).hexdigest()
    return directory / f'{safe}-{model.digest[:16]}-discrete-{key[:12]}.json'


def _point_json(p: DiscretePoint) -> dict[str, Any]:
    return {'mad': p.mad_s, 'mati': p.mati_s, 'h_min': p.h_min_s, 'verified': str(p.verified),
            'grid_points': p.grid_points, 'rounds': p.rounds, 'seconds': p.seconds,
            'status': p.status, 'protocol': p.protocol, 'merges': p.merges,
            'certificate': p.certificate}


def result_to_json(model: Model, inputs: DiscreteInputs, result: DiscreteResult) -> dict:
    """The saved form of a discrete result, proofs included."""
    return {'format': FORMAT, 'format_version': FORMAT_VERSION, 'model_name': model.name,
            'model_digest': model.digest, 'inputs': inputs.as_dict(),
            'protocol': result.protocol,
            'rr_order': None if result.rr_order is None else list(result.rr_order),
            'persistence': result.persistence, 'merge_limit': result.merge_limit_s,
            'limit': result.limit_s, 'points': [_point_json(p) for p in result.points],
            'versions': versions()}


def result_from_json(data: Any) -> DiscreteResult:
    """Rebuild a result from :func:`result_to_json` (not yet rechecked).

    Raises
    ------
    ValueError
        For anything that is not such a document.
    """
    if not isinstance(data, dict) or data.get('format') != FORMAT or \
            data.get('format_version') != FORMAT_VERSION:
        raise ValueError('not a discrete certificate of this format')
    try:
        points = tuple(
            DiscretePoint(mad_s=float(p['mad']), mati_s=float(p['mati']),
                          h_min_s=float(p['h_min']), verified=Verified(p['verified']),
                          grid_points=int(p['grid_points']), rounds=int(p['rounds']),
                          seconds=float(p['seconds']), status=str(p['status']),
                          certificate=dict(p['certificate'] or {}),
                          protocol=str(p['protocol']), merges=_flag(p['merges']))
            for p in data['points'])
        order = data['rr_order']
        limit, merge_limit, n = data['limit'], data['merge_limit'], data['persistence']
        return DiscreteResult(str(data['protocol']),
                              None if order is None else tuple(int(n) for n in order),
                              None if limit is None else float(limit), points,
                              persistence=None if n is None else int(n),
                              merge_limit_s=None if merge_limit is None else float(merge_limit))
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f'malformed discrete certificate ({exc})') from None


def recheck_result(model: Model, inputs: DiscreteInputs, data: Any) -> DiscreteResult | None:
    """A loaded discrete certificate, checked again; None when it cannot be used.

    It must be for this model digest and these inputs, list the points of every asked MAD in
    that order (each MAD's points together, with the asked h_min values and merges flags),
    and every point that claims a MATI must pass
    :meth:`~mati_monitor.certify.discrete.DiscreteProblem.recheck` on the automaton of its
    protocol and merges flag (rebuilt from the model); a failed point (no claim) stays failed.
    """
    try:
        if data.get('model_digest') != model.digest or data.get('inputs') != inputs.as_dict():
            return None
        result = result_from_json(data)
    except (AttributeError, ValueError):
        return None
    mads = tuple(dict.fromkeys(p.mad_s for p in result.points))
    if mads != inputs.mad_s or [p.mad_s for p in result.points] != sorted(
            (p.mad_s for p in result.points), key=inputs.mad_s.index):
        return None
    problems: dict = {}
    try:
        if result.protocol != DiscreteProblem(model, inputs.rr_order).protocol:
            return None  # the digest covers the protocol; this keeps a TOD P off an RR loop
    except DiscreteNotSupportedError:
        return None
    for point in result.points:
        if inputs.merges is not None and point.merges not in inputs.merges and \
                point.protocol != 'sampled-data':
            return None
        if point.verified is Verified.FAILED:
            if point.mati_s != 0.0:
                return None
            continue
        if point.verified is not Verified.NUMERIC or (
                inputs.h_min_s is not None and point.h_min_s != 0.0
                and point.h_min_s not in inputs.h_min_s):
            return None
        try:
            if point.merges not in problems:
                problems[point.merges] = DiscreteProblem(model, inputs.rr_order, point.merges)
        except DiscreteNotSupportedError:
            return None
        if not problems[point.merges].recheck(point):
            return None
    return result


def _flag(value: Any) -> bool:
    if not isinstance(value, bool):
        raise ValueError(f'merges must be true or false, found {value!r}')
    return value


def load_or_certify_discrete(model: Model, inputs: DiscreteInputs | None = None, *,
                             use_cache: bool = True, directory: Path | None = None,
                             ) -> tuple[DiscreteResult | None, str]:
    """The discrete certificate of a model: from the cache when it rechecks, else computed.

    Parameters
    ----------
    model : Model
    inputs : DiscreteInputs, optional
        Default: :func:`inputs_for` of the model.
    use_cache : bool
        Read and write the cache.
    directory : Path, optional
        Cache directory (default :func:`~mati_monitor.certify.cache_dir`).

    Returns
    -------
    (DiscreteResult or None, str)
        None with the reason when the method does not apply to the loop; else the result and
        ``'cache'`` or ``'computed'``.

    Raises
    ------
    CertificationError
        When the method applies in principle but not to these matrices (e.g. an NCS without a
        held value for the delay lift), one line.
    """
    reason = discrete_support(model)
    if reason is not None:
        return None, reason
    inputs = inputs_for(model) if inputs is None else inputs
    path = discrete_cache_path(model, inputs, directory)
    if use_cache and path.exists():
        try:
            data = json.loads(path.read_text(encoding='utf-8'))
        except (OSError, ValueError):
            data = None     # damage is a cache miss
        cached = None if data is None else recheck_result(model, inputs, data)
        if cached is not None:
            return cached, 'cache'
    try:
        result = certify_discrete(model, mad_s=inputs.mad_s, h_min_s=inputs.h_min_s,
                                  rr_order=inputs.rr_order, max_trials=inputs.max_trials,
                                  merges=inputs.merges)
    except DiscreteNotSupportedError as exc:
        raise CertificationError(str(exc)) from None
    if use_cache:
        try:
            write_json_atomic(path, result_to_json(model, inputs, result))
        except OSError:
            pass    # a read-only cache directory only costs the next start its speed
    return result, 'computed'
