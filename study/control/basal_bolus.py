"""Standard therapy as a controller: the patient's basal rate, and at each announced meal a
correction bolus on top of the meal bolus when glucose is high (the baseline a clinician compares
against).

Rule (simglucose's basal-bolus controller, the convention of the open UVA/Padova simulators): at a
tick with an announced meal, ``correction = (CGM - target) / CF`` units if ``CGM > threshold``,
with the patient's tabulated correction factor ``CF`` (mg/dl/U); defaults threshold 150 and target
140 mg/dl, as simglucose. The meal bolus itself (``grams / CR``) is given by the loop, as for every
controller. Between meals the pump runs the basal rate; no model, no prediction.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

from study.common.errors import check_range
from study.control.interface import Command, PatientContext, Tick


@dataclass(frozen=True)
class BasalBolusConfig:
    """``correction_above_mg_dl``: CGM above which a meal gets a correction (mg/dl);
    ``target_mg_dl``: the glucose the correction aims at (mg/dl)."""

    correction_above_mg_dl: float = 150.0
    target_mg_dl: float = 140.0

    def __post_init__(self) -> None:
        check_range("basal_bolus.correction_above_mg_dl", self.correction_above_mg_dl, 70.0, 400.0)
        check_range("basal_bolus.target_mg_dl", self.target_mg_dl, 70.0, self.correction_above_mg_dl)


class BasalBolusController:
    """Basal rate always; a correction bolus at meals with high glucose (module docstring).

    Parameters
    ----------
    patient : PatientContext
        The patient's therapy settings: its basal rate (U/min) is the command at every tick and
        its correction factor (mg/dl/U) sizes the correction.
    cfg : BasalBolusConfig
        When a meal gets a correction and the glucose it aims at.
    """

    def __init__(self, patient: PatientContext, cfg: BasalBolusConfig = BasalBolusConfig()) -> None:
        self.patient = patient
        self.cfg = cfg

    @property
    def phase_time_s(self) -> Mapping[str, float]:
        """No blocks to time."""
        return {}

    def step(self, tick: Tick) -> Command:
        """Basal, plus ``(CGM - target) / CF`` units at a meal when ``CGM`` is above the threshold.

        Parameters
        ----------
        tick : Tick
            This tick's screened CGM reading (mg/dl) and announcement (g).

        Returns
        -------
        Command
            The basal rate (U/min), source ``basal`` or ``correction``, and the correction (U).
        """
        cgm = tick.cgm_mg_dl
        correction = 0.0
        if tick.announced_g > 0 and math.isfinite(cgm) and cgm > self.cfg.correction_above_mg_dl:
            correction = (cgm - self.cfg.target_mg_dl) / self.patient.correction_factor_mg_dl_per_u
        return Command(self.patient.basal_u_per_min, "basal" if correction == 0 else "correction", correction)
