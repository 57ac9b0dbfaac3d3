"""Safety between the sensor, the controller and the pump.

:class:`SensorGuard` screens every CGM reading before the filter sees it, as clinical AID systems
(OpenAPS oref0, Loop, AndroidAPS) do with stale or noisy data:

* ``missing``: not a finite number (a gap in the data);
* ``range``: outside the plausible [39, 400] mg/dl;
* ``jump``: more than 30 mg/dl away from the last accepted reading 5 min earlier (the limit grows by
  30 mg/dl per 5 min of gap; glucose cannot change faster than about 4 mg/dl/min);
* ``stuck``: the same value (within 0.01 mg/dl) for 45 min: flagged and not used.

:class:`RateGuard` turns the controller's request into the pump command:

* always finite and within ``[0, u_max]`` (boluses are separate and unchanged);
* low-glucose suspend: 0 while the accepted CGM, or the filter's glucose predicted 30 min ahead,
  is below ``suspend_below_mg_dl`` (70);
* at most ``max_u_per_hour`` of controller insulin (basal-rate channel) in any 60-min window;
* nothing above basal without an accepted reading (``no_cgm_basal``): a plan made on readings that
  are now missing or rejected may lower insulin but not raise it, as OpenAPS and Loop drop a high
  temporary basal when the CGM data go stale (a stuck sensor at 201 mg/dl while glucose fell to
  100 had the kept plan deliver four times child#005's basal for 30 min);
* insulin on board (``iob_limit``, on by default; :class:`IOBGuard`): insulin above basal only
  while the net insulin on board stays within ``(CGM - target) / drop per unit + COB / CR``.

:class:`BolusGuard` guards meal boluses (opt-in; the fault campaign uses the gate):

* split (``bolus_upfront_fraction`` < 1): that fraction at the announcement, the rest
  ``bolus_confirm_min`` (30) min later only if the CGM has risen by ``bolus_confirm_rise_mg_dl``
  (15) since, i.e. the meal is being absorbed; otherwise the rest is withheld and logged, and the
  meal is taken out of the controller model (it was not eaten, so the MPC must not dose for it);
* glucose gate (``bolus_fasting_floor_mg_dl`` > 0): the units given for a meal never exceed what
  the glucose the meal accounts for can absorb without food, ``(G_meal - floor) / drop per unit``;
  before the confirmation and, after it, as the meal raises glucose; until the CGM confirms the
  meal (against the controller's prediction without it, once the predictions with and without
  it are 30 mg/dl apart), the controller's insulin above basal counts into the same budget
  (details in :class:`BolusGuard`; the campaign's floor is the suspend threshold, 70 mg/dl).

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
from dataclasses import dataclass

from study.safety.bolus_guard import BolusGuard
from study.safety.config import SafetyConfig
from study.safety.iob_guard import IOBGuard
from study.safety.rate_guard import RateGuard
from study.safety.sensor_guard import JUMP, MISSING, OK, RANGE, STUCK, SensorGuard

__all__ = [
    "JUMP", "MISSING", "OK", "RANGE", "STUCK", "BolusGuard", "BolusRelease", "IOBGuard", "RateGuard",
    "SafetyConfig", "SafetyLayer", "Screened", "SensorGuard",
]  # fmt: skip


@dataclass(frozen=True)
class Screened:
    """A CGM reading after the sensor guard: ``value`` (mg/dl; NaN if rejected) and ``verdict``."""

    value: float
    verdict: str

    @property
    def ok(self) -> bool:
        """Whether the reading was accepted."""
        return self.verdict == OK


@dataclass(frozen=True)
class BolusRelease:
    """Deferred meal-bolus units due now, the reason if some were withheld, and the meal taken as
    not eaten (``not_eaten_g`` > 0, announced at ``announced_min``) when its rise never came."""

    units: float
    reason: str
    not_eaten_g: float
    announced_min: int


class SafetyLayer:
    """The safety layer, in the order of the loop: screen each reading once, guard the meal
    boluses with the screened reading, and check the controller's rate request before the pump.

    Parameters
    ----------
    cfg : SafetyConfig
        The rules' settings.
    u_max_u_per_min : float
        Largest basal-channel rate (U/min).
    ts_min : float
        Control period (min).
    drop_per_unit_mg_dl, fasting_mg_dl : float
        The patient's glucose drop per unit of bolus insulin (mg/dl/U) and fasting glucose
        (mg/dl), for the glucose-gated bolus (see :class:`BolusGuard`).
    basal_u_per_min : float
        The patient's basal rate (U/min): with the gate on, the controller's insulin above it
        counts into an unconfirmed meal's budget (:meth:`BolusGuard.rate_cap`); without an accepted
        reading nothing above it passes; the insulin-on-board limit counts deviations from it.
    carb_ratio_g_per_u : float
        The patient's carbohydrate ratio (g/U), for the carbohydrate on board of the
        insulin-on-board limit.
    """

    def __init__(
        self,
        cfg: SafetyConfig,
        u_max_u_per_min: float,
        ts_min: float,
        drop_per_unit_mg_dl: float = math.inf,
        fasting_mg_dl: float = math.inf,
        basal_u_per_min: float = 0.0,
        carb_ratio_g_per_u: float = math.inf,
    ) -> None:
        if cfg.enabled and cfg.bolus_fasting_floor_mg_dl > 0 and not basal_u_per_min > 0:
            raise ValueError(
                "basal_u_per_min must be > 0 with the bolus gate on (its budget is insulin above basal)"
            )
        iob_on = cfg.enabled and cfg.iob_limit
        if iob_on and not (math.isfinite(drop_per_unit_mg_dl) and math.isfinite(carb_ratio_g_per_u)
                           and basal_u_per_min > 0 and math.isfinite(fasting_mg_dl)):  # fmt: skip
            raise ValueError(
                "the insulin-on-board limit (safety.iob_limit) needs the patient's drop per unit, "
                "carbohydrate ratio, fasting glucose and basal rate"
            )
        self.cfg = cfg
        self.basal = basal_u_per_min
        self.sensor = SensorGuard(cfg)
        self.bolus = BolusGuard(cfg, ts_min, drop_per_unit_mg_dl, fasting_mg_dl)
        self.rate = RateGuard(cfg, u_max_u_per_min, ts_min)
        self.iob = (
            IOBGuard(cfg, ts_min, basal_u_per_min, drop_per_unit_mg_dl, carb_ratio_g_per_u, fasting_mg_dl)
            if iob_on
            else None
        )
        self.ts = ts_min
        self._now = 0.0
        self._screened = Screened(math.nan, MISSING)

    def screen(self, time_min: float, reading_mg_dl: float) -> Screened:
        """Screen the reading taken at ``time_min``; the controller sees only the result."""
        self._now = time_min
        verdict = self.sensor.check(time_min, reading_mg_dl)
        self._screened = Screened(reading_mg_dl if verdict == OK else math.nan, verdict)
        return self._screened

    def meal_bolus(self, time_min: int, units: float, grams: float) -> float:
        """Units to deliver now of a meal bolus of ``units`` announced with ``grams``."""
        now = self.bolus.announce(time_min, units, self._screened.value, grams)
        if self.iob is not None:
            self.iob.meal(time_min, grams)
            self.iob.dose(time_min, now)
        return now

    def bolus_due(
        self, time_min: int, without_meal_mg_dl: float = math.nan, meal_effect_mg_dl: float = math.nan
    ) -> BolusRelease:
        """Deferred meal-bolus units due at ``time_min`` (see :meth:`BolusGuard.due`);
        ``without_meal_mg_dl`` the controller's prediction of glucose now had the last announced
        meal not been eaten, ``meal_effect_mg_dl`` that meal's predicted effect now (NaN if it has
        none)."""
        units, reason, grams, at = self.bolus.due(
            time_min, self._screened.value, without_meal_mg_dl, meal_effect_mg_dl
        )
        if self.iob is not None:
            self.iob.dose(time_min, units)
            if grams > 0:
                self.iob.not_eaten(at, grams)
        return BolusRelease(units, reason, grams, at)

    def extra_bolus(self, units: float) -> float:
        """A bolus the controller asks for (a correction): finite and >= 0, else none."""
        given = units if math.isfinite(units) and units > 0 else 0.0
        if self.iob is not None:
            self.iob.dose(self._now, given)
        return given

    def command(self, rate_u_per_min: float, predicted_mg_dl: float) -> tuple[float, str]:
        """The pump rate (U/min) for the controller's request and its glucose prediction, and the
        reason when it differs (``""`` if the request passes unchanged). The rate above basal is
        first held within the budget of any meal the CGM has not yet confirmed (bolus gate on,
        ``meal_unconfirmed``) and within the insulin-on-board room (``iob_limit``), and at basal
        without an accepted reading (``no_cgm_basal``)."""
        cap = self.basal + self.bolus.rate_cap(self._screened.value)
        held = math.isfinite(rate_u_per_min) and rate_u_per_min > cap
        iob_cap = math.inf if self.iob is None else self.iob.rate_cap(self._now, self._screened.value)
        stacked = not held and math.isfinite(rate_u_per_min) and rate_u_per_min > iob_cap
        cap = min(cap, iob_cap)
        held = held or stacked
        stale = self.cfg.enabled and not self._screened.ok and self.basal > 0
        blind = stale and math.isfinite(rate_u_per_min) and min(rate_u_per_min, cap) > self.basal
        request = self.basal if blind else (min(rate_u_per_min, cap) if held else rate_u_per_min)
        rate, reason = self.rate.apply(request, self._screened.value, predicted_mg_dl)
        self.bolus.count_rate(rate - self.basal)
        if self.iob is not None:
            self.iob.dose(self._now, (rate - self.basal) * self.ts)
        held_reason = "iob_limit" if stacked else "meal_unconfirmed"
        return rate, reason or ("no_cgm_basal" if blind else held_reason if held else "")
