"""Meal and bolus schedules, and the per-minute carbohydrate intake they imply.

Times are minutes since 00:00 of day 1. A meal of ``G`` grams starting at minute ``t`` is eaten at
5 g/min (simglucose's ``EAT_RATE``): 5 g in each minute from ``t`` until less than 5 g are left,
then the remainder. Meals that overlap queue up exactly as in simglucose's ``_announce_meal``.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from study.errors import InputError
from study.plant import EAT_RATE_G_PER_MIN


@dataclass(frozen=True)
class Meal:
    """A meal: start ``minute``, carbohydrate ``grams``, and whether it is announced."""

    minute: int
    grams: float
    announced: bool = True


@dataclass(frozen=True)
class Bolus:
    """An insulin bolus of ``units`` U delivered within ``minute`` (i.e. ``units`` U/min for 1 min)."""

    minute: int
    units: float


def validate_events(meals: Sequence[Meal], boluses: Sequence[Bolus], minutes: int) -> None:
    """Raise :class:`InputError` for meals or boluses outside ``[0, minutes)`` or negative amounts."""
    for m in meals:
        if not (0 <= m.minute < minutes):
            raise InputError("meal", f"time {m.minute} min is outside the run [0, {minutes})")
        if not (np.isfinite(m.grams) and 0.0 < m.grams <= 500.0):
            raise InputError("meal", f"{m.grams} g at minute {m.minute}: grams must be in (0, 500]")
    for b in boluses:
        if not (0 <= b.minute < minutes):
            raise InputError("bolus", f"time {b.minute} min is outside the run [0, {minutes})")
        if not (np.isfinite(b.units) and 0.0 < b.units <= 50.0):
            raise InputError("bolus", f"{b.units} U at minute {b.minute}: units must be in (0, 50]")


def intake_per_minute(meals: Iterable[Meal], minutes: int) -> npt.NDArray[np.float64]:
    """Carbohydrate eaten in each minute, g/min, with simglucose's 5 g/min queue."""
    planned = np.zeros(minutes)
    for m in meals:
        planned[m.minute] += m.grams
    out = np.zeros(minutes)
    queue = 0.0
    for t in range(minutes):
        queue += planned[t]
        if queue > 0.0:
            eat = min(EAT_RATE_G_PER_MIN, queue)
            out[t] = eat
            queue = max(0.0, queue - eat)
    return out
