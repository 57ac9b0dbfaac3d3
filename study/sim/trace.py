"""The trace of a closed-loop run: one row per control tick, filled in the order of the loop."""

from __future__ import annotations

import numpy as np
import pandas as pd

from study.control.interface import Command

#: The trace's columns, in order (units and meanings: docs/columns.md).
COLUMNS = (
    "time_min", "bg", "cgm", "insulin", "bolus", "cho", "announced", "unannounced", "k_is",
    "gp_mean", "gp_std", "train_time_min", "train_value", "train_kept", "train_reason",
    "solver_status", "command_source", "solve_time_s", "solver_time_s", "iterations",
    "disturbance_est", "glucose_est", "glucose_pred_30", "glucose_forecast_low", "sensor", "safety",
    "fault", "controller_reason", "eventual_bg", "iob", "cob", "bolus_asked",
)  # fmt: skip


class TraceRecorder:
    """Collects the rows: :meth:`tick` opens one per control tick, :meth:`minute` adds each
    minute's delivered insulin and eaten carbohydrate to it."""

    def __init__(self) -> None:
        self._rows: list[dict[str, object]] = []
        self._insulin = 0.0
        self._bolus = 0.0
        self._cho = 0.0

    def _close(self) -> None:
        if self._rows:
            self._rows[-1] |= {"insulin": self._insulin, "bolus": self._bolus, "cho": self._cho}
        self._insulin = self._bolus = self._cho = 0.0

    def tick(self, t: int, *, bg: float, reading: float, announced_g: float, unannounced_g: float,
             k_is: float, cmd: Command, sensor: str, safety: str, fault: str) -> None:  # fmt: skip
        """Open the row of the tick at minute ``t`` (glucose in mg/dl, carbohydrate in g)."""
        self._close()
        tp = cmd.training
        self._rows.append({
            "time_min": t, "bg": bg, "cgm": reading, "announced": announced_g, "unannounced": unannounced_g,
            "k_is": k_is, "gp_mean": cmd.gp_mean, "gp_std": cmd.gp_std,
            "train_time_min": tp.time_min if tp else np.nan, "train_value": tp.value if tp else np.nan,
            "train_kept": bool(tp.kept) if tp else False, "train_reason": tp.reason if tp else "none",
            "solver_status": cmd.solver_status, "command_source": cmd.source,
            "solve_time_s": cmd.solve_time_s, "solver_time_s": cmd.solver_time_s,
            "iterations": cmd.iterations,
            "disturbance_est": cmd.disturbance, "glucose_est": cmd.glucose_estimate_mg_dl,
            "glucose_pred_30": cmd.glucose_predicted_mg_dl,
            "glucose_forecast_low": cmd.glucose_forecast_low_mg_dl, "sensor": sensor, "safety": safety,
            "fault": fault, "controller_reason": cmd.reason, "eventual_bg": cmd.eventual_bg_mg_dl,
            "iob": cmd.iob_u, "cob": cmd.cob_g, "bolus_asked": cmd.bolus_u,
        })  # fmt: skip

    def minute(self, insulin_per_tick: float, bolus_u: float, cho_g: float) -> None:
        """Add one minute: basal-channel insulin (U/min over the minute, divided by the minutes of
        a tick, so that the row holds the tick's mean rate), bolus (U) and carbohydrate (g)."""
        self._insulin += insulin_per_tick
        self._bolus += bolus_u
        self._cho += cho_g

    def frame(self) -> pd.DataFrame:
        """The trace as a table with :data:`COLUMNS`."""
        self._close()
        frame = pd.DataFrame(self._rows)
        if frame.empty:
            return pd.DataFrame(columns=list(COLUMNS))
        return frame[list(COLUMNS)]
