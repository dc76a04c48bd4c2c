"""Certificates: the checked result of ``mati certify``, saved as JSON and reloaded.

A :class:`Certificate` holds, for each delta, the baseline (k = 0, Carnevale et al. 2007)
and the improved point (the best k of Corollary 1) with everything that proves them: P (or
V and its Gram matrices), gamma, L, k, lambda. It is saved with all inputs (the model's
digest and content), the solver and the package versions. A saved certificate is only
used when the model digest matches, and it is checked again on load
(:func:`mati_monitor.certify.recheck`): a file is never trusted blindly.
"""

import json
import os
import platform
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mati_monitor.certify._point import KPoint, Verified
from mati_monitor.errors import ConfigError
from mati_monitor.files import write_json_atomic

__all__ = ['DeltaResult', 'Certificate', 'FORMAT', 'cache_dir', 'versions',
           'weakest_verification']

FORMAT = 'mati_monitor/certificate'
FORMAT_VERSION = 1

_ORDER = {Verified.EXACT: 2, Verified.NUMERIC: 1, Verified.FAILED: 0}


def weakest_verification(*levels: Verified) -> Verified:
    """Return the weakest of several ``verified`` values (exact > numeric > failed)."""
    return min(levels, key=lambda level: _ORDER.get(level, 0))


@dataclass(frozen=True)
class DeltaResult:
    """Certified MATI for one delta: the baseline and the improved point.

    Attributes
    ----------
    delta : float
        Decay rate of rho(s) = delta^2 s^2.
    baseline : KPoint or None
        k = 0 (None when even the baseline program is infeasible).
    improved : KPoint
        The best checked k.
    solves : int
        Certificate programs solved for this delta.
    seconds : float
        Wall time spent on this delta.
    curve : tuple of (k, mati_s)
        Every evaluated k with its MATI (0 when not certified), sorted by k.
    """

    delta: float
    baseline: KPoint | None
    improved: KPoint
    solves: int
    seconds: float
    curve: tuple[tuple[float, float], ...] = ()

    @property
    def verified(self) -> Verified:
        """The weaker verification of the reported points (a baseline without a checked
        certificate is reported as none, not as a MATI, and does not count)."""
        levels = [self.improved.verified]
        if self.baseline is not None and self.baseline.ok:
            levels.append(self.baseline.verified)
        return weakest_verification(*levels)

    @property
    def improvement(self) -> float | None:
        """Relative gain of the improved MATI over the baseline (0.99 means +99 %)."""
        if self.baseline is None or self.baseline.mati_s <= 0.0:
            return None
        return self.improved.mati_s / self.baseline.mati_s - 1.0


def _point_json(point: KPoint | None, with_certificate: bool = True) -> dict | None:
    if point is None:
        return None
    out = {'mati': point.mati_s, 'gamma': point.gamma, 'L': point.L, 'k': point.k,
           'status': point.status, 'verified': point.verified}
    if with_certificate:
        out['certificate'] = point.certificate
    return out


def _point_from_json(data: dict | None) -> KPoint | None:
    if data is None:
        return None
    return KPoint(k=float(data['k']), mati_s=float(data['mati']),
                  gamma=None if data['gamma'] is None else float(data['gamma']),
                  L=float(data['L']), status=str(data['status']),
                  verified=Verified(data['verified']), certificate=data.get('certificate'))


@dataclass(frozen=True)
class Certificate:
    """Everything ``mati certify`` established for one model.

    Attributes
    ----------
    model_name, model_digest, kind : str
        Identify the model (kind is ``'linear'`` or ``'polynomial'``).
    model : dict
        The model content that was certified (matrices or polynomials), for the record.
    protocol : dict
        ``Protocol.as_dict()``.
    search : dict
        ``{'method': .., 'step': ..}``.
    results : tuple of DeltaResult
    failures : tuple of (delta, message)
        Deltas for which no MATI could be certified.
    solver : str
    versions : dict
    stability : str
        What the certificate proves about the loop (``'UGES'`` or ``'UGAS'``), from the back
        end that computed or rechecked it; empty for a file loaded and not yet rechecked. Not
        saved: it follows from the model.
    """

    model_name: str
    model_digest: str
    kind: str
    model: dict
    protocol: dict
    search: dict
    results: tuple[DeltaResult, ...]
    failures: tuple[tuple[float, str], ...] = ()
    solver: str = 'CLARABEL'
    versions: dict = field(default_factory=dict)
    stability: str = ''

    def result_for(self, delta: float) -> DeltaResult | None:
        """Return the result for ``delta`` (compared to 1e-12 relative), if certified."""
        for result in self.results:
            if abs(result.delta - delta) <= 1e-12 * max(1.0, abs(delta)):
                return result
        return None

    def summary(self) -> dict[str, Any]:
        """Return the ``--json`` document of ``mati certify`` (no proofs, times in s)."""
        results = []
        for r in self.results:
            entry = {'delta': r.delta, 'baseline': _point_json(r.baseline, False),
                     'improved': _point_json(r.improved, False), 'verified': r.verified,
                     'improvement': r.improvement, 'solves': r.solves, 'seconds': r.seconds}
            for key, point in (('baseline', r.baseline), ('improved', r.improved)):
                if point is not None and isinstance(point.certificate, dict) \
                        and 'V' in point.certificate:
                    entry[key]['V'] = point.certificate['V']
            results.append(entry)
        return {'model': self.model_name, 'kind': self.kind, 'protocol': self.protocol,
                'search': self.search, 'results': results,
                'failures': [{'delta': d, 'error': msg} for d, msg in self.failures]}

    def to_json(self) -> dict[str, Any]:
        """Return the full saved form, proofs included."""
        return {
            'format': FORMAT, 'format_version': FORMAT_VERSION,
            'model_name': self.model_name, 'model_digest': self.model_digest,
            'kind': self.kind, 'model': self.model, 'protocol': self.protocol,
            'search': self.search, 'solver': self.solver, 'versions': self.versions,
            'failures': [list(f) for f in self.failures],
            'results': [{'delta': r.delta, 'baseline': _point_json(r.baseline),
                         'improved': _point_json(r.improved), 'solves': r.solves,
                         'seconds': r.seconds, 'curve': [list(c) for c in r.curve]}
                        for r in self.results],
        }

    @classmethod
    def from_json(cls, data: Any, source: str = 'certificate') -> 'Certificate':
        """Rebuild a certificate from :meth:`to_json` output.

        Raises
        ------
        ConfigError
            When the document is not a certificate of this format.
        """
        if not isinstance(data, dict) or data.get('format') != FORMAT:
            raise ConfigError(f'{source}: not a mati_monitor certificate')
        if data.get('format_version') != FORMAT_VERSION:
            raise ConfigError(f'{source}: certificate format version '
                              f'{data.get("format_version")!r} is not {FORMAT_VERSION}')
        try:
            if any(r['improved'] is None for r in data['results']):
                raise ValueError('a result without an improved point')
            results = tuple(
                DeltaResult(delta=float(r['delta']), baseline=_point_from_json(r['baseline']),
                            improved=_point_from_json(r['improved']), solves=int(r['solves']),
                            seconds=float(r['seconds']),
                            curve=tuple((float(k), float(t)) for k, t in r.get('curve', [])))
                for r in data['results'])
            return cls(model_name=str(data['model_name']),
                       model_digest=str(data['model_digest']), kind=str(data['kind']),
                       model=data['model'], protocol=dict(data['protocol']),
                       search=dict(data['search']), results=results,
                       failures=tuple((float(d), str(m)) for d, m in data.get('failures', [])),
                       solver=str(data.get('solver', '')),
                       versions=dict(data.get('versions', {})))
        except (KeyError, TypeError, ValueError) as exc:
            raise ConfigError(f'{source}: malformed certificate ({exc})') from None

    def save(self, path: str | Path) -> Path:
        """Write the certificate as JSON under a temporary name, then rename it.

        Raises
        ------
        ConfigError
            When the file cannot be written (one line naming it).
        """
        path = Path(path)
        try:
            return write_json_atomic(path, self.to_json(), indent=1)
        except OSError as exc:
            raise ConfigError(f'cannot write certificate {path}: {exc.strerror or exc}') from None

    @classmethod
    def load(cls, path: str | Path) -> 'Certificate':
        """Read a certificate file written by :meth:`save`.

        Raises
        ------
        ConfigError
            For a missing, unreadable or malformed file.
        """
        path = Path(path)
        try:
            data = json.loads(path.read_text(encoding='utf-8'))
        except FileNotFoundError:
            raise ConfigError(f'certificate file not found: {path}') from None
        except (OSError, ValueError) as exc:
            raise ConfigError(f'cannot read certificate {path}: {exc}') from None
        return cls.from_json(data, str(path))


def cache_dir() -> Path:
    """Directory of cached certificates: ``$MATI_CACHE_DIR``, else the user cache dir."""
    env = os.environ.get('MATI_CACHE_DIR')
    if env:
        return Path(env)
    base = os.environ.get('XDG_CACHE_HOME') or os.path.join(os.path.expanduser('~'), '.cache')
    return Path(base) / 'mati_monitor'


def versions() -> dict[str, str]:
    """Versions of what produced a certificate."""
    from importlib.metadata import PackageNotFoundError, version

    out = {'python': platform.python_version()}
    for name in ('mati_monitor', 'cvxpy', 'clarabel', 'numpy'):
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = 'unknown'
    return out
