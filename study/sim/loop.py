"""The closed loop: virtual patient (with k_IS(t) and CGM noise) minute by minute, controller every
``Ts`` minutes (paper section V).

At each tick the controller reads the CGM and learns of meals announced since the last tick (with
their bolus ``G / CR``, the patient's carbohydrate ratio); the pump then holds the commanded rate
until the next tick, and delivers the bolus within the tick's minute. Unannounced meals give neither
bolus nor announcement. Seeds: one ``seed`` per run feeds, through ``numpy.random.SeedSequence``,
independent streams for the CGM noise and the random meals.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any, Literal

import numpy as np
import pandas as pd

from study.common.errors import InputError
from study.control.controller import Controller, ControllerConfig, TickInput
from study.control.lunze import discretise
from study.devices.pump import Pump, load_pump
from study.devices.sensor import CGM, load_sensor
from study.patient.gain import bolus_drop_per_unit
from study.patient.patients import load_patient
from study.patient.plant import Plant, PlantConfig
from study.patient.sensitivity import load_profile
from study.safety.layer import BolusGuard
from study.sim.faults import FaultSpec, FaultyCFTOC, apply_meal_faults, draw_plan
from study.sim.metrics import metrics_table
from study.sim.scenario import SCENARIOS, Meal, intake_per_minute, scenario_meals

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
    faults: FaultSpec = field(default_factory=FaultSpec)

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
        cftoc = replace(base.cftoc, solver=self.solver, terminal=self.terminal)
        return replace(base, use_gp=self.controller == "gp-mpc", cftoc=cftoc)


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
    cgm_ss, meal_ss, fault_ss = np.random.SeedSequence(cfg.seed).spawn(3)
    meals = scenario_meals(cfg.scenario, cfg.days, np.random.default_rng(meal_ss))
    fault_rng = np.random.default_rng(fault_ss)
    plan = draw_plan(cfg.faults, cfg.days * 1440, TS_MIN, fault_rng)
    meals = apply_meal_faults(meals, plan, fault_rng)
    ccfg = cfg.controller_config()
    reference = params.Gb if ccfg.reference_mg_dl is None else ccfg.reference_mg_dl
    scale = 1.0
    if ccfg.model == "per-patient":
        from study.patient.gain import insulin_gain

        scale = insulin_gain(params.name) / discretise().dc_gain
    model = discretise(TS_MIN, params.Vg, params.BW, scale)
    controller = Controller(model, params.basal_u_per_min, params.Gb, reference, ccfg)
    if cfg.qp_path == "native":
        # the fast path is compiled from the controller's own cvxpy problem (study.control.native)
        from study.control.native import NativeCFTOC

        controller.cftoc = NativeCFTOC(controller.cftoc, cfg.solver, dict(cfg.native_settings))  # type: ignore[assignment]
    clock = [0]
    if plan.solver:
        controller.cftoc = FaultyCFTOC(controller.cftoc, plan, lambda: clock[0])  # type: ignore[assignment]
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
        if m.told_grams > 0:
            tick = -(-m.minute // TS_MIN) * TS_MIN
            if tick < minutes:
                announce[tick] = announce.get(tick, 0.0) + m.told_grams
    unannounced = {(-(-m.minute // TS_MIN) * TS_MIN): m.grams for m in meals if not m.announced and m.eaten}

    n_ticks = minutes // TS_MIN
    rows: list[dict[str, object]] = []
    rate = params.basal_u_per_min
    bolus_u = 0.0
    plant_s = 0.0
    held: dict[int, float] = {}
    drop = bolus_drop_per_unit(cfg.patient) if ccfg.safety.bolus_fasting_floor_mg_dl > 0 else math.inf
    boluses = BolusGuard(ccfg.safety, TS_MIN, drop, params.Gb)
    for t in range(minutes):
        if t % TS_MIN == 0:
            clock[0] = t
            grams = announce.get(t, 0.0)
            reading = cgm.read(t, plant.sensor_glucose)
            fault = plan.cgm.get(t)
            if fault is not None:
                kind, value = fault
                if kind == "cgm_gap":
                    reading = math.nan
                elif kind == "cgm_jump":
                    reading += value
                elif kind == "cgm_range":
                    reading = value
                else:
                    reading = held.get(int(value), reading)
            held[t] = reading
            screened = reading if controller.guard.check(float(t), reading) == "ok" else math.nan
            bolus_u = boluses.announce(t, grams / params.CR, screened, grams) if grams > 0 else 0.0
            deferred, withheld, not_eaten_g, announced_at = boluses.due(t, screened)
            bolus_u += deferred
            if not_eaten_g > 0:
                controller.cancel_meal(not_eaten_g, announced_at, t)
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
                    "glucose_pred_30": out.glucose_predicted,
                    "sensor": out.sensor,
                    "safety": withheld or out.safety,
                    "fault": plan.solver.get(t) or (fault[0] if fault else ""),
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
        "disturbance_est", "glucose_est", "glucose_pred_30", "sensor", "safety", "fault",
    ]  # fmt: skip
    trace = trace[order]
    metrics = metrics_table(trace.time_min.to_numpy(), trace.bg.to_numpy())
    phases = {"plant": plant_s, **controller.phase_time_s}
    return ClosedLoopResult(trace, metrics, meals, time.perf_counter() - t_start, phases)
