"""The solver benchmark's quick mode (the CI form of ``make bench``): it runs every solver, path and
profile in the closed loop and its report says what the full one says, in figures we can assert on
(no wall-time asserts: those are the benchmark's output, not a test's)."""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import pytest

from solvers_bench.bench_solvers import SOLVERS, U_TOL, build_jobs, main, relabel, shared_note, shared_runs
from solvers_bench.cvxpygen_bench import cvxpygen_rows, section
from solvers_bench.profiles import PROFILES
from study.common.schema import (
    BENCH_CLINICAL,
    BENCH_FAILURES,
    BENCH_HARD,
    BENCH_RUNS,
    BENCH_STEPS,
    BENCH_SUMMARY,
    Table,
    undocumented,
)
from study.common.workers import default_jobs
from study.control.native import available

pytestmark = pytest.mark.slow  # every solver x path x profile in the closed loop


@pytest.fixture(scope="module")
def bench(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("bench")
    assert main(["--quick", "--jobs", str(default_jobs()), "--out", str(out)]) == 0
    return out


def test_every_solver_path_and_profile_is_measured(bench: Path) -> None:
    summary = pd.read_csv(bench / "summary.csv")
    want = {
        (s, p, prof) for s in SOLVERS if s in available() for p in ("cvxpy", "native") for prof in PROFILES
    }
    assert set(zip(summary.solver, summary.path, summary.profile, strict=True)) == want
    assert (summary.median_us > 0).all() and (summary.iter_median > 0).all()
    steps = pd.read_csv(bench / "steps.csv", keep_default_na=False)
    assert len(steps) > 0 and set(steps.columns) >= {"wall_s", "solver_s", "prim", "dual", "gap", "du"}


def test_high_accuracy_solvers_agree_with_the_reference(bench: Path) -> None:
    """At eps 1e-9 every solver but OSQP (first-order; see test_native) returns, on every step, a
    plan within U_TOL of the high-accuracy Clarabel reference, and succeeds on every step."""
    s = pd.read_csv(bench / "summary.csv").set_index(["solver", "path", "profile"])
    for solver in ("CLARABEL", "PIQP", "PROXQP"):
        for path in ("cvxpy", "native"):
            row = s.loc[(solver, path, "high")]
            assert row.du_max <= U_TOL, (solver, path, row.du_max)
            assert row.success_pct == 100.0, (solver, path, row.success_pct)


def test_report_names_clinical_divergence_and_the_hard_terminal_outcome(bench: Path) -> None:
    text = (bench / "REPORT.md").read_text()
    for heading in ("## Per-step time and accuracy", "## Failures by kind", "## Did the solver change",
                    "## Hard terminal constraint"):  # fmt: skip
        assert heading in text
    # the interior-point and ProxQP runs give the reference's clinical metrics
    clin = text.split("## Did the solver change")[1].split("## Hard terminal")[0]
    for line in clin.splitlines():
        cells = [c.strip() for c in line.split("|")[1:-1]]
        if len(cells) == 7 and cells[0] in ("CLARABEL", "PIQP", "PROXQP"):
            assert float(cells[4]) <= 0.01, line
    # every solver reports the same infeasible steps of the hard problem, all taken by the soft one
    hard = [
        line
        for line in text.split("## Hard terminal")[1].splitlines()
        if line.startswith("| ") and "infeasible" in line
    ]
    assert len(hard) == len([x for x in SOLVERS if x in available()])
    counts = {line.split("infeasible ")[1].split(" ")[0].rstrip(",|") for line in hard}
    assert len(counts) == 1, counts
    (n,) = counts
    assert all(f"fallback_soft {n}" in line for line in hard)


def _header(text: str, heading: str) -> list[str]:
    """The column names of the first Markdown table after ``heading``."""
    section = text.split(heading, 1)[1]
    line = next(ln for ln in section.splitlines() if ln.startswith("| "))
    return [c.strip() for c in line.split("|")[1:-1]]


def test_every_written_column_is_in_the_schema(bench: Path) -> None:
    files: dict[str, Table] = {"summary.csv": BENCH_SUMMARY, "steps.csv": BENCH_STEPS, "runs.csv": BENCH_RUNS}
    for name, table in files.items():
        assert undocumented(table, pd.read_csv(bench / name, nrows=1).columns) == [], name
    text = (bench / "REPORT.md").read_text()
    assert undocumented(BENCH_SUMMARY, _header(text, "## Per-step time and accuracy")) == []
    assert undocumented(BENCH_CLINICAL, _header(text, "## Did the solver change")) == []
    assert undocumented(BENCH_HARD, _header(text, "## Hard terminal")) == []
    if "## Failures by kind\n\nnone" not in text:
        assert undocumented(BENCH_FAILURES, _header(text, "## Failures by kind")) == []


def test_generators_that_did_not_build_are_report_rows_with_their_reason() -> None:
    # what collect() returns when no generator builds (a missing installer, a failed compile)
    steps = pd.DataFrame([{"solver": "OSQP", "note": "the build failed: see build.log"},
                          {"solver": "QOCO", "note": "neither pip nor uv is available"}])  # fmt: skip
    table = cvxpygen_rows(steps)
    assert list(table.solver) == ["OSQP", "QOCO"] and list(table.path) == ["cvxpygen"] * 2
    text = section(table, quick=True)
    assert "the build failed: see build.log" in text and "neither pip nor uv is available" in text


def test_a_profile_with_the_defaults_settings_shares_the_default_run() -> None:
    """tuned is default's settings for every solver but ProxQP: those jobs take their default
    twin's rows under their own name, ProxQP's tuned and every high run its own; a tuned job whose
    twin is not in the list runs itself."""
    jobs = build_jobs(True, ["CLARABEL", "PROXQP"])
    shared = shared_runs(jobs)
    assert {(jobs[i][0], jobs[i][1], jobs[i][2]) for i in shared} == {("CLARABEL", "cvxpy", "tuned"),
                                                                      ("CLARABEL", "native", "tuned")}  # fmt: skip
    for i, j in shared.items():
        assert jobs[j] == (jobs[i][0], jobs[i][1], "default", *jobs[i][3:])
    assert shared_runs([j for j in jobs if j[2] != "default"]) == {}
    steps, run = relabel(
        (pd.DataFrame({"profile": ["default"], "wall_s": [1e-4]}), {"profile": "default"}), "tuned"
    )
    assert (
        steps.profile.tolist() == ["tuned"]
        and steps.wall_s.tolist() == [1e-4]
        and run == {"profile": "tuned"}
    )
    assert "tuned CLARABEL" in shared_note(
        pd.DataFrame({"solver": ["CLARABEL", "PROXQP"], "profile": ["tuned"] * 2})
    )
    assert "tuned PROXQP" not in shared_note(pd.DataFrame({"solver": ["PROXQP"], "profile": ["tuned"]}))
