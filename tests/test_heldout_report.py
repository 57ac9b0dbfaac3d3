"""The held-out report on a small held-out sweep run here: profiles as labels, checks that say
"not run" for a missing baseline, and the refusal of tuning seeds."""

from __future__ import annotations

import io
import json
from pathlib import Path

import pandas as pd
import pytest

from paper_figures import heldout_report, tuning_record
from paper_figures.heldout_report import TREATED, build_report, checks, gp_points, labelled_runs
from paper_figures.paths import TUNING_RECORD
from study.common.errors import InputError
from study.experiments.sweep import parse_sweep, run_sweep
from study.sim.profiles import ABLATIONS, ControllerProfile, Setting, ablation_name, get_profile

SWEEP = (
    '[sweep]\npatients = ["adult#001"]\ncontrollers = ["basal-bolus", "mpc", "gp-mpc"]\n'
    'scenarios = ["everyday"]\ndays = 1\npath = "native"\nsolvers = ["PIQP"]\nmeal_sizes = ["weight"]\n'
    'safety = true\nprofile = ["paper", "clinical"]\nseeds = [SEED]\n'
)


@pytest.fixture(scope="module")
def heldout(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("heldout")
    run_sweep(parse_sweep(SWEEP.replace("SEED", "103")), out, jobs=1, stream=io.StringIO())
    return out


@pytest.fixture(scope="module")
def ablation(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The GP-MPC under each departure of clinical alone, on the days of ``heldout``."""
    out = tmp_path_factory.mktemp("ablation")
    profiles = ", ".join(f'"{name}"' for name in ABLATIONS)
    text = SWEEP.replace("SEED", "103").replace('["paper", "clinical"]', f"[{profiles}]")
    text = text.replace('["basal-bolus", "mpc", "gp-mpc"]', '["gp-mpc"]')
    run_sweep(parse_sweep(text), out, jobs=1, stream=io.StringIO())
    return out


@pytest.mark.slow
def test_each_mpc_is_labelled_with_its_profile_and_a_baseline_runs_once(heldout: Path) -> None:
    runs = labelled_runs([heldout, heldout])  # the same folder twice: each run counts once
    assert sorted(runs.controller) == [
        "basal-bolus",
        "gp-mpc clinical",
        "gp-mpc paper",
        "mpc clinical",
        "mpc paper",
    ]


@pytest.mark.slow
def test_the_report_checks_what_it_has_and_says_what_was_not_run(heldout: Path, tmp_path: Path) -> None:
    tuning = {
        "tuning_scenarios": ["random"], "seeds": [1], "patients": "all",
        "limits": {"pct_lt_54": 1.0, "pct_lt_70": 4.0}, "choice": {"reference_mg_dl": 110.0},
        "steps": [{"lever": "reference_mg_dl", "chosen": 110.0, "candidates": [
            {"lever": "reference_mg_dl", "value": v, "pct_70_180": 90.0, "worst_cell_pct_70_180": 80.0,
             "max_cell_pct_lt_54": 0.0, "max_cell_pct_lt_70": 1.0, "inadmissible_cells": [], "runs": 90}
            for v in (None, 110.0)]}],
    }  # fmt: skip
    (tmp_path / "tuning.json").write_text(json.dumps(tuning))
    patients = build_report([heldout], tmp_path / "tuning.json", tmp_path / "out")
    rows = pd.DataFrame(checks(patients))
    one = rows[rows.item == 1]
    assert set(one[one.what.str.contains("oref")].verdict) == {"not run"}
    bb = one[one.what.str.contains("basal-bolus")]
    assert len(bb) == 1 and bb.verdict.iloc[0] in ("met", "NOT met")
    mine = patients[patients.controller == TREATED]
    margin = float(mine.time_70_180_pct.iloc[0]) - float(
        patients[patients.controller == "basal-bolus"].time_70_180_pct.iloc[0]
    )
    assert bb.verdict.iloc[0] == ("met" if margin >= 0 else "NOT met")
    assert f"{margin:+.2f} pp" in bb.figure.iloc[0]
    for figure, verdict in zip(rows[rows.item == 3].figure, rows[rows.item == 3].verdict, strict=True):
        assert figure.count("(adult#001)") + figure.count("(none)") == 2, (
            figure
        )  # each worst names its patient
        assert (verdict == "met") == ("; 0 of 1 patients over" in figure), figure
    five = rows[rows.item == 5]
    assert set(five.what) == {
        "gp-mpc paper minus mpc paper, every scenario pooled: >= +1 pp, CI above 0",
        "gp-mpc clinical minus mpc clinical, every scenario pooled: >= +1 pp, CI above 0",
    }
    for figure, verdict in zip(five.figure, five.verdict, strict=True):  # one patient: the CI is the mean
        mean = float(figure.split(" pp")[0])
        assert verdict == ("met" if mean >= 1.0 and mean > 0 else "NOT met"), figure
    text = (tmp_path / "out" / "REPORT.md").read_text()
    assert "## The tuning (tuning data, not held out)" in text and "Choice: `reference_mg_dl = 110.0`" in text
    # make tuning's table of the same record, which is committed with the profile
    assert (
        tuning_record.main(["--tuning", str(tmp_path / "tuning.json"), "--out", str(tmp_path / "r.csv")]) == 0
    )
    written = pd.read_csv(tmp_path / "r.csv")
    assert written.value.tolist() == ["gb", "110.0"] and written.chosen.fillna("").tolist() == ["", "yes"]
    assert pd.read_csv(tmp_path / "out" / "tuning.csv").equals(written)


def test_a_tuning_seed_is_refused(tmp_path: Path) -> None:
    folder = tmp_path / "tuned"
    folder.mkdir()
    key = "0123456789abcdef"
    (folder / "summary.csv").write_text(
        "key,patient,controller,scenario,seed,sensitivity,meal_size,days,failure_reason\n"
        f"{key},adult#001,gp-mpc,everyday,1,paper,weight,1,\n"
    )
    with pytest.raises(InputError, match=r"^results: .*seeds \[1\] are not held out \(101, 102"):
        labelled_runs([folder])


def test_the_gp_is_judged_on_points_formed_after_its_prediction() -> None:
    """The point of time t is formed at the tick after t; the prediction for t was made at t."""
    trace = pd.DataFrame({
        "time_min": [0.0, 5.0, 10.0, 15.0],
        "gp_mean_mg_dl_per_min": [0.1, 0.2, 0.3, 0.4],
        "train_time_min": [float("nan"), 0.0, 5.0, 10.0],
        "train_value_mg_dl_per_min": [float("nan"), 1.0, 2.0, 3.0],
        "train_kept": [False, True, False, True],
    })  # fmt: skip
    mean, value = gp_points(trace)
    assert mean.tolist() == [0.1, 0.3] and value.tolist() == [1.0, 3.0]


def test_the_horizon_end_prediction_is_scored_against_the_point_formed_at_its_time() -> None:
    """A prediction made at t for t + 10 min meets the point of time t + 10, formed at t + 15."""
    trace = pd.DataFrame({
        "time_min": [0.0, 5.0, 10.0, 15.0, 20.0],
        "gp_mean_end_mg_dl_per_min": [0.1, 0.2, 0.3, 0.4, 0.5],
        "train_time_min": [float("nan"), 0.0, 5.0, 10.0, 15.0],
        "train_value_mg_dl_per_min": [float("nan"), 1.0, 2.0, 3.0, 4.0],
        "train_kept": [False, True, True, True, True],
    })  # fmt: skip
    mean, value = gp_points(trace, "gp_mean_end_mg_dl_per_min", lead_min=10.0)
    assert mean.tolist() == [0.1, 0.2] and value.tolist() == [3.0, 4.0]


@pytest.mark.slow
def test_the_report_holds_the_gps_fit_per_profile_and_patient(heldout: Path, tmp_path: Path) -> None:
    build_report([heldout], None, tmp_path)
    fit = pd.read_csv(tmp_path / "gp_fit.csv")
    assert sorted(fit.controller) == ["gp-mpc clinical", "gp-mpc paper"]
    assert (fit.points > 0).all() and (fit.r2_one_step <= 1.0).all()
    assert fit.r2_horizon_end.notna().all() and (fit.r2_horizon_end <= 1.0).all()
    # no ablation runs given: with several departures each is a row "not run alone"; with one,
    # clinical is paper with it alone, so its own runs are the ablation's
    runs = labelled_runs([heldout])
    two = ControllerProfile("clinical", "two departures", (*get_profile("clinical").own, Setting(
        "reference_mg_dl", 120.0, "a second departure")), base="paper")  # fmt: skip
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(
            heldout_report, "get_profile", lambda name: two if name == "clinical" else get_profile(name)
        )
        several = heldout_report.ablation_table(runs)
    assert several.departure.tolist() == [f"{s.path} = {s.value}" for s in two.own]
    assert set(several.figure) == {"not run alone"} and several.patients.tolist() == [0, 0]
    table = pd.read_csv(tmp_path / "ablation.csv")
    if len(get_profile("clinical").own) == 1:
        tir = runs.set_index("controller").time_70_180_pct
        assert table.scenario.tolist() == ["everyday", "all"] and (table.patients == 1).all()
        assert table.delta_70_180_pp.iloc[0] == pytest.approx(
            tir["gp-mpc clinical"] - tir["gp-mpc paper"], abs=0.006
        )
    # no tuning.json: the committed record of the tuning that chose the profile
    text = (tmp_path / "REPORT.md").read_text()
    assert "the committed record of the tuning" in text and "tuning_record.csv" in text
    record = pd.read_csv(tmp_path / "tuning.csv")
    assert record.equals(pd.read_csv(TUNING_RECORD)) and (record.chosen == "yes").any()


def test_the_readme_block_is_what_the_heldout_report_gives() -> None:
    from paper_figures import heldout_block

    if not heldout_block.CHECKS.exists():
        pytest.skip("the held-out report is not generated here (make heldout)")
    assert heldout_block.BLOCK.current() == heldout_block.block_from_report()


@pytest.mark.slow
def test_the_ablation_is_each_departure_alone_minus_the_paper_on_the_days_both_ran(
    heldout: Path, ablation: Path, tmp_path: Path
) -> None:
    """A seed the paper profile ran and the ablation did not (104 here) stays out of the difference."""
    extra = tmp_path / "extra"
    text = SWEEP.replace("SEED", "104").replace('["paper", "clinical"]', '["paper"]')
    run_sweep(parse_sweep(text.replace('["basal-bolus", "mpc", "gp-mpc"]', '["gp-mpc"]')), extra, jobs=1,
              stream=io.StringIO())  # fmt: skip
    patients = build_report([heldout, ablation, extra], None, tmp_path / "out")
    table = pd.read_csv(tmp_path / "out" / "ablation.csv")
    runs = labelled_runs([heldout, ablation])
    for setting in get_profile("clinical").own:
        rows = table[table.departure == f"{setting.path} = {setting.value}"]
        assert rows.scenario.tolist() == ["everyday", "all"] and (rows.patients == 1).all()
        tir = runs.set_index("controller").time_70_180_pct  # seed 103 alone
        delta = tir[f"gp-mpc {ablation_name(setting)}"] - tir["gp-mpc paper"]
        assert rows.delta_70_180_pp.iloc[0] == pytest.approx(delta, abs=0.006)  # table rounds to 0.01
    # the ablation's runs are in its table only: the checks and cohorts are of the profiles run
    assert not any("+" in c for c in patients.controller)
    assert int(patients[patients.controller == "gp-mpc paper"].seeds.iloc[0]) == 2  # 103 and 104


def test_a_seed_seen_while_tuning_is_refused(tmp_path: Path) -> None:
    folder = tmp_path / "seen"
    folder.mkdir()
    (folder / "summary.csv").write_text(
        "key,patient,controller,scenario,seed,sensitivity,meal_size,days,failure_reason\n"
        "0123456789abcdef,adult#001,gp-mpc,everyday,101,paper,weight,1,\n"
        "0123456789abcdf0,adult#001,gp-mpc,everyday,102,paper,weight,1,\n"
    )
    with pytest.raises(InputError, match=r"^results: .*seeds \[101, 102\] were seen while tuning"):
        labelled_runs([folder])
