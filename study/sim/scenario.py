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

from study.common.errors import InputError
from study.common.tables import data_file, read_csv_table
from study.patient.plant import EAT_RATE_G_PER_MIN


@dataclass(frozen=True)
class Meal:
    """A meal: start ``minute``, carbohydrate ``grams``, whether it is announced, the grams the
    announcement says (``announced_grams``; None means ``grams``), and whether it is eaten."""

    minute: int
    grams: float
    announced: bool = True
    announced_grams: float | None = None
    eaten: bool = True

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


SCENARIOS = ("paper", "paper-unannounced", "random")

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


def scenario_meals(name: str, days: int, rng: np.random.Generator | None = None) -> tuple[Meal, ...]:
    """Meals of a named scenario for ``days`` days.

    ``paper``: Table III, all announced. ``paper-unannounced``: the same, with the 60 g breakfast of
    day 3 not announced (no bolus, not in the controller model). ``random``: each day a breakfast,
    lunch and dinner drawn by the paper's rules, times uniform on a 5-min grid (the controller's
    tick, so that a meal and its bolus are seen at the tick they start), sizes uniform in whole
    grams; needs ``rng``.
    """
    if name in ("paper", "paper-unannounced"):
        table = [m for m in paper_meal_table() if m.day <= days]
        if days > 7:
            raise InputError("days", f"{days}: the paper scenario has 7 days")
        return tuple(
            Meal(
                m.minute, m.grams, not (name == "paper-unannounced" and m.day == 3 and m.name == "breakfast")
            )
            for m in table
        )
    if name == "random":
        if rng is None:
            raise ValueError("the random scenario needs a generator")
        meals = []
        for d in range(days):
            for _, lo, hi, g_lo, g_hi in RANDOM_MEAL_RULES:
                minute = d * 1440 + 5 * int(rng.integers(lo // 5, hi // 5 + 1))
                meals.append(Meal(minute, float(rng.integers(int(g_lo), int(g_hi) + 1))))
        return tuple(meals)
    raise InputError("scenario", f"{name!r}: allowed are {', '.join(SCENARIOS)}")
