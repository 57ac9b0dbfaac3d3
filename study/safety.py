"""Safety between the sensor, the controller and the pump.

:class:`SensorGuard` screens every CGM reading before the filter sees it, as clinical AID systems
(OpenAPS oref0, Loop, AndroidAPS) do with stale or noisy data:

* ``missing``: not a finite number (a gap in the data);
* ``range``: outside the plausible [39, 400] mg/dl;
* ``jump``: more than 30 mg/dl away from the last accepted reading 5 min earlier (the limit grows by
  30 mg/dl per 5 min of gap; glucose cannot change faster than about 4 mg/dl/min);
* ``stuck``: the same value (within 0.01 mg/dl) for 45 min: flagged and not used.

:class:`SafetyLayer` turns the controller's request into the pump command:

* always finite and within ``[0, u_max]`` (boluses are separate and unchanged);
* low-glucose suspend: 0 while the accepted CGM, or the filter's glucose predicted 30 min ahead,
  is below ``suspend_below_mg_dl`` (70);
* at most ``max_u_per_hour`` of controller insulin (basal-rate channel) in any 60-min window.

:class:`BolusGuard` can split each meal bolus (opt-in, ``bolus_upfront_fraction`` < 1; the fault
campaign uses 0.6): that fraction at the announcement,
the rest ``bolus_confirm_min`` (30) min later only if the CGM has risen by
``bolus_confirm_rise_mg_dl`` (15) since, i.e. the meal is being absorbed; otherwise the rest is
withheld and logged, and the meal is taken out of the controller model (it was not eaten, so the
MPC must not dose for it). Why: a meal announced but not eaten, or announced too large, otherwise delivers
a full meal bolus into a patient without the food, which no basal suspension can undo (measured on
adult#001 with 7 such meals a week: time < 54 mg/dl 1.2 % and 1.0 % against 0.0 % fault-free).
Why opt-in: it costs post-meal control when meals are announced correctly (adult#001, ``paper``,
GP-MPC, fault-free: 70-180 mg/dl 68.3 % with the split against 85.2 % without).

Each intervention is returned with its reason, for the trace.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from study.errors import require_positive

OK, MISSING, RANGE, JUMP, STUCK = "ok", "missing", "range", "jump", "stuck"


@dataclass(frozen=True)
class SafetyConfig:
    """Limits of the guard and the safety layer. ``enabled`` False reproduces the paper exactly
    (no guard beyond dropping non-finite readings, no suspend, no hourly limit; the command is still
    clipped to ``[0, u_max]`` and never non-finite)."""

    enabled: bool = True
    plausible_lo_mg_dl: float = 39.0
    plausible_hi_mg_dl: float = 400.0
    max_jump_mg_dl_per_5min: float = 30.0
    stuck_window_min: float = 45.0
    suspend_below_mg_dl: float = 70.0
    prediction_min: float = 30.0
    max_u_per_hour: float = 4.0
    plan_hold_max_min: float = 30.0
    bolus_upfront_fraction: float = 1.0
    bolus_confirm_min: float = 30.0
    bolus_confirm_rise_mg_dl: float = 15.0

    def __post_init__(self) -> None:
        if not (0 < self.plausible_lo_mg_dl < self.plausible_hi_mg_dl):
            raise ValueError("SafetyConfig: plausible range must be 0 < lo < hi")
        require_positive(
            self, "max_jump_mg_dl_per_5min", "stuck_window_min", "max_u_per_hour", "plan_hold_max_min"
        )
        if not (0.0 < self.bolus_upfront_fraction <= 1.0):
            raise ValueError("SafetyConfig.bolus_upfront_fraction must be in (0, 1]")


class SensorGuard:
    """Screens CGM readings (see module docstring); keeps the last accepted one."""

    def __init__(self, cfg: SafetyConfig) -> None:
        self.cfg = cfg
        self._last_value = math.nan
        self._last_time = -math.inf
        self._flat_since = math.nan
        self._flat_value = math.nan
        self._cache: tuple[float, float, str] | None = None

    def check(self, time_min: float, value: float) -> str:
        """The verdict on a reading taken at ``time_min`` (asking twice for the same reading
        returns the same verdict without counting it twice)."""
        if (
            self._cache is not None
            and self._cache[0] == time_min
            and (self._cache[1] == value or (math.isnan(value) and math.isnan(self._cache[1])))
        ):
            return self._cache[2]
        verdict = self._check(time_min, value)
        self._cache = (time_min, value, verdict)
        return verdict

    def _check(self, time_min: float, value: float) -> str:
        cfg = self.cfg
        if not math.isfinite(value):
            return MISSING
        if not cfg.enabled:
            return OK
        if not (cfg.plausible_lo_mg_dl <= value <= cfg.plausible_hi_mg_dl):
            return RANGE
        if abs(value - self._flat_value) <= 0.01:
            if time_min - self._flat_since >= cfg.stuck_window_min:
                return STUCK
        else:
            self._flat_value, self._flat_since = value, time_min
        if math.isfinite(self._last_value):
            gap = max(time_min - self._last_time, 5.0)
            if abs(value - self._last_value) > cfg.max_jump_mg_dl_per_5min * gap / 5.0:
                # a real change persists: the next reading in line confirms it and is accepted
                self._last_value, self._last_time = value, time_min
                return JUMP
        self._last_value, self._last_time = value, time_min
        return OK


class BolusGuard:
    """Split meal bolus with a confirmation (see module docstring)."""

    def __init__(self, cfg: SafetyConfig, ts_min: float) -> None:
        self.cfg = cfg
        self.ts = ts_min
        # due minute -> (units, CGM at announcement, grams, announcement minute)
        self._pending: dict[int, tuple[float, float, float, int]] = {}

    def announce(self, time_min: int, units: float, cgm_mg_dl: float, grams: float = 0.0) -> float:
        """Units to deliver now for a meal bolus of ``units`` announced at ``time_min``."""
        if units <= 0 or not self.cfg.enabled or self.cfg.bolus_upfront_fraction >= 1.0:
            return units
        now = units * self.cfg.bolus_upfront_fraction
        due = time_min + round(self.cfg.bolus_confirm_min / self.ts) * round(self.ts)
        rest, _, g, _ = self._pending.get(due, (0.0, math.nan, 0.0, time_min))
        self._pending[due] = (rest + units - now, cgm_mg_dl, g + grams, time_min)
        return now

    def due(self, time_min: int, cgm_mg_dl: float) -> tuple[float, str, float, int]:
        """Deferred units due now (0 if none or withheld), the reason if withheld, and when withheld
        for want of a rise the grams and announcement minute of the meal taken as not eaten."""
        if time_min not in self._pending:
            return 0.0, "", 0.0, time_min
        units, before, grams, at = self._pending.pop(time_min)
        if not (math.isfinite(before) and math.isfinite(cgm_mg_dl)):
            return 0.0, "bolus_withheld_no_cgm", 0.0, at
        if cgm_mg_dl - before < self.cfg.bolus_confirm_rise_mg_dl:
            return 0.0, "bolus_withheld_no_rise", grams, at
        return units, "", 0.0, at


class SafetyLayer:
    """Final check of the basal-rate command (see module docstring)."""

    def __init__(self, cfg: SafetyConfig, u_max_u_per_min: float, ts_min: float) -> None:
        self.cfg = cfg
        self.u_max = u_max_u_per_min
        self.ts = ts_min
        self._window: deque[float] = deque(maxlen=max(1, round(60.0 / ts_min) - 1))

    def apply(self, rate_u_per_min: float, cgm_mg_dl: float, predicted_mg_dl: float) -> tuple[float, str]:
        """``(rate, reason)``; ``reason`` is ``""`` when the request passes unchanged."""
        reason = ""
        rate = rate_u_per_min
        if not math.isfinite(rate):
            rate, reason = 0.0, "nonfinite"
        clipped = min(max(rate, 0.0), self.u_max)
        if clipped != rate:
            reason = reason or "clipped"
        rate = clipped
        if self.cfg.enabled:
            low = self.cfg.suspend_below_mg_dl
            if (math.isfinite(cgm_mg_dl) and cgm_mg_dl < low) or (
                math.isfinite(predicted_mg_dl) and predicted_mg_dl < low
            ):
                if rate > 0:
                    reason = "low_glucose_suspend"
                rate = 0.0
            room = (self.cfg.max_u_per_hour - self.ts * sum(self._window)) / self.ts
            if rate > room:
                rate, reason = max(room, 0.0), "hourly_limit"
        self._window.append(rate)
        return rate, reason
