"""The controller model: the printed matrices, the discretisation, the meal scaling, eq. 7."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.signal import cont2discrete

from study.control.lunze import (
    GUT_IN,
    GUT_OUT,
    NX,
    ROW_KIS,
    continuous_model,
    discretise,
    steady_state_input_gain,
)
from study.patient.gain import insulin_gain
from study.patient.patients import load_patient


def test_matrices_as_printed() -> None:
    a, b, bk, c = continuous_model(1.0)
    assert a.shape == (NX, NX)
    assert a[0, 0] == -0.70 and a[1, 5] == 5.11 and a[1, 6] == -5.63 and a[11, 11] == -0.0077
    assert a[3, 4] == -0.025
    assert continuous_model(1.4)[0][3, 4] == pytest.approx(-0.025 * 1.4)
    assert b[8] == 0.0216 and b[9] == 0.0014 and np.count_nonzero(b) == 2
    assert bk[ROW_KIS] == 1.0 and np.count_nonzero(bk) == 1
    assert c[0] == 1.0 and np.count_nonzero(c) == 1
    assert np.all(np.linalg.eigvals(a).real < 0)


@pytest.mark.slow
def test_dc_gain_matches_the_paper_and_adult001() -> None:
    """The printed model's steady-state gain is the paper's -7.40 mg/dl per mU/min, and adult#001's,
    measured on the plant by a step test, is within 3 % of it (the closest of the 30 patients: why
    adult#001 stands in for the paper's patient 1)."""
    model_gain = discretise().dc_gain
    assert model_gain == pytest.approx(-7.402, abs=5e-4)
    assert insulin_gain(load_patient("adult#001")) == pytest.approx(model_gain, rel=0.03)
    names = [f"{g}#{i:03d}" for g in ("adolescent", "adult", "child") for i in range(1, 11)]
    assert min(names, key=lambda n: abs(insulin_gain(load_patient(n)) - model_gain)) == "adult#001"


def test_zoh_equals_scipy_cont2discrete() -> None:
    """Independent implementation: scipy.signal's ZOH (rtol 1e-10: both use expm, differ in rounding)."""
    a, b, bk, c = continuous_model()
    model = discretise(5.0)
    ad, bd, *_ = cont2discrete((a, np.c_[b, bk], c[None, :], np.zeros((1, 2))), 5.0, method="zoh")
    np.testing.assert_allclose(model.a, ad, rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(model.b, bd[:, 0], rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(model.bk, bd[:, 1], rtol=1e-10, atol=1e-14)


@pytest.mark.parametrize("name", ["adult#001", "child#004"])
def test_meal_puts_90_percent_into_glucose_space(name: str) -> None:
    p = load_patient(name)
    model = discretise(5.0, p.Vg, p.BW)
    a = continuous_model()[0]
    gut = a[np.ix_([GUT_OUT, GUT_IN], [GUT_OUT, GUT_IN])]
    grams = 60.0
    x0 = np.array([0.0, model.meal_scale * grams])
    appearance_mg_dl = 0.024 * np.linalg.solve(-gut, x0)[0]  # integral of 0.024 x11 dt
    assert appearance_mg_dl * p.Vg * p.BW == pytest.approx(0.9 * grams * 1000.0, rel=1e-12)
    # the same through the discrete Ra tracker: sum of Ra * Ts over a long horizon
    x = x0.copy()
    total = 0.0
    ad = model.a[np.ix_([GUT_OUT, GUT_IN], [GUT_OUT, GUT_IN])]
    for _ in range(2000):
        total += model.ra_mg_per_min_per_x11 * x[0] * 5.0
        x = ad @ x
    assert total == pytest.approx(0.9 * grams * 1000.0, rel=0.03)  # rectangle rule on a 5-min grid


def test_steady_state_of_eq7() -> None:
    model = discretise()
    g, h = steady_state_input_gain(model)
    for w, r in [(1.3, 0.0), (-0.7, -16.5)]:
        u = g * w + h * r
        x = np.linalg.solve(np.eye(NX) - model.a, model.b * u + model.bk * w)
        assert model.c @ x == pytest.approx(r, abs=1e-9)
    assert g > 0  # a glucose-raising disturbance needs more insulin
