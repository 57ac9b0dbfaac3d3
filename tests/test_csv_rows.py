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
    dtypes = {"float": "float64", "int": "int64", "bool": "bool", "object": "object"}
    cases: list[list[Any]] = [[1, 2.5], [1, np.int64(2)], [True, np.bool_(False)], [True, None], [1, None],
                              [None, None], [np.float32(1.5), 2], [2**63 - 1, 0]]  # fmt: skip
    for values in cases:
        dtype = str(pd.DataFrame([{"c": v} for v in values]).c.dtype)
        assert dtypes[column_kind(values)] == dtype, values
    assert str(pd.DataFrame([{"c": "a"}, {"c": 1.5}]).c.dtype) == "object" == column_kind(["a", 1.5])


@pytest.mark.parametrize("cell", [1 + 2j, np.complex128(1.5), 2**64, pd.NA, pd.Timestamp(0)])
def test_cells_pandas_writes_otherwise_are_refused(cell: Any) -> None:
    with pytest.raises(TypeError, match="column c"):
        csv_text([{"c": 1.5}, {"c": cell}], ["c"])


def test_a_trace_row_is_closed_once() -> None:
    from study.control.interface import NO_FORECAST, Command
    from study.sim.trace import TraceRecorder

    rec = TraceRecorder()
    with pytest.raises(RuntimeError, match="no open row"):
        rec.minute(0.1, 0.0, 0.0)
    rec.tick(0, bg=120.0, reading=118.0, announced_g=0.0, unannounced_g=0.0, k_is=1.0,
             cmd=Command(rate_u_per_min=0.02, source="basal"), forecast=NO_FORECAST, sensor="ok",
             safety="", fault="")  # fmt: skip
    rec.minute(0.1, 0.5, 3.0)
    rows = rec.rows()
    assert rec.frame().bolus_u.tolist() == [0.5] == [r["bolus_u"] for r in rows]  # read twice, same sums
    with pytest.raises(RuntimeError, match="no open row"):
        rec.minute(0.1, 0.0, 0.0)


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
