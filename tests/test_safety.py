"""Safety: the sensor guard, the safety layer, the split bolus, the solver-fault chain, and a
property test that no CGM sequence can make the controller command a non-finite or out-of-range rate."""

from __future__ import annotations

import itertools
import math
import warnings
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from study.common.errors import InputError
from study.control.interface import Tick
from study.control.lunze import discretise
from study.control.mpc import ControllerConfig, MPCController, cvxpy_backend
from study.safety.layer import (
    JUMP,
    MISSING,
    OK,
    RANGE,
    STUCK,
    BolusGuard,
    RateGuard,
    SafetyConfig,
    SafetyLayer,
    SensorGuard,
)
from study.sim.faults import KINDS, FaultSpec, FaultyCFTOC, draw_plan
from study.sim.loop import ClosedLoopConfig, run_closed_loop

U_MAX = 0.1


def test_sensor_guard_verdicts() -> None:
    g = SensorGuard(SafetyConfig())
    assert g.check(0, 120.0) == OK
    assert g.check(5, math.nan) == MISSING
    assert g.check(10, 20.0) == RANGE and g.check(15, 450.0) == RANGE
    assert g.check(20, 125.0) == OK
    assert g.check(25, 190.0) == JUMP  # +65 in 5 min
    assert g.check(30, 195.0) == OK  # the new level confirmed
    for t in range(35, 35 + 45, 5):
        g.check(t, 150.0)
    assert g.check(85, 150.0) == STUCK


def test_a_flat_low_reading_is_a_low_not_a_stuck_sensor() -> None:
    """A CGM at its floor (39 mg/dl) for two hours stays accepted, so the low-glucose suspend holds
    through it (oref0 checks for unchanged readings above 60 mg/dl only); the same flatness above
    ``stuck_above_mg_dl`` is rejected after the stuck window."""
    g = SensorGuard(SafetyConfig())
    assert {g.check(t, 39.0) for t in range(0, 125, 5)} == {OK}
    # the layer: the suspend holds for the whole two hours; with every flat reading a stuck one
    # (the rule before), the loop fell back to basal once the stuck window had passed
    for above, last in ((60.0, (0.0, "low_glucose_suspend")), (0.0, (0.01, "no_cgm_basal"))):
        layer = SafetyLayer(SafetyConfig(stuck_above_mg_dl=above, iob_limit=False), U_MAX, 5.0,
                            basal_u_per_min=0.01)  # fmt: skip
        for t in range(0, 125, 5):
            layer.screen(float(t), 39.0)
            command = layer.command(0.05, math.nan)
        assert command == last, above
    for level in (60.0, 60.5):
        g = SensorGuard(SafetyConfig())
        verdicts = [g.check(t, level) for t in range(0, 125, 5)]
        assert (STUCK in verdicts) == (level > 60.0), level
    higher = SensorGuard(SafetyConfig(stuck_above_mg_dl=30.0))
    assert [higher.check(t, 39.0) for t in range(0, 125, 5)][-1] == STUCK
    for bad in (-1.0, 250.0, math.nan):
        with pytest.raises(InputError, match=r"^safety\.stuck_above_mg_dl"):
            SafetyConfig(stuck_above_mg_dl=bad)


def test_sensor_guard_off_only_drops_nonfinite() -> None:
    g = SensorGuard(SafetyConfig(enabled=False))
    assert g.check(0, -5.0) == OK and g.check(5, math.inf) == MISSING


def test_safety_layer_rules() -> None:
    layer = RateGuard(SafetyConfig(), U_MAX, 5.0)
    assert layer.apply(math.nan, 120, 120) == (0.0, "nonfinite")
    assert layer.apply(0.5, 120, 120)[0] == U_MAX
    assert layer.apply(0.05, 65, 120) == (0.0, "low_glucose_suspend")
    assert layer.apply(0.05, 120, 60) == (0.0, "low_glucose_suspend")
    limited = RateGuard(SafetyConfig(max_u_per_hour=1.0), U_MAX, 5.0)
    rates = [limited.apply(0.1, 150, 150)[0] for _ in range(24)]
    for i in range(len(rates) - 11):
        assert 5 * sum(rates[i : i + 12]) <= 1.0 + 1e-12
    assert layer.apply(0.05, 120, 120, 65.0) == (0.0, "forecast_low_suspend")
    assert layer.apply(0.05, 65, 120, 65.0) == (0.0, "low_glucose_suspend")  # the CGM's reason first
    assert layer.apply(0.05, 120, 120, math.nan) == (0.05, "")  # no forecast (basal-bolus)
    assert layer.apply(0.05, 120, 120, 70.0) == (0.05, "")  # at the threshold: not below it
    assert layer.apply(0.05, 120, 120, -math.inf) == (0.0, "forecast_low_suspend")  # a diverged forecast
    assert layer.apply(0.0, 120, 120, 65.0) == (0.0, "")  # nothing requested, nothing withheld
    assert layer.apply(1e-13, 120, 120, 65.0) == (0.0, "")  # a solver's "zero" is no intervention
    no_forecast = RateGuard(SafetyConfig(forecast_suspend=False), U_MAX, 5.0)
    assert no_forecast.apply(0.05, 120, 120, 65.0) == (0.05, "")
    off = RateGuard(SafetyConfig(enabled=False), U_MAX, 5.0)
    assert off.apply(0.05, 40, 40) == (0.05, "")
    assert off.apply(0.05, 120, 120, 40.0) == (0.05, "")
    assert off.apply(-1.0, 40, 40)[0] == 0.0


def test_bolus_guard_splits_and_withholds() -> None:
    assert BolusGuard(SafetyConfig(), 5.0).announce(0, 5.0, 100.0) == 5.0  # off by default
    g = BolusGuard(SafetyConfig(bolus_upfront_fraction=0.6), 5.0)
    assert g.announce(100, 5.0, 120.0, 50.0) == pytest.approx(3.0)
    assert g.due(125, 200.0)[0] == 0.0  # not due yet
    assert g.due(130, 150.0)[:2] == (pytest.approx(2.0), "")  # +30 mg/dl: eaten
    g.announce(200, 5.0, 120.0, 50.0)
    units, reason, grams, at = g.due(230, 110.0)
    assert (units, reason, grams, at) == (0.0, "bolus_withheld_no_rise", 50.0, 200)
    g.announce(300, 5.0, math.nan)
    assert g.due(330, 150.0)[1] == "bolus_withheld_no_cgm"
    assert BolusGuard(SafetyConfig(enabled=False), 5.0).announce(0, 5.0, 100.0) == 5.0


GATED = SafetyConfig(bolus_fasting_floor_mg_dl=90.0, iob_limit=False)


def test_gated_bolus_gives_what_glucose_can_absorb_and_the_rest_as_it_rises() -> None:
    g = BolusGuard(GATED, 5.0, drop_per_unit_mg_dl=100.0)
    assert g.announce(0, 3.0, 140.0, 75.0) == pytest.approx(0.5)  # (140 - 90) / 100
    assert g.due(25, 200.0)[0] == 0.0  # before the confirmation nothing more
    units, reason, _, _ = g.due(30, 160.0)  # +20: confirmed; room (160 - 90) / 100 - 0.5
    assert (units, reason) == (pytest.approx(0.2), "")
    assert g.due(35, 150.0)[0] == 0.0  # glucose fell: nothing more
    assert g.due(40, 250.0)[0] == pytest.approx(0.9)  # 1.6 - 0.7
    assert g.due(120, 400.0)[0] == pytest.approx(1.4)  # room 1.5, but only 3 - 1.6 U are left
    assert g.due(125, 400.0) == (0.0, "", 0.0, 125)  # nothing pending
    # a meal whose glucose never rises far enough: the rest is withheld at the window's end
    g.announce(200, 3.0, 100.0, 75.0)
    assert g.due(230, 130.0)[0] == pytest.approx(0.3)
    assert g.due(320, 130.0)[1] == "bolus_withheld_cap"
    # no reading at the announcement: nothing before the confirmation; without a prediction from
    # the controller there is no evidence either way (withheld, the meal not taken as not eaten)
    assert g.announce(400, 3.0, math.nan) == 0.0
    assert g.due(405, 150.0)[:2] == (0.0, "")  # the first reading after the gap: the baseline
    assert g.due(430, 190.0) == (0.0, "bolus_withheld_no_cgm", 0.0, 430)
    # with the controller's no-meal prediction the same meal can be confirmed
    assert g.announce(500, 3.0, math.nan) == 0.0
    assert g.due(530, 150.0, without_meal_mg_dl=120.0)[0] == pytest.approx(0.6)  # (150 - 90) / 100


def test_gate_confirms_a_meal_against_the_no_meal_prediction() -> None:
    # flat CGM, but 20 mg/dl above what the controller predicts without the meal: eaten
    g = BolusGuard(GATED, 5.0, drop_per_unit_mg_dl=100.0)
    g.announce(0, 3.0, 140.0, 75.0)
    assert g.rate_cap(140.0) == pytest.approx(0.0)  # (140 - 90) / 100 given upfront: no room left
    assert g.due(30, 140.0, without_meal_mg_dl=120.0)[:2] == (0.0, "")  # confirmed; no room yet
    assert g.rate_cap(140.0) == math.inf  # no unconfirmed meal: no budget
    # a rebound of +30 that the prediction expected: not a meal
    g = BolusGuard(GATED, 5.0, drop_per_unit_mg_dl=100.0)
    g.announce(0, 3.0, 140.0, 75.0)
    assert g.due(30, 170.0, without_meal_mg_dl=168.0) == (0.0, "bolus_withheld_no_rise", 75.0, 0)


def test_gate_waits_until_the_predictions_with_and_without_the_meal_are_apart() -> None:
    """A slowly absorbed meal (its predicted effect still under twice the rise threshold) is not
    judged at 30 min; it is once the effect reaches 30 mg/dl, or at the window's end."""
    g = BolusGuard(GATED, 5.0, drop_per_unit_mg_dl=100.0)
    g.announce(0, 3.0, 140.0, 75.0)
    assert g.due(30, 140.0, without_meal_mg_dl=140.0, meal_effect_mg_dl=8.0)[:2] == (0.0, "")  # waits
    assert g.due(55, 150.0, without_meal_mg_dl=140.0, meal_effect_mg_dl=29.0)[:2] == (0.0, "")  # waits
    # apart now: 25 mg/dl above the no-meal prediction, confirmed; room (165 - 90) / 100 - 0.5
    assert g.due(60, 165.0, without_meal_mg_dl=140.0, meal_effect_mg_dl=31.0)[0] == pytest.approx(0.25)
    g = BolusGuard(GATED, 5.0, drop_per_unit_mg_dl=100.0)
    g.announce(0, 3.0, 140.0, 75.0)
    assert g.due(115, 141.0, without_meal_mg_dl=140.0, meal_effect_mg_dl=20.0)[:2] == (0.0, "")
    # the window's end: judged whatever the effect, here not eaten
    assert g.due(120, 141.0, without_meal_mg_dl=140.0, meal_effect_mg_dl=20.0)[1] == "bolus_withheld_no_rise"


def test_unconfirmed_meal_budget_bounds_the_controllers_insulin_above_basal() -> None:
    basal = 0.01
    layer = SafetyLayer(GATED, U_MAX, 5.0, drop_per_unit_mg_dl=100.0, fasting_mg_dl=140.0,
                        basal_u_per_min=basal)  # fmt: skip
    layer.screen(0.0, 150.0)
    assert layer.meal_bolus(0, 3.0, 75.0) == pytest.approx(0.5)  # (140 - 90) / 100
    # room left (150 -> G_meal 140: 0.5 U) is used up by the bolus: the rate is held at basal
    assert layer.command(0.05, 150.0) == (pytest.approx(basal), "meal_unconfirmed")
    layer = SafetyLayer(GATED, U_MAX, 5.0, drop_per_unit_mg_dl=100.0, fasting_mg_dl=140.0,
                        basal_u_per_min=basal)  # fmt: skip
    layer.screen(0.0, 150.0)
    layer.meal_bolus(0, 0.3, 75.0)  # 0.2 U of room left: 0.04 U/min above basal over 5 min
    assert layer.command(0.09, 150.0) == (pytest.approx(basal + 0.04), "meal_unconfirmed")
    assert layer.command(0.09, 150.0) == (pytest.approx(basal), "meal_unconfirmed")  # spent
    assert layer.command(0.005, 150.0) == (pytest.approx(0.005), "")  # below basal: passes
    with pytest.raises(ValueError, match="basal_u_per_min"):
        SafetyLayer(GATED, U_MAX, 5.0, drop_per_unit_mg_dl=100.0)
    # with the gate off the same requests pass
    layer = SafetyLayer(SafetyConfig(iob_limit=False), U_MAX, 5.0, basal_u_per_min=basal)
    layer.screen(0.0, 150.0)
    layer.meal_bolus(0, 3.0, 75.0)
    assert layer.command(0.05, 150.0) == (pytest.approx(0.05), "")


def test_controller_predicts_glucose_without_the_last_announced_meal() -> None:
    """The no-meal prediction is the filter's state before the meal, stepped open loop with the
    insulin given: equal to the model's own step, and NaN when no meal was announced."""
    ctl = _controller()
    m = ctl.model
    cmd = ctl.step(Tick(0.0, 150.0))
    assert math.isnan(ctl.forecast().without_meal_next_mg_dl)
    ctl.step(Tick(5.0, 150.0, delivered_u_per_min=cmd.rate_u_per_min))
    x_before = ctl.estimator.x.copy()
    d = ctl.estimator.disturbance
    tick = Tick(10.0, 150.0, announced_g=60.0, bolus_u=4.0, delivered_u_per_min=0.02112)
    # the state before the meal: the filter's time update of x_before with basal delivered (u = 0)
    x0 = m.a @ x_before + m.bk * d + m.bolus_impulse * 4.0
    cmd = ctl.step(tick)
    u = cmd.rate_u_per_min * 1000.0 - 21.12
    expected = m.a[0] @ x0 + m.b[0] * u + m.bk[0] * d + 138.56
    assert ctl.forecast().without_meal_next_mg_dl == pytest.approx(expected, abs=1e-9)


def test_gate_gives_no_credit_for_glucose_already_high_at_the_announcement() -> None:
    g = BolusGuard(GATED, 5.0, drop_per_unit_mg_dl=10.0, fasting_mg_dl=140.0)
    assert g.announce(0, 13.0, 271.0, 90.0) == pytest.approx(5.0)  # (140 - 90) / 10, not 18.1
    assert g.due(30, 300.0)[0] == pytest.approx(2.9)  # rise 29: (140 + 29 - 90) / 10 - 5
    assert g.due(35, 250.0)[0] == 0.0  # below the announcement's reading: no more


@settings(max_examples=200, deadline=None)
@given(
    units=st.floats(0.1, 20.0),
    drop=st.floats(5.0, 200.0),
    cgm=st.lists(st.one_of(st.floats(0.0, 600.0), st.just(math.nan)), min_size=30, max_size=30),
)
def test_gated_bolus_never_exceeds_what_the_highest_glucose_allows(
    units: float, drop: float, cgm: list[float]
) -> None:
    """Whatever the CGM does, the insulin given for a meal stays within the bolus and within
    (highest CGM so far - floor) / drop: a meal not eaten costs at most what glucose can absorb."""
    g = BolusGuard(GATED, 5.0, drop_per_unit_mg_dl=drop)
    given_u = g.announce(0, units, cgm[0], 50.0)
    highest = cgm[0] if math.isfinite(cgm[0]) else -math.inf
    for k, value in enumerate(cgm[1:], start=1):
        given_u += g.due(5 * k, value)[0]
        if math.isfinite(value):
            highest = max(highest, value)
        assert given_u <= units + 1e-12
        assert given_u <= max(highest - 90.0, 0.0) / drop + 1e-12


def _controller(backend: Any = cvxpy_backend) -> MPCController:
    return MPCController(discretise(), 0.02112, 138.56, 122.0, cfg=ControllerConfig(), backend=backend)


readings = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -5.0, 1e9, 39.0, 400.0, math.nan]),
    st.floats(40.0, 400.0),
)


def _through_the_layer(ctl: MPCController, layer: SafetyLayer, k: int, value: float) -> float:
    """One tick as the loop runs it: screen, controller, rate checks."""
    screened = layer.screen(5.0 * k, value)
    cmd = ctl.step(Tick(5.0 * k, screened.value, screened.verdict))
    forecast = ctl.forecast()
    return layer.command(cmd.rate_u_per_min, forecast.glucose_mg_dl, forecast.low_mg_dl)[0]


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seq=st.lists(readings, min_size=1, max_size=40), safety=st.booleans())
def test_no_cgm_sequence_gives_an_unsafe_command(seq: list[float], safety: bool) -> None:
    ctl = _controller()
    layer = SafetyLayer(SafetyConfig(enabled=safety), U_MAX, 5.0, drop_per_unit_mg_dl=50.0,
                        fasting_mg_dl=140.0, basal_u_per_min=0.01, carb_ratio_g_per_u=10.0)  # fmt: skip
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for k, value in enumerate(seq):
            rate = _through_the_layer(ctl, layer, k, value)
            assert math.isfinite(rate) and 0.0 <= rate <= U_MAX


def test_every_solver_fault_falls_back_to_a_safe_command() -> None:
    plan = draw_plan(FaultSpec(), 100, 5, np.random.default_rng(0))
    now = [0]
    for k, kind in enumerate(("solver_exception", "solver_status", "solver_timeout", "solver_nan")):
        plan.solver[5 * (k + 1)] = kind
    ctl = _controller(lambda problem: FaultyCFTOC(problem, plan, lambda: now[0]))
    sources, statuses = [], []
    for k in range(8):
        now[0] = 5 * k
        out = ctl.step(Tick(5.0 * k, 130.0))
        sources.append(out.source)
        statuses.append(out.diagnostics["solver_status"])
        assert 0.0 <= out.rate_u_per_min <= U_MAX
    assert sources[0] == "cftoc" and all(s.startswith("fallback") for s in sources[1:5])
    # the NaN fault is caught by the solution check, not by the injector
    assert statuses[4] == "optimal:nonfinite"


def test_hard_terminal_falls_back_to_the_softened_problem() -> None:
    res = run_closed_loop(ClosedLoopConfig(controller="mpc", days=1).with_cftoc(terminal="hard"))
    assert (res.trace.command_source == "fallback_soft").sum() > 0


@pytest.mark.slow
def test_phantom_meal_bolus_is_withheld_and_forgotten_meal_gets_none() -> None:
    spec = FaultSpec.parse("meal_phantom=1,meal_forgot=1")
    res = run_closed_loop(
        ClosedLoopConfig(
            controller="gp-mpc", days=2, scenario="random", seed=3, faults=spec,
            safety=SafetyConfig(bolus_upfront_fraction=0.6),
        )
    )  # fmt: skip
    phantom = [m for m in res.meals if not m.eaten]
    forgot = [m for m in res.meals if not m.announced]
    assert len(phantom) == 1 and len(forgot) == 1
    tr = res.trace.set_index("time_min")
    assert tr.bolus_u[forgot[0].minute] == 0.0
    assert tr.safety[phantom[0].minute + 30] == "bolus_withheld_no_rise"
    assert tr.bolus_u[phantom[0].minute + 30] == 0.0


@pytest.mark.slow
def test_fault_runs_are_deterministic() -> None:
    spec = FaultSpec.parse("all=1,cgm_gap=3,solver_nan=3")  # one fault per meal: 3 meals in a day
    a = run_closed_loop(ClosedLoopConfig(days=1, faults=spec, seed=9)).trace
    b = run_closed_loop(ClosedLoopConfig(days=1, faults=spec, seed=9)).trace
    assert (
        a.fault.tolist() == b.fault.tolist() and a.insulin_u_per_min.tolist() == b.insulin_u_per_min.tolist()
    )


@pytest.mark.parametrize("text", ["cgm_gap", "cgm_gap=x", "cgm_gap=-1", "teleport=3", "all=99999"])
def test_bad_fault_spec(text: str) -> None:
    with pytest.raises(InputError, match="faults"):
        FaultSpec.parse(text)


def test_fault_spec_all() -> None:
    spec = FaultSpec.parse("all=2,cgm_gap=5")
    assert spec.count("cgm_gap") == 5 and all(spec.count(k) >= 2 for k in KINDS)
    assert not FaultSpec.parse("none")


@pytest.mark.slow
def test_gate_keeps_a_child_out_of_hypoglycaemia_when_meals_are_not_eaten() -> None:
    """child#001 (the plant drops 101 mg/dl per unit), 3 days, 4 meals announced but not eaten:
    without the gate their boluses cause time < 54 (measured 21.6 %); with it, none (0.0 %, as
    fault-free)."""

    def lt54(safety: SafetyConfig, faults: str) -> float:
        settings = ControllerConfig(model="per-patient", reference_mg_dl=None)
        cfg = ClosedLoopConfig(patient="child#001", controller="gp-mpc", days=3, seed=1,
                               faults=FaultSpec.parse(faults), controller_settings=settings,
                               safety=safety)  # fmt: skip
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            m = run_closed_loop(cfg).metrics.set_index(["window", "metric"]).value
        return float(m["day_and_night", "pct_lt_54"])

    assert lt54(SafetyConfig(), "meal_phantom=4") > 1.0
    assert lt54(GATED, "meal_phantom=4") <= lt54(GATED, "none") + 0.5


@pytest.mark.slow
def test_forecast_suspend_softens_the_low_a_childs_cr_bolus_causes_hours_later() -> None:
    """child#008 (23.7 kg, CR 15), the paper's adult-sized meals, GP-MPC with the safety layer,
    2 days: without the forecast suspend the lunch bolus of day 1 (6 U for 90 g) takes it below 54
    mg/dl about 6 h later; with it, withholding basal in the hours before, the low is shorter and
    the time in range not lower: the rule does not buy the low's reduction with time in range. With
    the stored model of the converged linear fit: 4.5 % of the 2 days below 54 without, 3.1 % with
    (with the former model 2.1 and 0.0 %): the suspend softens the low, it cannot undo a bolus
    that large, so the test asserts the softening, not an absolute bound."""

    def run(forecast: bool) -> tuple[float, float, int]:
        cfg = ClosedLoopConfig(patient="child#008", controller="gp-mpc", days=2, seed=1,
                               safety=SafetyConfig(forecast_suspend=forecast))  # fmt: skip
        res = run_closed_loop(cfg)
        m = res.metrics.set_index(["window", "metric"]).value
        held = int((res.trace.safety == "forecast_low_suspend").sum())
        return float(m["day_and_night", "pct_lt_54"]), float(m["day_and_night", "pct_70_180"]), held

    without, with_ = run(False), run(True)
    assert without[0] > 1.0 and without[2] == 0
    assert with_[0] < without[0] and with_[2] > 0
    assert with_[1] >= without[1]


def test_insulin_on_board_is_what_the_activity_curve_has_still_to_deliver() -> None:
    """The closed form equals one minus the integral of the exponential activity curve
    ``S / tau^2 t (1 - t / td) exp(-t / tau)`` (computed by quadrature), from 1 at 0 to 0 at td."""
    from scipy.integrate import quad

    from study.safety.iob_guard import iob_fraction

    tp, td = 75.0, 300.0
    tau = tp * (1 - tp / td) / (1 - 2 * tp / td)
    a = 2 * tau / td
    s = 1 / (1 - a + (1 + a) * math.exp(-td / tau))

    def activity(t: float) -> float:
        return s / tau**2 * t * (1 - t / td) * math.exp(-t / tau)

    assert iob_fraction(0.0, tp, td) == 1.0 and iob_fraction(td, tp, td) == 0.0
    for t in (5.0, 30.0, 75.0, 150.0, 240.0, 299.0):
        assert iob_fraction(t, tp, td) == pytest.approx(1.0 - quad(activity, 0.0, t)[0], abs=1e-9)
    fractions = [iob_fraction(float(t), tp, td) for t in range(0, 301, 5)]
    assert all(b <= a for a, b in itertools.pairwise(fractions))


IOB = SafetyConfig(iob_limit=True)


def test_iob_limit_holds_insulin_the_glucose_seen_does_not_call_for() -> None:
    """Room = (G - target) / drop + COB / CR - IOB: a correction bolus at target leaves none, a
    high reading or an announced meal gives room, a meal taken as not eaten takes its room away,
    and a request below basal always passes."""
    basal = 0.01
    layer = SafetyLayer(IOB, U_MAX, 5.0, drop_per_unit_mg_dl=100.0, fasting_mg_dl=140.0,
                        basal_u_per_min=basal, carb_ratio_g_per_u=25.0)  # fmt: skip
    layer.screen(0.0, 140.0)
    layer.extra_bolus(1.0)
    assert layer.command(0.05, 140.0) == (pytest.approx(basal), "iob_limit")
    assert layer.command(0.005, 140.0) == (pytest.approx(0.005), "")
    high = SafetyLayer(IOB, U_MAX, 5.0, drop_per_unit_mg_dl=100.0, fasting_mg_dl=140.0,
                       basal_u_per_min=basal, carb_ratio_g_per_u=25.0)  # fmt: skip
    high.screen(0.0, 400.0)  # (400 - 140) / 100 = 2.6 U against 1 U on board
    high.extra_bolus(1.0)
    assert high.command(0.05, 400.0) == (pytest.approx(0.05), "")
    meal = SafetyLayer(IOB, U_MAX, 5.0, drop_per_unit_mg_dl=100.0, fasting_mg_dl=140.0,
                       basal_u_per_min=basal, carb_ratio_g_per_u=25.0)  # fmt: skip
    meal.screen(0.0, 140.0)
    assert meal.meal_bolus(0, 2.8, 75.0) == 2.8  # the meal bolus itself is the therapy's
    # 75 g / 25 = 3 U of carbohydrate cover against 2.8 U on board: 0.2 U, 0.04 U/min over 5 min
    assert meal.command(0.09, 140.0) == (pytest.approx(basal + 0.04), "iob_limit")
    guard = meal.iob
    assert guard is not None
    guard.not_eaten(0.0, 75.0)
    assert guard.rate_cap(5.0, 140.0) == pytest.approx(basal)
    with pytest.raises(ValueError, match="iob_limit"):
        SafetyLayer(IOB, U_MAX, 5.0, basal_u_per_min=basal)
    off = SafetyLayer(SafetyConfig(iob_limit=False), U_MAX, 5.0, basal_u_per_min=basal)
    off.screen(0.0, 140.0)
    off.extra_bolus(1.0)
    assert off.command(0.05, 140.0) == (pytest.approx(0.05), "")


def test_insulin_on_board_keeps_every_dose_until_it_has_acted_and_credits_a_suspension() -> None:
    """Doses leave the history by age, not by count (many small releases cannot push out a bolus
    still acting), and insulin withheld below basal counts as negative insulin on board."""
    from study.safety.iob_guard import IOBGuard, iob_fraction

    guard = IOBGuard(IOB, 5.0, 0.01, 100.0, carb_ratio_g_per_u=25.0, target_mg_dl=140.0)
    guard.dose(0.0, 5.0)
    for k in range(1, 100):
        guard.dose(k * 1.0, 0.001)
    guard.forget(150.0)
    iob, _ = guard.on_board(150.0)
    expected = 5.0 * iob_fraction(150.0, 75.0, 300.0) + sum(0.001 * iob_fraction(150.0 - k, 75.0, 300.0)
                                                            for k in range(1, 100))  # fmt: skip
    assert iob == pytest.approx(expected, rel=1e-12)
    guard.forget(400.0)
    assert guard.on_board(400.0)[0] == 0.0
    suspended = IOBGuard(IOB, 5.0, 0.01, 100.0, carb_ratio_g_per_u=25.0, target_mg_dl=140.0)
    for k in range(24):  # 2 h at zero: 1.2 U withheld
        suspended.dose(5.0 * k, -0.05)
    assert suspended.on_board(120.0)[0] < 0.0
    assert suspended.rate_cap(120.0, 140.0) > 0.01  # at target, room only from the credit


def test_the_tightest_cap_names_the_reason() -> None:
    """With the default layer (insulin-on-board limit on) a missing reading is reported as such;
    otherwise the tighter of the meal's budget and the insulin-on-board room names the hold."""
    basal = 0.01
    layer = SafetyLayer(SafetyConfig(), U_MAX, 5.0, drop_per_unit_mg_dl=100.0, fasting_mg_dl=140.0,
                        basal_u_per_min=basal, carb_ratio_g_per_u=25.0)  # fmt: skip
    layer.screen(0.0, math.nan)
    assert layer.command(0.05, 150.0) == (pytest.approx(basal), "no_cgm_basal")
    off = SafetyLayer(
        SafetyConfig(no_cgm_above_basal=False, iob_limit=False), U_MAX, 5.0, basal_u_per_min=basal
    )
    off.screen(0.0, math.nan)
    assert off.command(0.05, 150.0) == (pytest.approx(0.05), "")
    with pytest.raises(ValueError, match="iob_limit = false"):
        SafetyLayer(SafetyConfig(), U_MAX, 5.0, drop_per_unit_mg_dl=0.0, fasting_mg_dl=140.0,
                    basal_u_per_min=basal, carb_ratio_g_per_u=25.0)  # fmt: skip


def test_no_insulin_above_basal_without_an_accepted_reading() -> None:
    """A plan made on readings that are now missing or rejected adds nothing above basal (as AID
    systems drop a high temporary basal when the CGM data go stale); less than basal passes."""
    basal = 0.01
    layer = SafetyLayer(SafetyConfig(iob_limit=False), U_MAX, 5.0, basal_u_per_min=basal)
    layer.screen(0.0, math.nan)
    assert layer.command(0.05, 150.0) == (pytest.approx(basal), "no_cgm_basal")
    assert layer.command(0.004, 150.0) == (pytest.approx(0.004), "")
    layer.screen(5.0, 150.0)
    assert layer.command(0.05, 150.0) == (pytest.approx(0.05), "")
    off = SafetyLayer(SafetyConfig(enabled=False), U_MAX, 5.0, basal_u_per_min=basal)
    off.screen(0.0, math.nan)
    assert off.command(0.05, 150.0) == (pytest.approx(0.05), "")


def test_uncertain_meal_lets_the_filter_find_a_meal_not_eaten() -> None:
    """The filter told of a 60 g meal that never comes, readings at basal for 2 h: with the meal's
    variance (``meal_cv``) the gut states shrink towards the truth and the glucose estimate stays
    near the readings; without it (the paper's filter) the meal stays in the gut."""
    from study.control.estimator import DisturbanceEstimator, FilterConfig

    model = discretise()
    results = {}
    for cv in (0.0, 0.3):
        f = DisturbanceEstimator(model, 140.0, FilterConfig(meal_cv=cv))
        dx = np.zeros(12)
        dx[11] = model.meal_scale * 60.0
        var = np.zeros(12)
        var[11] = (cv * dx[11]) ** 2
        p_before = f.state.P[11, 11]
        f.add_impulse(dx, var if cv else None)
        assert f.state.P[11, 11] == pytest.approx(p_before + var[11])
        for _ in range(24):
            f.predict(0.0)
            f.update(140.0)
        results[cv] = (f.x[10] + f.x[11], abs(f.x[0]))
    assert results[0.3][0] < 0.7 * results[0.0][0]  # measured: 230 against 390 (gut states, mg/dl)
    assert results[0.3][1] < results[0.0][1]


def test_the_bolus_calculator_subtracts_the_net_insulin_on_board() -> None:
    """A second meal's CR dose 60 min after a 2 U bolus is reduced by what of it is still on board
    (iob_fraction of 60 min times 2 U), never below 0; a suspension is not made up. Without the
    insulin-on-board limit the calculator subtracts the same, and no rate is held."""
    from study.safety.iob_guard import iob_fraction

    def layer(subtract: bool, limit: bool = True, drop: float = 50.0) -> SafetyLayer:
        cfg = SafetyConfig(bolus_subtract_iob=subtract, iob_limit=limit)
        out = SafetyLayer(cfg, U_MAX, 5.0, drop_per_unit_mg_dl=drop, fasting_mg_dl=120.0,
                          basal_u_per_min=0.01, carb_ratio_g_per_u=10.0)  # fmt: skip
        out.screen(0.0, 150.0)
        return out

    left = 2.0 * iob_fraction(60.0, 75.0, 300.0)
    # the limit off: the patient's drop per unit is not needed (the loop passes none then)
    for on in (layer(True), layer(True, limit=False), layer(True, limit=False, drop=math.inf)):
        off = layer(False)
        assert on.meal_bolus(0, 2.0, 20.0) == pytest.approx(2.0) == off.meal_bolus(0, 2.0, 20.0)
        assert on.meal_bolus(60, 3.0, 30.0) == pytest.approx(3.0 - left)
        assert off.meal_bolus(60, 3.0, 30.0) == 3.0
        assert on.meal_bolus(65, 0.5, 5.0) == 0.0  # on board exceeds the dose
    suspended = layer(True)
    for t in range(0, 60, 5):
        suspended.screen(float(t), 150.0)
        suspended.command(0.0, 150.0)  # net insulin on board negative: basal withheld
    assert suspended.meal_bolus(60, 1.0, 10.0) == pytest.approx(1.0)
    limited, unlimited = layer(True), layer(True, limit=False)
    for guard in (limited, unlimited):
        guard.extra_bolus(2.0)  # on board: 2 U against the 0.6 U that 150 mg/dl justifies
    assert limited.command(U_MAX, 150.0) == (0.01, "iob_limit")
    assert unlimited.command(U_MAX, 150.0) == (U_MAX, "")


def test_a_closed_loop_runs_the_bolus_calculator_without_the_iob_limit() -> None:
    """A run with the calculator on and the limit off gives smaller meal boluses than without the
    calculator, where meals come while insulin is on board, and never larger ones."""
    runs = {}
    for subtract in (False, True):
        cfg = ClosedLoopConfig(controller="basal-bolus", days=1, scenario="random",
                               safety=SafetyConfig(bolus_subtract_iob=subtract, iob_limit=False))  # fmt: skip
        runs[subtract] = run_closed_loop(cfg).trace
    plain, subtracted = runs[False].bolus_u.to_numpy(), runs[True].bolus_u.to_numpy()
    given = plain > 0
    assert np.all(subtracted[given] <= plain[given] + 1e-12) and np.any(
        subtracted[given] < plain[given] - 0.05
    )
