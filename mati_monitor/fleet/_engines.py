"""Where the per-bag tasks run: a local process pool, or Ray (a local instance or a cluster).

Both engines take the bags one task each, keep a bounded number in flight (so that the driver
holds a window of futures, not one per bag of a large fleet) and yield each
:class:`~mati_monitor.fleet.BagOutcome` as it completes. The
:class:`~mati_monitor.fleet.FleetContext` (loops and certified plans) is shipped once:
to each pool worker by its initializer, to Ray once by ``ray.put``.

``local`` uses :class:`concurrent.futures.ProcessPoolExecutor` with the ``forkserver`` start
method (no fork of a driver that may hold threads; the server preloads the replay modules so
that a worker starts in milliseconds). ``ray`` needs the optional extra
(``pip install -e '.[fleet]'``): with an address (``auto`` or ``ray://host:port``) it joins that
cluster, whose workers must have mati_monitor installed and see the bags at the same paths;
without one it starts a local instance with ``jobs`` CPUs and stops it at the end.
"""

import enum
import logging
import multiprocessing
import os
import signal
import warnings
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool

from mati_monitor.errors import ConfigError
from mati_monitor.fleet._discover import FleetBag
from mati_monitor.fleet._task import BagOutcome, FleetContext, check_bag, one_line

__all__ = ['Engine', 'run_engine', 'default_jobs', 'RAY_OBJECT_STORE_BYTES']

#: Object store of a local Ray instance: outcomes are small and go inline, so the minimum
#: Ray accepts (75 MiB) plus a margin is plenty and leaves memory to the workers.
RAY_OBJECT_STORE_BYTES = 128 * 1024 * 1024
#: Tasks in flight per worker: enough to keep every worker busy, few enough to stay small.
_IN_FLIGHT_PER_JOB = 2
#: A bag in flight when a pool worker died is retried this often in a fresh pool.
_POOL_RETRIES = 1
#: How often the engines poll their stop flag while they wait for a result.
_POLL_S = 0.2


def _never() -> bool:
    return False


class Engine(enum.Enum):
    """The closed set of engines of ``mati fleet --engine``."""

    LOCAL = 'local'
    RAY = 'ray'


def default_jobs() -> int:
    """The CPUs this process may use (the default of ``--jobs``)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


# --------------------------------------------------------------------------------------------
# local: a process pool

_CONTEXT: FleetContext | None = None


def _init_worker(context: FleetContext) -> None:
    global _CONTEXT
    _CONTEXT = context
    # Ctrl-C goes to the whole process group: the driver stops the pool; a worker that
    # raised KeyboardInterrupt would only print a traceback.
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _pool_task(index: int, bag: FleetBag) -> BagOutcome:
    if _CONTEXT is None:  # the initializer runs first in every worker; this cannot happen
        raise RuntimeError('pool worker started without its fleet context')
    return check_bag(index, bag, _CONTEXT)


def _new_pool(jobs: int, context: FleetContext) -> ProcessPoolExecutor:
    start = multiprocessing.get_context('forkserver')
    start.set_forkserver_preload(['mati_monitor.fleet', 'mati_monitor.replay'])
    return ProcessPoolExecutor(max_workers=jobs, mp_context=start, initializer=_init_worker,
                               initargs=(context,))


def _run_local(bags: Sequence[FleetBag], context: FleetContext, jobs: int,
               stop: Callable[[], bool]) -> Iterator[BagOutcome]:
    queue = list(enumerate(bags))
    queue.reverse()  # pop() from the end gives the discovered order
    attempts: dict[int, int] = {}
    window = jobs * _IN_FLIGHT_PER_JOB
    pool = _new_pool(jobs, context)
    pending: dict = {}
    try:
        while queue or pending:
            while queue and len(pending) < window:
                index, bag = queue.pop()
                pending[pool.submit(_pool_task, index, bag)] = (index, bag)
            done, _ = wait(pending, timeout=_POLL_S, return_when=FIRST_COMPLETED)
            if stop():
                return
            broken = False
            for future in done:
                index, bag = pending.pop(future)
                try:
                    outcome = future.result()
                except BrokenProcessPool:
                    # A worker died (killed, out of memory, crashed): every bag in flight
                    # fails with it, so each gets another try in a new pool; a bag that
                    # breaks the pool again is the culprit and gets the error.
                    broken = True
                    attempts[index] = attempts.get(index, 0) + 1
                    if attempts[index] > _POOL_RETRIES:
                        yield BagOutcome(index, bag, f'{bag.name}: the worker process checking '
                                         'it ended abruptly (killed or crashed)')
                    else:
                        queue.append((index, bag))
                    continue
                except Exception as exc:  # noqa: BLE001 - e.g. an outcome that failed to pickle
                    outcome = BagOutcome(index, bag, one_line(
                        f'{bag.name}: cannot be checked: {type(exc).__name__}: {exc}'))
                yield outcome
            if broken:
                for future, item in pending.items():
                    future.cancel()
                    queue.append(item)
                pending.clear()
                pool.shutdown(wait=True, cancel_futures=True)
                pool = _new_pool(jobs, context)
    finally:
        # Also on KeyboardInterrupt / GeneratorExit: nothing new starts, running bags end.
        pool.shutdown(wait=True, cancel_futures=True)


# --------------------------------------------------------------------------------------------
# ray: one remote task per bag


def _import_ray():
    try:
        import ray
    except ImportError:
        raise ConfigError("--engine ray needs Ray: pip install -e '.[fleet]' (or pip install "
                          "'ray[client]>=2.9')") from None
    return ray


def _ray_task(index: int, bag: FleetBag, context: FleetContext) -> BagOutcome:
    return check_bag(index, bag, context)


def _run_ray(bags: Sequence[FleetBag], context: FleetContext, jobs: int,
             address: str | None, stop: Callable[[], bool]) -> Iterator[BagOutcome]:
    ray = _import_ray()
    started = False
    if not ray.is_initialized():
        try:
            with warnings.catch_warnings():
                # Ray warns (a Ray Client timeout, say) before it raises: the error says it.
                warnings.simplefilter('ignore', UserWarning)
                if address:
                    ray.init(address=address, log_to_driver=False,
                             logging_level=logging.WARNING)
                else:
                    ray.init(num_cpus=jobs, include_dashboard=False, log_to_driver=False,
                             object_store_memory=RAY_OBJECT_STORE_BYTES,
                             logging_level=logging.WARNING)
        except (ConnectionError, RuntimeError, ValueError, TimeoutError) as exc:
            where = f'the Ray cluster at {address}' if address else 'a local Ray instance'
            raise ConfigError(f'cannot start or reach {where}: '
                              f'{one_line(str(exc).splitlines()[0] if str(exc) else exc)}'
                              ) from None
        started = True
    try:
        if address:
            # A cluster: keep every CPU it has busy, not only --jobs of them.
            cpus = int(ray.cluster_resources().get('CPU', jobs) or jobs)
            window = max(jobs, cpus) * _IN_FLIGHT_PER_JOB
        else:
            window = jobs * _IN_FLIGHT_PER_JOB
        task = ray.remote(num_cpus=1, max_retries=_POOL_RETRIES)(_ray_task)
        shipped = ray.put(context)
        queue = list(enumerate(bags))
        queue.reverse()
        pending: dict = {}
        try:
            while queue or pending:
                while queue and len(pending) < window:
                    index, bag = queue.pop()
                    pending[task.remote(index, bag, shipped)] = (index, bag)
                ready, _ = ray.wait(list(pending), num_returns=1, timeout=_POLL_S)
                if stop():
                    return
                for ref in ready:
                    index, bag = pending.pop(ref)
                    try:
                        outcome = ray.get(ref)
                    except ray.exceptions.RayError as exc:
                        first = str(exc).strip().splitlines()[0] if str(exc).strip() else ''
                        outcome = BagOutcome(index, bag, one_line(
                            f'{bag.name}: the Ray task failed: {type(exc).__name__}: {first}'))
                    yield outcome
        finally:
            for ref in pending:
                ray.cancel(ref, force=True)
    finally:
        if started:
            ray.shutdown()


def run_engine(bags: Sequence[FleetBag], context: FleetContext, *, engine: Engine = Engine.LOCAL,
               jobs: int | None = None, address: str | None = None,
               stop: Callable[[], bool] | None = None) -> Iterator[BagOutcome]:
    """Check ``bags`` with ``engine``; yield one outcome per bag, in completion order.

    Parameters
    ----------
    bags : sequence of FleetBag
    context : FleetContext
        Loops and plans, shipped once.
    engine : Engine
    jobs : int, optional
        Worker processes (local), or CPUs of the local Ray instance; default: the CPUs this
        process may use.
    address : str, optional
        Ray only: ``auto`` or ``ray://host:port`` of a running cluster.
    stop : callable, optional
        Polled a few times a second; when it returns True the engine stops its workers and
        the iteration ends early (the CLI's SIGINT / SIGTERM flag).

    Raises
    ------
    ConfigError
        For an address with the local engine, Ray not installed, or a cluster that cannot be
        reached.
    """
    jobs = default_jobs() if jobs is None else jobs
    if jobs < 1:
        raise ConfigError(f'--jobs must be at least 1, found {jobs}')
    stop = stop if stop is not None else _never
    if engine is Engine.LOCAL:
        if address:
            raise ConfigError('--address is for --engine ray')
        return _run_local(bags, context, jobs, stop)
    _import_ray()  # the missing extra is an error now, not at the first bag
    return _run_ray(bags, context, jobs, address, stop)
