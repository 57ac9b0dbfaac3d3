"""The MPC and GP-MPC controllers (paper sections II-IV): filter, training data, GP, CFTOC.

Each call of :meth:`MPCController.step` is one control tick (every ``Ts = 5`` min):

1. time update of the filter with the insulin the pump delivered over the last step (and a meal
   found not eaten taken out of the model);
2. announced impulses at this tick (meal into ``x12``, bolus into the insulin depot);
3. measurement update with the screened CGM reading (skipped if the safety layer rejected it);
4. a training point from eq. 4, postprocessed (section IV-A), added to the GP if kept;
5. the GP's prediction of ``u_kIS`` over the horizon (zero for plain MPC);
6. the CFTOC; its first input is requested if the solve is optimal, otherwise a fallback: with the
   hard terminal the softened problem (through the same backend), then the previous plan shifted
   by one step, else suspend below the reference and basal above it; the reason is logged.

The safety layer (low-glucose suspend on the 30-min prediction and on the 6-h forecast of
:meth:`MPCController.forecast_low`, insulin-on-board and hourly limits) acts after the controller, in
the loop; the controller learns what was delivered at the next tick.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np

from study.common.errors import InputError, check_choice, check_range
from study.control.basal_bolus import BasalBolusConfig
from study.control.cftoc import CFTOC, CFTOCBackend, CFTOCConfig, CFTOCSolution
from study.control.estimator import DisturbanceEstimator, Estimator, FilterConfig
from study.control.gp import GPHyperparameters, IncrementalGP
from study.control.interface import NO_FORECAST, Command, Diagnostic, Forecast, Tick
from study.control.lunze import GUT_IN, GUT_OUT, NX, Array, DiscreteLunze
from study.control.lunze_nonlinear import step as nonlinear_step
from study.control.oref0.profile import OrefConfig
from study.control.training import (
    KEPT,
    SENSOR,
    AnnouncedMealAppearance,
    TrainingConfig,
    TrainingPoint,
    classify,
    extract,
)

#: Controller models: identified on the patient's own input-output data (the paper's procedure,
#: :mod:`study.identification`), the matrices printed in eq. 9, or those with ``B`` scaled to the
#: patient's insulin gain.
MODELS = ("identified", "identified-nonlinear", "paper", "per-patient")
#: State estimators: the UKF with the disturbance state (:class:`DisturbanceEstimator`) or the
#: true-glucose one (:class:`~study.control.estimator.TrueStateEstimator`).
ESTIMATORS = ("ukf", "true-state")
#: what the CFTOC is told the sensitivity disturbance does over its horizon (ControllerConfig)
HORIZON_DISTURBANCES = ("paper", "offset")

#: A way to solve a CFTOC problem: given the cvxpy problem (the definition), the backend to use.
BackendFactory = Callable[[CFTOC], CFTOCBackend]


def cvxpy_backend(problem: CFTOC) -> CFTOCBackend:
    """The cvxpy path: the problem solves itself through ``Problem.solve``."""
    return problem


@dataclass(frozen=True)
class ControllerConfig:
    """Settings of the MPC / GP-MPC (the controller kind itself is the run's ``controller``).

    ``reference_mg_dl`` is the glucose set point; None (the default) means the patient's fasting
    glucose ``Gb``, the paper's rule. The model stays linearised at the patient's basal state; a
    set point elsewhere enters the CFTOC as an offset (see :mod:`study.control.cftoc`).

    ``model``: ``"identified"`` (the default: the Lunze structure fitted to this patient's
    input-output data, as the paper fitted its patient 1's; read from ``study/data/models``),
    ``"paper"`` (the matrices printed in eq. 9, which belong to the paper's simulator's patient) or
    ``"per-patient"`` (the printed ones with ``B`` scaled so that the model's insulin gain equals
    the patient's, measured on the plant), or ``"identified-nonlinear"`` (the paper's
    arrangement: the identified reduced nonlinear variant in the filter, its linearisation at
    basal in the CFTOC and for the training data). The defaults are the ones safe for any patient: the
    printed model with a fixed set point can overdose a patient whose insulin gain is several times
    the model's (a child; docs/population.md). ``basal_bolus``: the settings of the
    standard-therapy baseline (used when the run's controller is ``basal-bolus``); ``oref``: the
    profile rules of OpenAPS's algorithm (used when it is ``oref0`` or ``oref1``).
    ``cftoc``: the CFTOC's horizon, weights, bound and solver (:class:`CFTOCConfig`); ``gp``:
    the GP's hyperparameters (paper Table I); ``filter``: the noise model of the UKF and
    disturbance estimator; ``estimator``: ``"ukf"`` (the default, the paper's filter) or
    ``"true-state"`` (the model's state with the plant's true glucose,
    :class:`~study.control.estimator.TrueStateEstimator`; a simulation-only reference);
    ``horizon_disturbance``: what the CFTOC is told the sensitivity disturbance ``w`` does over its
    horizon: ``"paper"`` (the default) the GP's prediction for GP-MPC and zero for MPC, as eq. 8
    has it; ``"offset"`` the filter's disturbance estimate now, held, plus for GP-MPC the GP's
    predicted change from now (``w_j = d + mu(t_j) - mu(t_0)``): offset-free MPC (the estimated
    disturbance persists, as the filter's random-walk model says), with the GP adding the daily
    shape. Why an option: with ``w = 0`` a patient whose model needs a large persistent ``d`` to
    follow the readings is predicted to fall far as soon as the horizon starts, and the CFTOC
    holds insulin back (adolescent#005: 2-h predictions hundreds of mg/dl too low).
    ``training``: the thresholds that keep or discard a training point of
    the GP. ``plan_hold_max_min``: how long the last plan may
    be followed while the sensor is out (min). ``prediction_min``: horizon of the glucose
    prediction handed to the safety layer (min). ``forecast_min``: length of the low-glucose
    forecast handed to the safety layer (min, a multiple of the control period; 0: no forecast,
    which leaves the safety layer's forecast suspend without input; see
    :meth:`MPCController.forecast_low`). Why 360: Loop's forecast length (the action of its
    rapid-acting insulin curve), and the plants are that slow: open loop from fasting, a meal with
    its CR bolus reaches its nadir about 7 h later (docs/population.md has the check), so a shorter
    forecast ends before the lowest point of the insulin already given.
    """

    reference_mg_dl: float | None = None
    model: Literal["identified", "identified-nonlinear", "paper", "per-patient"] = "identified"
    cftoc: CFTOCConfig = field(default_factory=CFTOCConfig)
    gp: GPHyperparameters = field(default_factory=GPHyperparameters)
    filter: FilterConfig = field(default_factory=FilterConfig)
    training: TrainingConfig = field(default_factory=TrainingConfig)
    basal_bolus: BasalBolusConfig = field(default_factory=BasalBolusConfig)
    oref: OrefConfig = field(default_factory=OrefConfig)
    plan_hold_max_min: float = 30.0
    prediction_min: float = 30.0
    forecast_min: float = 360.0
    estimator: Literal["ukf", "true-state"] = "ukf"
    horizon_disturbance: Literal["paper", "offset"] = "paper"

    def __post_init__(self) -> None:
        if self.reference_mg_dl is not None:
            check_range("reference_mg_dl", self.reference_mg_dl, 40.0, 300.0)
        check_choice("model", self.model, MODELS)
        check_choice("estimator", self.estimator, ESTIMATORS)
        check_choice("horizon_disturbance", self.horizon_disturbance, HORIZON_DISTURBANCES)
        check_range("plan_hold_max_min", self.plan_hold_max_min, 0.0, 1440.0)
        check_range("prediction_min", self.prediction_min, 0.0, 240.0)
        check_range("forecast_min", self.forecast_min, 0.0, 720.0)
        for name, kind in (("cftoc", CFTOCConfig), ("gp", GPHyperparameters), ("filter", FilterConfig),
                           ("training", TrainingConfig), ("basal_bolus", BasalBolusConfig)):  # fmt: skip
            if not isinstance(getattr(self, name), kind):
                raise InputError(name, f"must be a {kind.__name__}")


@dataclass
class _Step:
    """The filter's state at the last tick, for the next training point."""

    time_min: float
    x: Array
    ra: float


#: How long after an announcement the controller keeps its no-meal prediction (min).
SHADOW_MIN = 180.0


class MPCController:
    """MPC / GP-MPC for one patient (see module docstring).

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
    use_gp : bool
        False is the paper's MPC (no GP prediction), True the GP-MPC.
    backend : BackendFactory
        How the CFTOC is solved (:func:`cvxpy_backend`, the native path, or a wrapper); the
        softened fallback problem goes through the same factory.
    estimator : Estimator, optional
        The state estimator (:class:`~study.control.estimator.Estimator`); by default the UKF
        (:class:`DisturbanceEstimator`) on ``model`` with ``cfg.filter``.
    """

    def __init__(
        self,
        model: DiscreteLunze,
        basal_u_per_min: float,
        basal_glucose_mg_dl: float,
        reference_mg_dl: float,
        *,
        cfg: ControllerConfig,
        use_gp: bool = True,
        backend: BackendFactory = cvxpy_backend,
        estimator: Estimator | None = None,
    ) -> None:
        self.cfg = cfg
        self.use_gp = use_gp
        self.model = model
        self.ts = model.ts_min
        self.basal_mU = basal_u_per_min * 1000.0
        self.reference = reference_mg_dl
        self.basal_glucose = basal_glucose_mg_dl
        self.estimator: Estimator = (
            DisturbanceEstimator(model, basal_glucose_mg_dl, cfg.filter) if estimator is None else estimator
        )
        self.gp = IncrementalGP(cfg.gp)
        offset = reference_mg_dl - basal_glucose_mg_dl
        self.cftoc = backend(
            CFTOC(model, self.basal_mU, cfg.cftoc, offset, basal_glucose_mg_dl=basal_glucose_mg_dl)
        )
        # (1) of the solver-fault chain: the softened problem, when the primary one is the hard one
        soft = replace(cfg.cftoc, terminal="soft")
        self.soft_cftoc = (
            backend(CFTOC(model, self.basal_mU, soft, offset, basal_glucose_mg_dl=basal_glucose_mg_dl))
            if cfg.cftoc.terminal == "hard"
            else None
        )
        self.meal_ra = AnnouncedMealAppearance(model)
        self._N = cfg.cftoc.N
        self._u_lo = -self.basal_mU
        self._u_hi = cfg.cftoc.u_max_mU_per_min - self.basal_mU
        self._prev: _Step | None = None
        self._plan: Array | None = None
        self._last_meal_min = -math.inf
        self._last_good_min = -math.inf
        self._pred_row, self._pred_u, self._pred_d = self._prediction_rows(cfg.prediction_min)
        self._forecast_rows = self._glucose_rows(cfg.forecast_min)
        self._shadow: Array | None = None  # see _advance_shadow
        self._shadow_d = 0.0
        self._shadow_from = -math.inf
        self._meal_effect = np.zeros(NX)  # the last announced meal's own part of the state
        self._forecast = NO_FORECAST  # the forecasts behind the last command (see forecast)
        #: wall time spent per block (s), for the closed-loop benchmark
        self.phase_time_s = {"filter": 0.0, "training": 0.0, "gp": 0.0, "cftoc": 0.0}

    def cancel_meal(self, grams: float, announced_min: float, now_min: float) -> None:
        """Remove an announced meal that was not eaten from the filter's gut states and from the Ra
        tracker: the meal impulse ``meal_scale * grams`` into ``x12``, propagated through the
        linear gut block from the announcement to now, and never more than the filter still holds
        in each gut state (gut contents cannot be negative; with ``filter.meal_cv`` > 0 the
        readings may already have taken part of the meal out, and the nonlinear variant's gut
        empties on its own clock, which the linear propagation only approximates).

        Parameters
        ----------
        grams : float
            Carbohydrate of the announced meal (g), as announced.
        announced_min : float
            Minute of the announcement (min since 00:00 of day 1).
        now_min : float
            The current tick's time (min since 00:00 of day 1), at or after the announcement.
        """
        steps = round((now_min - announced_min) / self.ts)
        idx = [GUT_OUT, GUT_IN]
        gut = self.model.a[np.ix_(idx, idx)]
        x = np.array([0.0, self.model.meal_scale * grams])
        for _ in range(steps):
            x = gut @ x
        taken = np.minimum(x, np.maximum(self.estimator.x[idx], 0.0))
        dx = np.zeros(len(self.estimator.x))
        dx[GUT_OUT], dx[GUT_IN] = -taken[0], -taken[1]
        self.estimator.add_impulse(dx)
        self.meal_ra.cancel(x)

    def _advance_shadow(self, tick: Tick, u_delivered: float) -> None:
        """The open-loop prediction of the states had the last announced meal not been eaten: from
        the filter's estimate just before that meal's impulse, stepped with the insulin delivered
        and the boluses given and the disturbance held, never corrected by a reading (a correction
        would pull it towards the CGM, which is what it is compared with). Stepped with the
        filter's own model (the nonlinear variant where the filter uses it), glucose floored at 0
        mg/dl: left open loop for up to 2 h a linear child's model predicted -113 mg/dl after a
        2 U bolus (child#001), and any reading would then look like a meal. Kept for
        ``SHADOW_MIN`` after the announcement, longer than any confirmation the bolus guard waits
        for. The meal's own effect (the difference between the predictions with and without it)
        is the linear model's."""
        m = self.model
        if self._shadow is not None:
            if tick.time_min - self._shadow_from > SHADOW_MIN or tick.not_eaten_g > 0:
                self._shadow = None
            else:
                self._shadow = self._shadow_step(self._shadow, u_delivered)
                self._meal_effect = m.a @ self._meal_effect
        if tick.announced_g > 0:
            self._shadow = self.estimator.x.copy()
            self._shadow_d = self.estimator.disturbance
            self._shadow_from = tick.time_min
            self._meal_effect = np.zeros(NX)
            self._meal_effect[GUT_IN] = m.meal_scale * tick.announced_g
        if self._shadow is not None and tick.bolus_u > 0:
            self._shadow = self._shadow + m.bolus_impulse * tick.bolus_u

    def _shadow_step(self, x: Array, u: float) -> Array:
        """One tick of the no-meal prediction from ``x`` with ``u`` (mU/min above basal) held."""
        m = self.model
        nxt: Array
        if m.nonlinear is not None:
            nxt = nonlinear_step(m.nonlinear, x[None, :], u)[0] + m.bk * self._shadow_d
        else:
            nxt = m.a @ x + m.b * u + m.bk * self._shadow_d
        nxt[0] = max(nxt[0], -self.basal_glucose)
        return nxt

    def _meal_effect_next(self) -> float:
        """The last announced meal's own glucose effect (mg/dl) one tick ahead, as the model
        predicts it (NaN without a shadow)."""
        return float(self.model.a[0] @ self._meal_effect) if self._shadow is not None else math.nan

    def _without_meal_next(self, u: float) -> float:
        """The shadow's glucose (mg/dl) one tick ahead with ``u`` held (NaN without a shadow)."""
        if self._shadow is None:
            return math.nan
        return float(self._shadow_step(self._shadow, u)[0] + self.basal_glucose)

    def _time_update(self, tick: Tick) -> None:
        """Steps 1-3 of the module docstring."""
        est = self.estimator
        if tick.not_eaten_g > 0:
            self.cancel_meal(tick.not_eaten_g, tick.not_eaten_announced_min, tick.time_min)
        u_delivered = tick.delivered_u_per_min * 1000.0 - self.basal_mU
        if self._prev is not None:
            est.predict(u_delivered)
            self.meal_ra.advance()
        self._advance_shadow(tick, u_delivered)
        if tick.announced_g > 0 or tick.bolus_u > 0:  # most ticks have neither: no arrays built
            self._add_impulses(tick)
        if tick.sensor == "ok":
            est.update(tick.cgm_mg_dl)
            self._last_good_min = tick.time_min

    def _add_impulses(self, tick: Tick) -> None:
        """Step 2: this tick's announced meal into the gut state, with its size's uncertainty, and
        its bolus into the insulin depot."""
        est = self.estimator
        impulse = np.zeros(len(est.x))
        variance = np.zeros(len(est.x))
        if tick.announced_g > 0:
            impulse[GUT_IN] += self.model.meal_scale * tick.announced_g
            variance[GUT_IN] = (self.cfg.filter.meal_cv * impulse[GUT_IN]) ** 2
            self.meal_ra.announce(tick.announced_g)
            self._last_meal_min = tick.time_min
        if tick.bolus_u > 0:
            impulse += self.model.bolus_impulse * tick.bolus_u
        if np.any(impulse):
            est.add_impulse(impulse, variance if variance.any() else None)

    def _training_point(self, tick: Tick) -> TrainingPoint | None:
        """Step 4: eq. 4 over the last step, postprocessed; added to the GP if kept. A step that
        ends on a rejected reading gives no evidence (the filter only predicted): ``sensor``."""
        prev = self._prev
        if prev is None:
            return None
        u_prev = tick.delivered_u_per_min * 1000.0 - self.basal_mU
        value = extract(self.model, prev.x, self.estimator.x, u_prev)
        if tick.sensor != "ok":
            return TrainingPoint(prev.time_min, value, SENSOR)
        since = prev.time_min - self._last_meal_min
        reason = classify(value, prev.ra, self.meal_ra.ra_mg_per_min, self.cfg.training, since_meal_min=since)
        if reason == KEPT:
            self.gp.add(prev.time_min, value)
        return TrainingPoint(prev.time_min, value, reason)

    def _prediction(self, time_min: float) -> tuple[Array, float, float, float]:
        """Step 5: the GP's ``u_kIS`` over the horizon, its first mean and SD, and its last mean
        (the horizon-end prediction the held-out report scores)."""
        if not self.use_gp:
            held = self.estimator.disturbance if self.cfg.horizon_disturbance == "offset" else 0.0
            return np.full(self._N, held), 0.0, 0.0, 0.0
        times = time_min + self.ts * np.arange(self._N, dtype=float)
        pred = self.gp.predict(times, std_points=1)
        w = pred.mean
        if self.cfg.horizon_disturbance == "offset":
            w = w - w[0] + self.estimator.disturbance
        return w, float(pred.mean[0]), float(pred.std[0]), float(pred.mean[-1])

    def _guarded(self, backend: CFTOCBackend, x: Array, w: Array) -> CFTOCSolution:
        """A solve; any exception of a solver or its interface becomes a non-applied solution."""
        try:
            return backend.solve(x, w)
        except Exception as exc:
            return CFTOCSolution(np.full(self._N, np.nan), f"exception: {type(exc).__name__}", False, 0.0,
                                 math.nan, -1)  # fmt: skip

    def _solve(self, tick: Tick, w: Array) -> CFTOCSolution:
        """Step 6's solve: the primary problem, then the softened one (both guarded)."""
        if tick.sensor != "ok" and self._prev is not None:
            return CFTOCSolution(np.full(self._N, np.nan), f"no_cgm:{tick.sensor}", False, 0.0, math.nan, -1)
        x = self.estimator.x
        sol = self._guarded(self.cftoc, x, w)
        if not sol.applied and self.soft_cftoc is not None:
            soft = self._guarded(self.soft_cftoc, x, w)
            if soft.applied:
                sol = replace(soft, status=f"{sol.status}->soft")
        return sol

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

    def _choose(self, sol: CFTOCSolution, tick: Tick) -> tuple[float, str]:
        """The input (mU/min above basal) and its source: the plan's first input, or a fallback."""
        glucose = float(self.estimator.x[0] + self.basal_glucose)
        if sol.applied:
            self._plan = sol.u
            u, source = float(sol.u[0]), ("cftoc" if "->soft" not in sol.status else "fallback_soft")
        elif tick.sensor != "ok" and tick.time_min - self._last_good_min > self.cfg.plan_hold_max_min:
            # sensor out for longer than the plan may be trusted: the safe rate on the estimate
            self._plan = None
            u, source = self._fallback(glucose if math.isfinite(self._last_good_min) else math.nan)
        else:
            u, source = self._fallback(glucose)
        # min/max: np.clip's result for a finite float, without a numpy call each tick
        return (min(max(u, self._u_lo), self._u_hi) if math.isfinite(u) else self._u_lo), source

    def _power_rows(self, steps: int) -> Array:
        """The first rows of ``A^j``, ``j = 0 .. steps`` (row ``j``): ``x1`` ``j`` steps ahead of
        ``x`` with no input and no disturbance is row ``j`` times ``x``."""
        a = self.model.a
        rows = np.empty((steps + 1, len(a)))
        power = np.eye(len(a))
        for j in range(steps + 1):
            rows[j] = power[0]
            power = a @ power
        return rows

    def _prediction_rows(self, minutes: float) -> tuple[Array, float, float]:
        """``x1`` after ``n = minutes / Ts`` steps of ``x+ = A x + B u + B^kIS d`` with ``u`` and
        ``d`` held, as ``r . x + g_u u + g_d d``: ``r`` the first row of ``A^n``, ``g_u`` and ``g_d``
        that of ``sum_{j<n} A^j`` times ``B`` and ``B^kIS`` (computed once: a tick then costs one dot
        product instead of ``n`` matrix-vector products)."""
        n = round(minutes / self.ts)
        rows = self._power_rows(n)
        total = np.zeros(rows.shape[1])
        for row in rows[:n]:
            total += row
        return rows[n].copy(), float(total @ self.model.b), float(total @ self.model.bk)

    def _glucose_rows(self, minutes: float) -> Array:
        """The first rows of ``A^j``, ``j = 1 .. minutes / Ts``, for :meth:`forecast_low`. A horizon
        that is not a whole number of steps is refused rather than rounded (2 min would round to
        no forecast at all)."""
        steps = minutes / self.ts
        if minutes != 0.0 and not (steps >= 1 and math.isclose(steps, round(steps))):
            allowed = f"0 or a whole multiple of the control period ({self.ts} min)"
            raise InputError("forecast_min", f"{minutes}: {allowed}")
        return self._power_rows(round(steps))[1:]

    def forecast_low(self, cgm_mg_dl: float = math.nan) -> float:
        """The lowest glucose (mg/dl) of the model's forecast over the next ``forecast_min``
        minutes, with the basal rate continuing and the disturbance not extrapolated, started
        from the reading:

        ``G_low = G_0 + min_{j = 1..n} (e_1' A^j x - e_1' x)``, ``n = forecast_min / Ts``,

        ``x`` the filter's state after this tick's update (deviations from basal; ``x_1`` in
        mg/dl), ``A`` the model's (linear) transition over ``Ts``, ``G_0`` the accepted CGM
        reading ``cgm_mg_dl`` or, without one, the filter's glucose ``x_1 + Gb``. NaN with
        ``forecast_min`` 0.

        It is the forecast of Loop's suspend rule (zero temporary basal while any forecast
        glucose is below the suspend threshold), built as Loop builds it: the model's predicted
        change added to the current reading, so a filter that lags a fast meal rise (child#008:
        estimate 342 against a reading of 508 mg/dl) does not suspend at 500 mg/dl. The state
        carries the insulin already given (depot and plasma states) and the announced meal still
        in the gut, so the forecast sees the low that a meal bolus causes hours later, beyond the
        30-min prediction and the CFTOC's 150-min horizon. Basal continuing (``u = 0``): the
        rule asks whether the insulin already given is too much, whatever the plan (a plan above
        basal held for hours always forecasts a low). ``d = 0``: a disturbance estimate held for
        hours extrapolates a transient (docs/safety.md says what holding it did); a departure from
        Loop, which decays its retrospective correction over about an hour rather than dropping it
        (the decay was not compared).
        The same forecast for MPC and GP-MPC, so the safety rule does not depend on the learning
        part; the model's linear part (the CFTOC's) also with the nonlinear variant in the filter,
        for the same reason the CFTOC uses it: one linear prediction per tick, computed as ``n``
        precomputed rows times ``x``.

        Parameters
        ----------
        cgm_mg_dl : float
            The accepted CGM reading of this tick (mg/dl); NaN (the default) when there is none,
            and the forecast starts from the filter's glucose.

        Returns
        -------
        float
            The forecast's lowest glucose (mg/dl), NaN without a forecast.
        """
        if len(self._forecast_rows) == 0:
            return math.nan
        x = self.estimator.x
        start = cgm_mg_dl if math.isfinite(cgm_mg_dl) else float(x[0]) + self.basal_glucose
        return float((self._forecast_rows @ x).min()) - float(x[0]) + start

    def _predict_glucose(self, u: float) -> float:
        """The filter's glucose (mg/dl) ``prediction_min`` ahead with ``u`` held and the disturbance
        kept."""
        est = self.estimator
        return float(
            self._pred_row @ est.x + self._pred_u * u + self._pred_d * est.disturbance + self.basal_glucose
        )

    def step(self, tick: Tick) -> Command:
        """One control tick (module docstring); the rate (U/min) to hold until the next tick.

        Parameters
        ----------
        tick : Tick
            This tick's screened CGM reading (mg/dl), announcement (g), meal bolus (U) and the
            rate the pump delivered over the last period (U/min).

        Returns
        -------
        Command
            The rate, its source (``cftoc`` or a fallback), the predictions the safety layer
            uses and the trace's diagnostics.
        """
        clock = time.perf_counter
        t0 = clock()
        self._time_update(tick)
        t1 = clock()
        point = self._training_point(tick)
        t2 = clock()
        w, gp_mean, gp_std, gp_end = self._prediction(tick.time_min)
        t3 = clock()
        sol = self._solve(tick, w)
        t4 = clock()
        for name, dt in (("filter", t1 - t0), ("training", t2 - t1), ("gp", t3 - t2), ("cftoc", t4 - t3)):
            self.phase_time_s[name] += dt
        u, source = self._choose(sol, tick)
        est = self.estimator
        self._prev = _Step(tick.time_min, est.x.copy(), self.meal_ra.ra_mg_per_min)
        self._forecast = Forecast(
            glucose_mg_dl=self._predict_glucose(u),
            low_mg_dl=self.forecast_low(tick.cgm_mg_dl),
            without_meal_next_mg_dl=self._without_meal_next(u),
            meal_effect_next_mg_dl=self._meal_effect_next(),
        )
        diagnostics: dict[str, Diagnostic] = {
            "solver_status": sol.status,
            "solve_time_s": sol.wall_time_s,
            "solver_time_s": sol.solver_time_s,
            "iterations": sol.iterations,
            "gp_mean_mg_dl_per_min": gp_mean,
            "gp_std_mg_dl_per_min": gp_std,
            "gp_mean_end_mg_dl_per_min": gp_end,
            "disturbance_est_mg_dl_per_min": est.disturbance,
            "glucose_est_mg_dl": float(est.x[0] + self.basal_glucose),
        }
        if point is not None:
            diagnostics |= {"train_time_min": point.time_min, "train_value_mg_dl_per_min": point.value,
                            "train_kept": bool(point.kept), "train_reason": point.reason}  # fmt: skip
        return Command((self.basal_mU + u) / 1000.0, source, diagnostics=diagnostics)

    def forecast(self) -> Forecast:
        """The forecasts behind the last command (:class:`~study.control.interface.Forecaster`):
        glucose at ``prediction_min`` with its rate held, the lowest of :meth:`forecast_low`, and
        the meal-free prediction the bolus guard confirms a meal against."""
        return self._forecast
