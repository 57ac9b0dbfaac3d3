"""Screening of CGM readings before anything downstream sees them (see :mod:`study.safety.layer`)."""

from __future__ import annotations

import math

from study.safety.config import SafetyConfig

OK, MISSING, RANGE, JUMP, STUCK = "ok", "missing", "range", "jump", "stuck"


class SensorGuard:
    """Screens CGM readings (see module docstring); keeps the last accepted one."""

    def __init__(self, cfg: SafetyConfig) -> None:
        self.cfg = cfg
        self._last_value = math.nan
        self._last_time = -math.inf
        self._flat_since = math.nan
        self._flat_value = math.nan

    def check(self, time_min: float, value: float) -> str:
        """The verdict on a reading taken at ``time_min`` (each reading is screened once: the
        guard keeps state, the last accepted reading and how long the value has been flat)."""
        cfg = self.cfg
        if not math.isfinite(value):
            return MISSING
        if not cfg.enabled:
            return OK
        if not (cfg.plausible_lo_mg_dl <= value <= cfg.plausible_hi_mg_dl):
            return RANGE
        if abs(value - self._flat_value) <= 0.01:
            if time_min - self._flat_since >= cfg.stuck_window_min and value > cfg.stuck_above_mg_dl:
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
