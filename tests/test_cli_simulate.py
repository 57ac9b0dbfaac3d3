"""The open-loop command end to end, and its handling of bad input."""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import pytest
from cli_helpers import assert_bad_input, study, study_here


@pytest.mark.slow
def test_simulate_writes_minute_csv(tmp_path: Path) -> None:
    out = tmp_path / "o.csv"
    r = study(["simulate", "--patient", "adult#001", "--days", "1", "--meal", "07:00=50", "--bolus", "420=5.5",
               "--sensitivity", "paper", "--cgm-noise", "3", "--out", str(out)])  # fmt: skip
    assert r.returncode == 0, r.stderr
    df = pd.read_csv(out)
    assert len(df) == 1440
    assert {"time_min", "bg_mg_dl", "cgm_mg_dl", "insulin_u_per_min", "cho_g_per_min", "k_is"} <= set(
        df.columns
    )
    assert df.cho_g_per_min.sum() == pytest.approx(50.0)
    assert df.insulin_u_per_min[420] == pytest.approx(5.5 + df.insulin_u_per_min[0])
    assert df.bg_mg_dl.max() > 160 and (df.cgm_mg_dl >= 39).all()
    # same inputs give the same file
    out2 = tmp_path / "o2.csv"
    study(["simulate", "--patient", "adult#001", "--days", "1", "--meal", "07:00=50", "--bolus", "420=5.5",
           "--sensitivity", "paper", "--cgm-noise", "on", "--seed", "3", "--out", str(out2)])  # fmt: skip
    assert out.read_bytes() == out2.read_bytes()  # a seed given to --cgm-noise is --cgm-noise on --seed


@pytest.mark.parametrize(
    ("args", "field"),
    [
        (["--patient", "adult#099"], "patient"),
        (["--patient", "adult#001", "--meal", "10=-5"], "meal"),
        (["--patient", "adult#001", "--meal", "5000=20"], "meal"),
        (["--patient", "adult#001", "--meal", "25:00=20"], "meal"),
        (["--patient", "adult#001", "--meal", "lunch"], "meal"),
        (["--patient", "adult#001", "--bolus", "10=abc"], "bolus"),
        (["--patient", "adult#001", "--days", "-1"], "days"),
        (["--patient", "adult#001", "--basal", "-0.1"], "basal"),
        (["--patient", "adult#001", "--sensitivity", "no-such-profile"], "sensitivity"),
        (["--patient", "adult#001", "--cgm-noise", "x"], "cgm-noise"),
    ],
)
def test_bad_input_is_one_line_exit_2_no_file(tmp_path: Path, args: list[str], field: str) -> None:
    out = tmp_path / "o.csv"
    r = study_here(["simulate", *args, "--out", str(out)])
    assert_bad_input(r, field)
    assert not out.exists()
    assert list(tmp_path.iterdir()) == []


@pytest.mark.slow
def test_output_parents_are_created_and_an_unwritable_path_is_refused(tmp_path: Path) -> None:
    out = tmp_path / "new" / "folder" / "o.csv"
    assert study(["simulate", "--patient", "adult#001", "--days", "0.1", "--out", str(out)]).returncode == 0
    assert out.is_file()
    blocker = tmp_path / "a-file"
    blocker.write_text("x")
    r = study(["simulate", "--patient", "adult#001", "--days", "0.1", "--out", str(blocker / "o.csv")])
    assert_bad_input(r, "out")


@pytest.mark.slow
def test_existing_output_file_is_refused_unless_force(tmp_path: Path) -> None:
    out = tmp_path / "o.csv"
    assert study(["simulate", "--patient", "adult#001", "--days", "0.1", "--out", str(out)]).returncode == 0
    first = out.read_text()
    r = study(["simulate", "--patient", "adult#001", "--days", "0.2", "--out", str(out)])
    assert_bad_input(r, "out")
    assert "--force" in r.stderr and out.read_text() == first
    r = study(["simulate", "--patient", "adult#001", "--days", "0.2", "--out", str(out), "--force"])
    assert r.returncode == 0 and out.read_text() != first


def test_help_on_every_subcommand() -> None:
    for cmd in ([], ["simulate"], ["patients"], ["profiles"]):
        r = study([*cmd, "--help"])
        assert r.returncode == 0 and "usage" in r.stdout
