"""The certify engine: for each delta, the baseline and the best k, checked and cached.

This is what ``mati certify``, the node and replay share. For a linear model the
certificate program is the LMI of :mod:`mati_monitor.certify.lmi`, for a polynomial model
the SOS program of :mod:`mati_monitor.certify.sos`; both give one
:class:`~mati_monitor.certify.search.KPoint` per
``(k, delta)`` and are searched over k by :func:`mati_monitor.certify.search.search_k`.
"""

import time
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path

from mati_monitor.certify.bound import mati_bound
from mati_monitor.certify.certificate import Certificate, DeltaResult, cache_dir, versions
from mati_monitor.certify.model import Model
from mati_monitor.certify.search import KPoint, search_k
from mati_monitor.errors import CertificationError, ConfigError

__all__ = ['certify', 'make_program', 'recheck', 'cache_path', 'load_or_certify',
           'DEFAULT_STEP', 'DEFAULT_MAX_SOLVES']

DEFAULT_STEP = 1e-3
DEFAULT_MAX_SOLVES = 60


def make_program(model: Model, solver: str = 'CLARABEL'):
    """Return the compiled certificate program of a model (LMI or SOS).

    The program has ``solve(k, delta) -> KPoint`` and ``prove_exact(point, delta)``.
    """
    if model.kind == 'linear':
        from mati_monitor.certify.lmi import LmiProgram
        return LmiProgram(model.loop, model.protocol, solver=solver)
    from mati_monitor.certify.sos import SosProgram
    return SosProgram(model.loop, model.protocol)


def _model_record(model: Model) -> dict:
    if model.kind == 'linear':
        return {key: value.tolist() for key, value in
                (('A', model.loop.A), ('E', model.loop.E), ('C', model.loop.C),
                 ('F', model.loop.F))} | {'nodes': [list(n) for n in model.nodes]}
    return {'polynomial': model.loop.canonical(), 'nodes': [list(n) for n in model.nodes]}


def certify(model: Model, deltas: Sequence[float] | None = None, method: str = 'adaptive',
            step: float = DEFAULT_STEP, max_solves: int = DEFAULT_MAX_SOLVES,
            progress: Callable[[float, int], None] | None = None,
            program=None) -> Certificate:
    """Certify the MATI of a model for each delta, baseline and improved.

    Parameters
    ----------
    model : Model
    deltas : sequence of float, optional
        Defaults to the model's ``certify.delta``.
    method, step, max_solves
        Passed to :func:`mati_monitor.certify.search.search_k`.
    progress : callable, optional
        ``progress(delta, solves_done_for_this_delta)`` after every solve.
    program : optional
        A program from :func:`make_program` to reuse.

    Returns
    -------
    Certificate
        One :class:`DeltaResult` per certified delta; deltas without any checked point are
        listed in ``failures`` with the reason. The reported points are first checked
        numerically and then, where possible, proved exactly.
    """
    deltas = tuple(model.deltas if deltas is None else deltas)
    program = program or make_program(model)
    results, failures = [], []
    for delta in deltas:
        start = time.perf_counter()
        notify = None if progress is None else (lambda n, d=delta: progress(d, n))
        found = search_k(lambda k, d=delta: program.solve(k, d), method=method, step=step,
                         max_solves=max_solves, progress=notify)
        base = next((p for p in found.points if p.k == 0.0), None)
        if found.best is None:
            status = sorted({p.status for p in found.points})
            failures.append((delta, f'no MATI can be certified for delta={delta:g}: the '
                                    f'{"LMI" if model.kind == "linear" else "SOS program"} '
                                    f'gave no checked certificate for any k tried (solver status: '
                                    f'{", ".join(status)})'))
            continue
        best = program.prove_exact(found.best, delta)
        if base is not None and base.ok:
            base = best if base.k == best.k else program.prove_exact(base, delta)
        curve = tuple(sorted((p.k, p.mati_s if p.ok else 0.0) for p in found.points))
        results.append(DeltaResult(delta=delta, baseline=base, improved=best,
                                   solves=found.solves,
                                   seconds=time.perf_counter() - start, curve=curve))
    return Certificate(model_name=model.name, model_digest=model.digest, kind=model.kind,
                       model=_model_record(model), protocol=model.protocol.as_dict(),
                       search={'method': method, 'step': step, 'max_solves': max_solves},
                       results=tuple(results), failures=tuple(failures),
                       solver=getattr(program, 'solver', 'CLARABEL'), versions=versions())


def _recheck_point(model: Model, point: KPoint | None, delta: float) -> KPoint | None:
    if point is None or not point.ok:
        return point
    if model.kind == 'linear':
        import numpy as np

        from mati_monitor.certify.lmi import INFLATIONS, check_numeric, gain_bound_L, prove_exact
        try:
            P = np.array(point.certificate['P'], dtype=float)
            gamma2 = float(point.certificate['gamma2'])
        except (TypeError, KeyError, ValueError):
            return replace(point, verified='failed', mati_s=0.0)
        L = gain_bound_L(model.loop, model.protocol, point.k)
        checked = check_numeric(model.loop, model.protocol, P, gamma2, point.k, delta,
                                inflations=(0.0,) + INFLATIONS)
        if checked is None or L > point.L * (1 + 1e-9):
            return replace(point, verified='failed', mati_s=0.0)
        gamma = checked ** 0.5
        fresh = replace(point, gamma=gamma, L=L, verified='numeric',
                        mati_s=mati_bound(gamma, L, model.protocol.lam),
                        certificate=dict(point.certificate, gamma2=checked))
        return prove_exact(model.loop, model.protocol, fresh, delta) \
            if point.verified == 'exact' else fresh
    from mati_monitor.certify.sos import recheck_point
    return recheck_point(model.loop, model.protocol, point, delta)


def recheck(model: Model, cert: Certificate) -> Certificate:
    """Check a loaded certificate again against the model (never trust a file blindly).

    Each reported point is re-verified from its stored proof (P and gamma^2 for the LMI,
    the Gram data for SOS); its MATI is recomputed from the rechecked values.

    Raises
    ------
    ConfigError
        When the certificate is for another model (digest mismatch).
    """
    if cert.model_digest != model.digest:
        raise ConfigError(f'certificate is for model digest {cert.model_digest[:12]}..., '
                          f'but {model.source} has {model.digest[:12]}...')
    results = []
    for r in cert.results:
        improved = _recheck_point(model, r.improved, r.delta)
        baseline = _recheck_point(model, r.baseline, r.delta)
        results.append(replace(r, improved=improved, baseline=baseline))
    # What describes the loop comes from the model, never from the file.
    return replace(cert, results=tuple(results), model_name=model.name, kind=model.kind,
                   protocol=model.protocol.as_dict(), model=_model_record(model))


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
    if use_cache and path.exists():
        try:
            cached = recheck(model, Certificate.load(path))
        except Exception:  # noqa: BLE001 - any damage to a cache file is a cache miss
            cached = None
        if cached is not None and all(
                (r := cached.result_for(d)) is not None and r.improved.ok
                and (r.baseline is None or r.baseline.ok) for d in deltas):
            picked = tuple(cached.result_for(d) for d in deltas)
            return replace(cached, results=picked, failures=()), 'cache'
    cert = certify(model, deltas, method=method, step=step, progress=progress)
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
