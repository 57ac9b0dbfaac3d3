"""The MPC and GP-MPC controller (paper sections II-IV): filter, training data, GP, CFTOC.

Each call of :meth:`Controller.step` is one control tick (every ``Ts = 5`` min):

1. time update of the filter with the insulin delivered over the last step;
2. announced impulses at this tick (meal into ``x12``, bolus into the insulin depot);
3. measurement update with the CGM reading (skipped if the reading is not finite);
4. a training point from eq. 4, postprocessed (section IV-A), added to the GP if kept;
5. the GP's prediction of ``u_kIS`` over the horizon (zero for plain MPC);
6. the CFTOC; its first input is commanded if the solve is optimal, otherwise a fallback
   (the previous plan shifted by one step, else suspend below the reference and basal above it)
   and the reason is logged.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace

import numpy as np

from study.control.cftoc import CFTOC, CFTOCConfig, CFTOCSolution
from study.control.estimator import DisturbanceEstimator, FilterConfig
from study.control.gp import GPHyperparameters, IncrementalGP
from study.control.lunze import GUT_IN, GUT_OUT, Array, DiscreteLunze
from study.control.training import (
    KEPT,
    AnnouncedMealAppearance,
    TrainingConfig,
    TrainingPoint,
    classify,
    extract,
)
from study.safety.layer import OK, SafetyConfig, SafetyLayer, SensorGuard

SENSOR = "sensor"  # training-point reason: no accepted CGM reading at this tick


@dataclass(frozen=True)
class ControllerConfig:
    """Controller settings. ``use_gp`` False is the paper's MPC.

    ``reference_mg_dl`` is the glucose set point; None means the patient's fasting glucose ``Gb``
    (the paper's rule). The default is the paper's stated reference, 122 mg/dl (its patient 1's
    fasting glucose), because adult#001, the stand-in for patient 1, has ``Gb`` = 138.56 mg/dl, and
    with that set point the whole day sits 16 mg/dl higher: measured on ``paper`` (seed 1), MPC
    70-180 % 74.3 vs GP-MPC 70.5 with ``Gb``, against 85.4 vs 86.7 with 122. The model stays
    linearised at the patient's basal state; the offset enters the CFTOC (see :mod:`study.control.cftoc`).
    """

    use_gp: bool = True
    reference_mg_dl: float | None = 122.0
    cftoc: CFTOCConfig = field(default_factory=CFTOCConfig)
    gp: GPHyperparameters = field(default_factory=GPHyperparameters)
    filter: FilterConfig = field(default_factory=FilterConfig)
    training: TrainingConfig = field(default_factory=TrainingConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    #: "paper" (the printed model, fitted to the paper's patient 1) or "per-patient" (``B`` scaled so
    #: that the model's insulin gain equals the patient's, measured on the plant)
    model: str = "paper"


@dataclass(frozen=True)
class TickInput:
    """What the controller learns at a tick: time (min), CGM (mg/dl), announced carbohydrate (g)
    and the bolus given now (U)."""

    time_min: float
    cgm_mg_dl: float
    announced_g: float = 0.0
    bolus_u: float = 0.0


@dataclass(frozen=True)
class TickOutput:
    """The command and what led to it."""

    rate_u_per_min: float
    source: str
    solver_status: str
    solve_time_s: float
    solver_time_s: float
    iterations: int
    gp_mean: float
    gp_std: float
    training: TrainingPoint | None
    disturbance: float
    glucose_estimate: float
    plan: Array
    sensor: str = OK
    safety: str = ""
    glucose_predicted: float = math.nan


class Controller:
    """MPC / GP-MPC for one patient.

    Parameters
    ----------
    model : DiscreteLunze
        Controller model (discretised at ``model.ts_min``).
    basal_u_per_min : float
        The patient's basal rate (U/min); ``u`` is relative to it.
    basal_glucose_mg_dl : float
        The patient's basal glucose ``Gb`` (mg/dl), the model's linearisation point.
    reference_mg_dl : float
        The glucose reference (mg/dl).
    cfg : ControllerConfig
        Settings.
    """

    def __init__(
        self,
        model: DiscreteLunze,
        basal_u_per_min: float,
        basal_glucose_mg_dl: float,
        reference_mg_dl: float,
        cfg: ControllerConfig,
    ) -> None:
        self.cfg = cfg
        self.model = model
        self.ts = model.ts_min
        self.basal_mU = basal_u_per_min * 1000.0
        self.reference = reference_mg_dl
        self.basal_glucose = basal_glucose_mg_dl
        self.estimator = DisturbanceEstimator(model, basal_glucose_mg_dl, cfg.filter)
        self.gp = IncrementalGP(cfg.gp)
        self.cftoc = CFTOC(model, self.basal_mU, cfg.cftoc, reference_mg_dl - basal_glucose_mg_dl)
        self.meal_ra = AnnouncedMealAppearance(model)
        self._N = cfg.cftoc.N
        self._u_lo = -self.basal_mU
        self._u_hi = cfg.cftoc.u_max_mU_per_min - self.basal_mU
        self._prev: tuple[float, Array, float, float] | None = None  # (time, x, u, ra)
        self._plan: Array | None = None
        self._u_last = 0.0
        self._last_meal_min = -math.inf
        self.guard = SensorGuard(cfg.safety)
        self.safety = SafetyLayer(cfg.safety, cfg.cftoc.u_max_mU_per_min / 1000.0, self.ts)
        self._last_good_min = -math.inf
        # (1) of the solver-fault chain: the softened problem, when the primary one is the hard one
        self.soft_cftoc = (
            CFTOC(
                model,
                self.basal_mU,
                replace(cfg.cftoc, terminal="soft"),
                reference_mg_dl - basal_glucose_mg_dl,
            )
            if cfg.cftoc.terminal == "hard"
            else None
        )
        #: wall time spent per block (s), for the closed-loop benchmark
        self.phase_time_s = {"filter": 0.0, "training": 0.0, "gp": 0.0, "cftoc": 0.0}

    def _fallback(self, glucose: float) -> tuple[float, str]:
        """(2) the previous plan shifted by one step, else (3) a glucose-dependent safe rate: suspend
        below the reference (or when glucose is unknown), basal otherwise."""
        if self._plan is not None and len(self._plan) > 1 and np.all(np.isfinite(self._plan[1:])):
            u = float(self._plan[1])
            self._plan = self._plan[1:]
            return u, "fallback_shifted_plan"
        self._plan = None
        if math.isfinite(glucose) and glucose >= self.reference:
            return 0.0, "fallback_basal"
        return self._u_lo, "fallback_suspend"

    def _solve(self, x: Array, w: Array) -> CFTOCSolution:
        """The CFTOC; any exception of a solver or its interface becomes a non-applied solution."""
        try:
            return self.cftoc.solve(x, w)
        except Exception as exc:
            return CFTOCSolution(
                np.full(self._N, np.nan), f"exception: {type(exc).__name__}", False, 0.0, math.nan, -1
            )

    def cancel_meal(self, grams: float, announced_min: float, now_min: float) -> None:
        """Remove an announced meal that was not eaten (its bolus confirmation failed) from the
        filter's gut states and from the Ra tracker: the meal impulse ``meal_scale * grams`` into
        ``x12``, propagated through the gut block from the announcement to now."""
        steps = round((now_min - announced_min) / self.ts)
        idx = [GUT_OUT, GUT_IN]
        gut = self.model.a[np.ix_(idx, idx)]
        x = np.array([0.0, self.model.meal_scale * grams])
        for _ in range(steps):
            x = gut @ x
        dx = np.zeros(len(self.estimator.x))
        dx[GUT_OUT], dx[GUT_IN] = -x[0], -x[1]
        self.estimator.add_impulse(dx)
        self.meal_ra.cancel(x)

    def _predict_glucose(self, u: float, minutes: float) -> float:
        """The filter's glucose (mg/dl) ``minutes`` ahead with ``u`` held and the disturbance kept."""
        est = self.estimator
        x = est.x.copy()
        for _ in range(round(minutes / self.ts)):
            x = self.model.a @ x + self.model.b * u + self.model.bk * est.disturbance
        return float(x[0] + self.basal_glucose)

    def step(self, tick: TickInput) -> TickOutput:
        """One control tick; returns the pump rate (U/min) to hold until the next tick."""
        est = self.estimator
        clock = time.perf_counter
        t0 = clock()
        first = self._prev is None
        if not first:
            est.predict(self._u_last)
            self.meal_ra.advance()
        impulse = np.zeros(len(est.x))
        if tick.announced_g > 0:
            impulse[11] += self.model.meal_scale * tick.announced_g
            self.meal_ra.announce(tick.announced_g)
            self._last_meal_min = tick.time_min
        if tick.bolus_u > 0:
            impulse += self.model.bolus_impulse * tick.bolus_u
        if np.any(impulse):
            est.add_impulse(impulse)
        verdict = self.guard.check(tick.time_min, tick.cgm_mg_dl)
        good = verdict == OK
        cgm = tick.cgm_mg_dl if good else math.nan
        if good:
            est.update(cgm)
            self._last_good_min = tick.time_min
        t1 = clock()
        ra_now = self.meal_ra.ra_mg_per_min
        point = None
        if self._prev is not None:
            t_prev, x_prev, u_prev, ra_prev = self._prev
            value = extract(self.model, x_prev, est.x, u_prev)
            reason = classify(value, ra_prev, ra_now, self.cfg.training, t_prev - self._last_meal_min)
            point = TrainingPoint(t_prev, value, reason)
            t2 = clock()
            if point.reason == KEPT and math.isfinite(tick.cgm_mg_dl):
                self.gp.add(point.time_min, point.value)
        else:
            t2 = clock()
        times = tick.time_min + self.ts * np.arange(self._N, dtype=float)
        if self.cfg.use_gp:
            pred = self.gp.predict(times, std_points=1)
            w, gp_mean, gp_std = pred.mean, float(pred.mean[0]), float(pred.std[0])
        else:
            w, gp_mean, gp_std = np.zeros(self._N), 0.0, 0.0
        t3 = clock()
        if good or self._prev is None:
            sol = self._solve(est.x, w)
            if not sol.applied and self.soft_cftoc is not None:
                soft = self.soft_cftoc.solve(est.x, w)
                if soft.applied:
                    sol = replace(soft, status=f"{sol.status}->soft")
        else:
            sol = CFTOCSolution(np.full(self._N, np.nan), f"no_cgm:{verdict}", False, 0.0, math.nan, -1)
        t4 = clock()
        pt = self.phase_time_s
        pt["filter"] += t1 - t0
        pt["training"] += t2 - t1
        pt["gp"] += t3 - t2
        pt["cftoc"] += t4 - t3
        glucose = float(est.x[0] + self.basal_glucose)
        if sol.applied:
            u = float(np.clip(sol.u[0], self._u_lo, self._u_hi))
            self._plan = sol.u
            source = "cftoc" if "->soft" not in sol.status else "fallback_soft"
        elif not good and tick.time_min - self._last_good_min > self.cfg.safety.plan_hold_max_min:
            # sensor out for longer than the plan may be trusted: the safe rate on the estimate
            self._plan = None
            u, source = self._fallback(glucose if math.isfinite(self._last_good_min) else math.nan)
        else:
            u, source = self._fallback(glucose)
        u = float(np.clip(u, self._u_lo, self._u_hi)) if math.isfinite(u) else self._u_lo
        predicted = self._predict_glucose(u, self.cfg.safety.prediction_min)
        rate, intervention = self.safety.apply((self.basal_mU + u) / 1000.0, cgm, predicted)
        u = rate * 1000.0 - self.basal_mU
        self._u_last = u
        self._prev = (tick.time_min, est.x.copy(), u, ra_now)
        return TickOutput(
            rate_u_per_min=rate,
            source=source,
            solver_status=sol.status,
            solve_time_s=sol.wall_time_s,
            solver_time_s=sol.solver_time_s,
            iterations=sol.iterations,
            gp_mean=gp_mean,
            gp_std=gp_std,
            training=point,
            disturbance=est.disturbance,
            glucose_estimate=glucose,
            plan=sol.u,
            sensor=verdict,
            safety=intervention,
            glucose_predicted=predicted,
        )
