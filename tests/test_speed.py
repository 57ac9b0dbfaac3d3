"""The speed benchmark's bookkeeping (its timings are its output, not a test's): each row is judged
against its own target, rows without one stay unjudged, and a bad option stops it before it
measures anything."""

from __future__ import annotations

import pytest

from solvers_bench.speed import TARGETS, Row, main, report, table


def test_rows_are_judged_against_their_own_targets() -> None:
    rows = [
        Row("loop_s", "gp-mpc", 0.30, 0.29, 0.31),
        Row("loop_over_solver", "gp-mpc", 3.0, 2.9, 3.1),
        Row("loop_s", "mpc", 5.0, 5.0, 5.0),  # no target of its own
    ]
    frame = table(rows)
    assert frame.met.tolist() == ["yes", "no", ""]
    assert frame.target.iloc[0] == TARGETS["loop_s", "gp-mpc"]
    text = report(frame, repeats=3)
    assert "## Targets" in text and "| loop_over_solver | gp-mpc | 3.0 | 2.5 | no |" in text


@pytest.mark.parametrize(
    ("argv", "field"), [(["--repeats", "0"], "repeats"), (["--out", "/proc/no/o", "--repeats", "1"], "out")]
)
def test_bad_options_stop_before_measuring(
    argv: list[str], field: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(argv) == 2
    (line,) = capsys.readouterr().err.splitlines()
    assert line.startswith("speed: error: ") and field in line
