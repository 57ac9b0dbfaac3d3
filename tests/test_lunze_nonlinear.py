"""The nonlinear Lunze variant: linearisation at basal, the clamp, and the fit's simulation."""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from study.control.lunze import NX, ROW_KIS, discretise_matrices
from study.control.lunze_nonlinear import (
    BASAL_TURNOVER,
    INSULIN_STATE,
    LINEAR_GUT,
    PRODUCTION_SHARE,
    GutEmptying,
    NonlinearLunze,
    discretise_nonlinear,
    gut_term,
    nonlinear_rate,
    production_floor,
    step,
    uptake_term,
)
from study.identification.fit import N_PARAMS, TickInputs, build, printed_model, simulate
from study.identification.fit_nonlinear import NonlinearFitConfig, simulate_nonlinear, with_gut_rates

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
    lin = discretise_matrices(a, b, 5.0, 1.0, vg_dl_per_kg=VG, bw_kg=BW)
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
    total = a45 * x5 + uptake_term(x, a45, gamma / GB, rho, state=state)[0]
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


def _stepped_bg(nl: NonlinearLunze, b: np.ndarray, meal_scale: float, inp: TickInputs) -> np.ndarray:
    """BG (mg/dl) at each tick of the controller-layer ``step`` from basal, meals and boluses as
    impulses before each step (the reference the fit's batched simulation must equal)."""
    x = np.zeros((1, NX))
    ref = np.empty(len(inp.u))
    for k in range(len(inp.u)):
        ref[k] = x[0, 0] + GB
        x[0, 11] += meal_scale * inp.meal_g[k]
        x[0] += b * 1000.0 * inp.bolus_u[k]
        x = step(nl, x, inp.u[k])
    return ref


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
    ref = _stepped_bg(nl, b, model.meal_scale, inp)
    np.testing.assert_allclose(y, ref, atol=1e-9)


def _record_with_variant(tmp_path, gamma: float, saturate: bool, production: bool | None = None) -> str:
    """adult#001's stored record with a nonlinear block (its own linear part as the Jacobian);
    ``production`` None: a record without the production floor's settings (written before it)."""
    import json

    from study.control.models import model_path

    record = json.loads(model_path("adult#001").read_text())
    config: dict = {"state": 0, "substeps": 1, "saturate": saturate}
    if production is not None:
        config |= {"production": production, "production_share": PRODUCTION_SHARE}
    record["nonlinear"] = {
        "a": record["a"], "b": record["b"], "meal_scale": record["meal_scale"], "gamma": gamma, "rho": 0.0,
        "fit": {"config": config},
    }  # fmt: skip
    if saturate and production:
        floor = production_floor(np.array(record["a"]), float(record["gb_mg_dl"]))
        record["nonlinear"]["production_floor_mg_dl_min"] = floor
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


# --- the gastric emptying term ------------------------------------------------------------------

GUTS = [
    GutEmptying("saturating", q_ref=800.0),
    GutEmptying("tanh", q_ref=2000.0, r=0.05, b=0.75, d=0.2),
    GutEmptying("clock", q_ref=60.0, r=0.2, b=0.3, d=0.02),
]


def _swapped_model() -> tuple[np.ndarray, np.ndarray]:
    """A model with the gut time constants of the "clock" form (x11 40 min, x12 30 min)."""
    s = with_gut_rates(0.3 * np.random.default_rng(0).standard_normal(N_PARAMS), 40.0, 30.0)
    m = build(s, VG, BW, -7.0)
    assert m.a[10, 10] == pytest.approx(-1.0 / 40.0) and m.a[11, 11] == pytest.approx(-1.0 / 30.0)
    return m.a, m.b


@pytest.mark.parametrize("gut", GUTS, ids=[g.form for g in GUTS])
@pytest.mark.parametrize("substeps", [1, 3])
def test_gut_term_jacobian_at_basal_is_linear_step(gut: GutEmptying, substeps: int) -> None:
    """With the gut term on, central differences of the tick at x = 0 (including the gut and the
    glucose directions, and mixed ones) still equal ``A_d``: the term is ``O(x^2)`` at the empty gut
    (for "clock" below ``|x| << Q``, here ``eps / Q ~ 2e-6``)."""
    a, b = _swapped_model() if gut.form == "clock" else _model()
    nl = discretise_nonlinear(a, b, gamma=1.5, gb=GB, state=0, substeps=substeps, gut=gut)
    lin = discretise_matrices(a, b, 5.0, 1.0, vg_dl_per_kg=VG, bw_kg=BW)
    eps = 1e-4
    dirs = np.vstack([np.eye(NX), (np.eye(NX)[10] + np.eye(NX)[11]) / np.sqrt(2.0)])
    out = step(nl, np.vstack([dirs * eps, -dirs * eps]), 0.0)
    jac = (out[: len(dirs)] - out[len(dirs) :]) / (2 * eps)
    np.testing.assert_allclose(jac, dirs @ lin.a.T, atol=1e-7)


def test_gut_term_zero_at_basal_and_empties_at_a_rate_of_its_own_sign() -> None:
    """No gut term at the empty gut; the total emptying flux stays >= 0 for any content (the term
    never reverses the flow); the saturating and clock forms only slow the linear emptying."""
    rng = np.random.default_rng(5)
    x = np.zeros((400, NX))
    x[:, 10], x[:, 11] = rng.uniform(-50, 3000, 400), rng.uniform(-50, 5000, 400)
    k = 0.01
    for gut in GUTS:
        shape = {"r": gut.r, "b": gut.b, "d": gut.d}
        assert np.all(gut_term(np.zeros((1, NX)), k, 1.0 / gut.q_ref, gut.form, **shape) == 0.0)
        term = gut_term(x, k, 1.0 / gut.q_ref, gut.form, **shape)
        if gut.form != "tanh":  # tanh's profile peaks at 1 > h(0) ~ 0.99 on a full stomach
            assert np.all(term <= 1e-12)
        base = np.maximum(x[:, 10 if gut.form == "clock" else 11], 0.0) * (1.0 if gut.form == "clock" else k)
        assert np.all(base + term >= -1e-9)


@pytest.mark.parametrize(
    "off",
    [
        GutEmptying("saturating"),
        GutEmptying("tanh", q_ref=2000.0, r=1.0),
        GutEmptying("clock", q_ref=60.0, r=1.0),
    ],
    ids=["saturating-q-inf", "tanh-r-1", "clock-r-1"],
)
def test_gut_term_off_is_the_previous_variant(off: GutEmptying) -> None:
    """At their 'off' values (``Q = inf``; ``r = 1``) the gut forms step exactly as the variant
    without a gut term, meals and all."""
    a, b = _model()
    inp = _inputs(300)
    ref = discretise_nonlinear(a, b, gamma=1.3, gb=GB, state=0)
    new = discretise_nonlinear(a, b, gamma=1.3, gb=GB, state=0, gut=off)
    xs = [np.zeros((1, NX)), np.zeros((1, NX))]
    for k in range(len(inp.u)):
        for i, m in enumerate((ref, new)):
            xs[i][0, 11] += 40.0 * inp.meal_g[k]
            xs[i][0] += b * 1000.0 * inp.bolus_u[k]
            xs[i] = step(m, xs[i], inp.u[k])
        np.testing.assert_allclose(xs[1], xs[0], rtol=0, atol=1e-12 * (1.0 + np.abs(xs[0]).max()))


@pytest.mark.parametrize("gut", GUTS, ids=[g.form for g in GUTS])
def test_batched_step_with_gut_matches_control_step(gut: GutEmptying) -> None:
    """The fit's batched simulation with the gut term is the controller-layer ``step``."""
    a, b = _swapped_model() if gut.form == "clock" else _model()
    model = build(np.zeros(N_PARAMS), VG, BW, None)
    model = type(model)(a, b, model.meal_scale)
    inp = _inputs(300)
    cfg = NonlinearFitConfig(state=0, gut=gut.form)
    y = simulate_nonlinear(model, 1.3, inp, cfg, rho=0.0, gut=gut)
    nl = discretise_nonlinear(a, b, gamma=1.3, gb=GB, state=0, gut=gut)
    ref = _stepped_bg(nl, b, model.meal_scale, inp)
    np.testing.assert_allclose(y, ref, atol=1e-9)
    assert np.max(np.abs(y - simulate_nonlinear(model, 1.3, inp, cfg))) > 0.1  # the term acts


def test_record_without_gut_block_reads_as_the_previous_form(tmp_path) -> None:
    """A stored variant without a ``gut`` block (written before the gut term) loads with the linear
    emptying; a malformed gut block is refused."""
    import json

    from study.common.errors import InputError
    from study.control.models import controller_model

    d = _record_with_variant(tmp_path, 1.0, True)
    m = controller_model("identified-nonlinear", "adult#001", VG, BW, models_dir=d)
    assert m.nonlinear is not None and m.nonlinear.gut == LINEAR_GUT
    path = tmp_path / "adult#001.json"
    record = json.loads(path.read_text())
    record["nonlinear"]["gut"] = {"form": "clock", "q_ref": 50.0, "r": 0.2, "b": 0.3, "d": 0.02}
    path.write_text(json.dumps(record))
    m = controller_model("identified-nonlinear", "adult#001", VG, BW, models_dir=d)
    assert m.nonlinear is not None and m.nonlinear.gut.form == "clock"
    record["nonlinear"]["gut"] = {"form": "clock", "q_ref": 50.0, "r": 0.2, "b": 0.01, "d": 0.02}  # d > b
    path.write_text(json.dumps(record))
    with pytest.raises(InputError, match="malformed"):
        controller_model("identified-nonlinear", "adult#001", VG, BW, models_dir=d)


# --- the production floor -----------------------------------------------------------------------


def _stable_model() -> tuple[np.ndarray, np.ndarray]:
    """The printed model (stable; ``_model`` is not, and has no floor: ``production_floor`` is
    ``-inf`` where the steady-state gains are not positive)."""
    m = printed_model(VG, BW)
    return m.a, m.b


@pytest.mark.parametrize("substeps", [1, 3])
def test_jacobian_at_basal_with_the_production_floor_is_linear_step(substeps: int) -> None:
    """The floor (``lo < 0``) is inactive near basal: central differences of the tick still give
    ``A_d`` and ``B_d`` with the floor on."""
    a, b = _stable_model()
    nl = discretise_nonlinear(a, b, gamma=1.5, gb=GB, state=0, substeps=substeps)
    assert np.isfinite(nl.lo) and nl.lo < 0.0
    lin = discretise_matrices(a, b, 5.0, 1.0, vg_dl_per_kg=VG, bw_kg=BW)
    eps = 1e-4
    out = step(nl, np.vstack([np.eye(NX) * eps, -np.eye(NX) * eps]), 0.0)
    np.testing.assert_allclose((out[:NX] - out[NX:]).T / (2 * eps), lin.a, atol=1e-7)
    du = (step(nl, np.zeros((1, NX)), eps) - step(nl, np.zeros((1, NX)), -eps))[0] / (2 * eps)
    np.testing.assert_allclose(du, lin.b, atol=1e-7)


def test_production_floor_is_negative_and_off_where_undefined() -> None:
    """The floor sits below basal (inactive there) for a stable model, is ``-inf`` for a singular
    one, and scales with ``Gb`` and the basal turnover."""
    a, _ = _stable_model()
    lo = production_floor(a, GB)
    assert np.isfinite(lo) and lo < 0.0
    assert production_floor(a, 2.0 * GB) == pytest.approx(2.0 * lo)
    assert production_floor(a, GB, turnover=0.5 * BASAL_TURNOVER) == pytest.approx(0.5 * lo)
    assert production_floor(np.zeros((NX, NX)), GB) == -np.inf
    assert production_floor(_model()[0], GB) == -np.inf  # unstable: gains of the wrong sign
    # its definition: a constant rate lo into row 4 moves steady-state glucose as much as the basal
    # production's rate, -turnover Gb, into row 1 (mg/dl/min in blood glucose)
    e1, e4 = np.eye(NX)[0], np.eye(NX)[ROW_KIS]
    x_lo, x_prod = np.linalg.solve(a, -lo * e4), np.linalg.solve(a, BASAL_TURNOVER * GB * e1)
    assert x_lo[0] == pytest.approx(x_prod[0], rel=1e-12)
    with pytest.raises(ValueError, match="turnover"):
        production_floor(a, GB, turnover=0.0)


@settings(max_examples=200, deadline=None)
@given(
    x5=st.floats(-1e4, 1e4),
    xg=st.floats(-300.0, 1e3),
    gamma=st.floats(0.0, 5.0),
    lo=st.floats(-5.0, -1e-3),
    share=st.floats(0.05, 1.0),
)
def test_production_part_of_the_insulin_rate_is_floored(
    x5: float, xg: float, gamma: float, lo: float, share: float
) -> None:
    """The row-4 insulin rate is ``f ((1 - s) v + max(s v, lo))``: bit for bit the floorless rate
    while ``s v >= lo``; once floored it lowers glucose less than the floorless rate, but never
    raises it (the rate stays <= 0)."""
    a45 = -0.03
    x = np.zeros((1, NX))
    x[0, INSULIN_STATE], x[0, 0] = x5, xg
    v = a45 * x5
    f = max(1.0 + gamma * xg / GB, 0.0)
    total = v + uptake_term(x, a45, gamma / GB, rho=0.0, state=0, lo=lo, share=share)[0]
    expected = f * ((1.0 - share) * v + max(share * v, lo))
    assert total == pytest.approx(expected, rel=1e-9, abs=1e-9)
    floorless = v + uptake_term(x, a45, gamma / GB, 0.0, state=0)[0]
    if share * v >= lo:
        assert total == floorless  # bit for bit
    else:
        assert floorless - 1e-9 <= total <= 1e-9


def test_production_floor_raises_glucose_after_a_large_bolus_only() -> None:
    """With the floor on (the default of ``saturate``), a small bolus steps exactly as without it and a
    large one lowers glucose less; ``saturate=False`` switches both bounds off. (The printed model
    with its row-4 insulin entry 20 times stronger, so that a 2 U bolus reaches the floor.)"""
    a, b = _stable_model()
    a[ROW_KIS, INSULIN_STATE] *= 20.0
    on = discretise_nonlinear(a, b, gamma=1.0, gb=GB, state=0)
    off = discretise_nonlinear(a, b, gamma=1.0, gb=GB, state=0, production=False)
    assert on.lo == production_floor(a, GB) and off.lo == -np.inf
    assert discretise_nonlinear(a, b, gamma=1.0, gb=GB, state=0, saturate=False).lo == -np.inf
    paths = {}
    for units in (0.05, 2.0):
        xs = [b[None, :] * 1000.0 * units, b[None, :] * 1000.0 * units]
        path: list[list[float]] = [[], []]
        for _ in range(150):
            xs = [step(m, x, 0.0) for m, x in zip((on, off), xs, strict=True)]
            for trace, x in zip(path, xs, strict=True):
                trace.append(float(x[0, 0]))
        paths[units] = [np.array(t) for t in path]
    np.testing.assert_array_equal(paths[0.05][0], paths[0.05][1])  # the whole trajectory, bit for bit
    assert paths[2.0][0].min() > paths[2.0][1].min() + 1.0


def test_batched_step_with_the_production_floor_matches_control_step() -> None:
    """The fit's batched simulation with the floor active is the controller-layer ``step``, and the
    floor acts on these inputs."""
    a, b = _stable_model()
    model = build(np.zeros(N_PARAMS), VG, BW, None)
    model = type(model)(a, b, model.meal_scale)
    inp = _inputs(300)
    inp = TickInputs(inp.u, inp.meal_g, inp.bolus_u * 4.0, inp.bg, inp.gb)
    cfg = NonlinearFitConfig(state=0)
    y = simulate_nonlinear(model, 1.3, inp, cfg)
    ref = _stepped_bg(discretise_nonlinear(a, b, gamma=1.3, gb=GB, state=0), b, model.meal_scale, inp)
    np.testing.assert_allclose(y, ref, atol=1e-9)
    assert (
        np.max(np.abs(y - simulate_nonlinear(model, 1.3, inp, dataclasses.replace(cfg, production=False))))
        > 0.1
    )


def test_loaded_variant_has_the_production_floor_of_its_saturation(tmp_path) -> None:
    """The loader builds the floor from the stored ``A`` and ``Gb`` where the record's fit had it (with
    the saturation on), none for a record written before it; every stored variant has it."""
    import json

    from study.control.models import controller_model
    from study.patient.patients import patient_names

    for saturate, production in itertools.product((True, False), (True, False, None)):
        d = _record_with_variant(tmp_path, 1.0, saturate, production)
        m = controller_model("identified-nonlinear", "adult#001", VG, BW, models_dir=d)
        assert m.nonlinear is not None
        rec = json.loads((tmp_path / "adult#001.json").read_text())
        on = saturate and production is True
        expected = production_floor(np.array(rec["a"]), float(rec["gb_mg_dl"])) if on else -np.inf
        assert m.nonlinear.lo == expected and m.nonlinear.share == PRODUCTION_SHARE
    from study.control.models import model_path

    for name in patient_names():
        cfg = json.loads(model_path(name).read_text())["nonlinear"]["fit"]["config"]
        assert cfg["production"] and cfg["production_share"] == PRODUCTION_SHARE
