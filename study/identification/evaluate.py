"""Figures of merit of a controller model against the plant.

* NRMSE fit ``100 (1 - ||y - y_hat|| / ||y - mean(y)||)`` (%) and RMSE (mg/dl) of the simulated BG
  at the 5-min ticks (100 % is a perfect fit, 0 % no better than the mean, negative worse);
* single-event responses from the basal state with nothing else happening: the peak rise after a
  meal without bolus and the deepest drop after a bolus without food (mg/dl, over 12 h);
* residuals ``y_hat - y`` binned by the size of the last meal (within 4 h), the plant's glucose
  level and the time since the last bolus: where a linear model runs out, the bias shows which
  behaviour of the plant it cannot represent.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from study.identification.experiment import TICK_MIN, Experiment, run_plant
from study.identification.fit import LunzeModel, TickInputs, simulate
from study.patient.patients import Patient

Array = npt.NDArray[np.float64]

#: Length of the single-event response tests, min.
RESPONSE_MIN = 12 * 60


def nrmse_fit(y_hat: Array, y: Array) -> float:
    """NRMSE fit in percent."""
    return float(100.0 * (1.0 - np.linalg.norm(y_hat - y) / np.linalg.norm(y - np.mean(y))))


def rmse(y_hat: Array, y: Array) -> float:
    """Root-mean-square error, mg/dl."""
    return float(np.sqrt(np.mean((y_hat - y) ** 2)))


@dataclass(frozen=True)
class Response:
    """Extreme deviation from basal (mg/dl) and when it happens (min)."""

    value: float
    minute: float


def _extreme(dev: Array, step_min: float, peak: bool) -> Response:
    k = int(np.argmax(dev) if peak else np.argmin(dev))
    return Response(float(dev[k]), k * step_min)


def _single(meal_g: float, bolus_u: float, minutes: int) -> TickInputs:
    n = minutes // TICK_MIN
    meal = np.zeros(n)
    bolus = np.zeros(n)
    meal[0], bolus[0] = meal_g, bolus_u
    return TickInputs(np.zeros(n), meal, bolus, np.zeros(n), 0.0)


def model_response(model: LunzeModel, meal_g: float, bolus_u: float) -> Response:
    """Peak rise (meal) or deepest drop (bolus) of the model from basal."""
    y = simulate(model, _single(meal_g, bolus_u, RESPONSE_MIN))
    return _extreme(y, TICK_MIN, peak=meal_g > 0)


def plant_response(patient: Patient, meal_g: float, bolus_u: float) -> Response:
    """The same on the plant (noise-free BG, every minute)."""
    p = patient
    meals = [(0, meal_g)] if meal_g > 0 else []
    boluses = [(0, bolus_u)] if bolus_u > 0 else []
    exp = run_plant(patient, meals, boluses, np.full(RESPONSE_MIN, p.basal_u_per_min))
    return _extreme(exp.bg - p.Gb, 1.0, peak=meal_g > 0)


MEAL_BINS = (
    (0.0, 1.0, "no meal within 4 h"),
    (1.0, 55.0, "< 55 g"),
    (55.0, 80.0, "55-80 g"),
    (80.0, 1e9, ">= 80 g"),
)
GLUCOSE_BINS = (
    (0.0, 70.0, "< 70"),
    (70.0, 140.0, "70-140"),
    (140.0, 180.0, "140-180"),
    (180.0, 250.0, "180-250"),
    (250.0, 1e9, ">= 250"),
)
BOLUS_BINS = (
    (0.0, 60.0, "0-1 h"),
    (60.0, 120.0, "1-2 h"),
    (120.0, 240.0, "2-4 h"),
    (240.0, 480.0, "4-8 h"),
    (480.0, 1e12, ">= 8 h or none"),
)


def _last_event(ticks: int, events: tuple[tuple[int, float], ...]) -> tuple[Array, Array]:
    """Minutes since the last event and its size, at each tick (inf and 0 before the first)."""
    since = np.full(ticks, np.inf)
    size = np.zeros(ticks)
    for minute, amount in sorted(events):
        k0 = -(-minute // TICK_MIN)
        t = np.arange(k0, ticks) * TICK_MIN
        since[k0:] = t - minute
        size[k0:] = amount
    return since, size


def residual_table(exp: Experiment, y_hat: Array) -> list[dict[str, object]]:
    """Bias (mean of ``y_hat - y``), RMSE and count per bin of the three groupings."""
    y = exp.bg[: len(y_hat) * TICK_MIN : TICK_MIN]
    res = y_hat - y
    meal_since, meal_size = _last_event(len(y), exp.meals)
    bolus_since, _ = _last_event(len(y), exp.boluses)
    meal_key = np.where(meal_since <= 240.0, meal_size, 0.0)
    rows: list[dict[str, object]] = []
    for group, key, bins in (
        ("last meal", meal_key, MEAL_BINS),
        ("glucose mg/dl", y, GLUCOSE_BINS),
        ("since bolus", bolus_since, BOLUS_BINS),
    ):
        for lo, hi, label in bins:
            sel = (key >= lo) & (key < hi)
            n = int(sel.sum())
            rows.append(
                {
                    "group": group,
                    "bin": label,
                    "n": n,
                    "bias": float(res[sel].mean()) if n else float("nan"),
                    "rmse": float(np.sqrt(np.mean(res[sel] ** 2))) if n else float("nan"),
                }
            )
    return rows
