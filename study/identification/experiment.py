"""Open-loop identification experiments on a virtual patient, and the fixed operating-range test.

An experiment is a seeded schedule on the controller's 5-min grid (so that every event falls on a
model tick, where the controller model applies meals and boluses as impulses):

* three meals a day (breakfast 06:00-09:00, lunch 11:30-14:00, dinner 17:30-20:30) of 30-100 g,
  the paper scenario's range;
* a bolus with most meals (probability ``bolus_prob``): ``factor * grams / CR`` U with ``factor``
  uniform in 0.6-1.2 and an offset of -15..+30 min from the meal's start, the timing and dosing
  errors of real therapy, so that the meal and insulin routes are not collinear;
* a night correction bolus without food (01:00-04:00) sized to drop glucose by 20-50 mg/dl on the
  plant's measured correction factor (``study.patient.gain.bolus_drop_per_unit``);
* basal changes of 0-2x the patient's basal, held 30-180 min, and one long basal step a day
  (0.5-1.5x held 4-8 h) that excites the slow modes behind the steady-state gain.

The plant is the Dalla Man model at ``k_IS = 1`` from its basal steady state; blood glucose is
noise-free unless a CGM seed is given (then the CGM reading, which adds the sensor's lag and noise).

The fixed test is the ``paper`` scenario (Table III) for 7 days with the patient's basal and a
``grams / CR`` bolus at each meal's start, run by ``study.sim.open_loop``: a test anyone can repeat
and that no choice here is tuned on.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from study.common.errors import InputError
from study.patient.gain import bolus_drop_per_unit
from study.patient.patients import Patient
from study.sim.open_loop import OpenLoopConfig, simulate_open_loop
from study.sim.rig import build_rig
from study.sim.scenario import Bolus, intake_per_minute
from study.sim.scenarios import get_scenario

Array = npt.NDArray[np.float64]

#: Model tick (min): the controller model's sample time.
TICK_MIN = 5


@dataclass(frozen=True)
class DesignConfig:
    """Settings of a designed experiment (see module docstring); ``seed`` draws every event."""

    days: int = 6
    seed: int = 1
    meal_g: tuple[float, float] = (30.0, 100.0)
    bolus_prob: float = 0.85
    bolus_factor: tuple[float, float] = (0.6, 1.2)
    bolus_offset_min: tuple[int, int] = (-15, 30)
    correction_drop_mg_dl: tuple[float, float] = (20.0, 50.0)
    basal_changes_per_day: int = 2
    basal_factor: tuple[float, float] = (0.0, 2.0)
    basal_hold_min: tuple[int, int] = (30, 180)
    long_step_factor: tuple[float, float] = (0.5, 1.5)
    long_step_hold_min: tuple[int, int] = (240, 480)

    def __post_init__(self) -> None:
        if not (1 <= self.days <= 60):
            raise InputError("days", f"{self.days}: must be an integer in [1, 60]")
        if not (0 <= self.seed < 2**32):
            raise InputError("seed", f"{self.seed}: must be an integer in [0, 2**32)")
        if not (0.0 <= self.bolus_prob <= 1.0):
            raise InputError("bolus_prob", f"{self.bolus_prob}: must be in [0, 1]")
        for name in ("meal_g", "bolus_factor", "correction_drop_mg_dl", "basal_factor", "long_step_factor"):
            lo, hi = getattr(self, name)
            if not (0.0 <= lo <= hi):
                raise InputError(name, f"{(lo, hi)}: must be 0 <= low <= high")


@dataclass(frozen=True, kw_only=True)
class Experiment:
    """Inputs and the plant's answer, one entry per minute.

    ``cho`` (g/min eaten), ``basal`` (U/min delivered besides boluses), ``meals`` and ``boluses``
    as ``(minute, grams)`` and ``(minute, units)`` tuples, ``bg`` (mg/dl; the CGM reading if the
    experiment was run with sensor noise), ``basal_ref`` the patient's basal (U/min), ``gb`` its
    basal glucose (mg/dl); ``patient`` the patient's name (a label).
    """

    patient: str
    cho: Array
    basal: Array
    meals: tuple[tuple[int, float], ...]
    boluses: tuple[tuple[int, float], ...]
    bg: Array
    basal_ref: float
    gb: float

    @property
    def minutes(self) -> int:
        """Length in minutes."""
        return len(self.bg)


def _grid(rng: np.random.Generator, lo_min: float, hi_min: float) -> int:
    """A minute on the 5-min grid, uniform in [lo, hi]."""
    return TICK_MIN * int(rng.integers(int(lo_min) // TICK_MIN, int(hi_min) // TICK_MIN + 1))


def _hold(basal: Array, start: int, hold: int, rate: float) -> None:
    basal[start : min(start + hold, len(basal))] = rate


def design(
    patient: Patient, cfg: DesignConfig
) -> tuple[list[tuple[int, float]], list[tuple[int, float]], Array]:
    """Draw the schedule: meals, boluses (both on the 5-min grid) and the per-minute basal (U/min)."""
    p = patient
    rng = np.random.default_rng(cfg.seed)
    minutes = cfg.days * 1440
    basal = np.full(minutes, p.basal_u_per_min)
    meals: list[tuple[int, float]] = []
    boluses: list[tuple[int, float]] = []
    drop = bolus_drop_per_unit(patient)
    for day in range(cfg.days):
        t0 = day * 1440
        for lo, hi in ((360, 540), (690, 840), (1050, 1230)):
            minute = t0 + _grid(rng, lo, hi)
            grams = float(np.round(rng.uniform(*cfg.meal_g)))
            meals.append((minute, grams))
            if rng.uniform() < cfg.bolus_prob:
                units = rng.uniform(*cfg.bolus_factor) * grams / p.CR
                at = minute + _grid(rng, cfg.bolus_offset_min[0] + 15, cfg.bolus_offset_min[1] + 15) - 15
                boluses.append((max(at, 0), round(float(units), 2)))
        boluses.append(
            (t0 + _grid(rng, 60, 240), round(float(rng.uniform(*cfg.correction_drop_mg_dl) / drop), 2))
        )
        for _ in range(cfg.basal_changes_per_day):
            start = t0 + _grid(rng, 0, 1380)
            _hold(
                basal,
                start,
                _grid(rng, *cfg.basal_hold_min),
                rng.uniform(*cfg.basal_factor) * p.basal_u_per_min,
            )
        start = t0 + _grid(rng, 0, 1000)
        _hold(
            basal,
            start,
            _grid(rng, *cfg.long_step_hold_min),
            rng.uniform(*cfg.long_step_factor) * p.basal_u_per_min,
        )
    boluses = [(m, u) for m, u in boluses if u > 0.0]
    return meals, boluses, basal


def run_plant(
    patient: Patient,
    meals: list[tuple[int, float]],
    boluses: list[tuple[int, float]],
    basal: Array,
    *,
    cgm_seed: int | None = None,
) -> Experiment:
    """Run the plant open loop (k_IS = 1, the Insulet pump's limits, the GuardianRT sensor's noise
    if ``cgm_seed`` is given) on a schedule, on the rig of :func:`study.sim.rig.build_rig`."""
    p = patient
    minutes = len(basal)
    from study.sim.scenario import Meal

    cho = intake_per_minute([Meal(m, g) for m, g in meals], minutes)
    bolus = np.zeros(minutes)
    for m, u in boluses:
        bolus[m] += u
    rig = build_rig(p, minutes, cgm_seed, sensor="GuardianRT", pump="Insulet")
    plant, pump, cgm = rig.plant, rig.pump, rig.cgm
    bg = np.empty(minutes)
    delivered = np.empty(minutes)
    for t in range(minutes):
        bg[t] = plant.bg if cgm_seed is None else cgm.read(t, plant.sensor_glucose)
        rate = pump.deliver(float(basal[t]), float(bolus[t]))
        delivered[t] = rate - bolus[t]
        plant.step(float(cho[t]), rate, 1.0)
    return Experiment(
        patient=p.name, cho=cho, basal=delivered, meals=tuple(meals), boluses=tuple(boluses), bg=bg,
        basal_ref=p.basal_u_per_min, gb=p.Gb,
    )  # fmt: skip


def designed_experiment(patient: Patient, cfg: DesignConfig, cgm_seed: int | None = None) -> Experiment:
    """Design an experiment with ``cfg`` and run it on the plant."""
    meals, boluses, basal = design(patient, cfg)
    return run_plant(patient, meals, boluses, basal, cgm_seed=cgm_seed)


def fixed_test(patient: Patient, days: int = 7) -> Experiment:
    """The fixed operating-range test: the ``paper`` scenario open loop (see module docstring)."""
    p = patient
    meals = get_scenario("paper").events(days).meals
    boluses = tuple(Bolus(m.minute, round(m.grams / p.CR, 2)) for m in meals)
    frame = simulate_open_loop(OpenLoopConfig(patient=patient, days=days, meals=meals, boluses=boluses))
    insulin = frame["insulin_u_per_min"].to_numpy(dtype=float)
    bolus = np.zeros(len(insulin))
    for b in boluses:
        bolus[b.minute] += b.units
    return Experiment(
        patient=p.name,
        cho=frame["cho_g_per_min"].to_numpy(dtype=float),
        basal=insulin - bolus,
        meals=tuple((m.minute, m.grams) for m in meals),
        boluses=tuple((b.minute, b.units) for b in boluses),
        bg=frame["bg_mg_dl"].to_numpy(dtype=float),
        basal_ref=p.basal_u_per_min,
        gb=p.Gb,
    )
