"""What every controller is to the loop: a tick in, a command out.

The loop builds a controller once from a :class:`PatientContext` (what a clinician would enter into
the device: basal rate, fasting glucose, carbohydrate ratio, correction factor, weight) and then,
every ``ts_min`` minutes, hands it a :class:`Tick` and applies the :class:`Command` it returns,
after the safety layer. The loop does not know which controller it runs: MPC, GP-MPC, the
basal-bolus baseline, or a user's own class with the same two members.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import KW_ONLY, dataclass
from typing import Protocol

from study.control.training import TrainingPoint


@dataclass(frozen=True, kw_only=True)
class PatientContext:
    """The patient as the controller may know it (therapy settings and body size).

    ``basal_u_per_min`` (U/min), ``fasting_mg_dl`` (mg/dl, the paper's reference rule),
    ``carb_ratio_g_per_u`` (g/U), ``correction_factor_mg_dl_per_u`` (mg/dl/U), ``weight_kg``,
    ``glucose_volume_dl_per_kg`` (the distribution volume of glucose, dl/kg, for the meal input of
    the controller model), ``ts_min`` (control period, min), ``u_max_u_per_min`` (largest
    basal-channel rate, U/min), the patient's ``name`` (to load a model identified for it) and
    ``total_daily_insulin_u`` (U/day, the patient table's; NaN if unknown).
    """

    name: str
    basal_u_per_min: float
    fasting_mg_dl: float
    carb_ratio_g_per_u: float
    correction_factor_mg_dl_per_u: float
    weight_kg: float
    glucose_volume_dl_per_kg: float
    ts_min: float = 5.0
    u_max_u_per_min: float = 0.1
    total_daily_insulin_u: float = math.nan


@dataclass(frozen=True)
class Tick:
    """What the controller learns at a tick.

    ``time_min`` (min since 00:00 of day 1); ``cgm_mg_dl`` the screened reading (NaN when the
    safety layer rejected it) and ``sensor`` the screen's verdict (``"ok"`` or why not);
    ``announced_g`` carbohydrate announced now (g) and ``bolus_u`` the meal bolus delivered now
    (U); ``delivered_u_per_min`` the basal-channel rate the pump delivered over the last period
    (U/min; 0 at the first tick); ``not_eaten_g`` and ``not_eaten_announced_min``: a meal
    announced earlier that was found not to be eaten (0 if none); ``last_bolus_delivered_u`` the
    bolus the pump delivered at the previous tick, all of it (meal, released and the controller's
    own; U; 0 at the first tick).
    """

    time_min: float
    cgm_mg_dl: float
    sensor: str = "ok"
    _: KW_ONLY
    announced_g: float = 0.0
    bolus_u: float = 0.0
    delivered_u_per_min: float = 0.0
    not_eaten_g: float = 0.0
    not_eaten_announced_min: float = 0.0
    last_bolus_delivered_u: float = 0.0


@dataclass(frozen=True)
class Command:
    """The controller's request and what led to it.

    ``rate_u_per_min`` the basal-channel rate to hold until the next tick (U/min), ``source`` where
    it came from (``cftoc``, a fallback, ``basal``...), ``bolus_u`` an extra bolus the controller asks
    for now (U; e.g. a correction), ``glucose_predicted_mg_dl`` the controller's glucose prediction
    at the safety layer's horizon with this rate (NaN if it has no model),
    ``glucose_forecast_low_mg_dl`` the lowest glucose of its longer forecast with the basal rate
    continuing (the safety layer's forecast suspend; NaN if it has none),
    ``glucose_without_meal_next_mg_dl`` the controller's open-loop prediction for the next tick
    of the glucose as it would be had the last announced meal not been eaten (NaN if no meal is
    recent or it has no model; the bolus guard confirms a meal against it) and
    ``meal_effect_next_mg_dl`` that meal's own effect on glucose at the next tick as the model
    predicts it (the two predictions differ by it; NaN likewise). The remaining fields
    are diagnostics for the trace (NaN, -1 or empty when a controller has none):
    ``solver_status`` the CFTOC solve's status text, ``solve_time_s`` the wall time of the solve
    call and ``solver_time_s`` the solver's own reported time (s), ``iterations`` the solver's
    iteration count, ``gp_mean`` and ``gp_std`` the GP's predicted disturbance for the first
    horizon step and its standard deviation (mg/dl/min), ``training`` the training point formed at
    this tick (None if none), ``disturbance`` the filter's disturbance estimate (mg/dl/min),
    ``glucose_estimate_mg_dl`` the filter's glucose estimate (mg/dl), ``reason`` (the controller's
    own explanation of the command, text), ``eventual_bg_mg_dl`` (its eventual glucose, mg/dl),
    ``iob_u`` (insulin on board as it counts it, U) and ``cob_g`` (carbohydrate on board, g).
    """

    rate_u_per_min: float
    source: str
    bolus_u: float = 0.0
    glucose_predicted_mg_dl: float = math.nan
    glucose_forecast_low_mg_dl: float = math.nan
    solver_status: str = ""
    solve_time_s: float = math.nan
    solver_time_s: float = math.nan
    iterations: int = -1
    gp_mean: float = math.nan
    gp_std: float = math.nan
    training: TrainingPoint | None = None
    disturbance: float = math.nan
    glucose_estimate_mg_dl: float = math.nan
    glucose_without_meal_next_mg_dl: float = math.nan
    meal_effect_next_mg_dl: float = math.nan
    reason: str = ""
    eventual_bg_mg_dl: float = math.nan
    iob_u: float = math.nan
    cob_g: float = math.nan


class Controller(Protocol):
    """A controller: one :meth:`step` per tick; ``phase_time_s`` the wall time spent per block
    (s; empty if not measured), for the closed-loop benchmark."""

    @property
    def phase_time_s(self) -> Mapping[str, float]:
        """Wall time per block of the controller (s)."""
        ...

    def step(self, tick: Tick) -> Command:
        """The command for this tick.

        Parameters
        ----------
        tick : Tick
            What the controller learns at this tick (time, screened CGM, announcement, bolus).

        Returns
        -------
        Command
            The rate to hold until the next tick (U/min), any extra bolus (U) and what led to it.
        """
        ...
