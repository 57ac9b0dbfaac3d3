"""The output schema: docs/columns.md is what the schema renders, and every column the suite writes
(closed-loop trace, metrics, open-loop CSV, sweep summary) has an entry."""

from __future__ import annotations

import warnings
from pathlib import Path

import pandas as pd
import pytest

from paper_figures.columns import OUT, main
from study.common.schema import (
    METRICS,
    METRICS_CSV,
    OPEN_LOOP,
    SOURCES,
    SWEEP_SUMMARY,
    TRACE,
    WINDOWS,
    Table,
    entry,
    render_markdown,
    undocumented,
)
from study.experiments.sweep import parse_sweep, run_sweep
from study.sim import metrics as sim_metrics
from study.sim.loop import ClosedLoopConfig, ClosedLoopResult, run_closed_loop
from study.sim.open_loop import OpenLoopConfig, simulate_open_loop
from study.sim.results import TRACE_COLUMNS
from study.sim.scenario import Meal


@pytest.fixture(scope="module")
def one_day() -> ClosedLoopResult:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return run_closed_loop(
            ClosedLoopConfig(scenario="random", days=1, seed=3).with_cftoc(path="native", solver="PIQP")
        )


def test_committed_columns_doc_is_the_rendered_schema() -> None:
    assert OUT.read_text() == render_markdown(), "run python -m paper_figures.columns"
    assert main(["--check"]) == 0


def test_undocumented_catches_unknown_columns_and_placeholders() -> None:
    assert undocumented(TRACE, ["bg_mg_dl", "wibble"]) == ["wibble"]
    assert undocumented(SWEEP_SUMMARY, ["overnight:pct_lt_70", "overnight:nope", "evening:mean"]) == [
        "overnight:nope",
        "evening:mean",
    ]
    assert entry(SWEEP_SUMMARY, "day_and_night:gmi") is not None


def test_metric_and_window_names_match_the_code() -> None:
    assert [c.name for c in METRICS] == [name for name, _ in sim_metrics.METRICS]
    assert tuple(c.name for c in WINDOWS) == sim_metrics.WINDOWS


def test_closed_loop_trace_and_metrics_columns_all_documented(one_day: ClosedLoopResult) -> None:
    trace = one_day.trace
    assert undocumented(TRACE, trace.columns) == []
    assert [c.name for c in TRACE.columns] == list(trace.columns)  # same columns, same order
    assert set(TRACE_COLUMNS) <= set(trace.columns)
    assert set(trace.command_source) <= {c.name for c in SOURCES}
    assert undocumented(METRICS_CSV, one_day.metrics.columns) == []
    assert set(one_day.metrics.metric) == {c.name for c in METRICS}
    assert set(one_day.metrics.window) == {c.name for c in WINDOWS}


def test_open_loop_columns_all_documented() -> None:
    frame = simulate_open_loop(OpenLoopConfig(days=1, meals=(Meal(480, 50.0),)))
    assert undocumented(OPEN_LOOP, frame.columns) == []
    assert [c.name for c in OPEN_LOOP.columns] == list(frame.columns)


def test_sweep_summary_columns_all_documented(tmp_path: Path) -> None:
    spec = parse_sweep('[sweep]\npatients = ["adult#001"]\ncontrollers = ["mpc"]\nscenarios = ["random"]\n'
                       'days = 1\npath = "native"\n')  # fmt: skip
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        run_sweep(spec, tmp_path, jobs=1)
    summary = pd.read_csv(tmp_path / "summary.csv")
    assert undocumented(SWEEP_SUMMARY, summary.columns) == []


#: How a unit is spelled at the end of a column name (the trace's and the open-loop CSV's).
UNIT_SUFFIX = {"mg/dl": "_mg_dl", "mg/dl/min": "_mg_dl_per_min", "U/min": "_u_per_min", "U": "_u", "g": "_g",
               "g/min": "_g_per_min", "min": "_min", "s": "_s"}  # fmt: skip


@pytest.mark.parametrize("table", [TRACE, OPEN_LOOP], ids=lambda t: t.name)
def test_every_signal_column_names_its_unit(table: Table) -> None:
    """A per-tick signal says its unit in its name (``bg_mg_dl``, ``insulin_u_per_min``), as the
    patient table does (``Gb_mg_dl``); labels, flags and pure numbers (``k_is``) have none."""
    wrong = [
        (c.name, c.unit)
        for c in table.columns
        if c.unit not in ("1", "text", "bool") and not c.name.endswith(UNIT_SUFFIX.get(c.unit, "?"))
    ]
    assert not wrong, wrong
