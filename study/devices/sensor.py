"""Continuous glucose monitor with the UVA/Padova sensor noise model.

Noise model (Breton & Kovatchev 2008, as in simglucose): on a 15-min grid a Gaussian AR(1) process
``e_k = PACF (e_{k-1} + w_k)``, ``w_k ~ N(0, 1)``, ``PACF = 0.7``, is mapped through the Johnson SU
transform ``eps = xi + lambda sinh((e - gamma) / delta)`` (xi -5.47, lambda 15.9574, gamma -0.5444,
delta 1.6898, all mg/dl or dimensionless) and interpolated by a cubic spline to the sensor's
sampling times (every 5 min). The reading is ``Gs/Vg + eps`` clipped to [39, 600] mg/dl, held
between samples.

Choices: the AR process starts from its stationary law ``N(0, PACF^2 / (1 - PACF^2))`` rather than
simglucose's ``N(0, 1)``, so that the statistics do not drift over the first hour; one spline spans
the whole run instead of simglucose's 150-min chunks, so there are no seams. Draws come from
``numpy.random.default_rng(seed)``: the same seed gives the same noise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from study.common.errors import InputError, check_positive, check_range
from study.common.tables import data_file, read_csv_table
from study.devices.cubic_spline import not_a_knot_spline

NOISE_GRID_MIN = 15.0


@dataclass(frozen=True)
class SensorParams:
    """CGM parameters: Johnson SU (``xi``, ``lam``, ``gamma``, ``delta``), AR coefficient ``pacf``,
    sampling period ``sample_time_min`` (min) and reading limits ``lo``, ``hi`` (mg/dl)."""

    name: str = "GuardianRT"
    pacf: float = 0.7
    gamma: float = -0.5444
    lam: float = 15.9574
    delta: float = 1.6898
    xi: float = -5.47
    sample_time_min: int = 5
    lo: float = 39.0
    hi: float = 600.0

    def __post_init__(self) -> None:
        check_range("sensor.pacf", self.pacf, 0.0, 0.99)
        check_positive(self, "sensor", ("lam", "delta", "sample_time_min", "lo"))
        if not self.lo < self.hi:
            raise InputError("sensor.hi", f"{self.hi!r}: must be above lo = {self.lo!r}")

    def stationary_stats(self) -> tuple[float, float, float]:
        """Mean (mg/dl), SD (mg/dl) and lag-15-min autocorrelation of the stationary noise.

        With ``e ~ N(0, s^2)``, ``s^2 = PACF^2 / (1 - PACF^2)``, ``a = 1/delta``, ``b = -gamma/delta``:
        ``E[sinh(a e + b)] = sinh(b) exp(a^2 s^2 / 2)`` and, for two values with correlation rho,
        ``E[sinh(x) sinh(y)] = (cosh(2b) exp(a^2 s^2 (1 + rho)) - exp(a^2 s^2 (1 - rho))) / 2``.
        """
        s2 = self.pacf**2 / (1.0 - self.pacf**2)
        a2 = 1.0 / self.delta**2
        b = -self.gamma / self.delta
        m = math.sinh(b) * math.exp(a2 * s2 / 2.0)

        def cross(rho: float) -> float:
            return (math.cosh(2 * b) * math.exp(a2 * s2 * (1 + rho)) - math.exp(a2 * s2 * (1 - rho))) / 2

        var = cross(1.0) - m * m
        cov1 = cross(self.pacf) - m * m
        return self.xi + self.lam * m, self.lam * math.sqrt(var), cov1 / var


def load_sensor(name: str = "GuardianRT") -> SensorParams:
    """Load sensor parameters by name from ``data/sensor_params.csv`` (simglucose's table)."""
    rows = {r["Name"]: r for r in read_csv_table(data_file("sensor_params.csv"), required=("Name",)).rows}
    if name not in rows:
        raise InputError("sensor", f"unknown sensor {name!r}; valid: {', '.join(rows)}")
    r = rows[name]
    return SensorParams(
        name=name,
        pacf=float(r["PACF"]),
        gamma=float(r["gamma"]),
        lam=float(r["lambda"]),
        delta=float(r["delta"]),
        xi=float(r["xi"]),
        sample_time_min=int(float(r["sample_time"])),
        lo=float(r["min"]),
        hi=float(r["max"]),
    )


def noise_sequence(params: SensorParams, n_samples: int, seed: int) -> npt.NDArray[np.float64]:
    """Sensor noise (mg/dl) at the first ``n_samples`` sampling times ``0, Ts, 2 Ts, ...``."""
    rng = np.random.default_rng(seed)
    horizon = n_samples * params.sample_time_min
    n_grid = math.ceil(horizon / NOISE_GRID_MIN) + 2
    s = params.pacf / math.sqrt(1.0 - params.pacf**2)
    w = rng.standard_normal(n_grid)
    e = np.empty(n_grid)
    e[0] = s * w[0]
    for k in range(1, n_grid):
        e[k] = params.pacf * (e[k - 1] + w[k])
    eps = params.xi + params.lam * np.sinh((e - params.gamma) / params.delta)
    # simglucose's cubic spline (scipy's CubicSpline, not-a-knot), by study.devices.cubic_spline
    grid = np.arange(n_grid) * NOISE_GRID_MIN
    return not_a_knot_spline(grid, eps, np.arange(n_samples) * float(params.sample_time_min))


class CGM:
    """A CGM that samples every ``sample_time_min`` minutes and holds its last reading.

    Parameters
    ----------
    params : SensorParams
        Noise and device parameters.
    minutes : int
        Length of the run in minutes (the noise is drawn for all of it up front).
    seed : int or None
        Noise seed; ``None`` gives a noise-free sensor (still clipped to its range).
    """

    def __init__(self, params: SensorParams, minutes: int, seed: int | None) -> None:
        self.params = params
        n = minutes // params.sample_time_min + 1
        self._noise = np.zeros(n) if seed is None else noise_sequence(params, n, seed)
        self._last = float("nan")

    def is_sample_minute(self, minute: int) -> bool:
        """Whether the sensor takes a new reading at ``minute``."""
        return minute % self.params.sample_time_min == 0

    def read(self, minute: int, sensor_glucose: float) -> float:
        """Reading (mg/dl) at ``minute`` given the true subcutaneous glucose (mg/dl)."""
        if self.is_sample_minute(minute):
            value = sensor_glucose + self._noise[minute // self.params.sample_time_min]
            self._last = min(max(value, self.params.lo), self.params.hi)
        return self._last
