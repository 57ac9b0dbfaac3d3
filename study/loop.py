"""The closed loop: virtual patient (with k_IS(t) and CGM noise) minute by minute, controller every
``Ts`` minutes (paper section V).

At each tick the controller reads the CGM and learns of meals announced since the last tick (with
their bolus ``G / CR``, the patient's carbohydrate ratio); the pump then holds the commanded rate
until the next tick, and delivers the bolus within the tick's minute. Unannounced meals give neither
bolus nor announcement. Seeds: one ``seed`` per run feeds, through ``numpy.random.SeedSequence``,
independent streams for the CGM noise and the random meals.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any, Literal

import numpy as np
import pandas as pd

from study.cftoc import CFTOCConfig
from study.controller import Controller, ControllerConfig, TickInput
from study.errors import InputError
from study.lunze import discretise
from study.metrics import metrics_table
from study.patients import load_patient
from study.plant import Plant, PlantConfig
from study.pump import Pump, load_pump
from study.scenario import SCENARIOS, Meal, intake_per_minute, scenario_meals
from study.sensitivity import load_profile
from study.sensor import CGM, load_sensor

TS_MIN = 5


@dataclass(frozen=True)
class ClosedLoopConfig:
    """One closed-loop run. ``cgm_noise`` False gives a noise-free sensor."""

    patient: str = "adult#001"
    controller: Literal["mpc", "gp-mpc"] = "gp-mpc"
    scenario: str = "paper"
    seed: int = 1
    days: int = 7
    solver: str = "CLARABEL"
    terminal: Literal["soft", "hard"] = "soft"
    sensitivity: str = "paper"
    cgm_noise: bool = True
    sensor: str = "GuardianRT"
    pump: str = "Insulet"
    controller_settings: ControllerConfig = field(default_factory=ControllerConfig)
    plant: PlantConfig = field(default_factory=PlantConfig)
    qp_path: Literal["cvxpy", "native"] = "cvxpy"
    #: settings of the native fast path's adapter (generic keys ``eps_abs``, ``eps_rel``)
    native_settings: tuple[tuple[str, float], ...] = ()

    def __post_init__(self) -> None:
        if self.controller not in ("mpc", "gp-mpc"):
            raise InputError("controller", f"{self.controller!r}: allowed are mpc, gp-mpc")
        if self.scenario not in SCENARIOS:
            raise InputError("scenario", f"{self.scenario!r}: allowed are {', '.join(SCENARIOS)}")
        if not (isinstance(self.days, int) and 1 <= self.days <= 365):
            raise InputError("days", f"{self.days}: must be a whole number of days in [1, 365]")
        if self.scenario != "random" and self.days > 7:
            raise InputError("days", f"{self.days}: the {self.scenario} scenario has at most 7 days")
        if not (isinstance(self.seed, int) and 0 <= self.seed < 2**63):
            raise InputError("seed", f"{self.seed}: must be an integer >= 0")
        if self.terminal not in ("soft", "hard"):
            raise InputError("terminal", f"{self.terminal!r}: allowed are soft, hard")
        if self.qp_path not in ("cvxpy", "native"):
            raise InputError("path", f"{self.qp_path!r}: allowed are cvxpy, native")

    def controller_config(self) -> ControllerConfig:
        """The controller settings with this run's GP switch, solver and terminal applied."""
        base = self.controller_settings
        cftoc = CFTOCConfig(**{**asdict(base.cftoc), "solver": self.solver, "terminal": self.terminal})
        return ControllerConfig(
            use_gp=self.controller == "gp-mpc",
            reference_mg_dl=base.reference_mg_dl,
            cftoc=cftoc,
            gp=base.gp,
            filter=base.filter,
            training=base.training,
        )


@dataclass(frozen=True)
class ClosedLoopResult:
    """The trace (one row per tick), the metrics table and the meals of the run."""

    trace: pd.DataFrame
    metrics: pd.DataFrame
    meals: tuple[Meal, ...]
    wall_time_s: float
    phase_time_s: dict[str, float] = field(default_factory=dict)


def run_closed_loop(
    cfg: ClosedLoopConfig,
    progress: Callable[[int, int], None] | None = None,
    wrap_cftoc: Callable[[Any], Any] | None = None,
) -> ClosedLoopResult:
    """Run one closed loop (see module docstring).

    ``progress(step, total)`` is called at every control tick if given (for a progress display);
    ``wrap_cftoc(cftoc)`` may wrap the controller's CFTOC (e.g. to record its inputs) and must
    return an object with the same ``solve(x0, w)``.
    """
    t_start = time.perf_counter()
    params = load_patient(cfg.patient)
    minutes = cfg.days * 1440
    cgm_ss, meal_ss = np.random.SeedSequence(cfg.seed).spawn(2)
    meals = scenario_meals(cfg.scenario, cfg.days, np.random.default_rng(meal_ss))
    ccfg = cfg.controller_config()
    reference = params.Gb if ccfg.reference_mg_dl is None else ccfg.reference_mg_dl
    model = discretise(TS_MIN, params.Vg, params.BW)
    controller = Controller(model, params.basal_u_per_min, params.Gb, reference, ccfg)
    if cfg.qp_path == "native":
        # the fast path is compiled from the controller's own cvxpy problem (solvers_bench.native)
        from solvers_bench.native import NativeCFTOC

        controller.cftoc = NativeCFTOC(controller.cftoc, cfg.solver, dict(cfg.native_settings))  # type: ignore[assignment]
    if wrap_cftoc is not None:
        controller.cftoc = wrap_cftoc(controller.cftoc)
    plant = Plant(params, cfg.plant)
    cgm = CGM(load_sensor(cfg.sensor), minutes, int(cgm_ss.generate_state(1)[0]) if cfg.cgm_noise else None)
    pump = Pump(load_pump(cfg.pump))
    k_is = load_profile(cfg.sensitivity).at_minutes(np.arange(minutes)).tolist()
    cho = intake_per_minute(meals, minutes).tolist()

    # announced meals (and their boluses) are given at the first tick at or after their start
    announce: dict[int, float] = {}
    for m in meals:
        if m.announced:
            tick = -(-m.minute // TS_MIN) * TS_MIN
            if tick < minutes:
                announce[tick] = announce.get(tick, 0.0) + m.grams
    unannounced = {(-(-m.minute // TS_MIN) * TS_MIN): m.grams for m in meals if not m.announced}

    n_ticks = minutes // TS_MIN
    rows: list[dict[str, object]] = []
    rate = params.basal_u_per_min
    bolus_u = 0.0
    plant_s = 0.0
    for t in range(minutes):
        if t % TS_MIN == 0:
            grams = announce.get(t, 0.0)
            bolus_u = grams / params.CR if grams > 0 else 0.0
            reading = cgm.read(t, plant.sensor_glucose)
            out = controller.step(TickInput(float(t), reading, grams, bolus_u))
            rate = out.rate_u_per_min
            tp = out.training
            if progress is not None:
                progress(t // TS_MIN + 1, n_ticks)
            rows.append(
                {
                    "time_min": t,
                    "bg": plant.bg,
                    "cgm": reading,
                    "announced": grams,
                    "unannounced": unannounced.get(t, 0.0),
                    "k_is": k_is[t],
                    "gp_mean": out.gp_mean,
                    "gp_std": out.gp_std,
                    "train_time_min": tp.time_min if tp else np.nan,
                    "train_value": tp.value if tp else np.nan,
                    "train_kept": bool(tp.kept) if tp else False,
                    "train_reason": tp.reason if tp else "none",
                    "solver_status": out.solver_status,
                    "command_source": out.source,
                    "solve_time_s": out.solve_time_s,
                    "solver_time_s": out.solver_time_s,
                    "iterations": out.iterations,
                    "disturbance_est": out.disturbance,
                    "glucose_est": out.glucose_estimate,
                }
            )
        delivered_basal = pump.deliver(rate)
        delivered_bolus = pump.deliver(0.0, bolus_u) if t % TS_MIN == 0 else 0.0
        row = rows[-1]
        row["insulin"] = row.get("insulin", 0.0) + delivered_basal / TS_MIN  # type: ignore[operator]
        row["bolus"] = row.get("bolus", 0.0) + delivered_bolus  # type: ignore[operator]
        row["cho"] = row.get("cho", 0.0) + cho[t]  # type: ignore[operator]
        tp0 = time.perf_counter()
        plant.step(cho[t], delivered_basal + delivered_bolus, k_is[t])
        plant_s += time.perf_counter() - tp0
    trace = pd.DataFrame(rows)
    assert len(trace) == n_ticks
    order = [
        "time_min", "bg", "cgm", "insulin", "bolus", "cho", "announced", "unannounced", "k_is",
        "gp_mean", "gp_std", "train_time_min", "train_value", "train_kept", "train_reason",
        "solver_status", "command_source", "solve_time_s", "solver_time_s", "iterations",
        "disturbance_est", "glucose_est",
    ]  # fmt: skip
    trace = trace[order]
    metrics = metrics_table(trace.time_min.to_numpy(), trace.bg.to_numpy())
    phases = {"plant": plant_s, **controller.phase_time_s}
    return ClosedLoopResult(trace, metrics, meals, time.perf_counter() - t_start, phases)
