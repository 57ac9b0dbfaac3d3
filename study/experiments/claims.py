"""The paper's qualitative claims as data: GP-MPC against MPC on the announced-meal study.

Ortmann et al. (Table II and Section V) claim that learning the insulin-sensitivity pattern lets
GP-MPC spend less time in hypoglycaemia (day and night, and overnight), with a lower glucose SD and
more time in 70-180 mg/dl than the nominal MPC. Each claim is one row: the metric, its window and
the direction GP-MPC should move it. The golden test, ``make golden``, the paper report and the
population report all read this table, so a claim is stated once.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from study.common.errors import InputError

Direction = Literal["lower", "higher"]


@dataclass(frozen=True, kw_only=True)
class Claim:
    """GP-MPC's ``metric`` over ``window`` is ``direction`` than MPC's on ``experiment``.

    ``name`` is a stable identifier, ``text`` the sentence the reports print, ``unit`` the unit of
    the metric (and of the paired difference GP-MPC - MPC).
    """

    name: str
    text: str
    experiment: str
    window: str
    metric: str
    direction: Direction
    unit: str

    def __post_init__(self) -> None:
        if self.direction not in ("lower", "higher"):
            raise InputError("claim.direction", f"{self.direction!r}: allowed are lower, higher")
        if self.window not in ("day_and_night", "overnight"):
            raise InputError("claim.window", f"{self.window!r}: allowed are day_and_night, overnight")

    @property
    def sign(self) -> int:
        """-1 if GP-MPC should be lower, +1 if higher."""
        return -1 if self.direction == "lower" else 1

    @property
    def column(self) -> str:
        """The ``window:metric`` column of a sweep's ``summary.csv``."""
        return f"{self.window}:{self.metric}"

    def difference(self, mpc: float, gp_mpc: float) -> float:
        """The paired difference GP-MPC - MPC (in :attr:`unit`)."""
        return gp_mpc - mpc

    def holds(self, mpc: float, gp_mpc: float) -> bool:
        """Whether GP-MPC moved the metric strictly in the claimed direction."""
        return self.sign * self.difference(mpc, gp_mpc) > 0


CLAIMS: tuple[Claim, ...] = (
    Claim(name="less_hypo", text="GP-MPC less time < 70 mg/dl (day and night)", experiment="paper",
          window="day_and_night", metric="pct_lt_70", direction="lower", unit="%"),
    Claim(name="less_hypo_overnight", text="GP-MPC less time < 70 mg/dl (overnight)", experiment="paper",
          window="overnight", metric="pct_lt_70", direction="lower", unit="%"),
    Claim(name="lower_sd", text="GP-MPC lower SD (day and night)", experiment="paper",
          window="day_and_night", metric="sd", direction="lower", unit="mg/dl"),
    Claim(name="more_in_range", text="GP-MPC more time 70-180 mg/dl (day and night)", experiment="paper",
          window="day_and_night", metric="pct_70_180", direction="higher", unit="%"),
)  # fmt: skip
