r"""Rigorous norm bounds for matrix exponentials over an interval of times.

The discrete certificate (:mod:`mati_monitor.certify.discrete`) checks a matrix condition at
grid points and must bound how far the condition can move between them. Everything it needs
reduces to two kinds of numbers, both computed here in floating point and inflated by
:data:`NORM_INFLATION` to cover the rounding of their own computation:

- :math:`\|X Z^k\|` for a fixed selector :math:`X` and the powers :math:`Z^k` (exact formulas
  times float norms);
- :math:`\sup_{t \in [0, T]} \|e^{Z t}\|`. With a table of :math:`c_j = \|e^{Z t_j}\|` on
  :math:`t_j = j\,\Delta` and the logarithmic norm
  :math:`\mu(Z) = \lambda_{\max}((Z + Z^\top)/2)` (so :math:`\|e^{Z s}\| \le e^{\mu s}`,
  Dahlquist), :math:`e^{Z t} = e^{Z t_j} e^{Z (t - t_j)}` gives
  :math:`\|e^{Z t}\| \le c_j\, e^{\max(\mu, 0)\Delta}` on :math:`[t_j, t_{j+1}]`: a bound
  that is tight to :math:`O(\Delta)` instead of the crude :math:`e^{\|Z\| T}`.

References
----------
.. [1] G. Dahlquist, "Stability and error bounds in the numerical integration of ordinary
   differential equations", 1958 (the logarithmic norm).
.. [2] C. Van Loan, "Computing integrals involving the matrix exponential", IEEE TAC 23(3),
   1978 (block exponentials for :math:`\varphi_1`).
"""

import contextlib
import ctypes
import math

import numpy as np
from scipy.linalg import expm

__all__ = ['NORM_INFLATION', 'ExpNormTable', 'phi1', 'norm_up', 'log_norm', 'single_blas_thread']

#: Relative inflation of every float norm and eigenvalue bound computed here. The float error
#: of a 2-norm (an SVD) or of scipy's expm on matrices of norm <= ~16 is a few hundred ulps
#: (~1e-13 relative) for the sizes met here (< 50); 1e-9 leaves four orders of safety.
NORM_INFLATION = 1e-9
#: Number of steps of the table of ||e^{Zt}||: the bound's excess factor is
#: e^{mu+ T / TABLE_STEPS}, below 1 % for mu+ T <= 5 (the scaled loops met here).
TABLE_STEPS = 512


def norm_up(mat: np.ndarray) -> float:
    """Return an upper bound of the spectral norm of ``mat`` (float norm, inflated)."""
    if mat.size == 0:
        return 0.0
    return float(np.linalg.norm(mat, 2)) * (1.0 + NORM_INFLATION)


def log_norm(mat: np.ndarray) -> float:
    r"""Return an upper bound of the logarithmic 2-norm :math:`\mu(Z)` of ``mat``."""
    mu = float(np.linalg.eigvalsh((mat + mat.T) / 2.0)[-1])
    return mu + NORM_INFLATION * max(1.0, norm_up(mat))


def phi1(mat: np.ndarray) -> np.ndarray:
    r"""Return :math:`\varphi_1(Z) = \sum_{k \ge 0} Z^k/(k+1)!` by a block exponential.

    :math:`\exp\begin{bmatrix} Z & I \\ 0 & 0 \end{bmatrix}` has :math:`\varphi_1(Z)` as its
    top-right block (Van Loan 1978), accurate also for small :math:`Z` where
    :math:`Z^{-1}(e^Z - I)` would cancel.
    """
    n = mat.shape[0]
    block = np.zeros((2 * n, 2 * n))
    block[:n, :n] = mat
    block[:n, n:] = np.eye(n)
    return expm(block)[:n, n:]


class ExpNormTable:
    r"""Upper bounds of :math:`\sup_{0 \le t \le T}\|e^{Z t}\|` for :math:`T \le T_{\max}`.

    Parameters
    ----------
    mat : numpy.ndarray
        The square matrix :math:`Z`.
    t_max : float
        The largest time that will be asked for (larger ones raise ValueError).
    steps : int
        Table size.
    """

    def __init__(self, mat: np.ndarray, t_max: float, steps: int = TABLE_STEPS) -> None:
        if not t_max > 0.0 or not math.isfinite(t_max):
            raise ValueError(f'ExpNormTable needs a finite t_max > 0, found {t_max!r}')
        self.t_max = float(t_max)
        self.step = self.t_max / steps
        mu_plus = max(log_norm(mat), 0.0)
        growth = math.exp(mu_plus * self.step) * (1.0 + NORM_INFLATION)
        one_step = expm(mat * self.step)
        norms = np.empty(steps + 1)
        power = np.eye(mat.shape[0])
        # e^{Z t_j} by repeated products drifts from expm(Z t_j) by rounding only; recompute
        # every 32 steps so that the drift stays at a few ulps (it is covered by the
        # inflation above).
        for j in range(steps + 1):
            if j % 32 == 0:
                power = expm(mat * (j * self.step))
            elif j:
                power = power @ one_step
            norms[j] = norm_up(power)
        # bound[j] covers [t_j, t_{j+1}]; the running maximum covers [0, t_{j+1}].
        cell = norms[:-1] * growth
        self._prefix = np.maximum.accumulate(np.maximum(cell, norms[1:]))

    def sup(self, t_end: float) -> float:
        r"""Return a bound of :math:`\sup_{0 \le t \le t_{end}}\|e^{Z t}\|`."""
        if t_end < 0.0 or t_end > self.t_max * (1.0 + 1e-12):
            raise ValueError(f'time {t_end!r} outside the table [0, {self.t_max!r}]')
        j = min(len(self._prefix) - 1, max(0, math.ceil(t_end / self.step) - 1))
        return float(self._prefix[j])


_THREAD_SYMBOLS = (('scipy_openblas_set_num_threads64_', 'scipy_openblas_get_num_threads64_'),
                   ('scipy_openblas_set_num_threads', 'scipy_openblas_get_num_threads'),
                   ('openblas_set_num_threads', 'openblas_get_num_threads'))


def _openblas_controls() -> list[tuple]:
    try:
        with open('/proc/self/maps', encoding='utf-8') as maps:
            paths = {line.split()[-1] for line in maps if 'openblas' in line.lower()}
    except OSError:
        return []
    out = []
    for path in sorted(paths):
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for set_name, get_name in _THREAD_SYMBOLS:
            if hasattr(lib, set_name) and hasattr(lib, get_name):
                out.append((getattr(lib, set_name), getattr(lib, get_name)))
                break
    return out


@contextlib.contextmanager
def single_blas_thread():
    """Run the block with OpenBLAS on one thread (best effort; restored afterwards).

    The certificate multiplies thousands of matrices of size < 50, where BLAS worker threads
    only cost: on the shared 2-core machine they made an 8x8 expm 400 times slower (18 ms
    instead of 0.04 ms). Only OpenBLAS libraries already loaded are touched; elsewhere this
    does nothing.
    """
    controls = _openblas_controls()
    saved = []
    for set_threads, get_threads in controls:
        saved.append((set_threads, int(get_threads())))
        set_threads(1)
    try:
        yield
    finally:
        for set_threads, count in saved:
            set_threads(count)
