"""Controllers behind one protocol, QP backends chosen at construction, and the bugs the
architecture exposed (each test fails on the code before its fix)."""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping
from dataclasses import replace

import numpy as np
import pytest

from study.common.errors import InputError
from study.control.basal_bolus import BasalBolusConfig, BasalBolusController
from study.control.cftoc import CFTOC, CFTOCConfig, CFTOCSolution, RawSolve
from study.control.interface import Command, PatientContext, Tick
from study.control.lunze import Array, discretise
from study.control.mpc import BackendFactory, ControllerConfig, MPCController
from study.control.native import native_backend
from study.control.training import KEPT, SENSOR
from study.patient.patients import load_patient
from study.sim.faults import FaultSpec
from study.sim.loop import ClosedLoopConfig, run_closed_loop

CTX = PatientContext(
    name="adult#001", basal_u_per_min=0.02112, fasting_mg_dl=138.56, carb_ratio_g_per_u=9.0,
    correction_factor_mg_dl_per_u=8.8, weight_kg=102.32, glucose_volume_dl_per_kg=1.9152,
)  # fmt: skip


class _Raising:
    """A backend whose solver always raises (as a broken solver interface does)."""

    def __init__(self, problem: CFTOC) -> None:
        self.problem = problem

    @property
    def cfg(self) -> CFTOCConfig:
        return self.problem.cfg

    def solve_raw(self, x0: Array, w: Array) -> RawSolve:
        raise RuntimeError("broken solver")

    def solve(self, x0: Array, w: Array) -> CFTOCSolution:
        raise RuntimeError("broken solver")


def _mpc(cfg: ControllerConfig | None = None, backend: BackendFactory | None = None) -> MPCController:
    settings = ControllerConfig() if cfg is None else cfg
    if backend is None:
        return MPCController(discretise(), 0.02112, 138.56, 122.0, cfg=settings)
    return MPCController(discretise(), 0.02112, 138.56, 122.0, cfg=settings, backend=backend)


def test_softened_fallback_is_guarded_too() -> None:
    """With the hard terminal, a solver that raises on the primary and on the softened problem
    gives a fallback command; before the fix the softened solve's exception ended the run."""
    hard = ControllerConfig(cftoc=CFTOCConfig(terminal="hard"))
    ctl = _mpc(hard, _Raising)
    assert ctl.soft_cftoc is not None
    out = ctl.step(Tick(0.0, 130.0))
    assert out.source.startswith("fallback") and str(out.diagnostics["solver_status"]).startswith("exception")
    assert math.isfinite(out.rate_u_per_min)


def test_rejected_reading_adds_no_training_point() -> None:
    """A reading the safety layer rejected (here a jump) gives a ``sensor`` point and nothing is
    added to the GP; before the fix the point was added whenever the raw reading was finite."""
    ctl = _mpc()
    for k in range(6):
        ctl.step(Tick(5.0 * k, 138.56))
    n = ctl.gp.n
    out = ctl.step(Tick(30.0, math.nan, "jump"))
    assert out.diagnostics["train_reason"] == SENSOR and ctl.gp.n == n
    out = ctl.step(Tick(35.0, math.nan, "missing"))
    assert out.diagnostics["train_reason"] not in (KEPT, "none") and not out.diagnostics["train_kept"]
    assert ctl.gp.n == n
    out = ctl.step(Tick(40.0, 138.56))
    assert out.diagnostics["train_reason"] == KEPT and out.diagnostics["train_kept"] and ctl.gp.n == n + 1


@pytest.mark.parametrize("path", ["cvxpy", "native"])
def test_solver_nan_is_caught_by_the_paths_own_check(path: str) -> None:
    """The injected NaN plan passes through the solution check both paths use: its status says
    ``nonfinite`` and the tick falls back."""
    cfg = replace(ClosedLoopConfig(days=1, controller="mpc", faults=FaultSpec.parse("solver_nan=5")))
    cfg = cfg.with_cftoc(path=path, solver="PIQP")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        tr = run_closed_loop(cfg).trace
    hit = tr[tr.fault == "solver_nan"]
    assert len(hit) == 5
    assert hit.solver_status.str.endswith(":nonfinite").all()
    assert (hit.command_source != "cftoc").all()


def test_a_solver_that_cannot_solve_the_qp_is_refused() -> None:
    with pytest.raises(
        InputError, match=r"cftoc.solver: SCIPY cannot solve this QP; solvers that can: .*CLARABEL"
    ):
        CFTOCConfig(solver="SCIPY")
    with pytest.raises(InputError, match=r"cftoc\.solver"):
        CFTOCConfig(solver="NOPE")
    with pytest.raises(InputError, match=r"cftoc\.path: no native path for SCS"):
        CFTOCConfig(solver="SCS", path="native")


def test_unknown_solver_options_are_refused_naming_the_allowed() -> None:
    with pytest.raises(InputError, match=r"'tol_gap' is not an option of CLARABEL.*allowed: .*tol_gap_abs"):
        CFTOCConfig(solver_options=(("tol_gap", 1e-9),))
    with pytest.raises(InputError, match=r"'polish' is not an option of OSQP on the native path"):
        CFTOCConfig(solver="OSQP", path="native", solver_options=(("polish", True),))
    assert CFTOCConfig(solver="OSQP", solver_options=(("polish", True),)).solver == "OSQP"


@pytest.mark.parametrize(
    ("faults", "days", "match"),
    [
        ("meal_phantom=50", 1, "50 meal faults, but 3 meals"),
        ("meal_forgot=2,meal_size=2", 1, "4 meal faults"),
    ],
)
def test_more_meal_faults_than_meals_are_refused(faults: str, days: int, match: str) -> None:
    with pytest.raises(InputError, match=match):
        ClosedLoopConfig(days=days, faults=FaultSpec.parse(faults))


def test_more_sensor_faults_than_fit_are_refused() -> None:
    with pytest.raises(InputError, match="cgm_stuck=500: only"):
        run_closed_loop(ClosedLoopConfig(days=1, faults=FaultSpec.parse("cgm_stuck=500")))


def test_model_and_controller_kinds_are_checked() -> None:
    with pytest.raises(
        InputError, match="model: 'papr': allowed are identified, identified-nonlinear, paper, per-patient"
    ):
        ControllerConfig(model="papr")  # type: ignore[arg-type]
    with pytest.raises(InputError, match="controller: 'pid'"):
        ClosedLoopConfig(controller="pid")  # type: ignore[arg-type]
    with pytest.raises(InputError, match=r"safety\.bolus_fasting_floor_mg_dl"):
        from study.safety.config import SafetyConfig

        SafetyConfig(enabled=False, bolus_fasting_floor_mg_dl=70.0)


def test_the_backend_is_chosen_at_construction() -> None:
    """The native path and the cvxpy path are given to the controller, not assigned afterwards,
    and the softened fallback problem goes through the same backend."""
    hard = ControllerConfig(cftoc=CFTOCConfig(terminal="hard", solver="PIQP", path="native"))
    ctl = _mpc(hard, native_backend)
    assert type(ctl.cftoc).__name__ == "NativeCFTOC" and type(ctl.soft_cftoc).__name__ == "NativeCFTOC"
    assert ctl.soft_cftoc is not None and ctl.soft_cftoc.cfg.terminal == "soft"


def test_basal_bolus_corrects_only_high_glucose_at_meals() -> None:
    ctl = BasalBolusController(CTX, BasalBolusConfig())
    assert ctl.step(Tick(0.0, 250.0)).bolus_u == 0.0  # no meal: basal only
    at_meal = ctl.step(Tick(5.0, 250.0, announced_g=50.0))
    assert at_meal.bolus_u == pytest.approx((250.0 - 140.0) / 8.8) and at_meal.rate_u_per_min == 0.02112
    assert ctl.step(Tick(10.0, 140.0, announced_g=50.0)).bolus_u == 0.0
    assert ctl.step(Tick(15.0, math.nan, "missing", announced_g=50.0)).bolus_u == 0.0


def test_basal_bolus_in_the_loop_gives_basal_and_meal_plus_correction_boluses() -> None:
    res = run_closed_loop(ClosedLoopConfig(controller="basal-bolus", days=1, scenario="random", seed=2))
    tr = res.trace
    assert np.allclose(tr.insulin_u_per_min, 0.02112, atol=1e-4)
    meals = tr[tr.announced_g > 0]
    cr = load_patient("adult#001").CR
    assert len(meals) == 3 and (meals.bolus_u >= meals.announced_g / cr - 1e-9).all()
    assert (meals.bolus_u > meals.announced_g / cr + 1e-9).sum() == (meals.cgm_mg_dl > 150).sum()
    assert tr.bolus_u[tr.announced_g == 0].eq(0).all()
    assert res.command_shares.keys() <= {"basal", "correction"}


class _Constant:
    """A user's own controller: a fixed rate, nothing else."""

    def __init__(self, rate: float) -> None:
        self.rate = rate
        self.ticks = 0

    @property
    def phase_time_s(self) -> Mapping[str, float]:
        return {}

    def step(self, tick: Tick) -> Command:
        self.ticks += 1
        return Command(self.rate, "constant")


def test_a_users_controller_plugs_into_the_loop() -> None:
    made: list[_Constant] = []

    def factory(ctx: PatientContext, cfg: ClosedLoopConfig, backend: BackendFactory) -> _Constant:
        made.append(_Constant(ctx.basal_u_per_min * 1.5))
        return made[0]

    res = run_closed_loop(ClosedLoopConfig(days=1), controller_factory=factory)
    assert made[0].ticks == 288 and (res.trace.command_source == "constant").all()
    # the safety layer still acts on it: never above u_max, suspended when glucose is low
    assert (res.trace.insulin_u_per_min <= 0.1 + 1e-12).all()
    assert res.command_shares == {"constant": 100.0}


def test_weight_rule_scales_meals_by_body_weight() -> None:
    from study.sim.loop import meal_size_factor

    child = ClosedLoopConfig(patient="child#001", days=1, controller="basal-bolus")
    paper = run_closed_loop(child).meals
    scaled = run_closed_loop(replace(child, meal_size="weight")).meals
    factor = load_patient("child#001").BW / 86.0704
    assert meal_size_factor(load_patient("child#001")) == pytest.approx(factor)
    assert [m.grams * factor for m in paper] == pytest.approx([m.grams for m in scaled])
    assert [m.minute for m in paper] == [m.minute for m in scaled]


def _faulty(kinds: dict[int, str]) -> tuple[BackendFactory, list[int]]:
    """A cvxpy backend with solver faults at the given minutes, and the clock that drives it."""
    from study.sim.faults import FaultPlan, FaultyCFTOC

    plan, now = FaultPlan(solver=dict(kinds)), [0]
    return (lambda problem: FaultyCFTOC(problem, plan, lambda: now[0])), now


def test_a_failed_solve_follows_the_previous_plan_shifted_by_one_step() -> None:
    backend, now = _faulty({5: "solver_status", 10: "solver_status"})
    ctl = _mpc(backend=backend)
    first = ctl.step(Tick(0.0, 180.0))
    assert first.source == "cftoc" and ctl._plan is not None
    plan = ctl._plan.copy()
    rates = []
    for k in (1, 2):
        now[0] = 5 * k
        out = ctl.step(Tick(5.0 * k, 180.0, delivered_u_per_min=first.rate_u_per_min))
        assert out.source == "fallback_shifted_plan"
        rates.append(out.rate_u_per_min)
    basal = 21.12
    assert rates == pytest.approx([(basal + plan[1]) / 1000.0, (basal + plan[2]) / 1000.0])


def test_the_plan_is_held_while_the_sensor_is_out_then_the_safe_rate() -> None:
    ctl = _mpc()
    for k in range(12):
        ctl.step(Tick(5.0 * k, 80.0))
    assert ctl.estimator.x[0] + 138.56 < 122.0
    sources = [ctl.step(Tick(5.0 * k, math.nan, "missing")).source for k in range(12, 20)]
    # 5..30 min since the last reading: the plan (ControllerConfig.plan_hold_max_min = 30), then the
    # glucose-dependent safe rate: the estimate is below the reference, so suspend
    assert sources[:6] == ["fallback_shifted_plan"] * 6
    assert sources[6:] == ["fallback_suspend"] * 2


def test_cancel_meal_removes_the_propagated_meal_exactly() -> None:
    """The gut content removed equals the impulse propagated by the continuous gut block over the
    elapsed steps (an independent computation with expm of eq. 9's two gut rows)."""
    from scipy.linalg import expm

    from study.control.lunze import GUT_IN, GUT_OUT, continuous_model

    ctl = _mpc()
    ctl.step(Tick(0.0, 138.56, announced_g=50.0))
    for k in range(1, 7):
        ctl.step(Tick(5.0 * k, 138.56))
    before = ctl.estimator.x.copy()
    ra_before = ctl.meal_ra.ra_mg_per_min
    ctl.cancel_meal(50.0, 0.0, 30.0)
    a = continuous_model()[0][np.ix_([GUT_OUT, GUT_IN], [GUT_OUT, GUT_IN])]
    gut = expm(a * 30.0) @ np.array([0.0, ctl.model.meal_scale * 50.0])
    removed = before - ctl.estimator.x
    # rel 1e-8: removal is capped by what the filter holds, and its readings have moved the gut
    # states by about 5e-9 relative (their variance is q_state = 1e-6 per step)
    assert removed[[GUT_OUT, GUT_IN]] == pytest.approx(gut, rel=1e-8)
    assert np.count_nonzero(removed) == 2
    assert ra_before > 0 and ctl.meal_ra.ra_mg_per_min == pytest.approx(0.0, abs=1e-9)


def test_the_glucose_prediction_is_the_models_steps_with_input_and_disturbance_held() -> None:
    ctl = _mpc()
    for k in range(10):
        ctl.step(Tick(5.0 * k, 150.0 + 3.0 * k))
    est = ctl.estimator
    x = est.x.copy()
    for _ in range(round(ctl.cfg.prediction_min / ctl.ts)):
        x = ctl.model.a @ x + ctl.model.b * 7.0 + ctl.model.bk * est.disturbance
    assert ctl._predict_glucose(7.0) == pytest.approx(float(x[0]) + 138.56, abs=1e-9)


def test_the_low_glucose_forecast_is_the_lowest_of_the_models_steps_from_the_reading() -> None:
    """After a bolus the forecast is the reading plus the lowest change of ``A^j x`` over
    ``j = 1..72`` (6 h; u = 0, d = 0), the filter's glucose without a reading; it sees the bolus's
    low that the 30-min prediction does not, and it is what the command hands to the safety layer."""
    ctl = _mpc()
    for k in range(6):
        ctl.step(Tick(5.0 * k, 150.0 + 3.0 * k, bolus_u=4.0 if k == 2 else 0.0))
    x0 = ctl.estimator.x.copy()
    x, changes = x0.copy(), []
    for _ in range(72):
        x = ctl.model.a @ x
        changes.append(float(x[0] - x0[0]))
    estimate = float(x0[0]) + 138.56
    assert ctl.forecast_low() == pytest.approx(estimate + min(changes), abs=1e-9)
    assert ctl.forecast_low(165.0) == pytest.approx(165.0 + min(changes), abs=1e-9)
    assert ctl.forecast().low_mg_dl == pytest.approx(ctl.forecast_low(165.0), abs=1e-9)
    assert 0 < int(np.argmin(changes)) < 71  # the low lies inside the horizon, not at its end
    assert ctl.forecast_low() < 70.0 < ctl._predict_glucose(0.0)
    assert math.isnan(_mpc(ControllerConfig(forecast_min=0.0)).forecast_low())
    for bad in (2.0, 362.0):  # not whole steps: refused, not rounded
        with pytest.raises(InputError, match=r"^forecast_min: "):
            _mpc(ControllerConfig(forecast_min=bad))


def test_cancel_meal_never_takes_out_more_than_the_filter_holds() -> None:
    """With an uncertain meal the readings take part of it out first; cancelling it then leaves the
    gut states at zero, not below."""
    from study.control.estimator import FilterConfig
    from study.control.lunze import GUT_IN, GUT_OUT

    ctl = _mpc(ControllerConfig(filter=FilterConfig(meal_cv=1.0)))
    ctl.step(Tick(0.0, 138.56, announced_g=50.0))
    for k in range(1, 25):
        ctl.step(Tick(5.0 * k, 138.56))
    ctl.cancel_meal(50.0, 0.0, 120.0)
    gut = ctl.estimator.x[[GUT_OUT, GUT_IN]]
    assert np.all(gut >= 0.0) and np.all(gut <= 1e-9)
