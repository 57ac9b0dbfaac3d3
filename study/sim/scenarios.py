"""The scenario library: named, seeded generators of the meals (and any boluses) of a run.

Each scenario is a frozen dataclass whose fields are its parameters (with the defaults used by
``study run --scenario NAME`` and sweeps), whose ``description`` is the line ``study scenarios``
prints, and whose docstring states its rule and source. :meth:`Scenario.events` turns a number of
days, a random generator (the run's meal stream, drawn from the run's seed) and a meal-size scale
(1, or the body-weight rule of :func:`study.sim.loop.meal_size_factor`) into
:class:`ScenarioEvents`. The same generator state gives the same events, bit for bit.

Times are minutes since 00:00 of day 1, carbohydrate in grams. A meal is announced at
``Meal.announced_minute``; the closed loop gives the announcement and its bolus to the controller
at the first control tick at or after it.

The scenarios that perturb a normal day (``carb-errors``, ``missed-bolus``, ``late-bolus``,
``fasting``) first draw the ``random`` scenario's meals from the generator and only then their own
perturbations, so for the same seed they change exactly one thing of the ``random`` days: the
comparison with ``random`` is paired.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, replace
from types import MappingProxyType
from typing import ClassVar

import numpy as np

from study.common.errors import InputError
from study.sim.scenario import RANDOM_MEAL_RULES, Bolus, Meal, paper_meal_table

MINUTES_PER_DAY = 1440
#: the controller's tick; announcement delays on this grid reach the controller when stated
TICK_MIN = 5


@dataclass(frozen=True)
class ScenarioEvents:
    """What a scenario makes happen: ``meals`` (eaten or not, announced or not) and ``boluses``
    given by the person besides the controller's (U, at minutes since 00:00 of day 1)."""

    meals: tuple[Meal, ...]
    boluses: tuple[Bolus, ...] = ()


def _check_days(name: str, days: object, lo: int, hi: int) -> int:
    if isinstance(days, bool) or not (isinstance(days, int) and lo <= days <= hi):
        rule = f"in [{lo}, {hi}]"
        if hi < 365:
            rule += f": the {name} scenario has at most {hi} days"
        elif lo > 1:
            rule += f": the {name} scenario needs at least {lo} days"
        raise InputError("days", f"{days!r}: a whole number of days {rule}")
    return days


def _check_scale(grams_scale: object) -> float:
    if isinstance(grams_scale, bool) or not (
        isinstance(grams_scale, int | float) and math.isfinite(grams_scale) and 0.1 <= grams_scale <= 3.0
    ):
        raise InputError("meal_size", f"scale {grams_scale!r}: a number in [0.1, 3]")
    return float(grams_scale)


def _need(rng: np.random.Generator | None, name: str) -> np.random.Generator:
    if rng is None:
        raise ValueError(f"the {name} scenario needs a random generator")
    return rng


@dataclass(frozen=True)
class Scenario:
    """Base of the library's scenarios: checks the days and the meal-size scale, then generates.

    Subclasses set ``name``, ``description``, the allowed days (``min_days``, ``max_days``) and
    implement :meth:`_generate`.
    """

    name: ClassVar[str] = ""
    description: ClassVar[str] = ""
    min_days: ClassVar[int] = 1
    max_days: ClassVar[int] = 365

    def check_days(self, days: object) -> int:
        """``days`` if this scenario allows it, else :class:`InputError` (field ``days``).

        Parameters
        ----------
        days : object
            The number of days asked for; allowed is a whole number in [``min_days``,
            ``max_days``].

        Returns
        -------
        int
            ``days``.
        """
        return _check_days(self.name, days, self.min_days, self.max_days)

    def events(
        self, days: int, rng: np.random.Generator | None = None, *, grams_scale: float = 1.0
    ) -> ScenarioEvents:
        """The scenario's events over ``days`` days.

        Parameters
        ----------
        days : int
            Length of the run in whole days.
        rng : numpy.random.Generator, optional
            The run's meal stream; required by every seeded scenario (all but ``paper`` and
            ``paper-unannounced``).
        grams_scale : float
            Factor on every meal's true carbohydrate (g/g), applied before any announcement error:
            1, or the body-weight rule.

        Returns
        -------
        ScenarioEvents
            Meals in order of their start, and boluses.

        Raises
        ------
        InputError
            Days outside what the scenario allows, or a scale outside [0.1, 3].
        """
        # a scale of 1 multiplies exactly, so unscaled meals are the generator's own numbers
        return self._generate(self.check_days(days), rng, _check_scale(grams_scale))

    def _generate(self, days: int, rng: np.random.Generator | None, grams_scale: float) -> ScenarioEvents:
        raise NotImplementedError


@dataclass(frozen=True)
class Paper(Scenario):
    """The paper's Table III (``data/paper_meals.csv``, 7 days), every meal announced with its exact
    grams."""

    name: ClassVar[str] = "paper"
    description: ClassVar[str] = "the paper's 7-day meal table (Table III), every meal announced"
    max_days: ClassVar[int] = 7

    def _announced(self, day: int, meal_name: str) -> bool:
        return True

    def _generate(self, days: int, rng: np.random.Generator | None, grams_scale: float) -> ScenarioEvents:
        table = [m for m in paper_meal_table() if m.day <= days]
        meals = tuple(Meal(m.minute, m.grams * grams_scale, self._announced(m.day, m.name)) for m in table)
        return ScenarioEvents(meals)


@dataclass(frozen=True)
class PaperUnannounced(Paper):
    """The paper's Table III with the 60 g breakfast of day 3 eaten but not announced (the paper's
    unannounced-meal experiment: no bolus, not in the controller model)."""

    name: ClassVar[str] = "paper-unannounced"
    description: ClassVar[str] = "the paper's meal table with day 3's breakfast eaten unannounced"

    def _announced(self, day: int, meal_name: str) -> bool:
        return not (day == 3 and meal_name == "breakfast")


@dataclass(frozen=True)
class RandomMeals(Scenario):
    """The paper's random-meal rule (section V): each day a breakfast (07:00-09:00, 40-60 g), lunch
    (12:00-14:00, 60-90 g) and dinner (18:00-20:00, 60-90 g), all announced with exact grams;
    times uniform on the 5-min grid of the controller's tick (so that a meal and its bolus are
    seen at the tick they start), sizes uniform in whole grams (``RANDOM_MEAL_RULES``)."""

    name: ClassVar[str] = "random"
    description: ClassVar[str] = "three announced meals a day, times and grams uniform by the paper's rules"

    def _generate(self, days: int, rng: np.random.Generator | None, grams_scale: float) -> ScenarioEvents:
        gen = _need(rng, self.name)
        meals = []
        for d in range(days):
            for _, lo, hi, g_lo, g_hi in RANDOM_MEAL_RULES:
                minute = d * MINUTES_PER_DAY + TICK_MIN * int(
                    gen.integers(lo // TICK_MIN, hi // TICK_MIN + 1)
                )
                grams = float(gen.integers(int(g_lo), int(g_hi) + 1))
                meals.append(Meal(minute, grams * grams_scale))
        return ScenarioEvents(tuple(meals))


def _day_of(meal: Meal) -> int:
    return meal.minute // MINUTES_PER_DAY


@dataclass(frozen=True)
class MealSlot:
    """One slot of a day, called ``name`` (e.g. ``breakfast``): taken with ``probability``; start
    truncated-normal (``mean_min``, ``sd_min``) on [``earliest_min``, ``latest_min``] minutes of the
    day, rounded to the minute; grams normal (``mean_g``, ``sd_g``) rounded to whole grams, a slot
    of 0 g being no meal; ``announced``: whether its meal is announced (with its exact grams)."""

    name: str
    probability: float
    earliest_min: int
    latest_min: int
    mean_min: float
    sd_min: float
    mean_g: float
    sd_g: float
    announced: bool

    def __post_init__(self) -> None:
        field = f"scenario.slot.{self.name}"
        if not (0.0 <= self.probability <= 1.0):
            raise InputError(field, f"probability {self.probability!r}: must be in [0, 1]")
        if not (0 <= self.earliest_min <= self.mean_min <= self.latest_min < MINUTES_PER_DAY):
            raise InputError(field, "needs 0 <= earliest_min <= mean_min <= latest_min < 1440")
        if not (self.sd_min > 0 and self.sd_g >= 0 and self.mean_g > 0):
            raise InputError(field, "sd_min must be > 0, sd_g >= 0, mean_g > 0")


def _simglucose_slots() -> tuple[MealSlot, ...]:
    """simglucose's ``RandomScenario.create_scenario`` (``simulation/scenario_gen.py``), one row per
    slot of its columns ``prob``, ``time_lb``, ``time_ub``, ``time_mu`` (h), ``time_sigma`` (min),
    ``amount_mu``, ``amount_sigma`` (g). Main meals are announced, snacks are not (people rarely
    bolus for a 10 g snack)."""
    rows = (
        ("breakfast", 0.95, 5, 9, 7, 60, 45, 10),
        ("morning snack", 0.3, 9, 10, 9.5, 30, 10, 5),
        ("lunch", 0.95, 10, 14, 12, 60, 70, 10),
        ("afternoon snack", 0.3, 14, 16, 15, 30, 10, 5),
        ("dinner", 0.95, 16, 20, 18, 60, 80, 10),
        ("evening snack", 0.3, 20, 23, 21.5, 30, 10, 5),
    )
    return tuple(
        MealSlot(name=n, probability=p, earliest_min=lb_h * 60, latest_min=ub_h * 60, mean_min=mu_h * 60,
                 sd_min=sd_min, mean_g=g, sd_g=sd_g, announced=not n.endswith("snack"))
        for n, p, lb_h, ub_h, mu_h, sd_min, g, sd_g in rows
    )  # fmt: skip


SIMGLUCOSE_SLOTS = _simglucose_slots()


@dataclass(frozen=True)
class Everyday(Scenario):
    """simglucose's random scenario (``RandomScenario`` in its ``simulation/scenario_gen.py``), day
    by day: in the order of ``slots`` each slot is taken if a uniform draw is below its
    probability, then its start is drawn truncated-normal and rounded to the minute, then its grams
    normal, rounded, and floored at 0 (a 0 g slot is no meal). Main meals are announced with their
    exact grams, snacks are eaten unannounced. A start off the 5-min grid is announced at the next
    control tick, up to 4 min late, as in any 5-min controller."""

    name: ClassVar[str] = "everyday"
    description: ClassVar[str] = (
        "simglucose's random day: 3 meals (p 0.95, announced) and 3 snacks (p 0.3, unannounced)"
    )
    slots: tuple[MealSlot, ...] = SIMGLUCOSE_SLOTS

    def __post_init__(self) -> None:
        if not self.slots:
            raise InputError("scenario.slots", "at least one slot")

    def _slot(self, slot: MealSlot, day: int, gen: np.random.Generator, grams_scale: float) -> Meal | None:
        # scipy.stats imported here, where simglucose's truncated normal is drawn: with the module
        # it would be start-up time for every process (make bench-speed measures start-up)
        from scipy.stats import truncnorm

        if not gen.random() < slot.probability:
            return None
        a = (slot.earliest_min - slot.mean_min) / slot.sd_min
        b = (slot.latest_min - slot.mean_min) / slot.sd_min
        tod = float(np.round(truncnorm.rvs(a, b, loc=slot.mean_min, scale=slot.sd_min, random_state=gen)))
        grams = float(max(round(gen.normal(slot.mean_g, slot.sd_g)), 0))
        if grams == 0.0:
            return None
        return Meal(day * MINUTES_PER_DAY + int(tod), grams * grams_scale, slot.announced)

    def _generate(self, days: int, rng: np.random.Generator | None, grams_scale: float) -> ScenarioEvents:
        gen = _need(rng, self.name)
        meals = [self._slot(s, d, gen, grams_scale) for d in range(days) for s in self.slots]
        return ScenarioEvents(tuple(sorted((m for m in meals if m is not None), key=lambda m: m.minute)))


def _random_days(
    days: int, rng: np.random.Generator | None, grams_scale: float, name: str
) -> tuple[Meal, ...]:
    """The ``random`` scenario's meals, drawn first so that the perturbation is paired."""
    return RandomMeals()._generate(days, _need(rng, name), grams_scale).meals


@dataclass(frozen=True)
class CarbErrors(Scenario):
    """The ``random`` days, each meal announced with its true grams times a counting-error factor.

    Source: Deeb et al., "Accurate carbohydrate counting is an important determinant of
    postprandial glycemia in children and adolescents with type 1 diabetes on insulin pump
    therapy", J Diabetes Sci Technol 11(4):753-758, 2017: of 247 meals counted by the patients and
    recounted by a dietitian, 165 (67 %) were within 20 % of the recount, 63 (26 %) were
    underestimated by more than 20 % and 19 (8 %) overestimated by more than 20 %. It is chosen
    because it classifies patients' own counts of real meals per meal (the quantity the scenario
    needs), in children and adolescents as well (two thirds of our cohort). The factor's class is
    drawn with those shares (``class_shares``: accurate, under, over), then the factor uniform in
    the class: [0.8, 1.2], [0.5, 0.8) or (1.2, 1.5] (``factor_edges``). The outer edges, ±50 %,
    are this library's assumption: the paper reports the classes, not the sizes of the errors.
    The mean factor is 0.94 (on average 6 % fewer grams announced than eaten).
    """

    name: ClassVar[str] = "carb-errors"
    description: ClassVar[str] = (
        "the random days, each meal announced with a counting error drawn from Deeb et al. 2017"
    )
    class_shares: tuple[float, float, float] = (165 / 247, 63 / 247, 19 / 247)
    factor_edges: tuple[float, float, float, float] = (0.5, 0.8, 1.2, 1.5)

    def __post_init__(self) -> None:
        shares, edges = self.class_shares, self.factor_edges
        if len(shares) != 3 or any(not (0 <= p <= 1) for p in shares) or not math.isclose(sum(shares), 1.0):
            raise InputError("scenario.class_shares", f"{shares!r}: three shares in [0, 1] summing to 1")
        if len(edges) != 4 or not (0 < edges[0] < edges[1] <= 1.0 <= edges[2] < edges[3] <= 5):
            raise InputError("scenario.factor_edges", f"{edges!r}: 0 < lo < under <= 1 <= over < hi <= 5")

    def factor(self, gen: np.random.Generator) -> float:
        """One meal's announced-over-eaten factor (g/g).

        Parameters
        ----------
        gen : numpy.random.Generator
            The run's meal stream (one class draw and one uniform draw per meal).

        Returns
        -------
        float
            The factor, in the drawn class's interval of ``factor_edges``.
        """
        lo, under, over, hi = self.factor_edges
        kind = int(gen.choice(3, p=self.class_shares))
        bounds = ((under, over), (lo, under), (over, hi))[kind]
        return float(gen.uniform(*bounds))

    def _generate(self, days: int, rng: np.random.Generator | None, grams_scale: float) -> ScenarioEvents:
        meals = _random_days(days, rng, grams_scale, self.name)
        gen = _need(rng, self.name)
        return ScenarioEvents(tuple(replace(m, announced_grams=m.grams * self.factor(gen)) for m in meals))


@dataclass(frozen=True)
class MissedBolus(Scenario):
    """The ``random`` days with ``missed_per_day`` of each day's meals, drawn uniformly without
    replacement, eaten without announcement (no bolus, not in the controller model): the
    forgotten bolus, the commonest cause of post-meal hyperglycaemia on pumps."""

    name: ClassVar[str] = "missed-bolus"
    description: ClassVar[str] = "the random days with one meal a day, drawn at random, eaten unannounced"
    missed_per_day: int = 1

    def __post_init__(self) -> None:
        n = len(RANDOM_MEAL_RULES)
        if isinstance(self.missed_per_day, bool) or self.missed_per_day not in range(1, n + 1):
            raise InputError(
                "scenario.missed_per_day", f"{self.missed_per_day!r}: a whole number in [1, {n}]"
            )

    def _generate(self, days: int, rng: np.random.Generator | None, grams_scale: float) -> ScenarioEvents:
        meals = list(_random_days(days, rng, grams_scale, self.name))
        gen = _need(rng, self.name)
        for d in range(days):
            of_day = [i for i, m in enumerate(meals) if _day_of(m) == d]
            for i in gen.choice(of_day, size=self.missed_per_day, replace=False):
                meals[int(i)] = replace(meals[int(i)], announced=False)
        return ScenarioEvents(tuple(meals))


@dataclass(frozen=True)
class LateBolus(Scenario):
    """The ``random`` days with every announcement, and so its bolus, made late: a delay drawn
    uniformly on the 5-min grid from ``earliest_delay_min`` to ``latest_delay_min`` (15, 20, ...,
    45 min by default) after the meal starts. The controller hears of the meal only then (as a
    person who boluses after eating tells the pump the grams then). On the grid because the
    controller sees announcements at its ticks: a delay between ticks would be rounded up."""

    name: ClassVar[str] = "late-bolus"
    description: ClassVar[str] = (
        "the random days with each announcement and bolus 15-45 min after the meal starts"
    )
    earliest_delay_min: int = 15
    latest_delay_min: int = 45

    def __post_init__(self) -> None:
        lo, hi = self.earliest_delay_min, self.latest_delay_min
        for field, v in (("earliest_delay_min", lo), ("latest_delay_min", hi)):
            if isinstance(v, bool) or not (isinstance(v, int) and 0 <= v <= 180 and v % TICK_MIN == 0):
                raise InputError(f"scenario.{field}", f"{v!r}: a multiple of {TICK_MIN} min in [0, 180]")
        if lo > hi:
            raise InputError("scenario.latest_delay_min", f"{hi}: must be >= earliest_delay_min ({lo})")

    def _generate(self, days: int, rng: np.random.Generator | None, grams_scale: float) -> ScenarioEvents:
        meals = _random_days(days, rng, grams_scale, self.name)
        gen = _need(rng, self.name)
        lo, hi = self.earliest_delay_min // TICK_MIN, self.latest_delay_min // TICK_MIN
        return ScenarioEvents(
            tuple(replace(m, announce_delay_min=TICK_MIN * int(gen.integers(lo, hi + 1))) for m in meals)
        )


@dataclass(frozen=True)
class Fasting(Scenario):
    """The hypoglycaemia test: a normal day (the ``random`` scenario's) followed by 24 h without
    food, repeated: days 1, 3, 5, ... are the ``random`` days, days 2, 4, 6, ... have no meal (their
    ``random`` meals are drawn and dropped, so the normal days equal ``random``'s for the same seed).
    At least 2 days, so that the run holds a fasting day."""

    name: ClassVar[str] = "fasting"
    description: ClassVar[str] = "a random day, then 24 h without food, alternating (at least 2 days)"
    min_days: ClassVar[int] = 2

    def _generate(self, days: int, rng: np.random.Generator | None, grams_scale: float) -> ScenarioEvents:
        meals = _random_days(days, rng, grams_scale, self.name)
        return ScenarioEvents(tuple(m for m in meals if _day_of(m) % 2 == 0))


#: the library, by name, in the order ``study scenarios`` lists it
LIBRARY: Mapping[str, Scenario] = MappingProxyType(
    {
        s.name: s
        for s in (
            Paper(), PaperUnannounced(), RandomMeals(), Everyday(), CarbErrors(), MissedBolus(),
            LateBolus(), Fasting(),
        )
    }
)  # fmt: skip
SCENARIOS = tuple(LIBRARY)


def get_scenario(name: str) -> Scenario:
    """The library's scenario called ``name``.

    Parameters
    ----------
    name : str
        A name of the library (``study scenarios`` lists them): ``paper``, ``paper-unannounced``,
        ``random``, ``everyday``, ``carb-errors``, ``missed-bolus``, ``late-bolus``, ``fasting``.

    Returns
    -------
    Scenario
        The scenario with its default parameters.

    Raises
    ------
    InputError
        Unknown name (field ``scenario``), naming the allowed ones.
    """
    if not isinstance(name, str) or name not in LIBRARY:
        raise InputError("scenario", f"{name!r}: allowed are {', '.join(SCENARIOS)} (see study scenarios)")
    return LIBRARY[name]
