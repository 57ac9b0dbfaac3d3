"""Meal and bolus schedules, and the per-minute carbohydrate intake they imply.

Times are minutes since 00:00 of day 1. A meal of ``G`` grams starting at minute ``t`` is eaten at
5 g/min (simglucose's ``EAT_RATE``): 5 g in each minute from ``t`` until less than 5 g are left,
then the remainder. Meals that overlap queue up exactly as in simglucose's ``_announce_meal``.
The named, seeded scenarios that generate these events are in :mod:`study.sim.scenarios`.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from study.common.errors import InputError
from study.common.tables import data_file, read_csv_table
from study.patient.plant import EAT_RATE_G_PER_MIN


@dataclass(frozen=True)
class Meal:
    """A meal: start ``minute`` (min since 00:00 of day 1), carbohydrate ``grams`` (g), whether it
    is ``announced``, the grams the announcement says (``announced_grams``; None means ``grams``),
    whether it is ``eaten``, and how many minutes after the start the announcement (and with it the
    meal bolus) is made (``announce_delay_min``, >= 0; 0 is at the start)."""

    minute: int
    grams: float
    announced: bool = True
    announced_grams: float | None = None
    eaten: bool = True
    announce_delay_min: int = 0

    @property
    def announced_minute(self) -> int:
        """Minute of the announcement, since 00:00 of day 1."""
        return self.minute + self.announce_delay_min

    @property
    def told_grams(self) -> float:
        """Carbohydrate the controller is told of (0 if not announced)."""
        if not self.announced:
            return 0.0
        return self.grams if self.announced_grams is None else self.announced_grams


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
        if isinstance(m.announce_delay_min, bool) or not (
            isinstance(m.announce_delay_min, int) and m.announce_delay_min >= 0
        ):
            raise InputError(
                "meal", f"announcement delay {m.announce_delay_min!r}: a whole number of min >= 0"
            )
    for b in boluses:
        if not (0 <= b.minute < minutes):
            raise InputError("bolus", f"time {b.minute} min is outside the run [0, {minutes})")
        if not (np.isfinite(b.units) and 0.0 < b.units <= 50.0):
            raise InputError("bolus", f"{b.units} U at minute {b.minute}: units must be in (0, 50]")


def intake_per_minute(meals: Iterable[Meal], minutes: int) -> npt.NDArray[np.float64]:
    """Carbohydrate eaten in each minute, g/min, with simglucose's 5 g/min queue."""
    planned = np.zeros(minutes)
    for m in meals:
        if m.eaten:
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


#: The paper's rules for random meals (section V): (name, earliest, latest minute of day, min g, max g).
RANDOM_MEAL_RULES = (
    ("breakfast", 7 * 60, 9 * 60, 40.0, 60.0),
    ("lunch", 12 * 60, 14 * 60, 60.0, 90.0),
    ("dinner", 18 * 60, 20 * 60, 60.0, 90.0),
)


@dataclass(frozen=True)
class TableMeal:
    """A row of the meal table: ``day`` (1-based), ``name``, ``minute`` since the start, ``grams``."""

    day: int
    name: str
    minute: int
    grams: float


def paper_meal_table() -> list[TableMeal]:
    """Table III as shipped in ``data/paper_meals.csv``."""
    table = read_csv_table(data_file("paper_meals.csv"), required=("day", "meal", "time", "grams"))
    out = []
    for r in table.rows:
        hh, mm = (int(v) for v in r["time"].split(":"))
        day = int(r["day"])
        out.append(TableMeal(day, r["meal"], (day - 1) * 1440 + hh * 60 + mm, float(r["grams"])))
    return out
