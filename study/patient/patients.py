"""The virtual patients of the UVA/Padova model: the 30 of simglucose's table, or a user's own.

The parameter table ``data/vpatient_params.csv`` and the therapy table ``data/Quest.csv`` are taken
unchanged from the simglucose 0.2.11 wheel (MIT licence, Copyright (c) 2017 Jinyu Xie; see
``data/LICENSE.simglucose``). They are read once with the standard ``csv`` module into frozen
dataclasses, so that the simulator's hot loop reads plain floats, never a pandas lookup.

This module is the one place where the table is read and where a name becomes parameters
(:meth:`Patient.named`, :func:`load_patient`, :func:`resolve_patient`; ``tests/test_patient.py``
checks it). Everything below the command line and the run entry points is given a
:class:`Patient` object and never looks a name up again, so a user's patient (a row of their own,
a file, or a table patient with :meth:`Patient.replace`) runs wherever a table patient does.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from study.common.errors import InputError
from study.common.tables import data_file, read_csv_table

#: Number of states of the Dalla Man model as simglucose orders them.
N_STATES = 13
#: The columns of ``Quest.csv`` and the fields they fill.
QUEST_COLUMNS = {"CR": "CR", "CF": "CF", "Age": "age", "TDI": "TDI"}


@dataclass(frozen=True)
class Patient:
    """Parameters of one virtual patient of the Dalla Man (UVA/Padova) model.

    Units follow simglucose: masses per kg of body weight (mg/kg glucose, pmol/kg insulin),
    rates per minute, ``BW`` in kg, ``Gb`` in mg/dl, ``u2ss`` in pmol/(kg min). ``name`` is the
    patient's label; ``x0`` is the basal steady state (13 values, simglucose order). The fields,
    by subsystem of the Dalla Man model (:mod:`study.patient.plant` has the equations): gut
    ``kabs``, ``kmax``, ``kmin``, ``b``, ``d``, ``f``, ``dosekempt``; glucose ``EGPb``, ``Gb``,
    ``Gpb``, ``Gtb``, ``Vg`` (dl/kg), ``k1``, ``k2``, ``kp1``, ``kp2``, ``kp3``, ``Fsnc``, ``ke1``,
    ``ke2``, ``Vm0``, ``Vmx``, ``Km0``, ``Rdb``, ``PCRb``; insulin ``Ib``, ``Ipb``, ``Ilb``, ``Vi``,
    ``m1``, ``m2``, ``m4``, ``m5``, ``m30``, ``CL``, ``HEb``, ``p2u``, ``ki``; subcutaneous insulin
    ``kd``, ``ka1``, ``ka2``, ``u2ss``, ``isc1ss``, ``isc2ss``; sensor ``ksc``; body weight
    ``BW``. From ``Quest.csv``, the therapy: ``CR`` (g/U), ``CF`` (mg/dl/U), ``age`` (years) and
    ``TDI`` (total daily insulin, U/day).

    Build one with :meth:`named` (a patient of the table), :meth:`from_row` (a row of one's own,
    with the table's columns), :meth:`from_csv` (a file of such rows) or :meth:`replace` (a copy
    with some parameters changed). ``PatientParams`` is the same class under its earlier name.
    """

    name: str
    x0: tuple[float, ...]
    BW: float
    EGPb: float
    Gb: float
    Ib: float
    kabs: float
    kmax: float
    kmin: float
    b: float
    d: float
    Vg: float
    Vi: float
    Ipb: float
    Vmx: float
    Km0: float
    k2: float
    k1: float
    p2u: float
    m1: float
    m5: float
    CL: float
    HEb: float
    m2: float
    m4: float
    m30: float
    Ilb: float
    ki: float
    kp2: float
    kp3: float
    f: float
    Gpb: float
    ke1: float
    ke2: float
    Fsnc: float
    Gtb: float
    Vm0: float
    Rdb: float
    PCRb: float
    kd: float
    ksc: float
    ka1: float
    ka2: float
    dosekempt: float
    u2ss: float
    isc1ss: float
    isc2ss: float
    kp1: float
    CR: float
    CF: float
    age: float
    TDI: float

    @property
    def basal_u_per_min(self) -> float:
        """Basal insulin rate in U/min: ``u2ss * BW / 6000`` (pmol/kg/min -> U/min)."""
        return self.u2ss * self.BW / 6000.0

    @property
    def group(self) -> str:
        """``adolescent``, ``adult`` or ``child`` (the part of the name before ``#``)."""
        return self.name.split("#")[0]

    @classmethod
    def named(cls, name: str) -> Patient:
        """The patient ``name`` of the table (e.g. ``"adult#001"``); as :func:`load_patient`.

        Parameters
        ----------
        name : str
            A name of :func:`patient_names`.

        Returns
        -------
        Patient
            The table's parameters, basal state and therapy settings.
        """
        return load_patient(name)

    @classmethod
    def from_row(cls, row: Mapping[str, Any], name: str | None = None) -> Patient:
        """A patient from one row with the columns of the table: those of ``vpatient_params.csv``
        (``x0_ 1`` to ``x0_13`` and the scalar parameters; ``Name``, ``i`` and
        ``patient_history`` are not needed) and of ``Quest.csv`` (``CR``, ``CF``, ``Age``,
        ``TDI``), values as numbers or numeric text.

        Parameters
        ----------
        row : mapping of str to number or str
            The row; columns beyond the table's are ignored.
        name : str, optional
            The patient's name; by default the row's ``Name``. It is a label (trace, results,
            reports) and the name under which an identified controller model is looked for
            (``study/data/models/<name>.json``); nothing looks its parameters up by it.

        Returns
        -------
        Patient
            The patient (its ``x0`` is the row's, not recomputed).

        Raises
        ------
        InputError
            A missing column or a value that is not a finite number (field ``patient``).
        """
        label = name if name is not None else row.get("Name")
        if not isinstance(label, str) or not label:
            raise InputError("patient", "a patient needs a name (the row's Name or name=...)")
        x0_keys = sorted((k for k in row if k.startswith("x0_") and k[3:].strip().isdigit()),
                         key=lambda k: int(k[3:]))  # fmt: skip
        if len(x0_keys) != N_STATES:
            raise InputError("patient", f"{label}: {len(x0_keys)} initial states x0_*, need {N_STATES}")
        columns = {k: k for k in _SCALAR_FIELDS} | QUEST_COLUMNS
        missing = [c for c in columns if c not in row]
        if missing:
            raise InputError("patient", f"{label}: missing columns {', '.join(missing)}")
        values = {field: _number(label, col, row[col]) for col, field in columns.items()}
        return cls(name=label, x0=tuple(_number(label, k, row[k]) for k in x0_keys), **values)

    def to_row(self) -> dict[str, Any]:
        """The patient as one row that :meth:`from_row` reads back to an equal patient: ``Name``,
        ``x0_ 1`` to ``x0_13``, the scalar parameters and ``CR``, ``CF``, ``Age``, ``TDI`` (the
        table's column names; what ``study patients --full`` writes).

        Returns
        -------
        dict of str to str or float
            Column name to value.
        """
        row: dict[str, Any] = {"Name": self.name}
        row |= {f"x0_{i + 1:2d}": v for i, v in enumerate(self.x0)}
        row |= {k: getattr(self, k) for k in _SCALAR_FIELDS}
        row |= {col: getattr(self, field) for col, field in QUEST_COLUMNS.items()}
        return row

    @classmethod
    def from_csv(cls, path: str | Path, name: str) -> Patient:
        """The patient ``name`` (column ``Name``) of a CSV file of rows as :meth:`from_row` takes.

        Parameters
        ----------
        path : str or Path
            The file (``#`` lines are comments).
        name : str
            The row's ``Name``.

        Returns
        -------
        Patient
            The patient of that row.

        Raises
        ------
        InputError
            An unreadable file, no row of that name, or a bad row (field ``patient``).
        """
        rows = [r for r in read_csv_table(Path(path), field="patient", required=("Name",)).rows
                if r["Name"] == name]  # fmt: skip
        if len(rows) != 1:
            raise InputError("patient", f"{path}: {len(rows)} rows named {name!r}, need one")
        return cls.from_row(rows[0])

    def replace(self, **changes: Any) -> Patient:
        """A copy with some parameters changed (``dataclasses.replace``), e.g.
        ``Patient.named("adult#001").replace(Vmx=0.8 * p.Vmx)``. The basal state ``x0`` is not
        recomputed: change it too if a change moves the steady state (``Vmx`` does not: it acts
        through ``X``, which is 0 at basal). The name stays unless changed, so a modified
        patient keeps its base patient's identified controller model.

        Parameters
        ----------
        **changes
            Fields and their new values.

        Returns
        -------
        Patient
            The new patient; this one is unchanged.

        Raises
        ------
        InputError
            A name that is not a field (field ``patient``).
        """
        for key in changes:
            if key not in _FIELDS:
                raise InputError("patient", f"{key!r} is not a patient parameter")
        return dataclasses.replace(self, **changes)


#: The class's earlier name, kept for existing code.
PatientParams = Patient

_FIELDS = frozenset(f.name for f in dataclasses.fields(Patient))
_NOT_IN_PARAMS_CSV = ("name", "x0", "CR", "CF", "age", "TDI")
_SCALAR_FIELDS = [f.name for f in dataclasses.fields(Patient) if f.name not in _NOT_IN_PARAMS_CSV]


def _number(label: str, column: str, value: Any) -> float:
    try:
        out = float(value)
    except (TypeError, ValueError):
        raise InputError("patient", f"{label}: {column} = {value!r} is not a number") from None
    if not math.isfinite(out):
        raise InputError("patient", f"{label}: {column} = {value!r} is not finite")
    return out


def _read_csv(filename: str) -> list[dict[str, str]]:
    return list(read_csv_table(data_file(filename), required=("Name",)).rows)


@functools.cache
def _table() -> dict[str, Patient]:
    quest = {row["Name"]: row for row in _read_csv("Quest.csv")}
    out: dict[str, Patient] = {}
    for row in _read_csv("vpatient_params.csv"):
        out[row["Name"]] = Patient.from_row({**row, **quest[row["Name"]]})
    return out


def patient_names() -> list[str]:
    """All 30 patient names, in table order (adolescents, adults, children)."""
    return list(_table())


def load_patient(name: str) -> Patient:
    """Return the parameters of patient ``name`` (e.g. ``"adult#001"``).

    Parameters
    ----------
    name : str
        ``adolescent#001`` to ``adolescent#010``, ``adult#001`` to ``adult#010`` or ``child#001``
        to ``child#010`` (see :func:`patient_names`).

    Returns
    -------
    Patient
        The patient's Dalla Man model parameters, basal state and therapy settings.

    Raises
    ------
    InputError
        If the name is unknown; the message lists the valid names.
    """
    table = _table()
    if name not in table:
        cohorts: dict[str, list[str]] = {}
        for known in table:
            cohort, _, number = known.partition("#")
            cohorts.setdefault(cohort, []).append(number)
        ranges = ", ".join(f"{c}#{min(n)}-{c}#{max(n)}" for c, n in cohorts.items())
        raise InputError("patient", f"unknown patient {name!r}; valid names are {ranges}")
    return table[name]


def resolve_patient(patient: str | Patient) -> Patient:
    """The patient a run is given: a :class:`Patient` as it is, a name from the table. Called
    once per run, where a run starts (the run's configuration may hold either); what the run
    builds is then given the object."""
    if isinstance(patient, Patient):
        return patient
    if not isinstance(patient, str):
        raise InputError("patient", f"{patient!r}: a name of the table or a Patient")
    return load_patient(patient)


def table_name(patient: Patient) -> str | None:
    """The patient's name if it is the table's patient of that name unchanged, else None (a
    result's key then records the name only, as it always has; see
    :func:`study.sim.results.config_dict`)."""
    found = _table().get(patient.name)
    return patient.name if found == patient else None


@functools.cache
def mean_adult_weight_kg() -> float:
    """The mean body weight of the table's ten adults (kg; 86.1), the reference of the
    ``weight`` meal-size rule (:func:`study.sim.loop.meal_size_factor`)."""
    adults = [p.BW for n, p in _table().items() if n.startswith("adult#")]
    return sum(adults) / len(adults)
