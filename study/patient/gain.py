"""A patient's steady-state insulin-to-glucose gain, measured on the plant (mg/dl per mU/min).

Step test: from the basal steady state, insulin ``+step`` mU/min held for 4 days (k_IS = 1, no
meals); the gain is the BG change over the step. 2 mU/min is about 10 % of an adult's basal, small
enough for the nonlinear model to answer linearly and large enough to dominate rounding. This is
the number the paper's model matches for adult#001 (-7.40) and that the population report compares.

Each function takes the :class:`~study.patient.patients.Patient` itself (a user's as well as the
table's) and caches its answer per patient (the object is frozen and hashable). The two drops per
unit of the 30 table patients are also stored, in ``study/data/bolus_drops.csv`` (written by
``make gains``, ``paper_figures/make_drop_table.py``, with these same functions, exact to the last
bit on the machine that wrote it): every run of a table patient with the safety layer on needs
them, and measuring them takes about ten simulated two-day settles per patient and process
(Brent's method on the basal rate), more than a simulated week of basal-bolus. A patient that
differs from the table's in any parameter is measured, never read; a test measures table
patients again and compares.
"""

from __future__ import annotations

import functools

from study.common.tables import data_file, read_csv_table
from study.patient.patients import Patient, table_name
from study.patient.plant import Plant

#: the stored drops per unit of the table patients (module docstring)
DROP_TABLE = "bolus_drops.csv"
DROP_COLUMNS = ("patient", "bolus_drop_per_unit_mg_dl_per_u", "bolus_drop_per_unit_high_mg_dl_per_u")

STEP_MU_PER_MIN = 2.0
MINUTES = 4 * 1440


@functools.cache
def insulin_gain(p: Patient) -> float:
    """Steady-state dBG/du of patient ``p`` (mg/dl per mU/min above basal)."""
    plant = Plant(p)
    u = p.basal_u_per_min + STEP_MU_PER_MIN / 1000.0
    for _ in range(MINUTES):
        plant.step(0.0, u, 1.0)
    return (plant.bg - p.Gb) / STEP_MU_PER_MIN


@functools.cache
def _stored_drops() -> dict[str, tuple[float, float]]:
    table = read_csv_table(data_file(DROP_TABLE), field=DROP_TABLE, required=DROP_COLUMNS)
    return {r[DROP_COLUMNS[0]]: (float(r[DROP_COLUMNS[1]]), float(r[DROP_COLUMNS[2]])) for r in table.rows}


def _stored(p: Patient) -> tuple[float, float] | None:
    """The stored drops of ``p`` if it is a table patient with the table's parameters, else None."""
    drops = _stored_drops().get(p.name)
    # a name the drop table lacks is a user's patient: measured, without reading the patient table
    return drops if drops is not None and table_name(p) is not None else None


def bolus_drop_per_unit(p: Patient) -> float:
    """Deepest glucose drop (mg/dl) after 1 U of bolus insulin with no food, from the basal steady
    state, over 10 h: the correction factor measured on the plant (mg/dl/U); stored for the table
    patients (module docstring).

    Why measured, not the ``CF`` of simglucose's patient table: for child#001 the plant drops
    101 mg/dl per unit against a tabulated CF of 42.7 (adult#001: 9.4 vs 8.8), so a cap built on
    the table would let 2.4x too much insulin through for that child.
    """
    stored = _stored(p)
    return stored[0] if stored is not None else measure_bolus_drop_per_unit(p)


@functools.cache
def measure_bolus_drop_per_unit(p: Patient) -> float:
    """:func:`bolus_drop_per_unit` measured on the plant, never read from the table."""
    plant = Plant(p)
    lowest = p.Gb
    for t in range(600):
        plant.step(0.0, p.basal_u_per_min + (1.0 if t == 0 else 0.0), 1.0)
        lowest = min(lowest, plant.bg)
    return p.Gb - lowest


#: The rule of 1800 (mg/dl/U times U/day): the clinician's correction factor, 1800 / total daily insulin.
RULE_OF_1800 = 1800.0
#: Glucose (mg/dl) at which :func:`bolus_drop_per_unit_high` measures: level-2 hyperglycaemia's
#: threshold, the top of where meal boluses and corrections are given in the campaign's runs.
HIGH_MG_DL = 250.0


def _settled(p: Patient, rate_u_per_min: float, minutes: int = 2 * 1440) -> Plant:
    plant = Plant(p)
    for _ in range(minutes):
        plant.step(0.0, rate_u_per_min, 1.0)
    return plant


def bolus_drop_per_unit_high(p: Patient, glucose_mg_dl: float = HIGH_MG_DL) -> float:
    """:func:`measure_bolus_drop_per_unit_high`, read from the table for a table patient at
    :data:`HIGH_MG_DL` (module docstring)."""
    stored = _stored(p) if glucose_mg_dl == HIGH_MG_DL else None
    return stored[1] if stored is not None else measure_bolus_drop_per_unit_high(p, glucose_mg_dl)


@functools.cache
def measure_bolus_drop_per_unit_high(p: Patient, glucose_mg_dl: float = HIGH_MG_DL) -> float:
    """Deepest glucose drop (mg/dl) after 1 U of bolus insulin with no food, over 10 h, from the
    steady state the plant settles at (2 days) with its basal rate lowered until glucose sits at
    ``glucose_mg_dl`` (Brent's method on the rate; where the plant settles below it even
    without insulin, adolescent#006 at 244 and adolescent#008 at 199 mg/dl, from that steady
    state): the correction factor at high glucose (mg/dl/U). Why: the plant's glucose
    utilisation rises with tissue glucose, so a unit lowers glucose more when it is high
    (child#001: 192 mg/dl/U at 250 against 101 at basal).
    """

    from scipy.optimize import brentq  # here, not at import: scipy.optimize is start-up time

    def above(rate: float) -> float:
        return _settled(p, rate).bg - glucose_mg_dl

    # the settled glucose falls smoothly with the rate: Brent's method needs about 8 settles where
    # bisection to the same tolerance needs 20 (this runs once per patient and process)
    rate = (
        0.0
        if above(0.0) <= 0.0
        else float(brentq(above, 0.0, p.basal_u_per_min, xtol=1e-6 * p.basal_u_per_min))
    )
    plant = _settled(p, rate)
    start = lowest = plant.bg
    for t in range(600):
        plant.step(0.0, rate + (1.0 if t == 0 else 0.0), 1.0)
        lowest = min(lowest, plant.bg)
    return start - lowest


def guard_drop_per_unit(p: Patient, rule: str = "high-or-1800") -> float:
    """Glucose drop per unit (mg/dl/U) the bolus gate and the insulin-on-board limit assume.

    ``measured``: :func:`bolus_drop_per_unit`, the plant's from its basal state; ``high``: the
    larger of that and :func:`bolus_drop_per_unit_high`, the plant's at 250 mg/dl; a suffix
    ``-or-1800`` takes the larger of that and the rule of 1800 on the patient's total daily
    insulin (``1800 / TDI``, the clinical rule for rapid-acting analogues). The default,
    ``high-or-1800``, is the largest of the three estimates: the guards bound what a unit can do,
    so they take the estimate that assumes the most of it. Why not ``measured`` alone: the plant's
    drop per unit grows with glucose, so the drop measured at fasting glucose understates what a
    unit does when a meal or a correction is given above it (adult#009: a 9.6 U bolus at
    190 mg/dl fell 145 mg/dl, 15 mg/dl/U against 7.9 measured at basal). What each rule did in
    the fault sweeps: docs/safety.md.
    """
    base, _, clinical = rule.partition("-or-")
    if base not in ("measured", "high") or clinical not in ("", "1800"):
        raise ValueError(f"rule must be measured, high, measured-or-1800 or high-or-1800, not {rule!r}")
    drop = bolus_drop_per_unit(p)
    if base == "high":
        drop = max(drop, bolus_drop_per_unit_high(p))
    if clinical:
        drop = max(drop, RULE_OF_1800 / p.TDI)
    return drop
