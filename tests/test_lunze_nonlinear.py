"""The nonlinear Lunze variant: linearisation at basal, the clamp, and the fit's simulation."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from study.control.lunze import NX, ROW_KIS, discretise_matrices
from study.control.lunze_nonlinear import (
    INSULIN_STATE,
    discretise_nonlinear,
    nonlinear_rate,
    step,
    uptake_term,
)
from study.identification.fit import N_PARAMS, TickInputs, build, printed_model, simulate
from study.identification.fit_nonlinear import NonlinearFitConfig, simulate_nonlinear

GB = 140.0
VG, BW = 1.9152, 102.32


def _model() -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(0)
    m = build(0.3 * rng.standard_normal(N_PARAMS), VG, BW, -7.0)
    return m.a, m.b


@pytest.mark.parametrize("state", [ROW_KIS, 0])
@pytest.mark.parametrize("substeps", [1, 3])
def test_jacobian_at_basal_is_linear_step(state: int, substeps: int) -> None:
    """Central differences of the nonlinear tick at x = 0 equal ``A_d`` and ``B_d``.

    The extra term is quadratic, so the central difference has no truncation error from it beyond
    ``O(eps^2)``: with ``eps = 1e-4`` mg/dl its contribution is ~``|A45| x5 x_g / G ~ 1e-8`` per
    unit, and the tolerance 1e-7 covers that plus rounding (``1e-16 / 1e-4``)."""
    a, b = _model()
    nl = discretise_nonlinear(a, b, gamma=1.5, gb=GB, rho=0.7, state=state, substeps=substeps)
    lin = discretise_matrices(a, b, 5.0, 1.0, VG, BW)
    eps = 1e-4
    pts = np.vstack([np.eye(NX) * eps, -np.eye(NX) * eps])
    out = step(nl, pts, 0.0)
    jac = (out[:NX] - out[NX:]).T / (2 * eps)
    np.testing.assert_allclose(jac, lin.a, atol=1e-7)
    du = (step(nl, np.zeros((1, NX)), eps) - step(nl, np.zeros((1, NX)), -eps))[0] / (2 * eps)
    np.testing.assert_allclose(du, lin.b, atol=1e-7)
    # the ZOH sub-steps compose to the tick's exact ZOH
    np.testing.assert_allclose(np.linalg.matrix_power(nl.a_h, substeps), lin.a, atol=1e-12)


def test_term_zero_at_basal_and_on_axes() -> None:
    """No extra rate at basal, nor with only insulin or only glucose away from basal."""
    x = np.zeros((3, NX))
    x[1, INSULIN_STATE] = 5.0
    x[2, ROW_KIS] = -80.0
    for rho in (0.0, 0.8):
        assert np.all(uptake_term(x, -0.025, 1.0 / GB, rho) == 0.0)
    assert np.all(nonlinear_rate(x, -0.025, 1.0 / GB)[:, np.arange(NX) != ROW_KIS] == 0.0)


@settings(max_examples=200, deadline=None)
@given(
    x5=st.floats(-1e4, 1e4),
    xg=st.floats(-1e4, 1e4),
    gamma=st.floats(0.0, 20.0),
    rho=st.floats(0.0, 20.0),
    state=st.sampled_from([ROW_KIS, 0]),
)
def test_total_uptake_factor_clamped(x5: float, xg: float, gamma: float, rho: float, state: int) -> None:
    """The total uptake ``A45 x5 f`` has ``0 <= f <= 1 + 1/rho`` for any state: insulin never raises
    glucose through it, and with ``rho > 0`` it saturates."""
    assume(abs(x5) > 1e-6)
    a45 = -0.03
    x = np.zeros((1, NX))
    x[0, INSULIN_STATE] = x5
    x[0, state] = xg
    total = a45 * x5 + uptake_term(x, a45, gamma / GB, rho, state)[0]
    f = total / (a45 * x5)
    assert f >= -1e-12
    if rho > 0.0:
        assert f <= 1.0 + 1.0 / rho + 1e-9


def test_glucose_floor() -> None:
    """With saturation on, ``x1`` and the scaling state never go below ``-Gb``."""
    a, b = _model()
    nl = discretise_nonlinear(a, b, gamma=1.0, gb=GB)
    x = np.zeros((1, NX))
    for _ in range(200):
        x = step(nl, x, 200.0)
        assert x[0, 0] >= -GB and x[0, ROW_KIS] >= -GB


def _inputs(n: int = 600) -> TickInputs:
    rng = np.random.default_rng(3)
    meal = np.where(rng.uniform(size=n) < 0.02, rng.uniform(30, 90, n), 0.0)
    bolus = np.where(rng.uniform(size=n) < 0.02, rng.uniform(1, 6, n), 0.0)
    return TickInputs(rng.uniform(-15.0, 30.0, n), meal, bolus, np.zeros(n), GB)


def test_off_equals_linear_simulation() -> None:
    """``gamma = 0`` without the floor is the linear model: the stepped simulation equals
    ``fit.simulate`` (FFT superposition) to rounding."""
    inp = _inputs()
    for model in (printed_model(VG, BW), build(np.full(N_PARAMS, 0.1), VG, BW, -7.0)):
        cfg = NonlinearFitConfig(saturate=False)
        y_nl = simulate_nonlinear(model, 0.0, inp, cfg)
        np.testing.assert_allclose(y_nl, simulate(model, inp), rtol=0, atol=1e-9 * np.abs(y_nl - GB).max())


def test_batched_step_matches_control_step() -> None:
    """The fit's batched simulation is the controller-layer ``step`` tick by tick."""
    a, b = _model()
    model = build(np.zeros(N_PARAMS), VG, BW, None)
    model = type(model)(a, b, model.meal_scale)
    inp = _inputs(200)
    cfg = NonlinearFitConfig(state=0, substeps=2)
    y = simulate_nonlinear(model, 1.3, inp, cfg, rho=0.5)
    nl = discretise_nonlinear(a, b, gamma=1.3, gb=GB, rho=0.5, state=0, substeps=2)
    x = np.zeros((1, NX))
    ref = np.empty(len(inp.u))
    for k in range(len(inp.u)):
        ref[k] = x[0, 0] + GB
        x[0, 11] += model.meal_scale * inp.meal_g[k]
        x[0] += b * 1000.0 * inp.bolus_u[k]
        x = step(nl, x, inp.u[k])
    np.testing.assert_allclose(y, ref, atol=1e-9)


def _record_with_variant(tmp_path, gamma: float, saturate: bool) -> str:
    """adult#001's stored record with a nonlinear block (its own linear part as the Jacobian)."""
    import json

    from study.control.models import model_path

    record = json.loads(model_path("adult#001").read_text())
    record["nonlinear"] = {
        "a": record["a"], "b": record["b"], "meal_scale": record["meal_scale"], "gamma": gamma, "rho": 0.0,
        "fit": {"config": {"state": 0, "substeps": 1, "saturate": saturate}},
    }  # fmt: skip
    (tmp_path / "adult#001.json").write_text(json.dumps(record))
    return str(tmp_path)


def test_nonlinear_filter_model_loads_with_the_linear_cftoc_model(tmp_path) -> None:
    """``identified-nonlinear``: ``A_d, B_d`` are the variant's linear part (the CFTOC's model),
    the filter's step is the variant's; with gamma = 0 and no floor the filter equals the linear one."""
    from study.control.estimator import DisturbanceEstimator
    from study.control.models import controller_model

    d = _record_with_variant(tmp_path, 0.0, False)
    lin = controller_model("identified", "adult#001", VG, BW, models_dir=d)
    nl = controller_model("identified-nonlinear", "adult#001", VG, BW, models_dir=d)
    assert nl.nonlinear is not None and lin.nonlinear is None
    np.testing.assert_allclose(nl.a, lin.a, rtol=0, atol=0)
    filters = [DisturbanceEstimator(m, GB) for m in (lin, nl)]
    for f in filters:
        f.add_impulse(lin.bolus_impulse * 2.0)
        for _ in range(30):
            f.predict(30.0)
            f.update(150.0)
    np.testing.assert_allclose(filters[1].state.x, filters[0].state.x, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(filters[1].state.P, filters[0].state.P, rtol=1e-9, atol=1e-12)


def test_nonlinear_filter_predicts_with_the_variants_step(tmp_path) -> None:
    """With a near-zero covariance the UKF's predicted mean is the variant's step of the mean plus the
    disturbance through ``B^kIS_d`` (sigma points collapse onto the mean: error ~ P, here 1e-14)."""
    from study.control.estimator import DisturbanceEstimator, FilterConfig
    from study.control.models import controller_model

    d = _record_with_variant(tmp_path, 2.0, True)
    m = controller_model("identified-nonlinear", "adult#001", VG, BW, models_dir=d)
    tiny = FilterConfig(
        q_state=1e-14, q_disturbance=1e-14, p0_glucose=1e-7, p0_state=1e-7, p0_disturbance=1e-7
    )
    f = DisturbanceEstimator(m, GB, tiny)
    x0 = np.zeros(NX)
    x0[0], x0[3], x0[INSULIN_STATE] = -60.0, -50.0, 3.0
    f.add_impulse(x0)
    f.state = dataclasses.replace(f.state, x=np.r_[f.state.x[:NX], 0.3])  # a disturbance of 0.3 mg/dl/min
    f.predict(12.0)
    assert m.nonlinear is not None
    expected = step(m.nonlinear, x0[None, :], 12.0)[0] + 0.3 * m.bk
    np.testing.assert_allclose(f.x, expected, rtol=0, atol=1e-6)
    linear = m.a @ x0 + m.b * 12.0
    assert np.max(np.abs(expected - linear)) > 1e-3  # the term acts away from basal


def test_missing_nonlinear_variant_is_refused(tmp_path) -> None:
    import json

    from study.common.errors import InputError
    from study.control.models import controller_model, model_path

    record = json.loads(model_path("adult#001").read_text())
    record.pop("nonlinear", None)
    (tmp_path / "adult#001.json").write_text(json.dumps(record))
    with pytest.raises(InputError, match="no nonlinear variant"):
        controller_model("identified-nonlinear", "adult#001", VG, BW, models_dir=str(tmp_path))
    record["nonlinear"] = {"a": record["a"]}  # no gamma, no fit settings
    (tmp_path / "adult#001.json").write_text(json.dumps(record))
    with pytest.raises(InputError, match="malformed"):
        controller_model("identified-nonlinear", "adult#001", VG, BW, models_dir=str(tmp_path))
