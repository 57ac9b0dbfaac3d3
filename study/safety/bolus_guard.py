"""Meal-bolus guard: split bolus with a confirmation, and the glucose gate (see
:mod:`study.safety.layer`)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from study.safety.config import SafetyConfig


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
    late: bool = False  # ``before`` is the first reading after a gap at the announcement


class BolusGuard:
    """Split meal bolus with a confirmation (see module docstring).

    ``drop_per_unit_mg_dl`` is the patient's glucose drop per unit of bolus insulin without food
    (mg/dl/U; see :func:`study.patient.gain.guard_drop_per_unit`), ``fasting_mg_dl`` the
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

    The same budget holds the controller's own insulin above basal until the CGM confirms the
    meal (:meth:`rate_cap`, :meth:`count_rate`): an MPC whose model knows the announced meal
    doses for it from the first tick, and with a model that predicts the meal's rise well it
    gives more in the 30 min before the confirmation than the bolus itself (child#001, identified
    model, a 90 g meal not eaten: 0.7 U of bolus and about 2.2 U above basal from the MPC, glucose
    17 mg/dl); the budget counts both, since the patient cannot tell them apart.

    How a meal is judged eaten (:meth:`_verdict`). The rise is tested once. Split bolus alone:
    ``bolus_confirm_min`` after the announcement, the reading minus the reading at the announcement.
    With the glucose gate: the reading minus the controller's prediction of glucose without the meal
    (``without_meal_mg_dl``) when the controller gives one (else the reading at the announcement;
    for a meal announced during a sensor gap, the first reading after it bounds the bolus, but a
    rise needs the prediction), at the first tick from ``bolus_confirm_min`` on at which the meal's
    own predicted effect (``meal_effect_mg_dl``, the difference between the controller's predictions
    with and without it) has reached twice the threshold, or at ``bolus_release_window_min`` if it
    never does: before that the two predictions are too close for the CGM, whose noise has an SD of
    about 12 mg/dl, to tell them apart. Why the prediction: it carries the glucose trend and the
    bolus already given (a phantom meal announced while glucose rebounded from a suspension passed
    the plain rise test: child#001, +35 mg/dl in 30 min without food), and until the test the
    unconfirmed meal's budget (:meth:`rate_cap`) bounds the controller's insulin, which keeps the
    prediction honest (an MPC dosing hard for a meal not eaten makes the prediction fall faster than
    the plant, and the difference looks like a rise). Why wait for the effect: some patients absorb
    slowly (adolescent#001's blood glucose rises 1 mg/dl in the 30 min after a 75 g meal), and a
    test at 30 min took their eaten meals as not eaten. Tried and not kept: repeating the test at
    every tick up to the window's end, which also confirms meals not eaten by the CGM's noise (the
    population's < 54 criterion held for 23 of 30 patients with it, 27 without; per-patient model).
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

    def rate_cap(self, cgm_mg_dl: float) -> float:
        """Largest rate above basal (U/min) the controller may have over the next tick while a
        meal is still unconfirmed: the smallest remaining budget of those meals over the tick (inf
        without a floor or an unconfirmed meal)."""
        if self.cfg.bolus_fasting_floor_mg_dl <= 0:
            return math.inf
        rooms = [self._room(cgm_mg_dl, d.before, d.given) for d in self._pending if not d.confirmed]
        return min(rooms) / self.ts if rooms else math.inf

    def count_rate(self, above_basal_u_per_min: float) -> None:
        """Count the controller's insulin above basal over the next tick into every unconfirmed
        meal's budget."""
        extra = max(above_basal_u_per_min, 0.0) * self.ts
        for d in self._pending:
            if not d.confirmed:
                d.given += extra

    def announce(self, time_min: int, units: float, cgm_mg_dl: float, grams: float = 0.0) -> float:
        """Units to deliver now for a meal bolus of ``units`` announced at ``time_min``."""
        cfg = self.cfg
        guarded = cfg.bolus_upfront_fraction < 1.0 or cfg.bolus_fasting_floor_mg_dl > 0
        if units <= 0 or not cfg.enabled or not guarded:
            return units
        now = min(units * cfg.bolus_upfront_fraction, self._room(cgm_mg_dl, cgm_mg_dl, 0.0))
        self._pending.append(_Deferred(units - now, cgm_mg_dl, grams, time_min, now))
        return now

    def due(
        self,
        time_min: int,
        cgm_mg_dl: float,
        without_meal_mg_dl: float = math.nan,
        meal_effect_mg_dl: float = math.nan,
    ) -> tuple[float, str, float, int]:
        """Deferred units due now (0 if none or withheld), the reason if some are withheld, and when
        withheld for want of a rise the grams and announcement minute of the meal taken as not
        eaten.

        How a meal is judged eaten: :meth:`_verdict`."""
        units, reason, not_eaten, at_out = 0.0, "", 0.0, time_min
        confirm = round(self.cfg.bolus_confirm_min / self.ts) * round(self.ts)
        gated = self.cfg.bolus_fasting_floor_mg_dl > 0
        # the controller's prediction is of its last announced meal: it judges a meal only while
        # that meal is the one unconfirmed
        if sum(not d.confirmed for d in self._pending) > 1:
            without_meal_mg_dl = meal_effect_mg_dl = math.nan
        keep: list[_Deferred] = []
        for d in self._pending:
            if gated and not math.isfinite(d.before) and math.isfinite(cgm_mg_dl):
                d.before, d.late = cgm_mg_dl, True
            if time_min < d.at + confirm:
                keep.append(d)
                continue
            if not d.confirmed:
                verdict = self._verdict(d, time_min, cgm_mg_dl, without_meal_mg_dl, meal_effect_mg_dl)
                if verdict == "wait":
                    keep.append(d)
                    continue
                if verdict:
                    reason = verdict
                    if verdict == "bolus_withheld_no_rise":
                        not_eaten, at_out = d.grams, d.at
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

    def _verdict(
        self,
        d: _Deferred,
        time_min: int,
        cgm_mg_dl: float,
        without_meal_mg_dl: float,
        meal_effect_mg_dl: float,
    ) -> str:
        """``""`` if the unconfirmed meal ``d`` is confirmed now, ``"wait"`` if it is not judged yet,
        else the reason its rest is withheld (``bolus_withheld_no_rise``: taken as not eaten;
        ``bolus_withheld_no_cgm``: no evidence either way).

        Why so: the class docstring (how a meal is judged eaten)."""
        thr = self.cfg.bolus_confirm_rise_mg_dl
        if self.cfg.bolus_fasting_floor_mg_dl > 0:
            early = time_min < d.at + self.cfg.bolus_release_window_min
            if early and meal_effect_mg_dl < 2.0 * thr:
                return "wait"  # the two predictions are not yet apart
            # without a prediction a late first reading is no baseline for a rise
            fallback = math.nan if d.late else d.before
            ref = without_meal_mg_dl if math.isfinite(without_meal_mg_dl) else fallback
        else:
            ref = d.before
        if cgm_mg_dl - ref >= thr:
            return ""
        if not (math.isfinite(ref) and math.isfinite(cgm_mg_dl)):
            return "bolus_withheld_no_cgm"
        return "bolus_withheld_no_rise"
