"""What every controller is to the loop: a tick in, a command out.

The loop builds a controller once from a :class:`PatientContext` (what a clinician would enter into
the device: basal rate, fasting glucose, carbohydrate ratio, correction factor, weight) and then,
every ``ts_min`` minutes, hands it a :class:`Tick` and applies the :class:`Command` it returns,
after the safety layer. The loop does not know which controller it runs: MPC, GP-MPC, the
basal-bolus baseline, oref0, or a user's own class with the same two members; one that forecasts
glucose also implements :class:`Forecaster`, which the safety layer reads.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import KW_ONLY, dataclass, field
from typing import Protocol, runtime_checkable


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


#: A value of a trace column a controller reports (see :class:`Command`).
Diagnostic = float | int | str | bool


@dataclass(frozen=True)
class Command:
    """The controller's request and what it wants the trace to show of it.

    Parameters
    ----------
    rate_u_per_min : float
        The basal-channel rate to hold until the next tick (U/min).
    source : str
        Where it came from (``cftoc``, a fallback, ``basal``...; the trace's ``command_source``).
    bolus_u : float
        An extra bolus the controller asks for now (U; e.g. a correction); 0 for none.
    diagnostics : mapping
        Values of the trace's controller columns, keyed by column name
        (``gp_mean_mg_dl_per_min``, ``solver_status``, ``iob_u``...: the columns the output schema
        marks as the controller's; the recorder refuses any other name, and a value of the wrong
        kind for its column: text, a flag or a number). A column left out gets its schema default (NaN, -1,
        ``""`` or False). A new trace signal is one schema entry and one key here.

    Notes
    -----
    What the safety layer reads from the controller's model is not part of the command: a
    controller that forecasts glucose implements :class:`Forecaster`.
    """

    rate_u_per_min: float
    source: str
    bolus_u: float = 0.0
    diagnostics: Mapping[str, Diagnostic] = field(default_factory=dict)


@dataclass(frozen=True, kw_only=True)
class Forecast:
    """What a controller's model forecasts at a tick, for the safety layer (mg/dl; NaN: none).

    Parameters
    ----------
    glucose_mg_dl : float
        Glucose a short horizon ahead with the command's rate held, the horizon being the
        controller's own (the MPC's ``ControllerConfig.prediction_min``, 30 min by default): the
        low-glucose suspend stops the pump when it is below ``SafetyConfig.suspend_below_mg_dl``
        (the trace's ``glucose_pred_mg_dl``).
    low_mg_dl : float
        The lowest glucose of a longer forecast with the basal rate continuing (the forecast
        suspend; the trace's ``glucose_forecast_low_mg_dl``).
    without_meal_next_mg_dl : float
        Glucose at the next tick as it would be had the last announced meal not been eaten (NaN
        if no meal is recent); the bolus guard confirms the meal against it at the next tick.
    meal_effect_next_mg_dl : float
        That meal's own effect on glucose at the next tick (the two forecasts differ by it).
    """

    glucose_mg_dl: float = math.nan
    low_mg_dl: float = math.nan
    without_meal_next_mg_dl: float = math.nan
    meal_effect_next_mg_dl: float = math.nan


#: A controller without a model: every forecast NaN, so the safety layer's forecast rules stay idle.
NO_FORECAST = Forecast()


@runtime_checkable
class Forecaster(Protocol):
    """A controller whose model forecasts glucose: the safety layer's suspend rules and the bolus
    guard read :meth:`forecast` after each :meth:`Controller.step`.

    The loop decides once, from the controller it is given, whether it has a ``forecast`` method;
    a wrapper around a forecasting controller (one that forwards ``step``) must forward
    ``forecast`` too, or the forecast rules go idle for it. The call must return a
    :class:`Forecast` (the loop raises :class:`TypeError` otherwise) made at the last step.
    """

    def forecast(self) -> Forecast:
        """The forecasts behind the command the last :meth:`Controller.step` returned."""
        ...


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
