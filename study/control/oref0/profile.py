"""The oref0 profile of a virtual patient: every number from a written rule, fixed before any outcome.

oref0 needs what a user enters into OpenAPS or AndroidAPS: basal schedule, carbohydrate ratio,
insulin sensitivity factor (ISF), target, duration of insulin action (DIA), insulin curve and the
safety settings. The rules, each with its source (all of them in :func:`oref_profile`, the only
place the numbers are made):

- **basal** (U/h): the patient's own basal rate (``PatientContext.basal_u_per_min`` x 60), one
  flat schedule entry (every schedule here has one entry, so the profile, built once per run, is
  the same at every time of day).
- **carbohydrate ratio** (g/U): the patient table's ``CR`` (simglucose's ``Quest.csv``), the same
  ratio the loop's meal boluses use.
- **ISF** (mg/dl/U), ``isf_rule``:

  - ``"1800"`` (default): the 1800 rule, ``ISF = 1800 / TDI``, the standard clinical rule for
    rapid-acting insulin (Walsh & Roberts, *Pumping Insulin*; the "1800 rule" of pump-therapy
    teaching). ``TDI`` (U/day) is the patient table's total daily insulin (``Quest.csv`` column
    ``TDI``, the UVA/Padova cohort's own figure, read through ``PatientContext``), not a value
    measured in a run here, so no outcome of this suite enters the profile.
  - ``"table"``: the patient table's correction factor ``CF`` (the variant).

- **target** (mg/dl): 100, low = high (a single target): the value of oref0's own example
  profiles and test cases (``min_bg`` 100-110) and inside AndroidAPS's hard limits for a target,
  80-200 mg/dl.
- **DIA** 5 h and curve ``rapid-acting`` (exponential activity, peak 75 min): oref0's default
  curve (``lib/profile`` defaults) and the minimum DIA oref0 enforces for it
  (``lib/iob/total.js``: ``requireLongDia``, 5 h) and AndroidAPS's minimum DIA (5 h).
- **max_daily_safety_multiplier** 3 and **current_basal_safety_multiplier** 4: oref0's defaults
  (``lib/profile`` defaults; the OpenAPS documentation's safety settings): no temp basal above
  ``min(max_basal, 3 x max daily basal, 4 x current basal)``.
- **max_basal** (U/h, the pump's max temp setting): 4 x the highest scheduled basal (the
  oref-based iAPS/Trio documentation's "Max Basal = 4x max daily basal"), capped by AndroidAPS's
  hard limit for the patient's age group (``HardLimits.MAX_BASAL``: child 2, teenage 5,
  adult 10 U/h).
- **max_iob** (U): "average meal bolus + 3 x max daily basal", the rule of the oref-based
  AndroidAPS/Trio documentation (oref0's own default, 0, allows no insulin above basal and is
  only a starting point), with the average meal bolus = half the TDI over three meals (the
  conventional 50/50 basal/bolus split), capped by AndroidAPS's hard limit for the age group and
  mode (``HardLimits.MAX_IOB_AMA``: child 3, teenage 5, adult 7 U; ``MAX_IOB_SMB``: child 7,
  teenage 13, adult 22 U). Age group: the cohort of the patient's name (``child#``,
  ``adolescent#`` = teenage, ``adult#``).
- **oref1** (``smb`` True): super micro-boluses on (``enableSMB_with_COB``,
  ``enableSMB_after_carbs``; ``microBolusAllowed``) and unannounced-meal detection
  (``enableUAM``), as the OpenAPS oref1 set-up enables them; **oref0**: temp basals only, SMB and
  UAM off. Everything else: oref0's ``lib/profile`` defaults (``maxCOB`` 120 g,
  ``min_5m_carbimpact`` 8, ``maxSMBBasalMinutes`` 30, ``bolus_increment`` 0.1 U...).
- **autosens**: ratio 1 (oref0 runs autosens as a separate job on 24 h of data; it is not run
  here).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any, Literal

from study.common.errors import InputError, check_choice, check_range

ISF_RULES = ("1800", "table")
AGE_GROUPS = ("child", "teenage", "adult")
#: AndroidAPS ``HardLimits`` by age group (child, teenage, adult): max temp basal (U/h)
HARD_MAX_BASAL_U_PER_H = {"child": 2.0, "teenage": 5.0, "adult": 10.0}
#: ... max IOB with temp basals only (AMA, U)
HARD_MAX_IOB_AMA_U = {"child": 3.0, "teenage": 5.0, "adult": 7.0}
#: ... max IOB with SMB (U)
HARD_MAX_IOB_SMB_U = {"child": 7.0, "teenage": 13.0, "adult": 22.0}


@dataclass(frozen=True)
class OrefConfig:
    """The rules of the oref0 profile and the bridge's limits (module docstring for the rules).

    ``isf_rule``: ``"1800"`` (1800 / TDI) or ``"table"`` (the patient table's correction factor);
    ``target_mg_dl`` (mg/dl); ``dia_h`` (h); ``max_basal_multiplier`` (of the highest basal, for
    the pump's max temp setting); ``meals_per_day`` and ``bolus_share`` (of the TDI) for the
    average meal bolus of the max_iob rule; ``timeout_s`` (s) the longest a call to Node may take
    before it counts as hung; ``max_restarts`` how often a failed Node process is restarted in one
    run (after that the run stays on basal); ``history``: ``"needed"`` (default) sends oref0 only
    the history its answer depends on (see :mod:`study.control.oref0.controller`), ``"24h"`` the
    last 24 hours of it, as an OpenAPS rig reads its pump (the same answers, slower: the check of
    the first).
    """

    isf_rule: Literal["1800", "table"] = "1800"
    target_mg_dl: float = 100.0
    dia_h: float = 5.0
    max_basal_multiplier: float = 4.0
    meals_per_day: int = 3
    bolus_share: float = 0.5
    timeout_s: float = 5.0
    max_restarts: int = 20
    history: Literal["needed", "24h"] = "needed"

    def __post_init__(self) -> None:
        check_choice("oref.isf_rule", self.isf_rule, ISF_RULES)
        check_range("oref.target_mg_dl", self.target_mg_dl, 80.0, 200.0)
        check_range("oref.dia_h", self.dia_h, 5.0, 9.0)
        check_range("oref.max_basal_multiplier", self.max_basal_multiplier, 1.0, 10.0)
        check_range("oref.meals_per_day", self.meals_per_day, 1, 10)
        check_range("oref.bolus_share", self.bolus_share, 0.0, 1.0)
        check_range("oref.timeout_s", self.timeout_s, 0.01, 600.0)
        check_range("oref.max_restarts", self.max_restarts, 0, 1000)
        check_choice("oref.history", self.history, ("needed", "24h"))


@dataclass(frozen=True)
class OrefProfile:
    """One patient's oref0 profile: the numbers and, in ``rules``, each one's rule and source.

    ``basal_u_per_h`` (U/h), ``carb_ratio_g_per_u`` (g/U), ``isf_mg_dl_per_u`` (mg/dl/U),
    ``target_mg_dl`` (mg/dl), ``dia_h`` (h), ``curve``, ``max_basal_u_per_h`` (U/h), ``max_iob_u``
    (U), the two safety multipliers (1), ``smb`` (oref1: SMB and UAM on), ``age_group``.
    """

    basal_u_per_h: float
    carb_ratio_g_per_u: float
    isf_mg_dl_per_u: float
    target_mg_dl: float
    dia_h: float
    curve: str
    max_basal_u_per_h: float
    max_iob_u: float
    max_daily_safety_multiplier: float
    current_basal_safety_multiplier: float
    smb: bool
    age_group: str
    rules: tuple[tuple[str, str], ...]

    def record(self) -> dict[str, Any]:
        """The profile as plain data, for the run's configuration record."""
        out = asdict(self)
        out["rules"] = dict(self.rules)
        return out

    def profile_inputs(self) -> dict[str, Any]:
        """The inputs of oref0's ``lib/profile`` (its pump-settings and preferences format)."""
        entry = {"i": 0, "start": "00:00:00", "offset": 0, "minutes": 0}
        target = self.target_mg_dl
        return {
            "settings": {"insulin_action_curve": self.dia_h, "maxBasal": self.max_basal_u_per_h},
            "basals": [{**entry, "rate": self.basal_u_per_h}],
            "targets": {"units": "mg/dL", "user_preferred_units": "mg/dL",
                        "targets": [{**entry, "low": target, "high": target}]},
            "temptargets": [],
            "isf": {"units": "mg/dL", "sensitivities": [{**entry, "sensitivity": self.isf_mg_dl_per_u}]},
            "carbratio": {"units": "grams", "schedule": [{**entry, "ratio": self.carb_ratio_g_per_u}]},
            "max_iob": self.max_iob_u,
            "max_daily_safety_multiplier": self.max_daily_safety_multiplier,
            "current_basal_safety_multiplier": self.current_basal_safety_multiplier,
            "curve": self.curve,
            "enableUAM": self.smb,
            "enableSMB_with_COB": self.smb,
            "enableSMB_after_carbs": self.smb,
            "enableSMB_always": False,
            "enableSMB_with_temptarget": False,
        }  # fmt: skip


def age_group(patient: str) -> str:
    """AndroidAPS's age group of a patient of the cohort, from its name (``child#001`` ...)."""
    cohort = patient.split("#", 1)[0]
    groups = {"child": "child", "adolescent": "teenage", "adult": "adult"}
    if cohort not in groups:
        raise InputError("patient", f"{patient!r}: no age group (child#, adolescent#, adult#) for oref0")
    return groups[cohort]


def oref_profile(
    patient: str,
    basal_u_per_min: float,
    carb_ratio_g_per_u: float,
    correction_factor_mg_dl_per_u: float,
    *,
    total_daily_insulin_u: float,
    cfg: OrefConfig,
    smb: bool,
) -> OrefProfile:
    """The profile of one patient by the rules of the module docstring.

    ``basal_u_per_min`` (U/min), ``carb_ratio_g_per_u`` (g/U), ``correction_factor_mg_dl_per_u``
    (mg/dl/U) and ``total_daily_insulin_u`` (U/day) are the patient table's; ``smb`` True for
    oref1. Raises :class:`InputError` when a number the rules need is missing or not positive.
    """
    for name, value in (("basal", basal_u_per_min), ("CR", carb_ratio_g_per_u),
                        ("CF", correction_factor_mg_dl_per_u), ("TDI", total_daily_insulin_u)):  # fmt: skip
        if not (math.isfinite(value) and value > 0):
            raise InputError(
                "patient", f"{patient}: the oref0 profile needs a positive {name}, got {value!r}"
            )
    group = age_group(patient)
    basal = round(basal_u_per_min * 60.0, 3)
    if cfg.isf_rule == "1800":
        isf, isf_rule = 1800.0 / total_daily_insulin_u, f"1800 / TDI, TDI {total_daily_insulin_u:.2f} U/day"
    else:
        isf, isf_rule = correction_factor_mg_dl_per_u, "patient table's correction factor CF"
    max_basal = min(cfg.max_basal_multiplier * basal, HARD_MAX_BASAL_U_PER_H[group])
    meal_bolus = cfg.bolus_share * total_daily_insulin_u / cfg.meals_per_day
    hard_iob = (HARD_MAX_IOB_SMB_U if smb else HARD_MAX_IOB_AMA_U)[group]
    max_iob = min(meal_bolus + 3.0 * basal, hard_iob)
    rules = (
        ("basal_u_per_h", "patient's basal rate x 60"),
        ("carb_ratio_g_per_u", "patient table's CR"),
        ("isf_mg_dl_per_u", isf_rule),
        ("target_mg_dl", "oref0's example target; AndroidAPS target limits 80-200"),
        ("dia_h", "oref0 minimum DIA for the rapid-acting curve; AndroidAPS minimum DIA"),
        ("curve", "oref0 lib/profile default"),
        ("max_basal_u_per_h", f"{cfg.max_basal_multiplier:g} x max daily basal, capped at AndroidAPS "
                              f"HardLimits.MAX_BASAL ({group}) {HARD_MAX_BASAL_U_PER_H[group]:g} U/h"),
        ("max_iob_u", f"average meal bolus ({cfg.bolus_share:g} x TDI / {cfg.meals_per_day}) + 3 x max daily "
                      f"basal, capped at AndroidAPS HardLimits.MAX_IOB_{'SMB' if smb else 'AMA'} ({group}) "
                      f"{hard_iob:g} U"),
        ("max_daily_safety_multiplier", "oref0 lib/profile default"),
        ("current_basal_safety_multiplier", "oref0 lib/profile default"),
        ("smb", "oref1: SMB with COB and after carbs, UAM" if smb else "oref0: temp basals only"),
    )  # fmt: skip
    return OrefProfile(
        basal_u_per_h=basal, carb_ratio_g_per_u=carb_ratio_g_per_u, isf_mg_dl_per_u=isf,
        target_mg_dl=cfg.target_mg_dl, dia_h=cfg.dia_h, curve="rapid-acting",
        max_basal_u_per_h=max_basal, max_iob_u=max_iob, max_daily_safety_multiplier=3.0,
        current_basal_safety_multiplier=4.0, smb=smb, age_group=group, rules=rules,
    )  # fmt: skip
