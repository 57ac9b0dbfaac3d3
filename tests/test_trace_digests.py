"""The trace digests that show a speed change changed no result: the same run gives the same digest,
a changed digest is named and fails the comparison, and bad input is one line with status 2."""

from __future__ import annotations

from pathlib import Path

import pytest

from solvers_bench.trace_digests import differences, main

SMALL = ["--patients", "adult#001", "--controllers", "basal-bolus", "--scenarios", "everyday", "--days", "1"]


def test_the_same_run_gives_the_same_digest_and_a_change_is_named(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    before = tmp_path / "before.csv"
    assert main([*SMALL, "--out", str(before)]) == 0
    assert main([*SMALL, "--compare", str(before)]) == 0
    assert "1 of 1 traces identical" in capsys.readouterr().err
    name, md5 = before.read_text().strip().split(",")
    assert name == "adult#001/basal-bolus/everyday/1d" and len(md5) == 32
    before.write_text(f"{name},{'0' * 32}\n")
    assert main([*SMALL, "--compare", str(before)]) == 1
    assert f"differs: {name}" in capsys.readouterr().err


def test_differences_name_changed_and_missing_runs() -> None:
    assert differences({"a": "1", "b": "2"}, {"a": "1", "b": "3", "c": "4"}) == ["b", "c"]


@pytest.mark.parametrize(
    ("argv", "field"),
    [(["--patients", "nobody#001"], "patient"), (["--compare", "/proc/no/such"], "compare")],
)
def test_bad_input_is_one_line_and_status_2(
    argv: list[str], field: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main([*SMALL, *argv]) == 2
    (line,) = capsys.readouterr().err.splitlines()
    assert line.startswith("trace_digests: error: ") and field in line
