"""Diurnal insulin-sensitivity profiles k_IS(t) (paper section III-A, eq. 8).

The simulator scales two patient parameters by the profile, following Visentin et al. (2015) and
the paper: ``Vmx(t) = Vmx * k_IS(t)`` and ``kp3(t) = kp3 * k_IS(t)`` (dimensionless multiplier).

A profile is data: a table of nodes (hour of day, level, transition width). The level holds from
one node to the next, periodically over 24 h, and each change is a quintic smoothstep
``S(s) = 6 s^5 - 15 s^4 + 10 s^3`` over ``transition_h`` hours centred on the node. The quintic is
chosen because it has continuous first and second derivatives, so the plant sees no kink.

Named profiles live in ``data/sensitivity_profiles.csv``:

``constant``
    k_IS = 1.
``paper`` (the study default)
    Nodes (00:00, 1.18), (04:00, 0.7), (10:00, 1.0), (20:00, 1.18): more sensitive at night, dawn
    resistance, nominal by day. The paper's own curve is not published (its figure is missing from
    the source); its shape follows Toffanin et al. (2013) as the paper says. The night level was
    calibrated on the MPC baseline alone (adult#001, ``paper`` scenario, seed 1, CGM noise on) so
    that MPC's time < 70 mg/dl approaches the paper's MPC column (2.4 % day and night, 7.8 %
    overnight): measured 1.18 -> 1.7 / 6.9 %, 1.19 -> 2.7 / 10.7 %, 1.2 -> 3.7 / 14.7 %
    (and, before the soft-terminal weight was raised to 1e5, 1.15 -> 0.8 / 3.2 %,
    1.25 -> 7.2 / 28.8 %). GP-MPC was judged only after this was fixed.
``paper-strong``
    The ``paper`` profile with its swing about 1 doubled, each level ``1 + 2 (k - 1)``: night
    1.36, dawn 0.4, day 1.0. A stronger rhythm than the paper's, for the question the GP exists to
    answer: does learning the changing sensitivity pay off when it changes more?
``design-prototype``
    The same shape with a night level of 1.3 (the first prototype's choice).
``visentin-low-breakfast`` / ``-lunch`` / ``-dinner``
    Three-period profiles of the Visentin kind, with levels switching at 04:00, 11:00 and 17:00.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from study.common.errors import InputError
from study.common.tables import CsvTable, data_file, read_csv_table

MINUTES_PER_DAY = 1440.0
#: the sensitivity axis of the scenario library: profile name -> what it is
SENSITIVITY_VARIANTS = {
    "paper": "the paper's k_IS profile (the default): night 1.18, dawn 0.7, day 1.0",
    "constant": "flat: k_IS = 1 all day",
    "paper-strong": "the paper's swing about 1 doubled, 1 + 2 (k - 1): night 1.36, dawn 0.4, day 1.0",
}
_COLUMNS = ("hour", "k_is")


@dataclass(frozen=True)
class SensitivityProfile:
    """A 24-h periodic insulin-sensitivity multiplier.

    Attributes
    ----------
    name : str
        Profile name (or file path it was read from).
    hours : tuple of float
        Node hours in [0, 24), strictly increasing.
    levels : tuple of float
        Level (dimensionless, > 0) that starts at each node.
    transition_h : float
        Width in hours of each smoothstep transition, centred on the node.
    """

    name: str
    hours: tuple[float, ...]
    levels: tuple[float, ...]
    transition_h: float = 2.0

    def __post_init__(self) -> None:
        if not self.hours or len(self.hours) != len(self.levels):
            raise InputError("sensitivity", f"profile {self.name!r} needs at least one node")
        if any(not (0.0 <= h < 24.0) for h in self.hours):
            raise InputError("sensitivity.hour", f"profile {self.name!r}: hours must be in [0, 24)")
        if any(b <= a for a, b in zip(self.hours, self.hours[1:], strict=False)):
            raise InputError("sensitivity.hour", f"profile {self.name!r}: hours must increase")
        if any(not (math.isfinite(v) and 0.05 <= v <= 5.0) for v in self.levels):
            raise InputError("sensitivity.k_is", f"profile {self.name!r}: levels must be in [0.05, 5]")
        if not (0.0 < self.transition_h <= 12.0):
            raise InputError("sensitivity.transition_h", "must be in (0, 12] hours")
        if len(self.hours) > 1:
            gaps = np.diff(np.r_[self.hours, self.hours[0] + 24.0])
            if gaps.min() < self.transition_h:
                raise InputError(
                    "sensitivity.hour",
                    f"profile {self.name!r}: nodes must be at least transition_h "
                    f"({self.transition_h} h) apart",
                )

    def at_minutes(self, minutes: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """Evaluate k_IS at times in minutes since 00:00 of day 1 (vectorised)."""
        t_h = (np.asarray(minutes, dtype=float) / 60.0) % 24.0
        hours = np.asarray(self.hours)
        levels = np.asarray(self.levels)
        if len(hours) == 1:
            return np.full_like(t_h, levels[0])
        # piecewise-constant level: the last node at or before t (cyclically)
        idx = np.searchsorted(hours, t_h, side="right") - 1  # -1 means "before first" = last
        out = levels[idx]
        half = self.transition_h / 2.0
        prev_levels = np.roll(levels, 1)
        for h, lvl, prev in zip(hours, levels, prev_levels, strict=True):
            tau = (t_h - h + 12.0) % 24.0 - 12.0  # signed distance to the node in (-12, 12]
            near = np.abs(tau) < half
            if np.any(near):
                s = (tau[near] + half) / self.transition_h
                out[near] = prev + (lvl - prev) * (s * s * s * (s * (6.0 * s - 15.0) + 10.0))
        return out


def _parse(name: str, table: CsvTable, select: str | None) -> dict[str, SensitivityProfile]:
    nodes: dict[str, list[tuple[float, float, float]]] = {}
    for i, row in zip(table.lines, table.rows, strict=True):
        prof = row.get("profile") or select or name
        try:
            hour, level = float(row["hour"]), float(row["k_is"])
            width = float(row.get("transition_h") or 2.0)
        except (TypeError, ValueError):
            raise InputError("sensitivity", f"{name} line {i}: hour, k_is must be numbers") from None
        nodes.setdefault(prof, []).append((hour, level, width))
    out = {}
    for prof, rows_ in nodes.items():
        rows_.sort()
        widths = {w for _, _, w in rows_}
        if len(widths) != 1:
            raise InputError("sensitivity.transition_h", f"{prof}: one width per profile")
        out[prof] = SensitivityProfile(
            prof, tuple(r[0] for r in rows_), tuple(r[1] for r in rows_), widths.pop()
        )
    return out


@functools.cache
def builtin_profiles() -> dict[str, SensitivityProfile]:
    """The named profiles shipped in ``data/sensitivity_profiles.csv``."""
    table = read_csv_table(data_file("sensitivity_profiles.csv"), field="sensitivity", required=_COLUMNS)
    return _parse("sensitivity_profiles.csv", table, None)


def load_profile(spec: str) -> SensitivityProfile:
    """Return a named profile, or read one from a CSV file with columns ``hour,k_is``.

    Raises
    ------
    InputError
        Unknown name, unreadable file, or a malformed table.
    """
    named = builtin_profiles()
    if spec in named:
        return named[spec]
    path = Path(spec)
    if not path.is_file():
        raise InputError(
            "sensitivity",
            f"{spec!r} is neither a profile name ({', '.join(named)}) nor a readable CSV file",
        )
    table = read_csv_table(path, field="sensitivity", required=_COLUMNS)
    profiles = _parse(str(path), table, path.stem)
    if len(profiles) != 1:
        raise InputError("sensitivity", f"{spec}: a profile file must hold exactly one profile")
    return next(iter(profiles.values()))
