"""The paper study's measurements on traces, against hand-computed series."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from study.experiments.analysis import (
    infeasible_steps,
    seed_spread,
    unannounced_effect,
    zero_insulin_after_boluses,
)


def _trace(n: int = 12 * 24 * 2) -> pd.DataFrame:
    t = 5.0 * np.arange(n)
    return pd.DataFrame({
        "time_min": t, "insulin_u_per_min": np.full(n, 0.02), "bolus_u": np.zeros(n), "gp_mean_mg_dl_per_min": np.zeros(n),
        "train_time_min": t - 5.0, "train_value_mg_dl_per_min": np.zeros(n), "train_kept": np.ones(n, dtype=bool),
        "train_reason": ["kept"] * n, "solver_status": ["optimal"] * n,
    })  # fmt: skip


def test_zero_insulin_after_boluses_counts_ticks_per_bolus() -> None:
    tr = _trace()
    tr.loc[[10, 100], "bolus_u"] = 5.0
    tr.loc[12:17, "insulin_u_per_min"] = 0.0  # 6 ticks = 30 min within 3 h of the first bolus
    tr.loc[100 + 36 :, "insulin_u_per_min"] = 0.0  # from 3 h after the second bolus on: not counted
    assert zero_insulin_after_boluses(tr) == pytest.approx((30.0 + 0.0) / 2)
    assert math.isnan(zero_insulin_after_boluses(_trace()))


def test_infeasible_steps_count_non_optimal_primary_solves() -> None:
    tr = _trace()
    tr.loc[[3, 4, 9], "solver_status"] = ["infeasible->soft", "infeasible", "user_limit"]
    assert infeasible_steps(tr) == 3


def test_seed_spread() -> None:
    rows = [("c", "mpc", s, "day_and_night", "pct_70_180", v) for s, v in ((1, 80.0), (2, 90.0), (3, 85.0))]
    m = pd.DataFrame(rows, columns=["configuration", "controller", "seed", "window", "metric", "value"])
    out = seed_spread(m).iloc[0]
    assert (out["mean"], out["min"], out["max"], out["n"]) == (85.0, 80.0, 90.0, 3)
    assert out["sd"] == pytest.approx(5.0)


def test_unannounced_effect_excludes_boluses_and_lists_kept_corrupted_points() -> None:
    a, u = _trace(), _trace()
    meal = 540.0  # 09:00 of day 1; the next day starts at 1440
    u.loc[u.time_min >= 1440, "insulin_u_per_min"] = 0.022  # +10 % controller insulin the next day
    a.loc[a.time_min == 1800, "bolus_u"] = u.loc[u.time_min == 1800, "bolus_u"] = 7.0
    u.loc[u.time_min >= 1440, "gp_mean_mg_dl_per_min"] = 0.3
    after = (u.train_time_min >= meal) & (u.train_time_min < meal + 360)
    u.loc[after, "train_value_mg_dl_per_min"] = 3.0
    u.loc[after, "train_kept"] = False
    u.loc[after, "train_reason"] = "range"
    first = u.index[after][0]
    u.loc[first, ["train_value_mg_dl_per_min", "train_kept", "train_reason"]] = [1.9, True, "kept"]
    eff = unannounced_effect(a, u, meal)
    assert eff["controller_insulin_u_announced"] == pytest.approx(0.02 * 1440)
    assert eff["controller_insulin_change_pct"] == pytest.approx(10.0)
    assert (eff["gp_mean_announced"], eff["gp_mean_unannounced"]) == (0.0, pytest.approx(0.3))
    assert eff["points_after_meal"] == 72 and eff["points_discarded_range"] == 71
    assert eff["corrupted_points_kept"] == 1 and eff["corrupted_values_kept"] == [1.9]


def test_identified_model_predicts_the_horizon_better_than_the_printed_one() -> None:
    """adult#001, one day: the 150-min prediction along the run, from the filter's estimate with
    the inputs really applied; the identified model's error must be well below the printed one's."""
    from dataclasses import replace

    from study.experiments.paper import experiment_config
    from study.experiments.prediction import prediction_rmse

    printed = replace(experiment_config("paper", "mpc", "printed"), days=1)
    identified = replace(experiment_config("paper", "mpc", "identified-table-i"), days=1)
    (rmse_p, n_p), (rmse_i, n_i) = prediction_rmse(printed), prediction_rmse(identified)
    assert n_p == n_i == 288 - 30
    assert np.isfinite(rmse_p) and rmse_i < 0.5 * rmse_p


def test_persistence_is_the_reading_against_the_glucose_one_horizon_later() -> None:
    """The persistence errors are the trace's readings minus its glucose 2 h later, and the
    identified model beats persistence on held-out days (adult#001, 1 day); both RMSEs are taken
    over the same ticks, those with an accepted reading."""
    from paper_figures.prediction_report import run_config
    from study.experiments.prediction import HorizonErrors, horizon_errors_by_inputs
    from study.sim.loop import run_closed_loop

    cfg = run_config("adult#001", "mpc", days=1)
    both = horizon_errors_by_inputs(cfg, 120.0)
    errors = both["plan"]
    tr = run_closed_loop(cfg).trace
    steps = 24
    expected = tr.cgm_mg_dl.to_numpy()[:-steps] - tr.bg_mg_dl.to_numpy()[steps:]
    np.testing.assert_allclose(errors.persistence_mg_dl, expected, rtol=0, atol=1e-9)
    assert len(errors.time_min) == 288 - steps and (tr.sensor == "ok").all()
    model, persistence, ticks = errors.rmse()
    assert ticks == 288 - steps and model < persistence
    # knowing the meals and boluses to come (the applied inputs) predicts better than the plan does
    known, _, _ = both["applied"].rmse()
    assert known < 0.8 * model
    np.testing.assert_array_equal(both["applied"].persistence_mg_dl, errors.persistence_mg_dl)
    gap = HorizonErrors(np.arange(3.0), np.array([1.0, 100.0, 1.0]), np.array([2.0, np.nan, 2.0]))
    assert gap.rmse() == (1.0, 2.0, 2)  # the tick without a reading counts for neither


def test_a_rejected_reading_has_no_prediction_and_no_persistence() -> None:
    """With a CGM gap the controller skips the solve at the gap's ticks: there both errors are NaN,
    and every other tick keeps the prediction it had (the solves line up with the ticks)."""
    from dataclasses import replace

    from paper_figures.prediction_report import run_config
    from study.experiments.prediction import horizon_errors
    from study.sim.faults import FaultSpec

    cfg = run_config("adult#001", "mpc", days=1)
    plain = horizon_errors(cfg, 120.0)
    gapped = horizon_errors(replace(cfg, faults=FaultSpec.parse("cgm_gap=1")), 120.0)
    missing = np.isnan(gapped.persistence_mg_dl)
    assert missing.sum() >= 1
    np.testing.assert_array_equal(np.isnan(gapped.model_mg_dl), missing)
    # a prediction ending before the gap is the same in both runs (it uses the inputs applied up to
    # its end, which differ from the gap on)
    same = int(np.argmax(missing)) - 24
    assert same > 0
    np.testing.assert_allclose(gapped.model_mg_dl[:same], plain.model_mg_dl[:same], rtol=0, atol=1e-9)


def test_the_prediction_report_counts_the_patients_meeting_the_target() -> None:
    from paper_figures.prediction_report import report

    frame = pd.DataFrame({
        "key": ["a", "b", "c", "d"], "patient": ["p1", "p1", "p2", "p2"],
        "controller": ["mpc", "gp-mpc", "mpc", "gp-mpc"], "model_rmse_mg_dl": [10.0, 20.0, 30.0, 12.0],
        "persistence_rmse_mg_dl": [40.0, 30.0, 40.0, 40.0], "ticks": [100] * 4,
        "known_inputs_rmse_mg_dl": [5.0, 6.0, 7.0, 8.0],
    })  # fmt: skip
    text = report(frame)
    summary = text.split("## Summary")[1].split("## Per patient")[0]
    assert "| mpc | 1 of 2 | 0.5 | 0.75 | p2 |" in summary
    assert "| gp-mpc | 1 of 2 | 0.483 | 0.667 | p1 |" in summary
