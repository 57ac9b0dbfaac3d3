"""Safety between the sensor, the controller and the pump.

:class:`SensorGuard` screens every CGM reading before the filter sees it, as clinical AID systems
(OpenAPS oref0, Loop, AndroidAPS) do with stale or noisy data:

* ``missing``: not a finite number (a gap in the data);
* ``range``: outside the plausible [39, 400] mg/dl;
* ``jump``: more than 30 mg/dl away from the last accepted reading 5 min earlier (the limit grows by
  30 mg/dl per 5 min of gap; glucose cannot change faster than about 4 mg/dl/min);
* ``stuck``: the same value (within 0.01 mg/dl) for 45 min, above 60 mg/dl: flagged and not used
  (a flat reading at or below 60 is a low, as oref0 reads it: a CGM reads its floor, 39 mg/dl,
  for as long as glucose is below its range).

:class:`RateGuard` and :meth:`SafetyLayer.command` turn the controller's request into the pump
command:

* always finite and within ``[0, u_max]`` (boluses are separate and unchanged);
* low-glucose suspend: 0 while the accepted CGM, or the filter's glucose predicted 30 min ahead,
  is below ``suspend_below_mg_dl`` (70);
* forecast suspend (``forecast_suspend``, on by default): 0 while the controller's forecast falls
  below the same threshold anywhere in the next ``forecast_min`` (360) minutes, the forecast
  being ``G_0 + min_j (e_1' A^j x - e_1' x)``: the model's predicted change with the basal rate
  continuing and no disturbance, added to the reading ``G_0`` (mg/dl; Loop's rule, see
  :meth:`~study.control.mpc.MPCController.forecast_low`). Why: a meal bolus lowers glucose for
  6-7 h, and its low comes when the meal has been absorbed, long after the 30-min prediction and
  the CFTOC's 150-min horizon; with the paper's adult-sized meals the CR bolus alone takes a
  child's plant below 54 mg/dl hours later, and only insulin withheld in the hours before can
  soften that low. It needs a model that forecasts that low: with the identified models it does,
  with the printed or gain-scaled ones it barely acts (docs/safety.md);
* at most ``max_u_per_hour`` of controller insulin (basal-rate channel) in any 60-min window;
* nothing above basal without an accepted reading (``no_cgm_basal``, ``no_cgm_above_basal``): a
  plan made on readings that are now missing or rejected may lower insulin but not raise it, as
  OpenAPS and Loop drop a high temporary basal when the CGM data go stale (a stuck sensor at
  201 mg/dl while glucose fell to 100 had the kept plan deliver four times child#005's basal for
  30 min);
* insulin on board (``iob_limit``, on in :class:`SafetyConfig`'s defaults and in both profiles;
  :class:`IOBGuard`): insulin above basal only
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
patient without the food, which no basal suspension can undo (child#001's plant drops 101 mg/dl
per unit from basal, 192 from 250 mg/dl). Why opt-in: both cost post-meal control when meals are
announced correctly (``make campaign``'s report has the fault-free time in range with and without
the gate; docs/safety.md).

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
        *,
        drop_per_unit_mg_dl: float = math.inf,
        fasting_mg_dl: float = math.inf,
        basal_u_per_min: float = 0.0,
        carb_ratio_g_per_u: float = math.inf,
    ) -> None:
        if cfg.enabled and cfg.bolus_fasting_floor_mg_dl > 0 and not basal_u_per_min > 0:
            raise ValueError(
                "basal_u_per_min must be > 0 with the bolus gate on (its budget is insulin above basal)"
            )
        # the bookkeeping of insulin on board serves the limit and the bolus calculator alike; the
        # patient's figures below only the limit's room (IOBGuard.rate_cap) reads
        iob_on = cfg.enabled and (cfg.iob_limit or cfg.bolus_subtract_iob)
        given = (drop_per_unit_mg_dl, carb_ratio_g_per_u, basal_u_per_min, fasting_mg_dl)
        if cfg.enabled and cfg.iob_limit and not all(math.isfinite(v) and v > 0 for v in given):
            raise ValueError(
                "the insulin-on-board limit (safety.iob_limit) needs the patient's drop per unit, "
                "carbohydrate ratio, fasting glucose and basal rate, all finite and > 0 (or "
                "safety.iob_limit = false)"
            )
        self.cfg = cfg
        self.basal = basal_u_per_min
        self.sensor = SensorGuard(cfg)
        self.bolus = BolusGuard(cfg, ts_min, drop_per_unit_mg_dl, fasting_mg_dl)
        self.rate = RateGuard(cfg, u_max_u_per_min, ts_min)
        self.iob = (
            IOBGuard(
                cfg,
                ts_min,
                basal_u_per_min,
                drop_per_unit_mg_dl,
                carb_ratio_g_per_u=carb_ratio_g_per_u,
                target_mg_dl=fasting_mg_dl,
            )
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
        """Units to deliver now of a meal bolus of ``units`` announced with ``grams``; with
        ``bolus_subtract_iob`` the dose is first reduced by the net insulin on board (positive
        part: a suspension is not made up by the meal's dose)."""
        if self.cfg.bolus_subtract_iob and self.iob is not None:
            units = max(units - max(self.iob.on_board(time_min)[0], 0.0), 0.0)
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

    def command(
        self, rate_u_per_min: float, predicted_mg_dl: float, forecast_low_mg_dl: float = math.nan
    ) -> tuple[float, str]:
        """The pump rate (U/min) for the controller's request, its glucose prediction and the lowest
        glucose of its forecast with basal continuing (NaN: none), and the reason when it differs
        (``""`` if the request passes unchanged). The rate above basal is first held within the
        budget of any meal the CGM has not yet confirmed (bolus gate on, ``meal_unconfirmed``) and
        within the insulin-on-board room (``iob_limit``), and at basal without an accepted reading
        (``no_cgm_basal``)."""
        caps = [(self.basal + self.bolus.rate_cap(self._screened.value), "meal_unconfirmed")]
        if self.iob is not None and self.cfg.iob_limit:
            caps.append((self.iob.rate_cap(self._now, self._screened.value), "iob_limit"))
        if self.cfg.enabled and self.cfg.no_cgm_above_basal and not self._screened.ok and self.basal > 0:
            caps.insert(0, (self.basal, "no_cgm_basal"))  # first: the reason when caps tie
        cap, held_reason = min(caps, key=lambda c: c[0])
        held = math.isfinite(rate_u_per_min) and rate_u_per_min > cap
        rate, reason = self.rate.apply(
            cap if held else rate_u_per_min, self._screened.value, predicted_mg_dl, forecast_low_mg_dl
        )
        self.bolus.count_rate(rate - self.basal)
        if self.iob is not None:
            self.iob.dose(self._now, (rate - self.basal) * self.ts)
        return rate, reason or (held_reason if held else "")
