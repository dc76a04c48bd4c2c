"""The solver call both cvxpy back ends share (a leaf: it imports no other certify module).

:mod:`mati_monitor.certify._lmi` and :mod:`mati_monitor.certify.sos` solve their programs
through :func:`run_solver`; :mod:`mati_monitor.certify._backend` picks the back end and
checks the solver name against :data:`DEFAULT_SOLVER` and cvxpy's installed solvers.
"""

import time
import warnings
from typing import Any

__all__ = ['DEFAULT_SOLVER', 'run_solver']

#: cvxpy solver used when none is asked for (interior point; every answer is checked anyway).
DEFAULT_SOLVER = 'CLARABEL'


def run_solver(problem: Any, solver: str) -> tuple[str, float, str | None]:
    """Solve a compiled cvxpy problem once, as both back ends do.

    Returns
    -------
    (str, float, str or None)
        The solver status, the wall time in seconds and, for a ``SolverError``, its message
        (status ``'solver_error'``). cvxpy reports ``optimal_inaccurate`` only as a warning;
        it is in the status, which the back ends check, so warnings are silenced.
    """
    import cvxpy as cp
    start = time.perf_counter()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter('ignore')
            problem.solve(solver=solver)
        return problem.status, time.perf_counter() - start, None
    except cp.error.SolverError as exc:
        return 'solver_error', time.perf_counter() - start, str(exc)
