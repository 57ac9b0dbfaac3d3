"""The closed loop end to end: the paper's claims, the unannounced meal, determinism, fallbacks."""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from cli_helpers import assert_bad_input, study, study_here

from study.control.interface import Tick
from study.control.lunze import discretise
from study.control.mpc import ControllerConfig, MPCController
from study.sim.loop import ClosedLoopConfig, ClosedLoopResult, run_closed_loop
from study.sim.results import TIMING_COLUMNS, TRACE_COLUMNS


def _run(**kw: object) -> ClosedLoopResult:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return run_closed_loop(ClosedLoopConfig(**kw))  # type: ignore[arg-type]


@pytest.fixture(scope="module")
def paper_runs(paper_results: dict[tuple[str, str], ClosedLoopResult]) -> dict[str, ClosedLoopResult]:
    return {c: paper_results["paper", c] for c in ("mpc", "gp-mpc")}


def _metric(res: ClosedLoopResult, window: str, metric: str) -> float:
    m = res.metrics.set_index(["window", "metric"]).value
    return float(m[window, metric])


def test_paper_claims_hold(paper_runs: dict[str, ClosedLoopResult]) -> None:
    mpc, gp = paper_runs["mpc"], paper_runs["gp-mpc"]
    for window in ("day_and_night", "overnight"):
        assert _metric(gp, window, "pct_lt_70") < _metric(mpc, window, "pct_lt_70")
    assert _metric(gp, "day_and_night", "sd") < _metric(mpc, "day_and_night", "sd")
    assert _metric(gp, "day_and_night", "pct_70_180") > _metric(mpc, "day_and_night", "pct_70_180")


def test_trace_schema_and_bookkeeping(paper_runs: dict[str, ClosedLoopResult]) -> None:
    tr = paper_runs["gp-mpc"].trace
    assert set(TRACE_COLUMNS) <= set(tr.columns)
    assert len(tr) == 7 * 288 and (np.diff(tr.time_min) == 5).all()
    assert tr.cho_g.sum() == pytest.approx(sum(m.grams for m in paper_runs["gp-mpc"].meals))
    assert tr.announced_g.sum() == tr.cho_g.sum()
    assert tr.bolus_u.sum() == pytest.approx(tr.announced_g.sum() / 10.0)  # adult#001's CR is 10 g/U
    assert (tr.insulin_u_per_min >= 0).all() and (tr.insulin_u_per_min <= 0.1 + 1e-12).all()
    assert (tr.solver_status == "optimal").all()
    assert set(tr.train_reason) <= {"kept", "meal", "range", "none"}
    kept = tr[tr.train_kept]
    assert (kept.train_value_mg_dl_per_min.abs() <= 2).all() and len(kept) > 200
    # the GP learned a night-time (sensitive) dip: its mean at 02:00 on day 7 is negative
    late = tr[tr.time_min == 6 * 1440 + 120]
    assert float(late.gp_mean_mg_dl_per_min.iloc[0]) < -0.3
    assert (paper_runs["mpc"].trace.gp_mean_mg_dl_per_min == 0).all()


def test_unannounced_meal_is_discarded_and_does_not_change_next_day(
    paper_runs: dict[str, ClosedLoopResult], paper_results: dict[tuple[str, str], ClosedLoopResult]
) -> None:
    un = paper_results["paper-unannounced", "gp-mpc"]
    tr = un.trace
    meal = next(m for m in un.meals if not m.announced)
    assert meal.minute == 2 * 1440 + 9 * 60 and meal.grams == 60
    assert tr.loc[tr.time_min == meal.minute, "announced_g"].iloc[0] == 0
    assert tr.bolus_u[tr.time_min == meal.minute].iloc[0] == 0
    # from 30 min after the meal to the next (announced) meal, the points it corrupts are discarded
    win = tr[(tr.train_time_min >= meal.minute + 30) & (tr.train_time_min < meal.minute + 210)]
    assert (win.train_reason == "range").mean() >= 0.8
    assert not win[win.train_value_mg_dl_per_min > 2].train_kept.any()

    def insulin_06_12_day4(res: ClosedLoopResult) -> float:
        t = res.trace
        w = t[(t.time_min >= 3 * 1440 + 360) & (t.time_min < 3 * 1440 + 720)]
        return float((w.insulin_u_per_min * 5 + w.bolus_u).sum())

    ref = insulin_06_12_day4(paper_runs["gp-mpc"])
    assert abs(insulin_06_12_day4(un) - ref) <= 0.10 * ref


@pytest.mark.slow
def test_same_configuration_same_results() -> None:
    a = _run(controller="gp-mpc", scenario="random", days=1, seed=5).trace
    b = _run(controller="gp-mpc", scenario="random", days=1, seed=5).trace
    c = _run(controller="gp-mpc", scenario="random", days=1, seed=6).trace
    cols = [col for col in a.columns if col not in TIMING_COLUMNS]
    pd.testing.assert_frame_equal(a[cols], b[cols], check_exact=True)  # bit for bit, not to a tolerance
    assert not np.allclose(a.cgm_mg_dl, c.cgm_mg_dl)


@pytest.mark.slow
def test_random_scenario_follows_the_papers_rules() -> None:
    res = _run(controller="mpc", scenario="random", days=3, seed=11)
    for m in res.meals:
        tod, grams = m.minute % 1440, m.grams
        assert m.minute % 5 == 0
        assert (
            (420 <= tod <= 540 and 40 <= grams <= 60)
            or (720 <= tod <= 840 and 60 <= grams <= 90)
            or (1080 <= tod <= 1200 and 60 <= grams <= 90)
        )
    assert len(res.meals) == 9


@pytest.mark.slow
def test_hard_terminal_falls_back_safely() -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        res = run_closed_loop(
            ClosedLoopConfig(controller="mpc", scenario="paper", days=2).with_cftoc(terminal="hard")
        )
    tr = res.trace
    fallback = tr[tr.command_source != "cftoc"]
    assert len(fallback) > 0 and (tr.solver_status[tr.command_source != "cftoc"] != "optimal").all()
    assert (tr.insulin_u_per_min >= 0).all() and (tr.insulin_u_per_min <= 0.1 + 1e-12).all()
    # a glucose-dependent fallback never delivers basal while the CGM is below the reference
    safe = tr[tr.command_source.isin(["fallback_basal", "fallback_suspend"])]
    assert not ((safe.command_source == "fallback_basal") & (safe.cgm_mg_dl < 122)).any()


def test_controller_survives_missing_and_absurd_readings() -> None:
    model = discretise()
    ctl = MPCController(model, 0.02112, 138.56, 122.0, cfg=ControllerConfig())
    for k, cgm in enumerate([120.0, math.nan, 130.0, math.inf, -5.0, 1e6, 90.0]):
        out = ctl.step(Tick(5.0 * k, cgm, "ok" if math.isfinite(cgm) else "missing"))
        assert math.isfinite(out.rate_u_per_min) and 0.0 <= out.rate_u_per_min <= 0.1


@pytest.mark.slow
def test_cli_run_writes_the_three_files(tmp_path: Path) -> None:
    out = tmp_path / "run"
    r = study(["run", "--controller", "mpc", "--scenario", "random", "--days", "1", "--out", str(out)])
    assert r.returncode == 0, r.stderr
    assert sorted(p.name for p in out.iterdir()) == ["metrics.csv", "run.json", "trace.csv"]
    assert len(pd.read_csv(out / "trace.csv")) == 288


def test_each_meal_fault_is_in_the_trace_at_its_meals_start() -> None:
    from study.sim.faults import FaultSpec

    cfg = ClosedLoopConfig(controller="basal-bolus", days=1,
                           faults=FaultSpec.parse("meal_forgot=1,meal_phantom=1,meal_size=1"))  # fmt: skip
    res = run_closed_loop(cfg)
    marked = res.trace[res.trace.fault != ""]
    # what each faulted meal became (run.meals are after the faults): the kind at its start's tick
    became = {m.minute: ("meal_forgot" if not m.announced else "meal_phantom" if not m.eaten
                         else "meal_size" if m.announced_grams is not None else "") for m in res.meals}  # fmt: skip
    assert dict(zip(marked.time_min.astype(int), marked.fault, strict=True)) == {
        t: k for t, k in became.items() if k
    }
    assert sorted(marked.fault) == ["meal_forgot", "meal_phantom", "meal_size"]


@pytest.mark.slow
def test_cli_run_options_reach_the_run(tmp_path: Path) -> None:
    """Faults, safety, bolus gate, model and QP path typed on the command line are what ran."""
    out = tmp_path / "run"
    r = study([
        "run", "--controller", "gp-mpc", "--scenario", "random", "--days", "1", "--faults", "cgm_gap=3",
        "--bolus-floor", "90", "--model", "per-patient", "--path", "native", "--solver", "PROXQP",
        "--out", str(out),
    ])  # fmt: skip
    assert r.returncode == 0, r.stderr
    tr = pd.read_csv(out / "trace.csv", keep_default_na=False)
    assert (tr.fault == "cgm_gap").sum() >= 3
    run = (out / "run.json").read_text()
    for text in ('"per-patient"', '"native"', '"bolus_fasting_floor_mg_dl": 90.0', '"cgm_gap"'):
        assert text in run, text
    off = tmp_path / "off"
    r = study(["run", "--controller", "mpc", "--scenario", "random", "--days", "1", "--safety", "off",
               "--out", str(off)])  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert '"enabled": false' in (off / "run.json").read_text()


@pytest.mark.parametrize(
    ("args", "field"),
    [
        (["--controller", "pid"], "controller"),
        (["--controller", "mpc", "--scenario", "holiday"], "scenario"),
        (["--controller", "mpc", "--days", "0"], "days"),
        (["--controller", "mpc", "--days", "9"], "days"),
        (["--controller", "mpc", "--seed", "-3"], "seed"),
        (["--controller", "mpc", "--solver", "NOSUCH"], "solver"),
        (["--controller", "mpc", "--terminal", "firm"], "terminal"),
        (["--controller", "mpc", "--reference", "999"], "reference"),
        (["--controller", "mpc", "--patient", "adult#077"], "patient"),
        (["--controller", "mpc", "--sensitivity", "nope"], "sensitivity"),
        (["--controller", "mpc", "--faults", "cgm_gap=x"], "faults"),
        (["--controller", "mpc", "--faults", "teleport=3"], "faults"),
        (["--controller", "mpc", "--split-bolus", "0"], "split-bolus"),
        (["--controller", "mpc", "--bolus-floor", "10"], "bolus-floor"),
        (["--controller", "mpc", "--model", "magic"], "model"),
        (["--controller", "mpc", "--path", "gpu"], "path"),
        (["--controller", "mpc", "--path", "native", "--solver", "SCS"], "path"),
        (["--controller", "mpc", "--safety", "maybe"], "safety"),
        (["--controller", "mpc", "--safety", "off", "--bolus-floor", "70"], "bolus_fasting_floor"),
        (["--controller", "mpc", "--safety", "off", "--split-bolus", "0.5"], "bolus_upfront_fraction"),
    ],
)
def test_cli_run_bad_input(tmp_path: Path, args: list[str], field: str) -> None:
    out = tmp_path / "run"
    r = study_here(["run", *args, "--out", str(out)])
    assert_bad_input(r, field)
    assert not out.exists()
