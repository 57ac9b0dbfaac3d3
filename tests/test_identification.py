"""Identification of the controller model: experiments, fit, the stored models and their loader."""

from __future__ import annotations

import json
import math
from typing import TYPE_CHECKING

import numpy as np
import pytest

if TYPE_CHECKING:
    from conftest import BackgroundJob, DriftLog

from study.common.errors import InputError
from study.control.lunze import discretise, discretise_matrices
from study.control.models import controller_model, model_path
from study.identification.cli import main
from study.identification.compare import SAME_FIT_PTS, SAME_RMSE_MG_DL, compare
from study.identification.evaluate import nrmse_fit
from study.identification.experiment import DesignConfig, design, designed_experiment
from study.identification.fit import (
    N_PARAMS,
    FitResult,
    LunzeModel,
    TickInputs,
    build,
    discrete,
    fir_responses,
    impulse_responses,
    impulse_responses_many,
    printed_model,
    simulate,
    simulate_many,
    tick_inputs,
)
from study.identification.identify import choose_start
from study.identification.jacobian import linearise, simulate_linearisation
from study.identification.lsq import BatchedResiduals
from study.patient.gain import insulin_gain
from study.patient.patients import load_patient

PATIENT = "adult#001"
#: the patient object the identification functions take (resolved from the name here, once)
P = load_patient(PATIENT)


@pytest.fixture(scope="module")
def record(identification_job: BackgroundJob) -> dict:
    """adult#001 re-identified with the default (stored) settings by the command `make models` runs,
    in a fresh process with this process's floating-point environment (BLAS threads and kernel,
    numpy's SIMD paths: what ``tests/variants.py`` varies); started in the background at collection
    (``tests/conftest.py``)."""
    status, err = identification_job.wait()
    assert status == 0, err
    data: dict = json.loads(model_path(PATIENT, identification_job.out).read_text())
    return data


def test_design_is_seeded_and_on_the_model_grid() -> None:
    a = design(P, DesignConfig(days=2, seed=5))
    b = design(P, DesignConfig(days=2, seed=5))
    c = design(P, DesignConfig(days=2, seed=6))
    assert a[0] == b[0] and a[1] == b[1] and np.array_equal(a[2], b[2])
    assert a[0] != c[0]
    assert all(m % 5 == 0 for m, _ in a[0] + a[1])
    assert all(30 <= g <= 100 for _, g in a[0])


def test_design_rejects_bad_input() -> None:
    with pytest.raises(InputError, match="days"):
        DesignConfig(days=0)
    with pytest.raises(InputError, match="bolus_prob"):
        DesignConfig(bolus_prob=1.5)


def test_printed_model_reproduces_the_controller_discretisation() -> None:
    """The fit's model of s = 0 without the DC closing is eq. 9, discretised as the controller does."""
    p = load_patient(PATIENT)
    m = build(np.zeros(N_PARAMS), p.Vg, p.BW, None)
    ref = discretise(5.0, p.Vg, p.BW)
    mine = discretise_matrices(m.a, m.b, 5.0, m.meal_scale, vg_dl_per_kg=p.Vg, bw_kg=p.BW)
    np.testing.assert_allclose(mine.a, ref.a, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(mine.b, ref.b, rtol=1e-12, atol=1e-15)
    assert math.isclose(mine.meal_scale, ref.meal_scale, rel_tol=1e-12)
    assert math.isclose(mine.ra_mg_per_min_per_x11, ref.ra_mg_per_min_per_x11, rel_tol=1e-12)


def test_block_simulation_equals_state_stepping() -> None:
    """The blocked simulation of several models at once is each model stepped tick by tick (the
    controller's own discretisation), to rounding; a batch of one is the same as in a batch."""
    p = load_patient(PATIENT)
    inp = tick_inputs(designed_experiment(P, DesignConfig(days=1, seed=3)))
    m = printed_model(p.Vg, p.BW)
    ad = discretise(5.0, p.Vg, p.BW)
    x = np.zeros(12)
    y = []
    for k in range(len(inp.u)):
        y.append(x[0] + inp.gb)
        x = x + ad.meal_scale * inp.meal_g[k] * np.eye(12)[11] + ad.bolus_impulse * inp.bolus_u[k]
        x = ad.a @ x + ad.b * inp.u[k]
    np.testing.assert_allclose(simulate(m, inp), y, rtol=0, atol=1e-9)
    # a model with slower insulin action beside it, and a length that is no whole number of blocks
    slow = build(np.r_[np.zeros(3), -0.5, np.zeros(N_PARAMS - 4)], p.Vg, p.BW, None)
    short = TickInputs(inp.u[:281], inp.meal_g[:281], inp.bolus_u[:281], inp.bg[:281], inp.gb)
    both = simulate_many([m, slow], short)
    np.testing.assert_allclose(both[0], y[:281], rtol=0, atol=1e-9)
    ad_s, bd_s = discrete(slow)
    x, y_slow = np.zeros(12), []
    for k in range(281):
        y_slow.append(x[0] + inp.gb)
        x = ad_s @ (x + slow.meal_scale * inp.meal_g[k] * np.eye(12)[11] + slow.b * 1000.0 * inp.bolus_u[k])
        x = x + bd_s * inp.u[k]
    np.testing.assert_allclose(both[1], y_slow, rtol=0, atol=1e-9)
    assert np.abs(both[1] - both[0]).max() > 1.0
    # the impulse responses of the two in one batch are each one's alone, and what the simulation
    # of a single meal gives
    h = impulse_responses_many([m, slow], 100)
    for i, model in enumerate((m, slow)):
        np.testing.assert_allclose(h[i].T, np.array(impulse_responses(model, 100)), rtol=0, atol=1e-12)
    meal = TickInputs(np.zeros(100), np.r_[1.0, np.zeros(99)], np.zeros(100), np.zeros(100), 0.0)
    np.testing.assert_allclose(simulate(slow, meal)[1:], h[1, 1:, 0], rtol=0, atol=1e-12)


def test_batched_jacobian_is_a_forward_difference() -> None:
    """``BatchedResiduals`` gives ``least_squares`` the residuals of the point and a forward-difference
    Jacobian from the same batch (scipy's own scheme, forward steps, as the reference)."""
    from scipy.optimize._numdiff import approx_derivative

    def rows(z: np.ndarray) -> np.ndarray:
        return np.column_stack([np.sin(z[:, 0]) * z[:, 1], z[:, 0] ** 2 + np.exp(z[:, 1]), z[:, 1]])

    res = BatchedResiduals(rows)
    z = np.array([0.3, -1.2])
    np.testing.assert_array_equal(res.fun(z), rows(z[None])[0])
    ref = approx_derivative(lambda v: rows(v[None])[0], z, method="2-point", bounds=(z, np.inf))
    np.testing.assert_allclose(res.jac(z), ref, rtol=1e-6, atol=1e-7)
    exact = np.array([[np.cos(0.3) * -1.2, np.sin(0.3)], [0.6, np.exp(-1.2)], [0.0, 1.0]])
    np.testing.assert_allclose(res.jac(z), exact, rtol=0, atol=1e-6)


def test_choose_start_prefers_converged_fits_then_breaks_ties_by_cost() -> None:
    """A fit stopped at its cap is chosen only if no fit converged; of two converged fits within
    the tie tolerance on validation, the one of lower training cost."""
    m = printed_model(P.Vg, P.BW)

    def cand(start: str, cost: float, converged: bool) -> FitResult:
        return FitResult(s=np.zeros(N_PARAMS), model=m, cost=cost, nfev=1, start=start, converged=converged)

    capped, done = cand("fir", 0.01, False), cand("printed", 0.02, True)
    assert choose_start([capped, done], {"fir": 80.0, "printed": 70.0}) is done
    assert choose_start([capped, cand("printed", 0.02, False)], {"fir": 80.0, "printed": 70.0}) is capped
    tie_a, tie_b = cand("fir", 0.03, True), cand("printed", 0.02, True)
    assert choose_start([tie_a, tie_b], {"fir": 70.1, "printed": 70.0}) is tie_b
    assert choose_start([tie_a, tie_b], {"fir": 71.0, "printed": 70.0}) is tie_a


def test_fir_recovers_the_responses_of_a_linear_model() -> None:
    """On data a linear model produced, the FIR stage returns that model's impulse responses (the
    printed model's slowest mode is 130 min: 24 h of lags leave a tail of e^-11)."""
    p = load_patient(PATIENT)
    m = printed_model(p.Vg, p.BW)
    inp = tick_inputs(designed_experiment(P, DesignConfig(days=8, seed=7)))
    lin_data = TickInputs(inp.u, inp.meal_g, inp.bolus_u, simulate(m, inp), inp.gb)
    fir = fir_responses(lin_data, 288)
    h_m, h_b, h_u = impulse_responses(m, 289)
    np.testing.assert_allclose(fir.meal, h_m[1:], atol=1e-3 * np.abs(h_m).max())
    np.testing.assert_allclose(fir.bolus, h_b[1:], atol=1e-3 * np.abs(h_b).max())
    np.testing.assert_allclose(fir.insulin, h_u[1:], atol=1e-3 * np.abs(h_u).max())


def test_jacobian_dc_gain_matches_a_small_step_on_the_linearisation() -> None:
    """The linearisation's DC gain is its own steady state: a 1 mU/min step held 20 days."""
    lin = linearise(P)
    x_ss = -np.linalg.solve(lin.a, lin.b_u * 6.0 / lin.bw_kg)
    assert math.isclose(float(lin.c @ x_ss), lin.dc_gain, rel_tol=1e-12)
    assert lin.dc_gain < 0.0


def test_identified_model_is_stable_gains_right_and_beats_baselines(record: dict) -> None:
    assert record["stable"] and record["max_real_eig_per_min"] < 0.0
    a = np.array(record["a"])
    assert np.max(np.linalg.eigvals(a).real) < 0.0
    dc = record["dc_gain"]
    assert abs(dc["identified"] / dc["plant"] - 1.0) <= 0.10
    v = record["scores"]["validation"]
    assert v["identified"]["fit_pct"] > v["jacobian"]["fit_pct"]
    assert v["identified"]["fit_pct"] > v["printed"]["fit_pct"]
    # the structure of eq. 9: the printed sparsity pattern and signs, k_IS entry and gut chain kept
    a0 = printed_model(1.0, 1.0).a
    assert np.array_equal(np.sign(a), np.sign(a0))


#: How far a re-identification may predict from the stored model (RMSE between the two
#: predictions, mg/dl; difference of fits, points) on the validation and fixed tests, per model
#: kind. The linear fit's residuals are smooth in its parameters, it runs to convergence, and its
#: response stage's ridge makes the second start unique, so another machine's rounding moves the
#: linear model only within its minimum's flatness: it must be the same model
#: (``study.identification.compare``). Measured for adult#001 between this machine's defaults and
#: numpy's AVX-512 paths off with OpenBLAS's Haswell kernels (the ``avx2-cpu`` variant of ``make
#: test``): 0.0009 mg/dl and 0.000 points (of all 30 patients 28 are the same model there;
#: child#007, whose fit ends on the stability margin, and adult#007 are not); it is the same model
#: under the two-thread variants too. The nonlinear variant's stages stop at their budgets, from
#: that start, so they end where the path is: 0.24 mg/dl and 0.016 points on ``avx2-cpu``, 0.24 and
#: 0.026 on ``other-cpu``, 0.34 and 0.27 with the two-threaded AVX-512 BLAS (``blas-2-threads``);
#: all 30 patients on ``avx2-cpu``: median 0.08 mg/dl, far more for some
#: (build/portable/IDENTIFICATION.md). Its tolerances are 2.5 times the worst of those three, for
#: the CPUs not imitated here. Every variant's drift is in build/portable/REPORT.md.
REIDENTIFY_RMSE_MG_DL = {"identified": SAME_RMSE_MG_DL, "nonlinear": 0.85}
REIDENTIFY_FIT_PTS = {"identified": SAME_FIT_PTS, "nonlinear": 0.7}


@pytest.mark.portable
def test_reidentified_model_predicts_as_the_stored_model(record: dict, drift: DriftLog) -> None:
    """Re-identifying adult#001 gives the model `make models` stored, judged as a user sees a
    model: its predicted glucose on the validation and fixed tests (both model kinds, the linear
    model and the nonlinear variant), not its matrix entries."""
    stored = json.loads(model_path(PATIENT).read_text())
    diffs = compare(stored, record, P)
    assert {(d.model, d.test) for d in diffs} == {
        (m, t) for m in ("identified", "nonlinear") for t in ("validation", "fixed")
    }
    for d in diffs:
        name = f"{d.patient}/{d.model}/{d.test}"
        tol_rmse, tol_fit = REIDENTIFY_RMSE_MG_DL[d.model], REIDENTIFY_FIT_PTS[d.model]
        drift("re-identified prediction RMSE (mg/dl)", name, d.rmse_mg_dl, 0.0, tol_rmse)
        drift("re-identified fit (points)", name, d.fit_b_pct, d.fit_a_pct, tol_fit)
    off = [
        d
        for d in diffs
        if d.rmse_mg_dl > REIDENTIFY_RMSE_MG_DL[d.model] or d.fit_diff_pts > REIDENTIFY_FIT_PTS[d.model]
    ]
    assert not off, off
    # what must not move at all: the structure and the stored settings
    assert record["fit"]["config"] == stored["fit"]["config"]
    assert record["nonlinear"]["gut"]["form"] == stored["nonlinear"]["gut"]["form"]


#: Stored models whose time-domain fit reached its evaluation cap (``fit.NFEV_TIME_CAP``) before
#: converging, as `make models` wrote them: none (the cap was raised so that every fit converges).
#: A change that leaves a fit unconverged fails.
NOT_CONVERGED: set[str] = set()


def test_stored_models_converged_and_name_a_commit() -> None:
    """Every stored model's time-domain fit converged (a fit stopped by its budget ends where the
    machine's rounding put it), except those listed, and names the commit that wrote it, not a
    dirty tree."""
    from study.identification.store import read_model
    from study.patient.patients import patient_names

    records = [read_model(n) for n in patient_names()]
    assert all(isinstance(r["fit"].get("converged"), bool) for r in records)
    assert {r["patient"] for r in records if not r["fit"]["converged"]} <= NOT_CONVERGED
    commits = {r["provenance"]["git_commit"] for r in records}
    assert all(len(c) == 40 and "-dirty" not in c for c in commits), commits


def test_compare_sees_a_changed_model() -> None:
    """The comparison is not blind: the stored model with its insulin input scaled by 5 % predicts
    differently by more than the tolerance."""
    stored = json.loads(model_path(PATIENT).read_text())
    other = json.loads(json.dumps(stored))
    other["b"] = [1.05 * v for v in stored["b"]]
    d = {(x.model, x.test): x for x in compare(stored, other, P)}
    assert d["identified", "fixed"].rmse_mg_dl > REIDENTIFY_RMSE_MG_DL["identified"]
    assert d["nonlinear", "fixed"].rmse_mg_dl == 0.0  # its own block untouched


def test_loader_gives_the_stored_model_and_guards_its_inputs() -> None:
    p = load_patient(PATIENT)
    ident = controller_model("identified", PATIENT, p.Vg, p.BW)
    paper = controller_model("paper", PATIENT, p.Vg, p.BW)
    np.testing.assert_array_equal(paper.a, discretise(5.0, p.Vg, p.BW).a)
    assert abs(ident.dc_gain / insulin_gain(P) - 1.0) <= 0.10
    stored = json.loads(model_path(PATIENT).read_text())
    m = LunzeModel(np.array(stored["a"]), np.array(stored["b"]), stored["meal_scale"])
    inp = tick_inputs(designed_experiment(P, DesignConfig(days=1, seed=9)))
    assert nrmse_fit(simulate(m, inp), inp.bg) > 0.0
    with pytest.raises(InputError, match="model"):
        controller_model("other", PATIENT, p.Vg, p.BW)  # type: ignore[arg-type]
    with pytest.raises(InputError, match="bw_kg"):
        controller_model("identified", PATIENT, p.Vg, p.BW + 1.0)
    with pytest.raises(InputError, match="model"):
        controller_model("identified", "nobody#000", p.Vg, p.BW)


def test_loader_builds_the_production_floor_the_record_was_fitted_with(tmp_path) -> None:
    """The variant is loaded with the floor its record was fitted with: on (at the stored bound) for
    the stored models, off for a record whose fit had it off or that predates it; a stored bound the
    code does not rebuild is refused."""
    p = load_patient(PATIENT)
    stored = json.loads(model_path(PATIENT).read_text())
    nl = controller_model("identified-nonlinear", PATIENT, p.Vg, p.BW).nonlinear
    assert nl is not None
    assert nl.lo == pytest.approx(stored["nonlinear"]["production_floor_mg_dl_min"], rel=1e-12)
    for drop in (False, True):
        old = json.loads(json.dumps(stored))
        config = old["nonlinear"]["fit"]["config"]
        if drop:
            del (
                config["production"],
                config["production_share"],
                old["nonlinear"]["production_floor_mg_dl_min"],
            )
        else:
            config["production"] = False
            old["nonlinear"]["production_floor_mg_dl_min"] = None
        (tmp_path / model_path(PATIENT).name).write_text(json.dumps(old))
        off = controller_model("identified-nonlinear", PATIENT, p.Vg, p.BW, models_dir=tmp_path).nonlinear
        assert off is not None and off.lo == -math.inf
    # a stored floor the code no longer builds (its constants changed since the fit) is refused
    stale = json.loads(json.dumps(stored))
    stale["nonlinear"]["production_floor_mg_dl_min"] *= 1.01
    (tmp_path / model_path(PATIENT).name).write_text(json.dumps(stale))
    with pytest.raises(InputError, match="production floor"):
        controller_model("identified-nonlinear", PATIENT, p.Vg, p.BW, models_dir=tmp_path)


def test_jacobian_simulation_starts_at_basal() -> None:
    exp = designed_experiment(P, DesignConfig(days=1, seed=4))
    y = simulate_linearisation(linearise(P), exp)
    assert y[0] == pytest.approx(exp.gb)


def test_cli_rejects_bad_input(capsys: pytest.CaptureFixture[str], tmp_path) -> None:
    assert main(["--patient", "nobody", "--out", str(tmp_path)]) == 2
    assert "patient" in capsys.readouterr().err
    assert main(["--patient", PATIENT, "--out", str(tmp_path), "--jobs", "0"]) == 2
    assert list(tmp_path.iterdir()) == []


def test_nonlinear_block_beside_unchanged_linear_model(record: dict) -> None:
    """The record carries the nonlinear variant next to the linear model, whose fields still rebuild
    from its own log-multipliers; the variant's gain stays within 10 % of the plant's."""
    p = load_patient(PATIENT)
    nl = record["nonlinear"]
    m = build(np.array(record["log_multipliers"]), p.Vg, p.BW, insulin_gain(P))
    np.testing.assert_allclose(np.array(record["a"]), m.a)
    assert nl["gamma"] > 0.0 and nl["stable"]
    assert nl["gut"]["form"] == "clock" and 0.0 < nl["gut"]["r"] < 1.0
    assert nl["fit"]["config"]["production"] and nl["production_floor_mg_dl_min"] < 0.0
    assert abs(nl["dc_gain"] / insulin_gain(P) - 1.0) <= 0.10
    for name in ("validation", "fixed"):
        assert nl["scores"][name]["nonlinear"]["fit_pct"] > 70.0


def test_report_lists_the_variants_own_misses_with_their_residuals() -> None:
    """The report's miss analysis of the nonlinear variant uses the variant's fit and residuals
    (not the linear model's): at a threshold of 60 % it lists exactly the stored variants under it."""
    from paper_figures.identification_report import _misses, _variant_misses
    from study.identification.store import read_model
    from study.patient.patients import patient_names

    records = [read_model(n) for n in patient_names()]
    frame = _misses(records, threshold=60.0, variant=True)
    under = {
        r["patient"] for r in records if r["nonlinear"]["scores"]["fixed"]["nonlinear"]["fit_pct"] < 60.0
    }
    assert set(frame["patient"]) == under
    for _, row in frame.iterrows():
        rec = next(r for r in records if r["patient"] == row["patient"])
        bins = {(b["group"], b["bin"]): b["bias"] for b in rec["nonlinear"]["residuals"]["fixed"]}
        assert row["bias after >= 80 g meal"] == bins[("last meal", ">= 80 g")]
    lines = _variant_misses(records)
    assert ("none" in lines[-1]) == all(
        r["nonlinear"]["scores"]["fixed"]["nonlinear"]["fit_pct"] >= 50.0 for r in records
    )
