"""The plant against simglucose 0.2.11's own T1DPatient (traces from tests/data/make_reference_traces.py).

Tolerance: the issue allows 0.5 mg/dl; we hold 0.05 mg/dl at every minute. Both sides solve the same
equations, simglucose with adaptive DOPRI5 (rtol 1e-6) and ours with RK4 at h = 1 min, whose
measured worst difference is 0.006 mg/dl; 0.05 leaves room for float-order effects across
platforms while still catching any change of an equation term (a 1 % change of kp3 or Vmx moves BG
by more than 0.5 mg/dl within a day).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from study.patient.patients import load_patient
from study.patient.plant import Plant
from study.sim.scenario import Meal, intake_per_minute

# compared with another implementation or a high-accuracy solve: rerun under other machines'
# floating point by tests/variants.py
pytestmark = pytest.mark.portable

REF = pd.read_csv(Path(__file__).parent / "data" / "simglucose_reference.csv")


def _replay(name: str) -> tuple[np.ndarray, np.ndarray, pd.DataFrame]:
    g = REF[REF.patient == name].reset_index(drop=True)
    minutes = len(g) - 1
    meals = [Meal(int(m), float(c)) for m, c in zip(g.minute, g.cho_g, strict=True) if c > 0]
    cho = intake_per_minute(meals, minutes)
    plant = Plant(load_patient(name))
    bg, gs = [plant.bg], [plant.sensor_glucose]
    for t in range(minutes):
        plant.step(cho[t], float(g.insulin_u_per_min[t]))
        bg.append(plant.bg)
        gs.append(plant.sensor_glucose)
    return np.array(bg), np.array(gs), g


@pytest.mark.parametrize("name", sorted(REF.patient.unique()))
def test_bg_matches_simglucose(name: str) -> None:
    bg, gs, g = _replay(name)
    assert np.max(np.abs(bg - g.bg.to_numpy())) <= 0.05
    assert np.max(np.abs(gs - g.sensor_glucose.to_numpy())) <= 0.05


def test_reference_covers_three_groups_and_meals() -> None:
    groups = {n.split("#")[0] for n in REF.patient.unique()}
    assert groups == {"adolescent", "adult", "child"}
    # the traces must actually exercise the meal and insulin routes
    for _, g in REF.groupby("patient"):
        assert (g.cho_g > 0).sum() == 3
        assert g.bg.max() - g.bg.min() > 40.0
