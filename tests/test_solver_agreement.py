"""Every QP solver the CLI accepts, through cvxpy and natively, in the closed loop: the CFTOC's own
command on >= 99 % of ticks and the clinical metrics within 0.1 points of CLARABEL's, on two days
of the paper study (``make bench-solvers`` reports seven). Where a solver cannot (a first-order
solver with the identified model), the run says so."""

from __future__ import annotations

from typing import TYPE_CHECKING

import pytest
from cli_helpers import study

from solvers_bench.compare_solvers import METRIC_PTS, METRICS, OWN_COMMAND_PCT, PATHS, SOLVERS, agreement
from study.common.workers import default_jobs
from study.control.cftoc import FIRST_ORDER_SOLVERS

if TYPE_CHECKING:
    from conftest import DriftLog

pytestmark = [pytest.mark.slow, pytest.mark.portable]


@pytest.fixture(scope="module")
def table():  # type: ignore[no-untyped-def]
    return agreement(days=2, jobs=default_jobs())


def test_every_solver_and_path_gives_the_cftoc_command_and_clarabels_metrics(table, drift: DriftLog) -> None:  # type: ignore[no-untyped-def]
    assert {(s, p) for s, p in zip(table.solver, table.path, strict=True)} == {
        (s, p) for s in SOLVERS for p in PATHS
    }
    for r in table.itertuples(index=False):
        if r.configuration == "cli-default" and r.solver in FIRST_ORDER_SOLVERS:
            continue  # expected to miss (the run says so, below): no golden value to drift from
        name = f"{r.configuration}/{r.solver}/{r.path}"
        for key in METRICS:
            drift(
                "solver agreement (points)",
                f"{name}/{key}",
                getattr(r, key),
                getattr(r, key) - getattr(r, f"d_{key}_pts"),
                METRIC_PTS,
            )
    paper = table[table.configuration == "paper"]
    assert paper.meets_targets.all(), paper[~paper.meets_targets]
    # with the identified model every solver but the first-order ones meets the targets too
    cli = table[(table.configuration == "cli-default") & ~table.solver.isin(FIRST_ORDER_SOLVERS)]
    assert cli.meets_targets.all(), cli[~cli.meets_targets]


def test_a_first_order_solver_says_so_at_the_start_and_in_the_summary(tmp_path) -> None:  # type: ignore[no-untyped-def]
    run = study(
        ["run", "--controller", "gp-mpc", "--days", "1", "--solver", "OSQP", "--out", str(tmp_path / "o")]
    )
    assert run.returncode == 0, run.stderr
    assert "OSQP is a first-order solver" in run.stderr
    assert "the CFTOC's own command on" in run.stderr and f"fewer than {OWN_COMMAND_PCT:g} %" in run.stderr
