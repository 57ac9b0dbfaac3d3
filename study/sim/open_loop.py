"""Open-loop simulation: a patient, a meal and bolus schedule, a basal rate, k_IS(t) and a CGM.

:class:`OpenLoopRun` holds the run's plant, CGM and pump and advances them one minute at a time at a
basal rate given each minute; :func:`simulate_open_loop` steps it at one fixed rate, and the
gymnasium environment (:mod:`study.envs`) at the rate its agent chooses every control period.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from study.common.errors import InputError
from study.patient.patients import Patient, resolve_patient
from study.patient.plant import PlantConfig
from study.patient.sensitivity import load_profile
from study.sim.rig import PumpSpec, SensorSpec, build_rig, check_devices
from study.sim.scenario import Bolus, Meal, intake_per_minute, validate_events


@dataclass(frozen=True)
class OpenLoopConfig:
    """An open-loop run.

    Parameters
    ----------
    patient : str or Patient
        A name of the patient table (``adult#001``...) or a :class:`~study.patient.patients.Patient`.
    days : float
        Length of the run (days, may be fractional, in (0, 365]).
    meals : tuple of Meal
        The meals (start in minutes since 00:00 of day 1, within the run); without a controller
        their announcements play no part.
    boluses : tuple of Bolus
        Insulin boluses (U, at minutes since 00:00 of day 1, within the run).
    basal_u_per_min : float or None
        Basal rate (U/min); None means the patient's own basal (``u2ss * BW / 6000``).
    sensitivity : str
        A k_IS profile name (``study profiles``) or a CSV file with columns ``hour,k_is``.
    cgm_seed : int or None
        Seed of the CGM noise; None means a noise-free sensor.
    sensor : str, SensorParams or callable
        A sensor of ``data/sensor_params.csv`` (``Dexcom``, ``GuardianRT``, ``Navigator``), a
        parameter row, or a user's ``factory(minutes, seed)`` (:mod:`study.sim.rig`).
    pump : str, PumpLimits or InsulinPump
        A pump of ``data/pumps.csv`` (``Insulet``, ``Cozmo``), its limits, or a user's pump
        object (:mod:`study.sim.rig`).
    plant : PlantConfig
        The plant's integration settings.
    """

    patient: str | Patient = "adult#001"
    days: float = 1.0
    meals: tuple[Meal, ...] = ()
    boluses: tuple[Bolus, ...] = ()
    basal_u_per_min: float | None = None
    sensitivity: str = "constant"
    cgm_seed: int | None = None
    sensor: SensorSpec = "GuardianRT"
    pump: PumpSpec = "Insulet"
    plant: PlantConfig = field(default_factory=PlantConfig)

    def __post_init__(self) -> None:
        check_devices(self.sensor, self.pump)

    @property
    def minutes(self) -> int:
        """Length of the run in minutes."""
        return round(self.days * 1440)


class OpenLoopRun:
    """The plant, CGM and pump of one open-loop run, advanced one minute at a time.

    Each :meth:`step` records the minute's blood glucose and CGM reading (before the plant moves),
    delivers the requested basal rate plus the schedule's bolus through the pump, and steps the
    plant over the minute with the schedule's carbohydrate and k_IS.

    Parameters
    ----------
    cfg : OpenLoopConfig
        The run; its ``basal_u_per_min`` is the rate :func:`simulate_open_loop` holds
        (:attr:`basal_u_per_min`).

    Raises
    ------
    InputError
        Days outside (0, 365], an unknown patient, sensitivity profile, sensor or pump, events
        outside the run, or a basal rate that is not a finite number >= 0 U/min.
    """

    def __init__(self, cfg: OpenLoopConfig) -> None:
        if not (np.isfinite(cfg.days) and 0 < cfg.days <= 365):
            raise InputError("days", f"{cfg.days}: must be in (0, 365]")
        params = resolve_patient(cfg.patient)  # the run's one look-up of a name
        self.minutes = cfg.minutes
        validate_events(cfg.meals, cfg.boluses, self.minutes)
        basal = params.basal_u_per_min if cfg.basal_u_per_min is None else cfg.basal_u_per_min
        if not (np.isfinite(basal) and basal >= 0):
            raise InputError("basal", f"{basal}: must be a finite rate >= 0 U/min")
        #: the configured basal rate, U/min
        self.basal_u_per_min = basal
        self._k_is = load_profile(cfg.sensitivity).at_minutes(np.arange(self.minutes)).tolist()
        self._cho = intake_per_minute(cfg.meals, self.minutes).tolist()
        self._bolus_u = [0.0] * self.minutes
        for b in cfg.boluses:
            self._bolus_u[b.minute] += b.units
        rig = build_rig(params, self.minutes, cfg.cgm_seed, sensor=cfg.sensor, pump=cfg.pump, plant=cfg.plant)
        self.plant, self.cgm, self.pump = rig.plant, rig.cgm, rig.pump
        self._bg = np.empty(self.minutes)
        self._reading = np.empty(self.minutes)
        self._insulin = np.empty(self.minutes)
        #: the next minute to simulate (minutes since the start)
        self.minute = 0

    def observe(self) -> tuple[float, float]:
        """Blood glucose and CGM reading (mg/dl) now, at :attr:`minute`; the plant does not move."""
        return self.plant.bg, self.cgm.read(self.minute, self.plant.sensor_glucose)

    def step(self, basal_u_per_min: float) -> float:
        """Record this minute, deliver ``basal_u_per_min`` (U/min, clipped by the pump) plus the
        schedule's bolus, advance the plant one minute; returns the insulin delivered (U/min).

        Parameters
        ----------
        basal_u_per_min : float
            The basal rate asked of the pump for this minute (U/min).

        Returns
        -------
        float
            The insulin delivered over the minute, basal and bolus (U/min).

        Raises
        ------
        RuntimeError
            The run has already reached its last minute.
        """
        t = self.minute
        if t >= self.minutes:
            raise RuntimeError(f"the run ended at minute {self.minutes}")
        self._bg[t], self._reading[t] = self.observe()
        insulin = self._insulin[t] = self.pump.deliver(basal_u_per_min, self._bolus_u[t])
        self.plant.step(self._cho[t], insulin, self._k_is[t])
        self.minute = t + 1
        return insulin

    def frame(self) -> pd.DataFrame:
        """The minutes simulated so far, one row each.

        Columns: ``time_min``, ``bg_mg_dl`` and ``cgm_mg_dl`` (the last sensor reading),
        ``insulin_u_per_min`` (delivered over the minute), ``cho_g_per_min`` (eaten), ``k_is``.
        """
        n = self.minute
        return pd.DataFrame(
            {"time_min": np.arange(n), "bg_mg_dl": self._bg[:n], "cgm_mg_dl": self._reading[:n],
             "insulin_u_per_min": self._insulin[:n], "cho_g_per_min": self._cho[:n], "k_is": self._k_is[:n]}
        )  # fmt: skip


def simulate_open_loop(cfg: OpenLoopConfig) -> pd.DataFrame:
    """Run the patient open loop at the configured basal and return one row per minute.

    Parameters
    ----------
    cfg : OpenLoopConfig
        The run: patient, days, meals, boluses, basal rate, k_IS profile, devices.

    Returns
    -------
    pandas.DataFrame
        Columns: ``time_min``, ``bg_mg_dl`` and ``cgm_mg_dl`` (the last sensor reading),
        ``insulin_u_per_min`` (delivered over the minute), ``cho_g_per_min`` (eaten), ``k_is``.

    Raises
    ------
    InputError
        Days out of range, events outside the run, a negative or non-finite basal rate, or an
        unknown patient, profile or device.
    """
    run = OpenLoopRun(cfg)
    for _ in range(run.minutes):
        run.step(run.basal_u_per_min)
    return run.frame()
