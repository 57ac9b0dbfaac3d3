"""Physiological properties of the plant that any correct implementation must have."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from study.patient.patients import load_patient, patient_names
from study.patient.plant import X_INDEX, Plant
from study.sim.scenario import Meal, intake_per_minute


def _run_constant(name: str, insulin_factor: float, k_is: float, minutes: int) -> Plant:
    p = load_patient(name)
    plant = Plant(p)
    u = p.basal_u_per_min * insulin_factor
    for _ in range(minutes):
        plant.step(0.0, u, k_is)
    return plant


@pytest.mark.parametrize("name", patient_names())
def test_basal_steady_state_holds_for_24h(name: str) -> None:
    p = load_patient(name)
    plant = Plant(p)
    worst = 0.0
    for _ in range(1440):
        plant.step(0.0, p.basal_u_per_min)
        worst = max(worst, abs(plant.bg - p.Gb))
    assert worst <= 0.1


@pytest.mark.slow
@settings(max_examples=15, deadline=None)
@given(
    name=st.sampled_from(patient_names()),
    f_lo=st.floats(0.5, 1.5),
    df=st.floats(0.05, 0.8),
)
def test_more_insulin_never_raises_steady_glucose(name: str, f_lo: float, df: float) -> None:
    lo = _run_constant(name, f_lo, 1.0, 3 * 1440).bg
    hi = _run_constant(name, f_lo + df, 1.0, 3 * 1440).bg
    assert hi <= lo + 1e-9


@pytest.mark.slow
@settings(max_examples=15, deadline=None)
@given(name=st.sampled_from(patient_names()), k_lo=st.floats(0.6, 1.4), dk=st.floats(0.05, 0.5))
def test_higher_sensitivity_never_raises_steady_glucose(name: str, k_lo: float, dk: float) -> None:
    lo = _run_constant(name, 1.0, k_lo, 3 * 1440).bg
    hi = _run_constant(name, 1.0, k_lo + dk, 3 * 1440).bg
    assert hi <= lo + 1e-9


@settings(max_examples=20, deadline=None)
@given(
    name=st.sampled_from(patient_names()),
    meals=st.lists(st.tuples(st.integers(0, 1200), st.floats(5.0, 150.0)), max_size=4),
    boluses=st.lists(st.tuples(st.integers(0, 1400), st.floats(0.1, 25.0)), max_size=4),
    insulin_factor=st.floats(0.0, 5.0),
)
def test_states_never_negative(
    name: str, meals: list[tuple[int, float]], boluses: list[tuple[int, float]], insulin_factor: float
) -> None:
    """All states but X (insulin action as a deviation from basal) stay >= 0, even when overdosed."""
    p = load_patient(name)
    plant = Plant(p)
    cho = intake_per_minute([Meal(t, g) for t, g in meals], 1440)
    bolus = np.zeros(1440)
    for t, u in boluses:
        bolus[t] += u
    for t in range(1440):
        plant.step(cho[t], p.basal_u_per_min * insulin_factor + bolus[t])
        x = np.array(plant.x)
        assert np.all(np.isfinite(x))
        assert np.all(np.delete(x, X_INDEX) >= 0.0)
