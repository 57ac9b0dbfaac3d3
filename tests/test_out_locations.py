"""Every CLI verb that writes refuses an output location it cannot create: one line naming
``out``, exit status 2, no traceback, nothing computed first (in-process, so the fast tier holds it)."""

from __future__ import annotations

from pathlib import Path

import pytest

from study.cli.main import main

ROOT = Path(__file__).parents[1]
#: ``/proc`` accepts no new folders, even for root (who may write anywhere else)
UNCREATABLE = "/proc/no/such/folder"
TINY_SWEEP = """
[sweep]
patients = ["adult#001"]
controllers = ["basal-bolus"]
scenarios = ["paper"]
seeds = [1]
days = 1
"""


def _verbs(tmp_path: Path) -> dict[str, list[str]]:
    sweep = tmp_path / "s.toml"
    sweep.write_text(TINY_SWEEP)
    return {
        "run": ["run", "--controller", "basal-bolus", "--days", "1", "--out", UNCREATABLE],
        "sweep": ["sweep", str(sweep), "--out", UNCREATABLE],
        "simulate": ["simulate", "--patient", "adult#001", "--days", "1", "--out", f"{UNCREATABLE}/o.csv"],
        "identify": ["identify", "--patient", "adult#001", "--out", UNCREATABLE],
    }


@pytest.mark.parametrize("verb", ["run", "sweep", "simulate", "identify"])
def test_an_uncreatable_out_is_one_line_and_status_2(
    verb: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(_verbs(tmp_path)[verb]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "out" in err[0] and UNCREATABLE.split("/")[1] in err[0], err


def test_a_reader_that_closes_the_pipe_is_no_error() -> None:
    """``study patients | head -1``: no BrokenPipeError traceback, status 0 from the CLI. The reader
    is gone before the command prints (it takes a second to import), so every write meets a
    closed pipe."""
    import subprocess
    import sys

    proc = subprocess.Popen(
        [sys.executable, "-m", "study", "patients"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=ROOT
    )
    assert proc.stdout is not None
    proc.stdout.close()
    err = proc.stderr.read().decode() if proc.stderr else ""
    assert proc.wait(timeout=60) == 0 and "Traceback" not in err, err
