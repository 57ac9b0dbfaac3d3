"""Settings of the safety layer (see :mod:`study.safety.layer` for what each rule does and why)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from study.common.errors import InputError, check_positive, check_range

#: How the glucose drop per unit of the gate and the insulin-on-board limit is obtained
#: (:func:`study.patient.gain.guard_drop_per_unit`).
DROP_RULES = ("high-or-1800", "high", "measured-or-1800", "measured")


@dataclass(frozen=True)
class SafetyConfig:
    """Limits of the guard and the safety layer (what each rule does and why: :mod:`study.safety.layer`).

    Parameters
    ----------
    enabled : bool
        False reproduces the paper exactly (no guard beyond dropping non-finite readings, no
        suspend, no hourly limit; the command is still clipped to ``[0, u_max]`` and never
        non-finite).
    plausible_lo_mg_dl, plausible_hi_mg_dl : float
        The plausible range of a CGM reading (mg/dl); a reading outside it is rejected (``range``).
    max_jump_mg_dl_per_5min : float
        The largest change from the last accepted reading per 5 min since it (mg/dl); a larger one
        is rejected (``jump``).
    stuck_window_min : float
        A reading unchanged (within 0.01 mg/dl) for this long (min) is rejected (``stuck``).
    stuck_above_mg_dl : float
        Only readings above this (mg/dl) can be rejected as stuck; a flat reading at or below it is
        a low, accepted. Why: below its range the sensor reads its floor
        (``study.devices.sensor``'s 39 mg/dl) for as long as glucose stays there, and rejecting
        those readings left the loop without a reading, hence at basal, through the deepest lows;
        accepted, they keep the low-glucose suspend acting. 60 is the rule of the oref0 the suite
        pins (``package-lock.json``; its determine-basal calls the CGM unchanged only when
        ``bg > 60`` and its deltas are flat, and zero-temps below), and a sensor truly frozen low
        then suspends insulin, the fail-safe direction.
    suspend_below_mg_dl : float
        Low-glucose suspend threshold (mg/dl): no insulin while the accepted reading, the
        controller's short prediction or (with ``forecast_suspend``) its forecast is below it.
    max_u_per_hour : float
        The most controller insulin (basal-rate channel, U) in any 60-min window.
    bolus_upfront_fraction : float
        The share of a meal bolus given at the announcement (1: all of it; below 1, the rest only
        after the CGM confirms the meal).
    bolus_confirm_min : float
        When the split bolus's confirmation is judged (min after the announcement).
    bolus_confirm_rise_mg_dl : float
        The CGM rise since the announcement that confirms a meal as eaten (mg/dl).
    bolus_fasting_floor_mg_dl : float
        The glucose gate's floor (mg/dl): a meal's units never exceed what the glucose the meal
        accounts for above it can absorb without food; 0 is no gate.
    bolus_release_window_min : float
        How long after the announcement the gated rest of a bolus may still be released (min);
        what is left then is withheld.
    no_cgm_above_basal : bool
        Nothing above basal without an accepted reading.
    iob_limit : bool
        Insulin above basal only while the net insulin on board stays within what the reading
        and the carbohydrate on board justify.
    bolus_subtract_iob : bool
        A meal bolus is the carbohydrate's CR dose less the net insulin on board (not below 0),
        as a pump's bolus calculator and Loop dose it; with or without ``iob_limit`` (the
        insulin-on-board bookkeeping is kept for either).
    forecast_suspend : bool
        Suspend also while the controller's low-glucose forecast (over
        ``ControllerConfig.forecast_min``) falls below ``suspend_below_mg_dl``.
    drop_rule : str
        How the glucose drop per unit of the gate and the insulin-on-board limit is obtained: one
        of :data:`DROP_RULES` (:func:`study.patient.gain.guard_drop_per_unit`).
    insulin_peak_min : float
        Peak of the insulin activity curve for insulin on board (min).
    insulin_duration_min : float
        Duration of insulin action for insulin on board (min).
    carb_absorption_min : float
        Carbohydrate on board is absorbed linearly over this time (min).
    """

    enabled: bool = True
    plausible_lo_mg_dl: float = 39.0
    plausible_hi_mg_dl: float = 400.0
    max_jump_mg_dl_per_5min: float = 30.0
    stuck_window_min: float = 45.0
    stuck_above_mg_dl: float = 60.0
    suspend_below_mg_dl: float = 70.0
    max_u_per_hour: float = 4.0
    bolus_upfront_fraction: float = 1.0
    bolus_confirm_min: float = 30.0
    bolus_confirm_rise_mg_dl: float = 15.0
    bolus_fasting_floor_mg_dl: float = 0.0
    bolus_release_window_min: float = 120.0
    no_cgm_above_basal: bool = True
    iob_limit: bool = True
    forecast_suspend: bool = True
    drop_rule: Literal["high-or-1800", "high", "measured-or-1800", "measured"] = "high-or-1800"
    insulin_peak_min: float = 75.0
    insulin_duration_min: float = 300.0
    carb_absorption_min: float = 180.0
    bolus_subtract_iob: bool = False

    def __post_init__(self) -> None:
        if not isinstance(self.enabled, bool):
            raise InputError("safety.enabled", f"{self.enabled!r}: true or false")
        check_range("safety.plausible_lo_mg_dl", self.plausible_lo_mg_dl, 1.0, 100.0)
        check_range("safety.plausible_hi_mg_dl", self.plausible_hi_mg_dl, 200.0, 1000.0)
        check_range("safety.stuck_above_mg_dl", self.stuck_above_mg_dl, 0.0, 200.0)
        check_positive(
            self, "safety", ("max_jump_mg_dl_per_5min", "stuck_window_min", "max_u_per_hour",
                             "bolus_confirm_min", "bolus_release_window_min"),
        )  # fmt: skip
        check_range("safety.suspend_below_mg_dl", self.suspend_below_mg_dl, 0.0, 200.0)
        check_range("safety.bolus_confirm_rise_mg_dl", self.bolus_confirm_rise_mg_dl, 0.0, 200.0)
        if self.drop_rule not in DROP_RULES:
            raise InputError("safety.drop_rule", f"{self.drop_rule!r}: one of {', '.join(DROP_RULES)}")
        for name in ("iob_limit", "no_cgm_above_basal", "forecast_suspend", "bolus_subtract_iob"):
            if not isinstance(getattr(self, name), bool):
                raise InputError(f"safety.{name}", f"{getattr(self, name)!r}: true or false")
        check_range("safety.insulin_duration_min", self.insulin_duration_min, 120.0, 600.0)
        check_range("safety.insulin_peak_min", self.insulin_peak_min, 30.0, self.insulin_duration_min / 2.5)
        check_range("safety.carb_absorption_min", self.carb_absorption_min, 30.0, 480.0)
        check_range("safety.bolus_upfront_fraction", self.bolus_upfront_fraction, 0.01, 1.0)
        # the controller keeps its no-meal prediction for 180 min after an announcement
        check_range(
            "safety.bolus_release_window_min", self.bolus_release_window_min, self.bolus_confirm_min, 180.0
        )
        floor = self.bolus_fasting_floor_mg_dl
        if floor != 0.0:
            check_range("safety.bolus_fasting_floor_mg_dl", floor, 40.0, 300.0)
        if not self.enabled:
            # the bolus guards belong to the safety layer: switching it off would silently drop them
            off = "with the safety layer off: the guard is part of it (enable it or drop the guard)"
            if floor > 0.0:
                raise InputError("safety.bolus_fasting_floor_mg_dl", f"{floor!r} {off}")
            if self.bolus_upfront_fraction < 1.0:
                raise InputError("safety.bolus_upfront_fraction", f"{self.bolus_upfront_fraction!r} {off}")
