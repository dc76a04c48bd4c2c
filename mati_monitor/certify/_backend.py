r"""Certification back ends: one small interface, chosen once from the model.

A back end turns one :math:`(k, \delta)` into a checked :class:`KPoint` and knows how to
prove and recheck its own certificates. The engine (:mod:`mati_monitor.certify._engine`)
searches :math:`k` through :meth:`Backend.solve`, proves the reported points with
:meth:`Backend.prove` and rechecks loaded certificates with :meth:`Backend.recheck`; nothing
outside this module asks which kind of model it has.

Back ends today:

- linear models: :class:`mati_monitor.certify.LmiProgram` (the LMI of eq. ``eq_lmi``);
- polynomial models: :class:`mati_monitor.certify.sos.SosProgram` (the SOS program of
  eq. ``eq_poly``).

A new certification method adds one class with this interface and one entry in
:data:`BACKENDS` (or a rule in :func:`backend_for` that picks it from the model).
"""

from collections.abc import Callable
from typing import Protocol

from mati_monitor.certify._model import Model
from mati_monitor.certify._point import KPoint
from mati_monitor.certify._solver import DEFAULT_SOLVER
from mati_monitor.errors import ConfigError, ModelError

__all__ = ['Backend', 'BACKENDS', 'DEFAULT_SOLVER', 'backend_for']


class Backend(Protocol):
    """What the engine needs from a certification method.

    Attributes
    ----------
    name : str
        The program's name in messages (``'LMI'``, ``'SOS program'``).
    stability : str
        What a certificate of this method proves about the loop (``'UGES'``, ``'UGAS'``).
    solver : str
        Name of the solver, recorded in certificates.
    """

    name: str
    stability: str
    solver: str

    def solve(self, k: float, delta: float) -> KPoint:
        r"""Solve the certificate program at one :math:`(k, \delta)` and check the answer.

        Parameters
        ----------
        k : float
            Tuning parameter in :math:`[0, 1)` (Corollary 1).
        delta : float
            :math:`\delta > 0` of :math:`\varrho(s) = \delta^2 s^2`.

        Returns
        -------
        KPoint
            ``verified`` exact or numeric with the MATI of the *checked* values (conditions
            recomputed from the returned matrices with a margin), or failed with
            ``mati_s = 0``.
        """
        ...

    def prove(self, point: KPoint, delta: float) -> KPoint:
        """Try to turn a numerically checked point of :meth:`solve` into an exact proof.

        Returns
        -------
        KPoint
            The point with ``verified='exact'`` when the exact check holds, else unchanged.
        """
        ...

    def recheck(self, point: KPoint | None, delta: float) -> KPoint | None:
        """Check a stored point again from its certificate alone (e.g. loaded from JSON).

        Returns
        -------
        KPoint or None
            ``point`` itself when it is None or carries no MATI; otherwise the point with
            values recomputed from its certificate, or ``verified='failed'`` and
            ``mati_s = 0`` when the certificate does not fit this model or does not hold.
        """
        ...


def _lmi(model: Model, solver: str) -> Backend:
    from mati_monitor.certify._lmi import LmiProgram
    return LmiProgram(model.loop, model.protocol, solver=solver)


def _sos(model: Model, solver: str) -> Backend:
    from mati_monitor.certify.sos import SosProgram
    return SosProgram(model.loop, model.protocol, solver=solver)


#: Model kind -> factory ``(model, solver) -> Backend``. The programs are imported on first
#: use, so that importing the engine (the node, replay) does not load cvxpy.
BACKENDS: dict[str, Callable[[Model, str], Backend]] = {'linear': _lmi, 'polynomial': _sos}


def backend_for(model: Model, solver: str | None = None) -> Backend:
    """Return the certification back end of a model.

    Parameters
    ----------
    model : Model
    solver : str, optional
        cvxpy solver name (default :data:`DEFAULT_SOLVER`); both back ends use it.

    Raises
    ------
    ConfigError
        If ``solver`` is not an installed cvxpy solver.
    ModelError
        If no back end certifies models of this kind.
    """
    factory = BACKENDS.get(model.kind)
    if factory is None:
        raise ModelError(f'{model.source}: no certification method for {model.kind!r} models')
    solver = DEFAULT_SOLVER if solver is None else str(solver)
    import cvxpy as cp
    installed = cp.installed_solvers()
    if solver.upper() not in installed:
        raise ConfigError(f'solver {solver!r} is not installed (installed cvxpy solvers: '
                          f'{", ".join(installed)})')
    return factory(model, solver)
