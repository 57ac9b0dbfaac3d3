"""The 30 open-parameter UVA/Padova virtual patients, loaded by name.

The parameter table ``data/vpatient_params.csv`` and the therapy table ``data/Quest.csv`` are taken
unchanged from the simglucose 0.2.11 wheel (MIT licence, Copyright (c) 2017 Jinyu Xie; see
``data/LICENSE.simglucose``). They are read once with the standard ``csv`` module into frozen
dataclasses, so that the simulator's hot loop reads plain floats, never a pandas lookup.
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass

from study.common.errors import InputError
from study.common.tables import data_file, read_csv_table

#: Number of states of the Dalla Man model as simglucose orders them.
N_STATES = 13


@dataclass(frozen=True)
class PatientParams:
    """Parameters of one virtual patient of the Dalla Man (UVA/Padova) model.

    Units follow simglucose: masses per kg of body weight (mg/kg glucose, pmol/kg insulin),
    rates per minute, ``BW`` in kg, ``Gb`` in mg/dl, ``u2ss`` in pmol/(kg min). ``x0`` is the
    basal steady state (13 values, simglucose order). ``CR`` (g/U) and ``CF`` (mg/dl/U) are the
    therapy parameters from ``Quest.csv``.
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
        """``adolescent``, ``adult`` or ``child``."""
        return self.name.split("#")[0]


_NOT_IN_PARAMS_CSV = ("name", "x0", "CR", "CF", "age", "TDI")
_SCALAR_FIELDS = [f.name for f in dataclasses.fields(PatientParams) if f.name not in _NOT_IN_PARAMS_CSV]


def _read_csv(filename: str) -> list[dict[str, str]]:
    return list(read_csv_table(data_file(filename), required=("Name",)).rows)


@functools.cache
def _table() -> dict[str, PatientParams]:
    quest = {row["Name"]: row for row in _read_csv("Quest.csv")}
    out: dict[str, PatientParams] = {}
    for row in _read_csv("vpatient_params.csv"):
        name = row["Name"]
        x0 = tuple(float(row[k]) for k in row if k.startswith("x0_"))
        if len(x0) != N_STATES:
            raise RuntimeError(f"vpatient_params.csv: {name} has {len(x0)} initial states")
        q = quest[name]
        out[name] = PatientParams(
            name=name,
            x0=x0,
            CR=float(q["CR"]),
            CF=float(q["CF"]),
            age=float(q["Age"]),
            TDI=float(q["TDI"]),
            **{k: float(row[k]) for k in _SCALAR_FIELDS},
        )
    return out


def patient_names() -> list[str]:
    """All 30 patient names, in table order (adolescents, adults, children)."""
    return list(_table())


def load_patient(name: str) -> PatientParams:
    """Return the parameters of patient ``name`` (e.g. ``"adult#001"``).

    Parameters
    ----------
    name : str
        ``adolescent#001`` to ``adolescent#010``, ``adult#001`` to ``adult#010`` or ``child#001``
        to ``child#010`` (see :func:`patient_names`).

    Returns
    -------
    PatientParams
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
