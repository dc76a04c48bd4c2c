"""The certify engine: for each delta, the baseline and the best k, checked and cached.

This is what ``mati certify``, the node and replay share. The certificate program is the
model's back end (:func:`mati_monitor.certify.backend_for`: the LMI of
:mod:`mati_monitor.certify._lmi` for a linear model, the SOS program of
:mod:`mati_monitor.certify.sos._program` for a polynomial one); it gives one
:class:`~mati_monitor.certify.KPoint` per ``(k, delta)``, searched over k by
:func:`mati_monitor.certify.search_k`, and proves and rechecks its own certificates.
"""

import time
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path

from mati_monitor.certify._backend import Backend, backend_for
from mati_monitor.certify._certificate import Certificate, DeltaResult, cache_dir, versions
from mati_monitor.certify._model import Model
from mati_monitor.certify._point import KPoint
from mati_monitor.certify._search import search_k
from mati_monitor.errors import CertificationError, ConfigError

__all__ = ['certify', 'recheck', 'cache_path', 'load_or_certify', 'require', 'DEFAULT_STEP',
           'DEFAULT_MAX_SOLVES']

DEFAULT_STEP = 1e-3
DEFAULT_MAX_SOLVES = 60
#: Points of a search whose exact proof is tried, best first, before a delta fails.
PROOF_TRIES = 5


def _best_proved(backend: Backend, points: Sequence[KPoint], delta: float) -> KPoint | None:
    # A point whose proof fails is 'failed' (issue 10 §5: a failed proof is never reported as
    # numeric); then the next best k is tried.
    for point in sorted((p for p in points if p.ok), key=lambda p: -p.mati_s)[:PROOF_TRIES]:
        proved = backend.prove(point, delta)
        if proved.ok:
            return proved
    return None


def certify(model: Model, deltas: Sequence[float] | None = None, method: str = 'adaptive',
            step: float = DEFAULT_STEP, max_solves: int = DEFAULT_MAX_SOLVES,
            progress: Callable[[float, int], None] | None = None,
            backend: Backend | None = None) -> Certificate:
    """Certify the MATI of a model for each delta, baseline and improved.

    Parameters
    ----------
    model : Model
    deltas : sequence of float, optional
        Defaults to the model's ``certify.delta``.
    method, step, max_solves
        Passed to :func:`mati_monitor.certify.search_k`.
    progress : callable, optional
        ``progress(delta, solves_done_for_this_delta)`` after every solve.
    backend : Backend, optional
        A back end from :func:`mati_monitor.certify.backend_for` to reuse (default:
        the model's, with the default solver).

    Returns
    -------
    Certificate
        One :class:`DeltaResult` per certified delta; deltas without any checked point are
        listed in ``failures`` with the reason. The reported points are first checked
        numerically and then, where possible, proved exactly.
    """
    deltas = tuple(model.deltas if deltas is None else deltas)
    backend = backend or backend_for(model)
    results, failures = [], []
    for delta in deltas:
        start = time.perf_counter()
        notify = None if progress is None else (lambda n, d=delta: progress(d, n))
        found = search_k(lambda k, d=delta: backend.solve(k, d), method=method, step=step,
                         max_solves=max_solves, progress=notify)
        base = next((p for p in found.points if p.k == 0.0), None)
        if found.best is None:
            status = sorted({p.status for p in found.points})
            failures.append((delta, f'no MATI can be certified for delta={delta:g}: the '
                                    f'{backend.name} gave no checked certificate for any k '
                                    f'tried (solver status: {", ".join(status)})'))
            continue
        best = _best_proved(backend, found.points, delta)
        if best is None:
            failures.append((delta, f'no MATI can be certified for delta={delta:g}: the '
                                    f'{backend.name} solutions passed the float check but '
                                    f'no exact proof held for the best '
                                    f'{PROOF_TRIES} k values'))
            continue
        if base is not None and base.ok:
            base = best if base.k == best.k else backend.prove(base, delta)
        curve = tuple(sorted((p.k, p.mati_s if p.ok else 0.0) for p in found.points))
        results.append(DeltaResult(delta=delta, baseline=base, improved=best,
                                   solves=found.solves,
                                   seconds=time.perf_counter() - start, curve=curve))
    return Certificate(model_name=model.name, model_digest=model.digest, kind=model.kind,
                       model=model.record(), protocol=model.protocol.as_dict(),
                       search={'method': method, 'step': step, 'max_solves': max_solves},
                       results=tuple(results), failures=tuple(failures),
                       solver=backend.solver, versions=versions(),
                       stability=backend.stability)


def recheck(model: Model, cert: Certificate, backend: Backend | None = None) -> Certificate:
    """Check a loaded certificate again against the model (never trust a file blindly).

    Each reported point is re-verified by the model's back end from its stored proof (P and
    gamma^2 for the LMI, the Gram data for SOS); its MATI is recomputed from the rechecked
    values. ``backend`` (default: the model's) may be passed to reuse one.

    Raises
    ------
    ConfigError
        When the certificate is for another model (digest mismatch).
    """
    if cert.model_digest != model.digest:
        raise ConfigError(f'certificate is for model digest {cert.model_digest[:12]}..., '
                          f'but {model.source} has {model.digest[:12]}...')
    backend = backend or backend_for(model)
    results = []
    for r in cert.results:
        improved = backend.recheck(r.improved, r.delta)
        baseline = backend.recheck(r.baseline, r.delta)
        results.append(replace(r, improved=improved, baseline=baseline))
    # What describes the loop comes from the model, never from the file.
    return replace(cert, results=tuple(results), model_name=model.name, kind=model.kind,
                   protocol=model.protocol.as_dict(), model=model.record(),
                   stability=backend.stability)


def cache_path(model: Model, method: str, step: float, directory: Path | None = None) -> Path:
    """Where the certificate of a model and search setting is cached."""
    directory = cache_dir() if directory is None else Path(directory)
    safe = ''.join(c if c.isalnum() or c in '-_' else '_' for c in model.name)[:64]
    return directory / f'{safe}-{model.digest[:16]}-{method}-{step:g}.json'


def load_or_certify(model: Model, deltas: Sequence[float] | None = None,
                    method: str = 'adaptive', step: float = DEFAULT_STEP,
                    use_cache: bool = True, directory: Path | None = None,
                    progress: Callable[[float, int], None] | None = None,
                    ) -> tuple[Certificate, str]:
    """Return a checked certificate from the cache when it matches, else compute and cache it.

    Returns
    -------
    (Certificate, str)
        The certificate and where it came from: ``'cache'`` or ``'computed'``.
    """
    deltas = tuple(model.deltas if deltas is None else deltas)
    path = cache_path(model, method, step, directory)
    backend = backend_for(model)
    if use_cache and path.exists():
        try:
            cached = recheck(model, Certificate.load(path), backend)
        except Exception:  # noqa: BLE001 - any damage to a cache file is a cache miss
            cached = None
        if cached is not None and all(
                (r := cached.result_for(d)) is not None and r.improved.ok
                and (r.baseline is None or r.baseline.ok) for d in deltas):
            picked = tuple(cached.result_for(d) for d in deltas)
            return replace(cached, results=picked, failures=()), 'cache'
    cert = certify(model, deltas, method=method, step=step, progress=progress,
                   backend=backend)
    if use_cache and cert.results:
        try:
            cert.save(path)
        except ConfigError:
            pass  # a read-only cache directory only costs the next start its speed
    return cert, 'computed'


def require(cert: Certificate, delta: float) -> DeltaResult:
    """Return the checked result for ``delta`` or raise CertificationError."""
    for d, message in cert.failures:
        if abs(d - delta) <= 1e-12 * max(1.0, delta):
            raise CertificationError(message)
    result = cert.result_for(delta)
    if result is None or not result.improved.ok:
        raise CertificationError(f'no MATI can be certified for delta={delta:g}: the '
                                 'certificate did not pass its check')
    return result
