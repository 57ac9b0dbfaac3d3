from __future__ import annotations

import dataclasses

import pytest

from study.common.errors import InputError
from study.patient.patients import N_STATES, load_patient, patient_names


def test_thirty_patients_in_three_groups() -> None:
    names = patient_names()
    assert len(names) == 30
    for group in ("adolescent", "adult", "child"):
        assert [n for n in names if n.startswith(group)] == [f"{group}#{i:03d}" for i in range(1, 11)]


def test_adult001_values_from_the_table() -> None:
    p = load_patient("adult#001")
    assert p.BW == pytest.approx(102.32)
    assert p.Gb == pytest.approx(138.56)
    assert p.CR == pytest.approx(10.0)  # Quest.csv
    assert len(p.x0) == N_STATES
    assert p.x0[3] / p.Vg == pytest.approx(p.Gb, rel=1e-6)
    assert p.basal_u_per_min == pytest.approx(1.2386244136 * 102.32 / 6000)
    assert p.group == "adult"


def test_params_are_frozen() -> None:
    p = load_patient("child#003")
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.BW = 1.0  # type: ignore[misc]


def test_unknown_name_lists_valid_names() -> None:
    with pytest.raises(InputError) as err:
        load_patient("adult#011")
    msg = str(err.value)
    assert msg.startswith("patient:")
    assert "adult#010" in msg and "child#001" in msg
