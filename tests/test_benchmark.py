"""The benchmark: the report's statistics on small synthetic tables (consensus flags at the targets'
edges, seeded bootstrap CIs, Wilcoxon against scipy, ranks), the quick tier against its golden
metrics (tests/golden/benchmark_quick.csv, written only by `make golden`), a controller of the
user's own registered and benchmarked, and the bad-input contract."""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from cli_helpers import assert_bad_input, study_here
from scipy.stats import wilcoxon

import study.sim.loop as loop
from paper_figures import benchmark_report as br
from paper_figures.cli import run_main
from paper_figures.make_golden_benchmark import RUN_COLUMNS, golden_rows, off_tolerance
from paper_figures.paths import GOLDEN_BENCHMARK, ROOT
from study.common.errors import InputError
from study.control.interface import Command, PatientContext, Tick
from study.control.mpc import BackendFactory
from study.experiments.sweep import load_sweep, parse_sweep, run_sweep

GOLD = pd.read_csv(GOLDEN_BENCHMARK)
QUICK = ROOT / "experiments" / "benchmark_quick.toml"


def _passing(**changes: float) -> dict[str, float]:
    """Metrics that meet every target, with ``changes``."""
    base = {"time_70_180_pct": 90.0, "time_lt_70_pct": 1.0, "time_lt_54_pct": 0.0, "time_gt_180_pct": 9.0,
            "time_gt_250_pct": 0.0, "cv_pct": 30.0}  # fmt: skip
    return base | changes


@pytest.mark.parametrize(
    ("changes", "met"),
    [
        ({}, True),
        ({"time_70_180_pct": 70.0}, False),  # "> 70 %": 70 itself misses
        ({"time_70_180_pct": 70.001}, True),
        ({"time_lt_70_pct": 4.0}, False),  # "< 4 %"
        ({"time_lt_70_pct": 3.999}, True),
        ({"time_lt_54_pct": 1.0}, False),  # "< 1 %"
        ({"time_gt_180_pct": 25.0}, False),  # "< 25 %"
        ({"time_gt_250_pct": 5.0}, False),  # "< 5 %"
        ({"cv_pct": 36.0}, True),  # "<= 36 %": 36 itself meets it
        ({"cv_pct": 36.001}, False),
    ],
)
def test_consensus_flags_at_the_targets_edges(changes: dict[str, float], met: bool) -> None:
    flags = br.consensus(pd.DataFrame([_passing(**changes)]))
    assert bool(flags.meets_all_targets.iloc[0]) is met
    per_target = flags.filter(like="meets ").iloc[0]
    assert len(per_target) == len(br.TARGETS) and int((~per_target).sum()) == (0 if met else 1)


def test_bootstrap_ci_contains_the_mean_and_is_seeded() -> None:
    x = np.random.default_rng(5).normal(70.0, 10.0, size=12)
    mean, lo, hi = br.bootstrap_ci(x, seed=3)
    assert mean == pytest.approx(x.mean()) and lo < mean < hi
    assert br.bootstrap_ci(x, seed=3) == (mean, lo, hi)
    assert br.bootstrap_ci(x, seed=4) != (mean, lo, hi)
    # the percentile interval of the mean shrinks like 1/sqrt(n): about +-1.96 SD/sqrt(n) here
    assert hi - lo == pytest.approx(2 * 1.96 * x.std() / np.sqrt(len(x)), rel=0.2)
    assert br.bootstrap_ci(np.full(5, 2.0)) == (2.0, 2.0, 2.0)


def test_paired_test_is_scipys_wilcoxon() -> None:
    rng = np.random.default_rng(1)
    base = rng.normal(80, 5, size=10)
    treated = base + rng.normal(2, 3, size=10)
    treated[3] = base[3]  # a zero difference: Pratt's handling
    diff, p = br.paired_test(treated, base)
    assert diff == pytest.approx(float(np.mean(treated - base)))
    assert p == pytest.approx(float(wilcoxon(treated - base, zero_method="pratt").pvalue))
    assert br.paired_test(base, base) == (0.0, 1.0)
    assert np.isnan(br.paired_test(base[:1] + 1, base[:1])[1])


def test_ranks_by_targets_then_time_in_range_then_time_below_54() -> None:
    stats = pd.DataFrame(
        {"patients_meeting_all": [3, 5, 5, 5, 1], "time_70_180_pct": [99.0, 80.0, 85.0, 80.0, 90.0],
         "time_lt_54_pct": [0.0, 0.5, 0.9, 0.5, 0.0]}, index=[10, 11, 12, 13, 14],
    )  # fmt: skip
    assert br.rank_controllers(stats).tolist() == [4, 2, 1, 2, 5]


def _patients() -> pd.DataFrame:
    """A per-patient table: 4 adults, one scenario, basal-bolus and mpc (mpc +5 pp in range)."""
    rows = []
    for i in range(4):
        for ctrl, tir in (("basal-bolus", 70.0 + i), ("mpc", 75.0 + i)):
            rows.append({"cohort": "adult", "patient": f"adult#00{i + 1}", "scenario": "everyday",
                         "sensitivity": "paper", "controller": ctrl, **_passing(time_70_180_pct=tir),
                         "time_lt_54_pct": 2.0 if (ctrl, i) == ("basal-bolus", 2) else 0.0,
                         "mean_glucose_mg_dl": 140.0, "lbgi": 1.0, "hbgi": 3.0, "insulin_u_per_day": 40.0})  # fmt: skip
    return br.consensus(pd.DataFrame(rows))


def test_cohort_statistics_of_a_synthetic_table() -> None:
    stats = br.cohort_stats(_patients())
    adult = stats[stats.cohort == "adult"].set_index("controller")
    # basal-bolus: adult#001 has 70.0 % in range (misses "> 70"), adult#003 2 % below 54
    assert adult.patients_meeting_all.to_dict() == {"basal-bolus": 2, "mpc": 4}
    assert adult.loc["basal-bolus", "worst_patient"] == "adult#003"
    assert adult.loc["basal-bolus", "worst_time_lt_54_pct"] == 2.0
    assert adult.loc["mpc", "worst_patient"] == "none"  # no time below 54 at all
    assert adult.loc["mpc", "diff time_70_180_pct vs basal-bolus"] == pytest.approx(5.0)
    assert adult.loc["mpc", "rank"] == 1 and adult.loc["basal-bolus", "rank"] == 2
    assert adult.loc["mpc", "time_70_180_pct"] == pytest.approx(76.5)
    assert set(stats.cohort) == {"adult", "all"}
    glance = br.rank_matrix(stats)
    assert glance.columns.tolist() == ["cohort", "scenario", "basal-bolus", "mpc"]
    assert glance.set_index("cohort").loc["adult", "mpc"] == "1 (4 of 4)"
    (sentence,) = br.winner_sentences(stats[stats.cohort == "adult"])
    assert sentence.startswith("- adult, everyday: mpc ranks first (4 of 4 patients")


def test_pooled_statistics_average_each_patients_runs_first() -> None:
    # the synthetic table on a second scenario where mpc has 10 pp more in range than on the first
    one = _patients()
    two = one.assign(
        scenario="fasting", time_70_180_pct=one.time_70_180_pct + 10.0 * (one.controller == "mpc")
    )
    both = br.consensus(pd.concat([one, two], ignore_index=True))
    pooled = br.pooled_stats(both)
    adult = pooled[pooled.cohort == "adult"].set_index("controller")
    assert adult.patients.tolist() == [4, 4] and adult.runs.tolist() == [8, 8]
    # basal-bolus: adult#001's 70.0 % misses "> 70" on both days, adult#003's 2 % below 54 too
    assert adult.runs_meeting_all.to_dict() == {"basal-bolus": 4, "mpc": 8}
    assert adult.loc["mpc", "time_70_180_pct"] == pytest.approx(81.5)  # (76.5 + 86.5) / 2
    assert adult.loc["mpc", "diff time_70_180_pct vs basal-bolus"] == pytest.approx(10.0)  # (5 + 15) / 2
    assert adult.loc["basal-bolus", "worst_run"] == "adult#003, everyday"  # the first of the tie
    assert adult.loc["mpc", "worst_run"] == "none"
    assert adult.loc["mpc", "rank"] == 1 and adult.loc["basal-bolus", "rank"] == 2
    table = br.pooled_markdown(pooled)
    assert table.loc[table.controller == "mpc", "runs meeting every target"].tolist() == ["8 of 8"] * 2
    # a failed run (its cell missing) leaves the pair on the cells both have: adult#001 is paired
    # on its everyday run alone (+5), the others on both (+10 each)
    dropped = both.drop(both[(both.controller == "mpc") & (both.patient == "adult#001")
                             & (both.scenario == "fasting")].index)  # fmt: skip
    adult = br.pooled_stats(dropped).query("cohort == 'adult'").set_index("controller")
    assert adult.loc["mpc", "diff time_70_180_pct vs basal-bolus"] == pytest.approx((5 + 10 * 3) / 4)
    # without basal-bolus there is nothing to pair with
    alone = br.pooled_stats(both[both.controller == "mpc"])
    assert alone["diff time_70_180_pct vs basal-bolus"].isna().all()


def test_projected_wall_is_the_longest_first_schedule_beside_its_bound() -> None:
    # three 10-min runs and one of 1 min: on 2 workers the longest-first schedule ends at 20 min
    # (10 + 10 on one worker), the bound says 15.5; on 32 the longest run alone sets both
    table = br.projected_walls([600.0, 600.0, 600.0, 60.0], workers=(1, 2, 32)).set_index("workers")
    assert table.loc[1].tolist() == [31.0, 31.0]
    assert table.loc[2].tolist() == [20.0, 15.5]
    assert table.loc[32].tolist() == [10.0, 10.0]
    assert br.projection_lines([]) == []
    # oref0's server time is a floor: 1800 s of it is 15 min on two workers; without oref0, no column
    floor = br.projected_walls([600.0, 60.0], workers=(1, 2), oref0_s=1800.0).set_index("workers")
    assert floor["oref0 server time alone [min]"].tolist() == [30.0, 15.0]
    assert "oref0 server time" in "\n".join(br.projection_lines([600.0], oref0_s=1800.0))
    assert "oref0 server time" not in "\n".join(br.projection_lines([600.0]))


def test_the_benchmark_files_cover_every_controller_and_scenario() -> None:
    from study.sim.scenarios import SCENARIOS

    full = load_sweep(ROOT / "experiments" / "benchmark.toml")
    assert {c.scenario for c in full.configs} == set(SCENARIOS)
    assert {c.controller for c in full.configs} == set(loop.CONTROLLERS)
    assert len({c.patient for c in full.configs}) == 30 and {c.days for c in full.configs} == {7}
    assert {c.meal_size for c in full.configs} == {"weight"}
    quick = load_sweep(QUICK)
    assert {c.patient.split("#")[0] for c in quick.configs} == set(br.COHORTS)
    assert len({c.scenario for c in quick.configs}) == 3 and {c.days for c in quick.configs} == {1}
    assert {c.controller for c in quick.configs} == set(loop.CONTROLLERS)


@pytest.mark.slow
def test_the_benchmark_runs_are_held_out_runs_of_make_heldout() -> None:
    """The benchmark's days are held out from the clinical profile's tuning, and its runs are
    make heldout's own (the same keys), which make benchmark takes instead of running them."""
    from study.experiments.tuning import HELD_OUT_SEEDS
    from study.sim.results import code_version, result_key

    full = load_sweep(ROOT / "experiments" / "benchmark.toml")
    assert {c.seed for c in full.configs} <= set(HELD_OUT_SEEDS)
    code = code_version()
    heldout = {result_key(c, code=code) for c in load_sweep(ROOT / "experiments" / "heldout.toml").configs}
    assert {result_key(c, code=code) for c in full.configs} <= heldout


def test_bad_sweep_and_missing_results_are_one_line_errors(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text('[sweep]\npatients = ["adult#001"]\ncontrollers = ["nope"]\n')
    assert_bad_input(study_here(["sweep", str(bad), "--out", str(tmp_path / "out")]), "sweep.controllers")
    bad.write_text('[sweep]\npatients = ["adult#001"]\nscenarios = ["nope"]\n')
    assert_bad_input(study_here(["sweep", str(bad), "--out", str(tmp_path / "out")]), "sweep.scenarios")
    assert not (tmp_path / "out").exists()
    with pytest.raises(InputError, match="results"):
        br.build_report(tmp_path / "none", tmp_path / "report")
    assert not (tmp_path / "report").exists()


def test_report_without_results_exits_2_with_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    args = ["--results", str(tmp_path / "none"), "--out", str(tmp_path / "report")]
    assert run_main(lambda: br.main(args)) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "error: results: " in err and "sweep.json: no such file" in err
    assert not (tmp_path / "report").exists()


@dataclass
class HalfBasal:
    """A user's controller: half the patient's basal rate, always (nothing learned, no bolus)."""

    basal_u_per_min: float
    phase_time_s: Mapping[str, float] = field(default_factory=dict)

    def step(self, tick: Tick) -> Command:
        """Half the basal rate (U/min) for every tick."""
        return Command(rate_u_per_min=0.5 * self.basal_u_per_min, source="basal")


def half_basal(ctx: PatientContext, cfg: loop.ClosedLoopConfig, backend: BackendFactory) -> HalfBasal:
    """The factory ``register_controller`` takes."""
    return HalfBasal(ctx.basal_u_per_min)


def test_register_controller_refuses_a_built_in_name(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(loop, "_REGISTERED", {})
    with pytest.raises(InputError, match="controller"):
        loop.register_controller("mpc", half_basal)
    with pytest.raises(InputError, match="controller"):
        loop.ClosedLoopConfig(controller="half-basal")


@pytest.mark.slow  # four one-day closed loops
def test_a_registered_controller_runs_in_a_benchmark_sweep_and_its_report(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(loop, "_REGISTERED", {})
    loop.register_controller("half-basal", half_basal)
    spec = parse_sweep('[sweep]\npatients = ["adult#001", "child#001"]\ncontrollers = ["basal-bolus", '
                       '"half-basal"]\nscenarios = ["everyday"]\ndays = 1\nmeal_sizes = ["weight"]\nsafety = true\n')  # fmt: skip
    counts = run_sweep(spec, tmp_path / "results", jobs=2)
    assert not counts["failed"], counts["failed"]
    runs = br.build_report(tmp_path / "results", tmp_path / "report")
    assert set(runs.controller) == {"basal-bolus", "half-basal"}
    half = runs[runs.controller == "half-basal"]
    bb = runs[runs.controller == "basal-bolus"]
    assert (
        half.insulin_u_per_day.to_numpy() < bb.insulin_u_per_day.to_numpy()
    ).all()  # no boluses, half basal
    text = (tmp_path / "report" / "REPORT.md").read_text()
    assert "| half-basal |" in text and "- half-basal: meets every target on" in text


@pytest.fixture(scope="module")
def quick_tier(tmp_path_factory: pytest.TempPathFactory) -> tuple[pd.DataFrame, Path]:
    """The quick tier's sweep, run once: its long table and its report's folder."""
    folder = tmp_path_factory.mktemp("benchmark-quick")
    counts = run_sweep(load_sweep(QUICK), folder / "results", jobs=int(os.environ.get("JOBS", "2")))
    assert not counts["failed"], counts["failed"]
    return br.build_report(folder / "results", folder / "report"), folder / "report"


def test_the_golden_file_covers_the_quick_tier_with_reasons() -> None:
    runs = {(c.patient, c.scenario, c.controller, c.seed) for c in load_sweep(QUICK).configs}
    assert set(map(tuple, GOLD[list(RUN_COLUMNS)].drop_duplicates().to_numpy().tolist())) == runs
    assert set(GOLD.metric) == set(br.METRICS)
    assert (GOLD.atol > 0).all() and GOLD.why.str.len().min() > 10


@pytest.mark.slow  # the quick tier: 45 one-day closed loops, about 1 min on 2 cores
@pytest.mark.portable
def test_quick_tier_metrics_within_golden_tolerance(quick_tier: tuple[pd.DataFrame, Path]) -> None:
    off = off_tolerance(golden_rows(quick_tier[0]), GOLD)
    assert not off, "; ".join(off)


def test_the_golden_check_catches_a_moved_metric() -> None:
    moved = GOLD.copy()
    assert off_tolerance(moved, GOLD) == []
    i = int(np.flatnonzero(moved.metric == "time_70_180_pct")[0])
    moved.loc[i, "value"] += 1.01 * moved.loc[i, "atol"]
    (line,) = off_tolerance(moved, GOLD)
    assert "time_70_180_pct" in line and "vs golden" in line
    assert off_tolerance(moved.drop(index=i), GOLD)[0].endswith("missing")


@pytest.mark.slow
def test_quick_tier_report_has_every_part(quick_tier: tuple[pd.DataFrame, Path]) -> None:
    runs, out = quick_tier
    assert {p.name for p in out.iterdir()} >= {"REPORT.md", "runs.csv", "patients.csv", "cohorts.csv",
                                              "heatmap_tir.png", "consensus.png", "agp.png", "cvga.png"}  # fmt: skip
    assert len(runs) == 45 and len(pd.read_csv(out / "runs.csv")) == 45
    text = (out / "REPORT.md").read_text()
    for part in (
        "## Who wins where",
        "## Which targets each controller misses",
        "## Per cohort and scenario",
        "## Per cohort, every scenario pooled",
    ):
        assert part in text
    for ctrl in loop.CONTROLLERS:
        assert f"- {ctrl}: meets every target on" in text
        assert f"| {ctrl} | 9 |" in text  # the timing table: nine timed runs per controller
    assert "The 45 timed runs took" in text and "| 32 |" in text  # the projection on n workers


def test_the_readme_block_is_a_pure_function_of_the_pooled_table(
    quick_tier: tuple[pd.DataFrame, Path],
) -> None:
    from paper_figures import benchmark_block

    _, out = quick_tier
    text = benchmark_block.block(pd.read_csv(out / "pooled.csv"))
    assert text.splitlines()[0].startswith("| cohort | controller | rank | runs meeting every target |")
    for ctrl in loop.CONTROLLERS:
        assert f"| all | {ctrl} |" in text
    assert isinstance(benchmark_block.BLOCK.current(), str)  # the page has the markers (else InputError)


def test_the_readme_block_is_what_the_benchmark_gives() -> None:
    from paper_figures import benchmark_block

    if not benchmark_block.POOLED.exists():
        pytest.skip("the benchmark's report is not generated here (make benchmark)")
    assert benchmark_block.BLOCK.current() == benchmark_block.block_from_report()
