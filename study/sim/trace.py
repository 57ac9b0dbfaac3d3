"""The trace of a closed-loop run: one row per control tick, filled in the order of the loop.

The columns are the output schema's (:data:`study.common.schema.TRACE`), in its order: the loop
fills its own (glucose, delivery, meals, the safety layer's verdicts, the controller's forecasts)
and each controller the columns the schema marks as the controller's, through its command's
``diagnostics``; what a controller does not report gets the column's default.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from study.common.schema import TRACE
from study.control.interface import Command, Diagnostic, Forecast

if TYPE_CHECKING:
    import pandas as pd

#: The trace's columns, in order (units and meanings: the output schema, docs/columns.md).
COLUMNS = tuple(c.name for c in TRACE.columns)
#: The controller's columns and the value of each when the controller does not report it.
CONTROLLER_DEFAULTS = {c.name: c.empty() for c in TRACE.columns if c.controller}
#: What each controller column holds: its unit's kind of value
_KINDS: dict[str, tuple[type, ...]] = {
    c.name: (str,)
    if c.unit == "text"
    else (bool, np.bool_)
    if c.unit == "bool"
    else (int, float, np.integer, np.floating)
    for c in TRACE.columns
    if c.controller
}


def _kind(name: str) -> str:
    kinds = _KINDS[name]
    return "text" if str in kinds else "a flag (bool)" if bool in kinds else "a number"


class TraceRecorder:
    """Collects the rows: :meth:`tick` opens one per control tick, :meth:`minute` adds each
    minute's delivered insulin and eaten carbohydrate to it."""

    def __init__(self) -> None:
        self._rows: list[dict[str, Diagnostic]] = []
        self._insulin = 0.0
        self._bolus = 0.0
        self._cho = 0.0
        self._open = False

    def _close(self) -> None:
        # once per row: closing it again (rows(), then frame()) must not overwrite its sums
        if self._open:
            self._rows[-1] |= {"insulin_u_per_min": self._insulin, "bolus_u": self._bolus, "cho_g": self._cho}
            self._open = False
        self._insulin = self._bolus = self._cho = 0.0

    def tick(self, t: int, *, bg: float, reading: float, announced_g: float, unannounced_g: float,
             k_is: float, cmd: Command, forecast: Forecast, sensor: str, safety: str,
             fault: str) -> None:  # fmt: skip
        """Open the row of the tick at minute ``t`` (glucose in mg/dl, carbohydrate in g).

        Raises
        ------
        ValueError
            If the command's diagnostics name a column that is not one of the controller's, or give
            one a value of the wrong kind (text, a flag, a number).
        """
        self._close()
        unknown = set(cmd.diagnostics) - CONTROLLER_DEFAULTS.keys()
        if unknown:
            raise ValueError(
                f"Command.diagnostics: {', '.join(sorted(unknown))} is not a controller column of the "
                f"trace (allowed: {', '.join(CONTROLLER_DEFAULTS)})"
            )
        for name, value in cmd.diagnostics.items():
            kinds = _KINDS[name]  # a flag is an int to Python: no flag in a number's column
            if not isinstance(value, kinds) or (isinstance(value, bool) and bool not in kinds):
                raise ValueError(f"Command.diagnostics: {name} = {value!r} is not {_kind(name)}")
        self._rows.append(CONTROLLER_DEFAULTS | dict(cmd.diagnostics) | {
            "time_min": t, "bg_mg_dl": bg, "cgm_mg_dl": reading, "announced_g": announced_g,
            "unannounced_g": unannounced_g,
            "k_is": k_is, "command_source": cmd.source, "glucose_pred_mg_dl": forecast.glucose_mg_dl,
            "glucose_forecast_low_mg_dl": forecast.low_mg_dl, "sensor": sensor, "safety": safety,
            "fault": fault, "bolus_asked_u": cmd.bolus_u,
        })  # fmt: skip
        self._open = True

    def minute(self, insulin_per_tick: float, bolus_u: float, cho_g: float) -> None:
        """Add one minute: basal-channel insulin (U/min over the minute, divided by the minutes of
        a tick, so that the row holds the tick's mean rate), bolus (U) and carbohydrate (g).

        Raises
        ------
        RuntimeError
            Before the first tick, or after the rows were read (the last row is closed then).
        """
        if not self._open:
            raise RuntimeError("TraceRecorder.minute: no open row (before the first tick, or after rows())")
        self._insulin += insulin_per_tick
        self._bolus += bolus_u
        self._cho += cho_g

    def rows(self) -> list[dict[str, Diagnostic]]:
        """The rows, one per tick, each with every name of :data:`COLUMNS` (the recorder's own
        list: the caller must not change it)."""
        self._close()
        return self._rows

    def frame(self) -> pd.DataFrame:
        """The trace as a table with :data:`COLUMNS` (:func:`trace_frame` of :meth:`rows`)."""
        return trace_frame(self.rows())


def trace_frame(rows: list[dict[str, Diagnostic]]) -> pd.DataFrame:
    """Trace rows as a table with :data:`COLUMNS`, in order (pandas imported here, not with the
    module: ``study run`` writes the rows without it, :mod:`study.common.csv_rows`)."""
    import pandas as pd

    if not rows:
        return pd.DataFrame(columns=list(COLUMNS))
    return pd.DataFrame(rows)[list(COLUMNS)]
