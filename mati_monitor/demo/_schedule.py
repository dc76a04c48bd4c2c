"""The demo's loop without ROS: the network's seeded schedule, the protocol and the plant.

Shared by the demo's ROS nodes (:mod:`mati_monitor.demo.nodes`), its supervisor and its
analysis; pure numpy, no rclpy, so that it can be tested without a process.
"""

from dataclasses import dataclass

import numpy as np

from mati_monitor.errors import ConfigError, ModelError
from mati_monitor.units import NS_PER_S

__all__ = ['ScheduleSettings', 'TransmissionSchedule', 'rk4_step', 'choose_node',
           'static_feedback', 'DEFAULT_DURATION_S', 'WARMUP_S', 'QUIET_S', 'BAND_NS']

DEFAULT_DURATION_S = 20.0
#: No excursions in the first and the last seconds of the run (see
#: :mod:`mati_monitor.demo._analysis`: why the comparison is exact).
WARMUP_S = 1.0
QUIET_S = 1.5
#: No drawn interval is within this of the MATI: the verdict of every interval is clear-cut.
BAND_NS = 2_000_000


@dataclass(frozen=True)
class ScheduleSettings:
    """The network's interval distribution (integer nanoseconds).

    Attributes
    ----------
    mati_ns : int
        The certified MATI the intervals are drawn around.
    seed : int
        Seed of the generator: equal settings give equal schedules.
    warmup_ns, excursion_end_ns : int
        Excursions only for intervals that start at or after ``warmup_ns`` and end by
        ``excursion_end_ns`` (offsets from the first transmission).
    safe_ratio, excursion_ratio : (float, float)
        Uniform ranges of an interval, as multiples of the MATI.
    excursion_probability : float
        Probability that an interval is drawn from the excursion range.
    band_ns : int
        No interval is within this of the MATI.

    Raises
    ------
    ConfigError
        If a range reaches into the band around the MATI, or a value is out of range.
    """

    mati_ns: int
    seed: int = 1
    warmup_ns: int = round(WARMUP_S * NS_PER_S)
    excursion_end_ns: int = round((DEFAULT_DURATION_S - QUIET_S) * NS_PER_S)
    safe_ratio: tuple[float, float] = (0.3, 0.9)
    excursion_ratio: tuple[float, float] = (1.1, 1.5)
    excursion_probability: float = 0.08
    band_ns: int = BAND_NS

    def __post_init__(self) -> None:
        if self.mati_ns <= 0:
            raise ConfigError(f'schedule mati_ns must be > 0, found {self.mati_ns}')
        low, high = self.safe_ratio
        if not 0.0 < low <= high or high * self.mati_ns >= self.mati_ns - self.band_ns:
            raise ConfigError(f'schedule safe_ratio {self.safe_ratio} must lie in (0, 1) and '
                              f'end {self.band_ns} ns below the MATI')
        low, high = self.excursion_ratio
        if not low <= high or low * self.mati_ns <= self.mati_ns + self.band_ns:
            raise ConfigError(f'schedule excursion_ratio {self.excursion_ratio} must start '
                              f'{self.band_ns} ns above the MATI')
        if not 0.0 <= self.excursion_probability <= 1.0:
            raise ConfigError('schedule excursion_probability must be in [0, 1], found '
                              f'{self.excursion_probability}')

    def phase(self, offset_ns: int) -> str:
        """``'warmup'``, ``'main'`` (excursions allowed) or ``'tail'`` at this offset."""
        if offset_ns < self.warmup_ns:
            return 'warmup'
        return 'main' if offset_ns < self.excursion_end_ns else 'tail'

class TransmissionSchedule:
    """Seeded transmission intervals: mostly safe, sometimes longer than the MATI.

    Every call of :meth:`next_interval_ns` draws the same random numbers whether or not an
    excursion is allowed at that time, so the schedule depends on the settings only.
    """

    def __init__(self, settings: ScheduleSettings) -> None:
        self.settings = settings
        self._rng = np.random.default_rng(settings.seed)
        self._elapsed_ns = 0

    def next_interval_ns(self) -> int:
        """The interval from the current transmission to the next one."""
        s = self.settings
        excursion = self._rng.random() < s.excursion_probability
        safe_ns = round(self._rng.uniform(*s.safe_ratio) * s.mati_ns)
        long_ns = round(self._rng.uniform(*s.excursion_ratio) * s.mati_ns)
        start = self._elapsed_ns
        interval = safe_ns
        if excursion and start >= s.warmup_ns and start + long_ns <= s.excursion_end_ns:
            interval = long_ns
        self._elapsed_ns += interval
        return interval

    def intervals(self, count: int) -> list[int]:
        """The next ``count`` intervals."""
        return [self.next_interval_ns() for _ in range(count)]


def rk4_step(A: np.ndarray, Bu: np.ndarray, x: np.ndarray, dt: float) -> np.ndarray:
    """One classical Runge-Kutta step of ``x' = A x + Bu`` with ``Bu`` held (zero-order hold)."""
    k1 = A @ x + Bu
    k2 = A @ (x + 0.5 * dt * k1) + Bu
    k3 = A @ (x + 0.5 * dt * k2) + Bu
    k4 = A @ (x + dt * k3) + Bu
    return x + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def choose_node(protocol: str, errors: list[float], count: int) -> int:
    """The node that gets the next slot.

    Parameters
    ----------
    protocol : {'TOD', 'RR'}
        Try-once-discard (the largest error ``|y_i - y_hat_i|``, ties to the lower index) or
        round robin (in turn, starting with node 0).
    errors : list of float
        The current error norm of each node.
    count : int
        How many transmissions came before this one.
    """
    if protocol == 'RR':
        return count % len(errors)
    return max(range(len(errors)), key=lambda i: (errors[i], -i))


def static_feedback(model) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                                 list[list[int]]]:
    """(A_P, B_P, C_P, D_C, nodes) of a static-output-feedback model with networked outputs."""
    plant = model.plant
    if plant is None or model.networked != 'outputs' or plant['Ac'].size:
        raise ModelError(f'{model.source}: the demo needs a plant with a static controller '
                         '(controller: D only) and networked outputs')
    nodes = [list(node) for node in model.nodes]
    if any(len(node) > 3 for node in nodes) or plant['Bp'].shape[1] > 3:
        raise ModelError(f'{model.source}: the demo carries at most 3 values per node and '
                         'per input')
    return plant['Ap'], plant['Bp'], plant['Cp'], plant['Dc'], nodes
