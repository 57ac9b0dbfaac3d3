"""Insulin pump: a basal rate plus boluses, each clipped to the device's limits (data)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from study.common.errors import InputError, check_positive
from study.common.tables import data_file, read_csv_table


@dataclass(frozen=True)
class PumpLimits:
    """Device limits: ``max_basal_u_per_min`` (U/min) and ``max_bolus_u`` (U)."""

    name: str = "Insulet"
    max_basal_u_per_min: float = 0.5
    max_bolus_u: float = 30.0

    def __post_init__(self) -> None:
        check_positive(self, "pump", ("max_basal_u_per_min", "max_bolus_u"))


def load_pump(name: str = "Insulet") -> PumpLimits:
    """Load pump limits by name from ``data/pumps.csv``."""
    table = read_csv_table(data_file("pumps.csv"), required=("name", "max_basal_u_per_min", "max_bolus_u"))
    rows = {r["name"]: r for r in table.rows}
    if name not in rows:
        raise InputError("pump", f"unknown pump {name!r}; valid: {', '.join(rows)}")
    r = rows[name]
    return PumpLimits(name, float(r["max_basal_u_per_min"]), float(r["max_bolus_u"]))


class Pump:
    """Delivers insulin minute by minute.

    ``deliver(basal, bolus)`` returns the rate in U/min over one minute: the basal rate clipped to
    ``[0, max_basal_u_per_min]`` plus the bolus (U, delivered within the minute) clipped to
    ``[0, max_bolus_u]``. A non-finite request is delivered as 0: the pump never passes NaN on.
    """

    def __init__(self, limits: PumpLimits = PumpLimits()) -> None:
        self.limits = limits

    def deliver(self, basal_u_per_min: float, bolus_u: float = 0.0) -> float:
        """Insulin delivered over this minute, U/min."""
        lim = self.limits
        basal = basal_u_per_min if math.isfinite(basal_u_per_min) else 0.0
        bolus = bolus_u if math.isfinite(bolus_u) else 0.0
        return min(max(basal, 0.0), lim.max_basal_u_per_min) + min(max(bolus, 0.0), lim.max_bolus_u)
