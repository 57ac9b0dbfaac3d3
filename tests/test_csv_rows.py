"""The run files written without pandas (``study.common.csv_rows``) are the bytes pandas writes:
on generated tables of every kind of value a trace holds, on the traces and metrics of real runs,
and ``study run`` then loads no pandas at all."""

from __future__ import annotations

import io
import math
import os
import subprocess
import sys
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from study.common.atomic import write_csv
from study.common.csv_rows import column_kind, csv_text
from study.sim.faults import FaultSpec
from study.sim.loop import ClosedLoopConfig, command_shares, run_closed_loop
from study.sim.metrics import METRICS_COLUMNS
from study.sim.results import write_run
from study.sim.trace import COLUMNS

# what a trace's cells are: numbers of Python and numpy, flags of both, NaN, None, text with commas,
# quotes and line ends
VALUE = st.one_of(
    st.none(), st.booleans(), st.integers(-(10**12), 10**12), st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=6), st.sampled_from([np.float64(0.1), np.float64(math.nan), np.bool_(True), np.int64(7),
                                          "a,b", 'say "x"', "x\ny", ""]),
)  # fmt: skip


def _pandas_csv(rows: list[dict[str, Any]], columns: list[str]) -> str:
    out = io.StringIO()
    pd.DataFrame(rows)[columns].to_csv(out, index=False, float_format="%.10g")
    return out.getvalue()


@settings(max_examples=200, deadline=None)
@given(
    st.integers(1, 3).flatmap(
        lambda w: st.lists(st.lists(VALUE, min_size=w, max_size=w), min_size=1, max_size=6)
    )
)
def test_csv_text_is_what_pandas_writes(cells: list[list[Any]]) -> None:
    columns = [f"c{i}" for i in range(len(cells[0]))]
    rows = [dict(zip(columns, r, strict=True)) for r in cells]
    assert csv_text(rows, columns) == _pandas_csv(rows, columns)


def test_column_kinds_are_pandas_dtypes() -> None:
    cases: dict[str, list[Any]] = {"float": [1, 2.5], "int": [1, np.int64(2)], "bool": [True, np.bool_(False)],
             "object": ["a", 1.5]}  # fmt: skip
    for kind, values in cases.items():
        dtype = pd.DataFrame({"c": values}).c.dtype
        assert column_kind(values) == kind, (kind, dtype)
    assert column_kind([1, None]) == "float" and pd.DataFrame([{"c": 1}, {"c": None}]).c.dtype == np.float64
    assert column_kind([True, None]) == "object" == pd.DataFrame([{"c": True}, {"c": None}]).c.dtype


RUNS = {
    "basal-bolus": ClosedLoopConfig(controller="basal-bolus", days=1, scenario="everyday"),
    # faults put text in the status columns, NaN in the forecasts and fallbacks among the sources
    "mpc, faults": ClosedLoopConfig(
        controller="mpc",
        days=1,
        faults=FaultSpec.parse("cgm_gap=2,cgm_jump=2,solver_exception=2,solver_nan=2,meal_forgot=1"),
    ),
    "gp-mpc": ClosedLoopConfig(controller="gp-mpc", days=1, scenario="missed-bolus"),
}


@pytest.mark.slow
@pytest.mark.parametrize("name", list(RUNS))
def test_run_files_are_the_frames_pandas_writes(name: str, tmp_path: Path) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        result = run_closed_loop(RUNS[name])
    folder = write_run(result, RUNS[name], tmp_path / "run")
    write_csv(result.trace, tmp_path / "trace.csv")
    write_csv(result.metrics, tmp_path / "metrics.csv")
    assert (folder / "trace.csv").read_bytes() == (tmp_path / "trace.csv").read_bytes()
    assert (folder / "metrics.csv").read_bytes() == (tmp_path / "metrics.csv").read_bytes()
    assert list(result.trace.columns) == list(COLUMNS) and list(result.metrics.columns) == list(
        METRICS_COLUMNS
    )
    # the shares as the pandas rule gives them
    shares = (result.trace.command_source.value_counts(normalize=True) * 100.0).round(4).to_dict()
    assert result.command_shares == {str(k): float(v) for k, v in sorted(shares.items())}
    assert (
        result.metric("pct_70_180")
        == result.metrics.set_index(["window", "metric"]).value["day_and_night", "pct_70_180"]
    )


def test_command_shares_round_as_numpy_does() -> None:
    assert command_shares(["a", "b", "b"]) == {"a": 33.3333, "b": 66.6667}
    assert sum(command_shares(["cftoc"] * 287 + ["hold"]).values()) == pytest.approx(100.0, abs=1e-3)


def test_a_run_from_the_command_line_loads_no_pandas(tmp_path: Path) -> None:
    """``study run`` (basal-bolus, one day) writes its files and ends without pandas imported (its
    import is a fifth of the process; make bench-speed measures the process), nor importlib.metadata
    (the package versions are read from the installs' folder names) or numpy.ma (the median)."""
    heavy = ("pandas", "importlib.metadata", "numpy.ma")
    code = ("import sys; from study.cli.main import main; code = main(['run', '--controller', 'basal-bolus',"
            f" '--days', '1', '--out', {str(tmp_path / 'run')!r}]);"
            f" print([m for m in {heavy!r} if m in sys.modules]); sys.exit(code)")  # fmt: skip
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=os.environ.copy())
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == "[]"
    assert (tmp_path / "run" / "trace.csv").exists()
