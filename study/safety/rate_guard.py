"""The last check of the basal-rate command before the pump (see :mod:`study.safety.layer`)."""

from __future__ import annotations

import math
from collections import deque

from study.safety.config import SafetyConfig

#: Below this a request counts as none when a suspend's reason is logged (U/min): the CFTOC's
#: solvers return "zero" insulin as ~1e-13, which is no intervention.
NEGLIGIBLE_U_PER_MIN = 1e-9


class RateGuard:
    """Final check of the basal-rate command: finite, within ``[0, u_max]``, low-glucose suspend,
    hourly limit (see :mod:`study.safety.layer`)."""

    def __init__(self, cfg: SafetyConfig, u_max_u_per_min: float, ts_min: float) -> None:
        self.cfg = cfg
        self.u_max = u_max_u_per_min
        self.ts = ts_min
        self._window: deque[float] = deque(maxlen=max(1, round(60.0 / ts_min) - 1))

    def apply(
        self,
        rate_u_per_min: float,
        cgm_mg_dl: float,
        predicted_mg_dl: float,
        forecast_low_mg_dl: float = math.nan,
    ) -> tuple[float, str]:
        """``(rate, reason)``; ``reason`` is ``""`` when the request passes unchanged.
        ``forecast_low_mg_dl``: the lowest glucose of the controller's forecast with basal continuing
        (NaN: the controller has none; -inf suspends, so a diverged forecast does not switch the
        rule off), for the forecast suspend."""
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
                if rate > NEGLIGIBLE_U_PER_MIN:
                    reason = "low_glucose_suspend"
                rate = 0.0
            elif self.cfg.forecast_suspend and forecast_low_mg_dl < low:  # NaN compares False
                if rate > NEGLIGIBLE_U_PER_MIN:
                    reason = "forecast_low_suspend"
                rate = 0.0
            room = (self.cfg.max_u_per_hour - self.ts * sum(self._window)) / self.ts
            if rate > room:
                rate, reason = max(room, 0.0), "hourly_limit"
        self._window.append(rate)
        return rate, reason
