"""The reports' shared parts: the provenance header, and the population report's paired claim
statistics and cohort table on data whose answer is known."""

from __future__ import annotations

import datetime as dt
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from paper_figures.population_report import claim_stats, cohort_table, with_insulin
from study.common.errors import InputError
from study.common.provenance import git_commit, header_lines
from study.experiments.claims import CLAIMS, Claim
from study.experiments.paper import RUNS
from study.sim.metrics import METRICS, WINDOWS


def test_header_has_date_commit_machine_and_versions() -> None:
    lines = header_lines(results_commit="abc", now=dt.datetime(2026, 1, 2, 3, 4, tzinfo=dt.UTC))
    text = "\n".join(lines)
    assert lines[0] == "- generated: 2026-01-02 03:04 UTC"
    assert f"- commit: `{git_commit()}`" in text and "- commit of the results: `abc`" in text
    assert "cores" in text and "numpy " in text and "clarabel " in text
    assert not any("commit of the results" in ln for ln in header_lines(results_commit=git_commit()))


def _pairs(diffs: dict[str, list[float]]) -> pd.DataFrame:
    n = len(next(iter(diffs.values())))
    frame = pd.DataFrame({"patient": [f"p{i}" for i in range(n)]})
    for claim in CLAIMS:
        d = diffs.get(claim.name, [0.0] * n)
        frame[f"{claim.column}|mpc"] = 50.0
        frame[f"{claim.column}|gp-mpc"] = [50.0 + x for x in d]
    return frame


@pytest.mark.slow  # scipy's exact Wilcoxon on 12 tied pairs: a permutation test of about 2 s
def test_claim_stats_judge_known_differences() -> None:
    n = 12
    pairs = _pairs({
        "less_hypo": [-1.0 - 0.1 * i for i in range(n)],  # GP-MPC lower for every patient: holds
        "less_hypo_overnight": [1.0] * n,  # GP-MPC higher for every patient: fails for all
        "lower_sd": [-1.0] * (n - 1) + [2.0],  # lower for all but p11
        "more_in_range": [0.0] * n,  # no difference at all
    })  # fmt: skip
    stats = claim_stats(pairs).set_index("claim")
    by = {c.name: stats.loc[c.text] for c in CLAIMS}
    assert by["less_hypo"]["holds (p < 0.05, CI excludes 0)"] == "yes"
    assert by["less_hypo"]["patients where it fails"] == "none"
    assert by["less_hypo_overnight"]["holds (p < 0.05, CI excludes 0)"] == "no"
    assert by["less_hypo_overnight"]["patients where it fails"].startswith(f"{n}: ")
    assert by["lower_sd"]["patients where it fails"] == "1: p11"
    assert by["more_in_range"]["ties (no difference)"] == n
    assert by["more_in_range"]["Wilcoxon p"] == "1"
    assert by["more_in_range"]["holds (p < 0.05, CI excludes 0)"] == "no"


def test_a_claim_whose_interval_reaches_zero_does_not_hold() -> None:
    """Most patients a little better, one much worse: the signed ranks say better (p < 0.05), the
    mean's bootstrap interval reaches below 0, so the claim does not hold (it did, when the
    interval's far end was checked instead of its near one)."""
    n = 26
    d = [1.0] * (n - 1) + [-20.0]
    pairs = _pairs({c.name: ([x * c.sign for x in d] if c.name in ("more_in_range", "lower_sd") else [0.0] * n)
                    for c in CLAIMS})  # fmt: skip
    stats = claim_stats(pairs).set_index("claim")
    for name in ("more_in_range", "lower_sd"):
        row = stats.loc[next(c.text for c in CLAIMS if c.name == name)]
        lo, hi = (float(x) for x in row["95 % CI"].strip("[]").split(","))
        assert float(row["Wilcoxon p"]) < 0.05 and lo < 0.0 < hi, row
        assert row["holds (p < 0.05, CI excludes 0)"] == "no"


def test_a_claim_holds_only_strictly_in_its_direction() -> None:
    lower = Claim(name="x", text="GP-MPC lower x", experiment="paper", window="overnight", metric="sd",
                  direction="lower", unit="mg/dl")  # fmt: skip
    assert lower.holds(mpc=2.0, gp_mpc=1.0) and not lower.holds(2.0, 2.0) and not lower.holds(1.0, 2.0)
    assert lower.column == "overnight:sd" and lower.difference(2.0, 1.5) == -0.5
    higher = Claim(name="y", text="GP-MPC higher y", experiment="paper", window="day_and_night",
                   metric="pct_70_180", direction="higher", unit="%")  # fmt: skip
    assert higher.holds(1.0, 2.0) and not higher.holds(2.0, 1.0)
    with pytest.raises(InputError, match=r"claim\.direction"):
        Claim(name="z", text="t", experiment="paper", window="overnight", metric="sd",
              direction="sideways", unit="1")  # type: ignore[arg-type]  # fmt: skip
    with pytest.raises(InputError, match=r"claim\.window"):
        Claim(name="z", text="t", experiment="paper", window="evening", metric="sd", direction="lower",
              unit="1")  # fmt: skip
    assert len({c.name for c in CLAIMS}) == len(CLAIMS)


def test_every_claim_names_a_real_metric_and_run() -> None:
    for claim in CLAIMS:
        assert claim.metric in dict(METRICS) and claim.window in WINDOWS
        assert {(claim.experiment, "mpc"), (claim.experiment, "gp-mpc")} <= set(RUNS)


def test_cohort_table_gives_each_controllers_insulin_per_day_from_its_traces(tmp_path: Path) -> None:
    # two adults' oref0 runs and one failed run: 0.01 U/min basal for a day (14.4 U) and a 5-U
    # bolus in the first; 0.02 U/min (28.8 U) in the second; the failed run has no trace
    ticks = 288
    rows = []
    for i, (basal_u_per_min, bolus_u) in enumerate([(0.01, 5.0), (0.02, 0.0)]):
        key = f"k{i}"
        (tmp_path / "runs" / key).mkdir(parents=True)
        bolus = np.zeros(ticks)
        bolus[10] = bolus_u
        pd.DataFrame({"insulin_u_per_min": basal_u_per_min, "bolus_u": bolus}, index=range(ticks)).to_csv(
            tmp_path / "runs" / key / "trace.csv", index=False
        )
        rows.append({"key": key, "patient": f"adult#00{i + 1}", "controller": "oref0", "failure_reason": ""})
    rows.append({"key": "k2", "patient": "adult#003", "controller": "oref0", "failure_reason": "crash"})
    summary = pd.DataFrame(rows)
    for column in ("day_and_night:pct_70_180", "day_and_night:pct_lt_70", "day_and_night:pct_lt_54",
                   "day_and_night:mean"):  # fmt: skip
        summary[column] = 50.0
    table = cohort_table(with_insulin(summary, tmp_path)).set_index("cohort")
    # the mean of 19.4 and 28.8 U/day; the bootstrap interval lies between the two patients
    assert table.loc["adult", "insulin U/day mean [95 % CI]"].startswith("24.1 [")
    assert table.loc["adult", "n"] == 2 and "glucose mg/dl mean [95 % CI]" in table.columns


def _gp_trace(predict: str) -> pd.DataFrame:
    """Three days of ticks: k_IS a daily sine, the training value its mirror, and the GP's
    prediction either exactly the value later observed or its mean."""
    t = np.arange(0, 3 * 1440, 5, dtype=float)
    k_is = 1.0 + 0.2 * np.sin(2 * np.pi * t / 1440)
    value = -(k_is - 1.0)  # the point formed at tick t is for t - 5
    train_value = np.r_[np.nan, value[:-1]]
    gp = value if predict == "exact" else np.full(len(t), float(np.mean(value[288:])))
    return pd.DataFrame({
        "time_min": t, "k_is": k_is, "gp_mean_mg_dl_per_min": gp, "train_time_min": t - 5.0,
        "train_value_mg_dl_per_min": train_value, "train_kept": np.r_[False, np.ones(len(t) - 1, dtype=bool)],
    })  # fmt: skip


def test_gp_stats_score_the_prediction_out_of_sample() -> None:
    from paper_figures.population_report import gp_run_stats

    exact = gp_run_stats(_gp_trace("exact"))
    assert exact["r2"] == pytest.approx(1.0) and exact["r_k_is"] == pytest.approx(-1.0)
    # a pure daily rhythm: its 30-min profile explains nearly all of it (within a bin it still moves)
    assert 0.95 < exact["r2_time_of_day"] <= 1.0
    assert exact["kept_per_day"] == pytest.approx(288.0) and exact["sd_seen"] == pytest.approx(
        0.2 / np.sqrt(2), rel=1e-2
    )
    flat = gp_run_stats(_gp_trace("mean"))
    assert abs(flat["r2"]) < 0.01 and flat["sd_predicted"] == 0.0 and np.isnan(flat["r_k_is"])
