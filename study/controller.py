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
from dataclasses import dataclass, field

import numpy as np

from study.cftoc import CFTOC, CFTOCConfig
from study.estimator import DisturbanceEstimator, FilterConfig
from study.gp import GPHyperparameters, IncrementalGP
from study.lunze import Array, DiscreteLunze
from study.training import KEPT, AnnouncedMealAppearance, TrainingConfig, TrainingPoint, classify, extract


@dataclass(frozen=True)
class ControllerConfig:
    """Controller settings. ``use_gp`` False is the paper's MPC.

    ``reference_mg_dl`` is the glucose set point; None means the patient's fasting glucose ``Gb``
    (the paper's rule). The default is the paper's stated reference, 122 mg/dl (its patient 1's
    fasting glucose), because adult#001, the stand-in for patient 1, has ``Gb`` = 138.56 mg/dl, and
    with that set point the whole day sits 16 mg/dl higher: measured on ``paper`` (seed 1), MPC
    70-180 % 74.3 vs GP-MPC 70.5 with ``Gb``, against 85.4 vs 86.7 with 122. The model stays
    linearised at the patient's basal state; the offset enters the CFTOC (see :mod:`study.cftoc`).
    """

    use_gp: bool = True
    reference_mg_dl: float | None = 122.0
    cftoc: CFTOCConfig = field(default_factory=CFTOCConfig)
    gp: GPHyperparameters = field(default_factory=GPHyperparameters)
    filter: FilterConfig = field(default_factory=FilterConfig)
    training: TrainingConfig = field(default_factory=TrainingConfig)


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
        #: wall time spent per block (s), for the closed-loop benchmark
        self.phase_time_s = {"filter": 0.0, "training": 0.0, "gp": 0.0, "cftoc": 0.0}

    def _fallback(self, cgm: float) -> tuple[float, str]:
        if self._plan is not None and len(self._plan) > 1 and np.all(np.isfinite(self._plan[1:])):
            u = float(self._plan[1])
            self._plan = self._plan[1:]
            return u, "fallback_shifted_plan"
        self._plan = None
        if math.isfinite(cgm) and cgm >= self.reference:
            return 0.0, "fallback_basal"
        return self._u_lo, "fallback_suspend"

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
        if math.isfinite(tick.cgm_mg_dl):
            est.update(tick.cgm_mg_dl)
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
        sol = self.cftoc.solve(est.x, w)
        t4 = clock()
        pt = self.phase_time_s
        pt["filter"] += t1 - t0
        pt["training"] += t2 - t1
        pt["gp"] += t3 - t2
        pt["cftoc"] += t4 - t3
        if sol.applied:
            u = float(np.clip(sol.u[0], self._u_lo, self._u_hi))
            self._plan = sol.u
            source = "cftoc"
        else:
            u, source = self._fallback(tick.cgm_mg_dl)
        u = float(np.clip(u, self._u_lo, self._u_hi))
        self._u_last = u
        self._prev = (tick.time_min, est.x.copy(), u, ra_now)
        rate = (self.basal_mU + u) / 1000.0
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
            glucose_estimate=float(est.x[0] + self.basal_glucose),
            plan=sol.u,
        )
