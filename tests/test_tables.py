"""Reading tables: the comment-skipping CSV reader of the data tables, and result files that are
missing or malformed failing with an InputError that names the file and what is wrong."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import pytest

from study.common.errors import InputError
from study.common.tables import data_file, load_json, read_csv_table, read_frame, read_json
from study.sim.results import TRACE_COLUMNS, read_trace


def test_comments_and_blank_lines_are_skipped_and_lines_kept(tmp_path: Path) -> None:
    path = tmp_path / "t.csv"
    path.write_text("# a comment\n\nname, value\n  # indented comment\na,1\n\nb, 2\n")
    table = read_csv_table(path, required=("name", "value"))
    assert table.columns == ("name", "value")
    assert table.rows == ({"name": "a", "value": "1"}, {"name": "b", "value": "2"})
    assert table.lines == (5, 7)


def test_every_shipped_table_reads() -> None:
    for name in ("paper_meals.csv", "pumps.csv", "sensor_params.csv", "sensitivity_profiles.csv",
                 "Quest.csv", "vpatient_params.csv"):  # fmt: skip
        assert len(read_csv_table(data_file(name)).rows) > 0, name
    assert len(read_csv_table(data_file("vpatient_params.csv")).rows) == 30


@pytest.mark.parametrize(
    ("text", "wanted"),
    [
        ("# only a comment\n", "no header line"),
        ("", "no header line"),
        ("hour,level\n1,2\n", "missing columns k_is"),
        ("hour,k_is\n1,2\n3\n", "line 3: 1 fields, the header has 2"),
        ("# c\nhour,k_is\n1,2,3\n", "line 3: 3 fields"),
    ],
)
def test_malformed_table_names_file_and_fault(tmp_path: Path, text: str, wanted: str) -> None:
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(InputError) as err:
        read_csv_table(path, field="sensitivity", required=("hour", "k_is"))
    assert err.value.field == "sensitivity"
    assert str(path) in str(err.value) and wanted in str(err.value)


def test_unreadable_table_is_an_input_error(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="cannot read"):
        read_csv_table(tmp_path / "missing.csv")
    (tmp_path / "bin.csv").write_bytes(b"\xff\xfe\x00bad")
    with pytest.raises(InputError, match="cannot read"):
        read_csv_table(tmp_path / "bin.csv")


def _trace(tmp_path: Path, drop: str | None = None) -> Path:
    cols = [c for c in TRACE_COLUMNS if c != drop]
    path = tmp_path / "trace.csv"
    pd.DataFrame({c: [0.0, 5.0] for c in cols}).to_csv(path, index=False)
    return path


def test_read_trace_checks_the_schema(tmp_path: Path) -> None:
    assert list(read_trace(_trace(tmp_path)).columns) == list(TRACE_COLUMNS)
    with pytest.raises(InputError) as err:
        read_trace(_trace(tmp_path, drop="bg_mg_dl"))
    assert (
        err.value.field == "trace"
        and "trace.csv" in str(err.value)
        and "missing columns bg_mg_dl" in str(err.value)
    )


@pytest.mark.parametrize(
    ("content", "wanted"),
    [(None, "no such file"), (b"", "not a readable CSV"), (b'a,b\n"1,2\n', "not a readable CSV"),
     (b"window,metric\nx,y\n", "missing columns value")],
)  # fmt: skip
def test_malformed_result_csv(tmp_path: Path, content: bytes | None, wanted: str) -> None:
    path = tmp_path / "metrics.csv"
    if content is not None:
        path.write_bytes(content)
    with pytest.raises(InputError) as err:
        read_frame(path, ("window", "metric", "value"))
    assert str(path) in str(err.value) and wanted in str(err.value)


def test_keys_stay_text(tmp_path: Path) -> None:
    path = tmp_path / "summary.csv"
    path.write_text("key,patient\n1234e56789012345,adult#001\n0000000000000012,adult#002\n")
    frame = read_frame(path, ("key",), text_columns=("key",))
    assert frame.key.tolist() == ["1234e56789012345", "0000000000000012"]


@pytest.mark.parametrize(
    ("content", "wanted"),
    [(None, "no such file"), ("{not json", "not valid JSON"), ("[1, 2]", "expected a JSON object"),
     (json.dumps({"config": {}}), "missing keys meals")],
)  # fmt: skip
def test_malformed_run_json(tmp_path: Path, content: str | None, wanted: str) -> None:
    path = tmp_path / "run.json"
    if content is not None:
        path.write_text(content)
    with pytest.raises(InputError) as err:
        read_json(path, ("config", "meals"))
    assert str(path) in str(err.value) and wanted in str(err.value)
    if content == "[1, 2]":
        assert load_json(path) == [1, 2]
