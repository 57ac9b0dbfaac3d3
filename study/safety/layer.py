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

:class:`BolusGuard` guards meal boluses (opt-in; the fault campaign uses the gate):

* split (``bolus_upfront_fraction`` < 1): that fraction at the announcement, the rest
  ``bolus_confirm_min`` (30) min later only if the CGM has risen by ``bolus_confirm_rise_mg_dl``
  (15) since, i.e. the meal is being absorbed; otherwise the rest is withheld and logged, and the
  meal is taken out of the controller model (it was not eaten, so the MPC must not dose for it);
* glucose gate (``bolus_fasting_floor_mg_dl`` > 0): the units given for a meal never exceed what
  the glucose the meal accounts for can absorb without food, ``(G_meal - floor) / drop per unit``;
  before the confirmation and, after it, as the meal raises glucose (details in
  :class:`BolusGuard`; the campaign's floor is the suspend threshold, 70 mg/dl).

Why: a meal announced but not eaten, or announced too large, otherwise delivers a meal bolus into a
patient without the food, which no basal suspension can undo (measured on adult#001 with 7 such
meals a week: time < 54 mg/dl 1.2 % against 0.0 % fault-free; on child#001, whose plant drops
101 mg/dl per unit, the split alone left 8.5 % against 0.0 %, the gate at 70 mg/dl 0.00 %).
Why opt-in: both cost post-meal control when meals are announced correctly (fault-free GP-MPC,
70-180 mg/dl, adult#001 ``paper``: 85.2 % without, 68.3 % with the 0.6 split; per-patient model:
85.8 % without, 83.8 % with the gate at 70 mg/dl; child#001 72.8 % and 63.6 %).

Each intervention is returned with its reason, for the trace.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from study.common.errors import require_positive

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
    bolus_fasting_floor_mg_dl: float = 0.0
    bolus_release_window_min: float = 120.0

    def __post_init__(self) -> None:
        if not (0 < self.plausible_lo_mg_dl < self.plausible_hi_mg_dl):
            raise ValueError("SafetyConfig: plausible range must be 0 < lo < hi")
        require_positive(
            self,
            "max_jump_mg_dl_per_5min",
            "stuck_window_min",
            "max_u_per_hour",
            "plan_hold_max_min",
            "bolus_release_window_min",
        )
        if not (0.0 < self.bolus_upfront_fraction <= 1.0):
            raise ValueError("SafetyConfig.bolus_upfront_fraction must be in (0, 1]")
        if not (0.0 <= self.bolus_fasting_floor_mg_dl < self.plausible_hi_mg_dl):
            raise ValueError("SafetyConfig.bolus_fasting_floor_mg_dl must be in [0, plausible_hi)")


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


@dataclass
class _Deferred:
    """The deferred part of one meal bolus: ``rest`` units still held, the CGM at the announcement,
    the grams and minute of the announcement, the units given so far and whether the CGM has
    confirmed the meal."""

    rest: float
    before: float
    grams: float
    at: int
    given: float
    confirmed: bool = False


class BolusGuard:
    """Split meal bolus with a confirmation (see module docstring).

    ``drop_per_unit_mg_dl`` is the patient's glucose drop per unit of bolus insulin without food
    (mg/dl/U; see :func:`study.patient.gain.bolus_drop_per_unit`), ``fasting_mg_dl`` the
    patient's fasting glucose. With ``bolus_fasting_floor_mg_dl`` > 0 the meal's bolus is also
    gated by glucose: at every tick the units given for the meal so far stay within what the
    glucose the meal itself accounts for can absorb without food,

        given <= max(0, G_meal - floor) / drop_per_unit,
        G_meal = min(CGM, min(CGM_0, G_fasting) + max(0, CGM - CGM_0)),

    ``CGM_0`` the reading at the announcement: before the confirmation (the upfront part) and
    after it (the rest comes as the meal raises glucose, until ``bolus_release_window_min`` after
    the announcement; what is left then is withheld and logged). Why after the confirmation too:
    the CGM's noise (SD 11.7 mg/dl, autocorrelated over tens of minutes) passes a 15 mg/dl rise
    test for some meals not eaten (seen on child#001: a +37 mg/dl CGM rise over 30 min while the
    blood glucose rose 5 mg/dl), and a child's full remainder then costs 190 mg/dl. Why only the
    meal's own rise (G_meal, not the CGM): glucose already high at the announcement is the
    controller's to correct, and counting it let a meal announced but not eaten after a forgotten
    one through in full (adolescent#002: 13 U at 271 mg/dl took it to 27; the plant's response at
    high glucose is larger than the drop per unit measured at basal). Measured on all 30
    patients with the campaign's faults and the floor at 90: the < 54 criterion held for 22 with
    the CGM, 26 with G_meal; fault-free 70-180 fell 3.8 pp on average (adult#001 81.1 -> 74.7 %).
    """

    def __init__(
        self,
        cfg: SafetyConfig,
        ts_min: float,
        drop_per_unit_mg_dl: float = math.inf,
        fasting_mg_dl: float = math.inf,
    ) -> None:
        self.fasting = fasting_mg_dl
        self.cfg = cfg
        self.ts = ts_min
        self.drop_per_unit = drop_per_unit_mg_dl
        self._pending: list[_Deferred] = []

    def _room(self, cgm_mg_dl: float, before: float, given: float) -> float:
        """Units that may still go in now for a meal announced at reading ``before`` that has had
        ``given`` (inf without a floor)."""
        floor = self.cfg.bolus_fasting_floor_mg_dl
        if floor <= 0:
            return math.inf
        if not (math.isfinite(cgm_mg_dl) and math.isfinite(before)):  # nothing without readings
            return 0.0
        # only the meal's own rise counts: glucose already high when it is announced is the
        # controller's to correct, not the meal bolus's
        g_meal = min(cgm_mg_dl, min(before, self.fasting) + max(cgm_mg_dl - before, 0.0))
        return max(max(g_meal - floor, 0.0) / self.drop_per_unit - given, 0.0)

    def announce(self, time_min: int, units: float, cgm_mg_dl: float, grams: float = 0.0) -> float:
        """Units to deliver now for a meal bolus of ``units`` announced at ``time_min``."""
        cfg = self.cfg
        guarded = cfg.bolus_upfront_fraction < 1.0 or cfg.bolus_fasting_floor_mg_dl > 0
        if units <= 0 or not cfg.enabled or not guarded:
            return units
        now = min(units * cfg.bolus_upfront_fraction, self._room(cgm_mg_dl, cgm_mg_dl, 0.0))
        self._pending.append(_Deferred(units - now, cgm_mg_dl, grams, time_min, now))
        return now

    def due(self, time_min: int, cgm_mg_dl: float) -> tuple[float, str, float, int]:
        """Deferred units due now (0 if none or withheld), the reason if some are withheld, and when
        withheld for want of a rise the grams and announcement minute of the meal taken as not
        eaten."""
        units, reason, not_eaten, at_out = 0.0, "", 0.0, time_min
        confirm = round(self.cfg.bolus_confirm_min / self.ts) * round(self.ts)
        keep: list[_Deferred] = []
        for d in self._pending:
            if time_min < d.at + confirm:
                keep.append(d)
                continue
            if not d.confirmed:
                if not (math.isfinite(d.before) and math.isfinite(cgm_mg_dl)):
                    reason = "bolus_withheld_no_cgm"
                    continue
                if cgm_mg_dl - d.before < self.cfg.bolus_confirm_rise_mg_dl:
                    reason, not_eaten, at_out = "bolus_withheld_no_rise", d.grams, d.at
                    continue
                d.confirmed = True
            release = min(d.rest, self._room(cgm_mg_dl, d.before, d.given))
            d.rest -= release
            d.given += release
            units += release
            if d.rest <= 1e-12:
                continue
            if time_min >= d.at + self.cfg.bolus_release_window_min:
                reason = "bolus_withheld_cap"
                continue
            keep.append(d)
        self._pending = keep
        return units, reason, not_eaten, at_out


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
