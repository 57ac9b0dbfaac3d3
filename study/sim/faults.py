"""Fault injection: sensor, solver and meal-announcement faults at seeded random times.

A fault specification is ``KIND=COUNT[,KIND=COUNT...]`` (or ``all=COUNT``), with kinds

* ``cgm_gap``: the CGM reports nothing (NaN) for 5-60 min;
* ``cgm_jump``: one reading off by 35-120 mg/dl (either sign);
* ``cgm_range``: one reading outside [39, 400] (0, negative, 500-10^6);
* ``cgm_stuck``: the reading freezes for 45-90 min;
* ``solver_exception``, ``solver_status``, ``solver_timeout``, ``solver_nan``: at one tick the
  CFTOC raises, returns a non-optimal status, hits its time limit, or returns non-finite numbers
  (for oref0 / oref1, :class:`FaultyBridge`: the Node process crashes, answers with an error,
  hangs, or answers a non-finite rate);
* ``meal_forgot``: a meal eaten but not announced (no bolus);
* ``meal_phantom``: a meal announced (with its bolus) but not eaten;
* ``meal_size``: a meal announced at +-50 % of what is eaten.

Times are drawn from ``numpy.random.default_rng`` seeded with the run's seed (its own stream), so a
configuration gives the same faults every time.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from study.common.errors import InputError
from study.control.cftoc import CFTOCBackend, CFTOCConfig, CFTOCSolution, RawSolve, checked
from study.control.lunze import Array
from study.control.oref0.bridge import BridgeFault
from study.sim.scenario import Meal

CGM_KINDS = ("cgm_gap", "cgm_jump", "cgm_range", "cgm_stuck")
SOLVER_KINDS = ("solver_exception", "solver_status", "solver_timeout", "solver_nan")
MEAL_KINDS = ("meal_forgot", "meal_phantom", "meal_size")
KINDS = CGM_KINDS + SOLVER_KINDS + MEAL_KINDS


@dataclass(frozen=True)
class FaultSpec:
    """How many faults of each kind to inject (``counts`` as sorted (kind, n) pairs)."""

    counts: tuple[tuple[str, int], ...] = ()

    @classmethod
    def parse(cls, text: str) -> FaultSpec:
        """Parse ``KIND=COUNT,...`` (see module docstring); ``none`` or empty for no faults.

        Parameters
        ----------
        text : str
            E.g. ``cgm_gap=2,meal_phantom=1`` or ``all=1``; counts are whole numbers in
            [0, 10000].

        Returns
        -------
        FaultSpec
            The counts, sorted by kind.

        Raises
        ------
        InputError
            A malformed pair, an unknown kind or a count out of range (field ``faults``).
        """
        text = text.strip()
        if text in ("", "none", "off"):
            return cls()
        counts: dict[str, int] = {}
        for part in text.split(","):
            key, sep, value = part.strip().partition("=")
            if not sep:
                raise InputError("faults", f"{part!r}: expected KIND=COUNT")
            try:
                n = int(value)
            except ValueError:
                raise InputError("faults", f"{part!r}: count must be a whole number") from None
            if not (0 <= n <= 10_000):
                raise InputError("faults", f"{part!r}: count must be in [0, 10000]")
            keys = KINDS if key == "all" else (key,)
            for k in keys:
                if k not in KINDS:
                    raise InputError("faults", f"unknown kind {key!r}; allowed: all, {', '.join(KINDS)}")
                counts[k] = n
        return cls(tuple(sorted(counts.items())))

    def count(self, kind: str) -> int:
        """How many faults of ``kind``.

        Parameters
        ----------
        kind : str
            A fault kind of the module docstring (e.g. ``cgm_gap``).

        Returns
        -------
        int
            Its count, 0 if the specification does not name it.
        """
        return dict(self.counts).get(kind, 0)

    def __bool__(self) -> bool:
        return any(n for _, n in self.counts)


@dataclass
class FaultPlan:
    """The faults of one run, drawn once: CGM overrides per tick, solver faults per tick, meals."""

    cgm: dict[int, tuple[str, float]] = field(default_factory=dict)  # tick minute -> (kind, value/NaN/hold)
    solver: dict[int, str] = field(default_factory=dict)
    meal_faults: list[tuple[int, str]] = field(default_factory=list)


def draw_plan(spec: FaultSpec, minutes: int, ts_min: int, rng: np.random.Generator) -> FaultPlan:
    """Place the faults of ``spec`` at random ticks of a run of ``minutes``."""
    plan = FaultPlan()
    ticks = np.arange(ts_min * 12, minutes, ts_min)  # not in the first hour: the filter settles
    for kind in CGM_KINDS:
        placed = 0
        for t0 in rng.permutation(ticks):
            if placed == spec.count(kind):
                break
            t0 = int(t0)
            # keep faults apart (one clean reading between), so that each is its own event
            if any(t in plan.cgm for t in range(t0 - ts_min, t0 + 2 * ts_min, ts_min)):
                continue
            if kind == "cgm_gap":
                span = range(t0, t0 + ts_min * int(rng.integers(1, 13)), ts_min)
                entry: tuple[str, float] = ("cgm_gap", math.nan)
            elif kind == "cgm_jump":
                span, entry = (
                    range(t0, t0 + 1),
                    ("cgm_jump", float(rng.choice([-1, 1]) * rng.uniform(35, 120))),
                )
            elif kind == "cgm_range":
                span, entry = range(t0, t0 + 1), ("cgm_range", float(rng.choice([0.0, -5.0, 500.0, 1e6])))
            else:
                span = range(t0 + ts_min, t0 + ts_min * int(rng.integers(10, 19)), ts_min)
                entry = ("cgm_stuck", float(t0))  # hold the reading taken at t0
            if any(t in plan.cgm or t >= minutes for t in span):
                continue
            for t in span:
                plan.cgm[t] = entry
            placed += 1
        if placed < spec.count(kind):
            raise InputError(
                "faults", f"{kind}={spec.count(kind)}: only {placed} fit in a run of {minutes // 1440} day(s)"
            )
    # solver faults on ticks with a good reading, where the controller does call the solver
    free = np.array([t for t in ticks if int(t) not in plan.cgm and int(t) - ts_min not in plan.cgm])
    n_solver = sum(spec.count(k) for k in SOLVER_KINDS)
    chosen: list[int] = (
        rng.choice(free, size=min(n_solver, len(free)), replace=False).tolist() if n_solver else []
    )
    if n_solver > len(free):
        raise InputError("faults", f"{n_solver} solver faults: at most {len(free)} fit in this run")
    kinds = [k for k in SOLVER_KINDS for _ in range(spec.count(k))]
    for t, kind in zip(chosen, kinds, strict=False):
        plan.solver[int(t)] = kind
    # meal faults on consecutive meals from a random start (taken modulo the number of meals). Only
    # the permutation's first entry is used; it is drawn as before so that a seed keeps its faults,
    # and not at all without meal faults (nothing after it depends on the stream then)
    kinds = [k for k in MEAL_KINDS for _ in range(spec.count(k))]
    if kinds:
        start = int(rng.permutation(10**6)[0])
        plan.meal_faults = [(start + i, kind) for i, kind in enumerate(kinds)]
    return plan


def faulted_meals(n_meals: int, plan: FaultPlan) -> list[tuple[int, str]]:
    """Which of ``n_meals`` meals each of the plan's meal faults hits: ``(index, kind)``, the
    draw modulo the number of meals (the one rule of :func:`apply_meal_faults` and of the trace's
    ``fault`` column at the meal's start)."""
    return [(draw % n_meals, kind) for draw, kind in plan.meal_faults] if n_meals else []


def apply_meal_faults(meals: tuple[Meal, ...], plan: FaultPlan, rng: np.random.Generator) -> tuple[Meal, ...]:
    """Meals with the plan's announcement faults applied, each to a distinct meal (consecutive draws
    modulo the number of meals).

    Raises
    ------
    InputError
        If there are more meal faults than meals.
    """
    out = list(meals)
    if len(plan.meal_faults) > len(out):
        raise InputError(
            "faults",
            f"{len(plan.meal_faults)} meal faults, but the run has {len(out)} meals (one fault per meal)",
        )
    if not out:
        return meals
    for i, kind in faulted_meals(len(out), plan):
        m = out[i]
        if kind == "meal_forgot":
            out[i] = replace(m, announced=False)
        elif kind == "meal_phantom":
            out[i] = replace(m, eaten=False)
        else:
            out[i] = replace(m, announced_grams=m.grams * float(rng.choice([0.5, 1.5])))
    return tuple(out)


class CGMFaults:
    """The plan's sensor faults applied to the readings: a gap reads NaN, a jump adds its offset,
    an out-of-range fault replaces the reading, a stuck sensor repeats the reading it froze at."""

    def __init__(self, plan: FaultPlan) -> None:
        self.plan = plan
        self._held: dict[int, float] = {}

    def apply(self, t: int, reading: float) -> float:
        """The reading at tick ``t`` after its fault, if any."""
        fault = self.plan.cgm.get(t)
        if fault is not None:
            kind, value = fault
            if kind == "cgm_gap":
                reading = math.nan
            elif kind == "cgm_jump":
                reading += value
            elif kind == "cgm_range":
                reading = value
            else:
                reading = self._held.get(int(value), reading)
        self._held[t] = reading
        return reading

    def kind(self, t: int) -> str:
        """The sensor fault at tick ``t`` (empty if none)."""
        fault = self.plan.cgm.get(t)
        return fault[0] if fault else ""


class FaultyCFTOC:
    """A :class:`~study.control.cftoc.CFTOCBackend` that wraps another and injects the plan's
    solver faults at their ticks (``now()`` is the loop's current minute).

    ``solver_nan`` hands the wrapped backend's own answer, with its plan replaced by NaN and its
    success flag kept, to :func:`~study.control.cftoc.checked`, the check both paths use, so the
    fault exercises that check rather than bypassing it.
    """

    def __init__(self, inner: CFTOCBackend, plan: FaultPlan, now: Callable[[], int]) -> None:
        self.inner = inner
        self.plan = plan
        self.now = now

    @property
    def cfg(self) -> CFTOCConfig:
        """The wrapped problem's settings."""
        return self.inner.cfg

    def solve_raw(self, x0: Array, w: Array) -> RawSolve:
        """The wrapped backend's answer, with this tick's fault applied."""
        kind = self.plan.solver.get(self.now())
        if kind == "solver_exception":
            raise RuntimeError("injected solver fault")
        raw = self.inner.solve_raw(x0, w)
        if kind == "solver_status":
            return replace(raw, status="infeasible_inaccurate", solver_ok=False)
        if kind == "solver_timeout":
            return replace(raw, status="user_limit", solver_ok=False)
        if kind == "solver_nan":
            return replace(raw, u=np.full(self.cfg.N, np.nan))
        return raw

    def solve(self, x0: Array, w: Array) -> CFTOCSolution:
        """``checked(solve_raw(x0, w))``."""
        return checked(self.solve_raw(x0, w), self.cfg.N)


class FaultyBridge:
    """An oref0 bridge (:class:`~study.control.oref0.bridge.NodeBridge`) that wraps another and
    injects the plan's solver faults into its step calls at their ticks (``now()`` is the loop's
    current minute): ``solver_exception`` a crashed process, ``solver_timeout`` a hung one (both
    as the bridge reports them, without waiting), ``solver_status`` an error answer, ``solver_nan``
    an answer whose rate is NaN (which the controller's check refuses)."""

    def __init__(self, inner: Any, plan: FaultPlan, now: Callable[[], int]) -> None:
        self.inner = inner
        self.plan = plan
        self.now = now
        self.node_version = getattr(inner, "node_version", None)

    def call(self, request: dict[str, Any]) -> dict[str, Any]:
        """The wrapped bridge's answer, with this tick's fault applied."""
        kind = self.plan.solver.get(self.now()) if request.get("op") == "step" else None
        injected = {"solver_exception": "crash", "solver_timeout": "timeout", "solver_status": "error"}
        if kind in injected:
            raise BridgeFault(injected[kind], f"injected {kind}")
        answer: dict[str, Any] = self.inner.call(request)
        if kind == "solver_nan":
            answer = {**answer, "rate": math.nan, "duration": 30}
        return answer

    def close(self) -> None:
        """Close the wrapped bridge."""
        self.inner.close()
