"""Training data for the GP: extraction from the state estimates (paper eq. 4) and postprocessing
(paper section IV-A).

Extraction: the disturbance over the step from ``k-1`` to ``k`` is the part of the row-4 change
that the nominal model does not explain::

    u_kIS[k-1] = ([x_k]_4 - [A_d x_{k-1}]_4 - [B_d u_{k-1}]_4) / [B^kIS_d]_4         (eq. 4)

stamped with the time of ``k-1``. ``x`` are the filter's posterior estimates and ``u`` the insulin
above basal that the pump delivered over the step (mU/min). Announced impulses (meal, bolus) do not
touch row 4, so they need no term here.

Postprocessing: a point is discarded (and its reason kept) if, at either end of its step, the
controller model's rate of glucose appearance from announced meals exceeds 150 mg/min (``meal``),
or if ``|u_kIS| > 2`` (``range``: the paper's guard against unannounced meals).

Extension (``post_meal_holdoff_min``, default 360 min; 0 gives the paper's rule alone): points
within that time after an announced meal's start are also discarded as ``meal``. Why: the
controller model's meal and bolus responses differ from the patient's (for 75 g with its 7.5 U
bolus the model predicts -168 mg/dl at 3 h, the patient does +27), and the 150 mg/min rule ends
about 2.8 h after a meal, while the residual it leaves is still biased. Measured on ``paper``
(MPC, seed 1), mean training value by hours since the last meal: +6.0 (1 h), +5.6 (2 h), +3.3 (3 h),
+2.1 (4 h), +0.5 (5 h), -0.9 (6 h). Kept points just under the +2 cut then taught the GP a positive
evening disturbance, more insulin went in before bed and nights went lower (as the first
prototype of the loop had found). With the hold-off the GP learns the night and late-morning
pattern and predicts its prior (zero) where it has no clean data.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from study.common.errors import check_positive, check_range
from study.control.lunze import GUT_IN, GUT_OUT, ROW_KIS, Array, DiscreteLunze

KEPT, MEAL, RANGE = "kept", "meal", "range"
#: reason of a point whose step ended on a reading the safety layer rejected (nothing was measured)
SENSOR = "sensor"


@dataclass(frozen=True)
class TrainingConfig:
    """Postprocessing thresholds: ``ra_limit_mg_per_min`` (mg/min) and ``max_abs`` (mg/dl/min)."""

    ra_limit_mg_per_min: float = 150.0
    max_abs: float = 2.0
    post_meal_holdoff_min: float = 360.0

    def __post_init__(self) -> None:
        check_positive(self, "training", ("ra_limit_mg_per_min", "max_abs"))
        check_range("training.post_meal_holdoff_min", self.post_meal_holdoff_min, 0.0, 7 * 1440.0)


@dataclass(frozen=True)
class TrainingPoint:
    """One extracted point: ``time_min``, ``value`` (mg/dl/min) and why it was kept or discarded."""

    time_min: float
    value: float
    reason: str

    @property
    def kept(self) -> bool:
        """Whether the point was kept for the GP."""
        return self.reason == KEPT


def extract(model: DiscreteLunze, x_prev: Array, x_now: Array, u_prev_mU: float) -> float:
    """Paper eq. 4 for one step."""
    i = ROW_KIS
    return float((x_now[i] - model.a[i] @ x_prev - model.b[i] * u_prev_mU) / model.bk[i])


class AnnouncedMealAppearance:
    """The controller model's gut (``x11``, ``x12``) driven by announced meals only.

    Gives the model's rate of glucose appearance ``Ra = 0.024 x11 Vg BW`` (mg/min) from announced
    meals, independently of the filter's corrections.
    """

    def __init__(self, model: DiscreteLunze) -> None:
        idx = [GUT_OUT, GUT_IN]
        self._a = model.a[np.ix_(idx, idx)]
        self._scale = model.meal_scale
        self._ra = model.ra_mg_per_min_per_x11
        self._x = np.zeros(2)

    def announce(self, grams: float) -> None:
        """An announced meal of ``grams`` at the current tick."""
        self._x[1] += self._scale * grams

    def cancel(self, x_gut: Array) -> None:
        """Remove a meal's remaining gut content ``[x11, x12]`` (a meal that was not eaten)."""
        self._x = np.maximum(self._x - x_gut, 0.0)

    def advance(self) -> None:
        """One controller step."""
        self._x = self._a @ self._x

    @property
    def ra_mg_per_min(self) -> float:
        """The model's rate of appearance of announced meals now (mg/min)."""
        return float(self._ra * self._x[0])


def classify(
    value: float, ra_prev: float, ra_now: float, cfg: TrainingConfig, *, since_meal_min: float = math.inf
) -> str:
    """Discard reason for a point (``meal`` takes precedence over ``range``), or ``kept``."""
    if max(ra_prev, ra_now) > cfg.ra_limit_mg_per_min or since_meal_min < cfg.post_meal_holdoff_min:
        return MEAL
    if not np.isfinite(value) or abs(value) > cfg.max_abs:
        return RANGE
    return KEPT
