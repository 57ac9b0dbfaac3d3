"""Open-loop simulation: a patient, a meal and bolus schedule, a basal rate, k_IS(t) and a CGM."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from study.common.errors import InputError
from study.devices.pump import Pump, load_pump
from study.devices.sensor import CGM, load_sensor
from study.patient.patients import load_patient
from study.patient.plant import Plant, PlantConfig
from study.patient.sensitivity import load_profile
from study.sim.scenario import Bolus, Meal, intake_per_minute, validate_events


@dataclass(frozen=True)
class OpenLoopConfig:
    """An open-loop run.

    Parameters
    ----------
    patient : str
        A name of the patient table (``adult#001``...).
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
    sensor : str
        A sensor of ``data/sensor_params.csv`` (``Dexcom``, ``GuardianRT``, ``Navigator``).
    pump : str
        A pump of ``data/pumps.csv`` (``Insulet``, ``Cozmo``).
    plant : PlantConfig
        The plant's integration settings.
    """

    patient: str = "adult#001"
    days: float = 1.0
    meals: tuple[Meal, ...] = ()
    boluses: tuple[Bolus, ...] = ()
    basal_u_per_min: float | None = None
    sensitivity: str = "constant"
    cgm_seed: int | None = None
    sensor: str = "GuardianRT"
    pump: str = "Insulet"
    plant: PlantConfig = field(default_factory=PlantConfig)

    @property
    def minutes(self) -> int:
        """Length of the run in minutes."""
        return round(self.days * 1440)


def simulate_open_loop(cfg: OpenLoopConfig) -> pd.DataFrame:
    """Run the patient open loop and return one row per minute.

    Parameters
    ----------
    cfg : OpenLoopConfig
        The run: patient, days, meals, boluses, basal rate, k_IS profile, devices.

    Returns
    -------
    pandas.DataFrame
        Columns: ``minute``, ``bg`` and ``cgm`` (mg/dl; cgm is the last sensor reading),
        ``insulin`` (U/min delivered over the minute), ``cho`` (g/min eaten), ``k_is`` (1).

    Raises
    ------
    InputError
        Days out of range, events outside the run, a negative or non-finite basal rate, or an
        unknown patient, profile or device.
    """
    if not (np.isfinite(cfg.days) and 0 < cfg.days <= 365):
        raise InputError("days", f"{cfg.days}: must be in (0, 365]")
    params = load_patient(cfg.patient)
    minutes = cfg.minutes
    validate_events(cfg.meals, cfg.boluses, minutes)
    basal = params.basal_u_per_min if cfg.basal_u_per_min is None else cfg.basal_u_per_min
    if not (np.isfinite(basal) and basal >= 0):
        raise InputError("basal", f"{basal}: must be a finite rate >= 0 U/min")
    k_is = load_profile(cfg.sensitivity).at_minutes(np.arange(minutes)).tolist()
    cho = intake_per_minute(cfg.meals, minutes).tolist()
    bolus = [0.0] * minutes
    for b in cfg.boluses:
        bolus[b.minute] += b.units
    plant = Plant(params, cfg.plant)
    cgm = CGM(load_sensor(cfg.sensor), minutes, cfg.cgm_seed)
    pump = Pump(load_pump(cfg.pump))
    bg = np.empty(minutes)
    reading = np.empty(minutes)
    insulin = np.empty(minutes)
    for t in range(minutes):
        bg[t] = plant.bg
        reading[t] = cgm.read(t, plant.sensor_glucose)
        insulin[t] = pump.deliver(basal, bolus[t])
        plant.step(cho[t], insulin[t], k_is[t])
    return pd.DataFrame(
        {"minute": np.arange(minutes), "bg": bg, "cgm": reading, "insulin": insulin, "cho": cho, "k_is": k_is}
    )
