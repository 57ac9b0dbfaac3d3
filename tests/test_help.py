"""Every script's --help says what the script and each option do, with defaults, and runs nothing;
bad input to a paper_figures script is one line and exit status 2."""

from __future__ import annotations

import importlib
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from paper_figures.cli import run_main
from paper_figures.paths import ROOT
from study.common.errors import InputError
from study.common.workers import default_jobs

SCRIPTS = [
    *(f"paper_figures.{m}" for m in (
        "fig1_block_diagram", "fig2_training_data", "fig3_announced", "fig4_announced_closeup",
        "fig5_unannounced", "fig6_unannounced_closeup", "table1_hyperparameters", "table2_results",
        "table3_meals", "report", "make_golden", "make_golden_oref", "run_experiments", "population_report",
        "faults_population_report", "open_loop_demo", "columns", "identification_portability",
        "benchmark_report", "make_golden_benchmark", "prediction_report", "make_drop_table")),
    *(f"solvers_bench.{m}" for m in ("bench_solvers", "bench_closed_loop", "bench_plant", "compare_solvers",
                                     "gym_bench", "oref0_bench", "speed", "trace_digests")),
]  # fmt: skip


#: What ``make test`` writes beside the suite while it runs (the AVX2 variant's report, the docs
#: site and its generated module pages): not a script's doing, and written at any moment.
BESIDE = tuple(str(ROOT / p) + os.sep for p in ("build/portable-ci", "build/docs", "docs/api/generated"))


def _snapshot() -> dict[str, int]:
    """Modification times of every output a script could write (``os.walk``: a results folder of
    a developer's holds tens of thousands of files, which ``Path.rglob`` takes about three times as
    long to list, twice per script), but what ``make test`` writes beside the suite
    (:data:`BESIDE`)."""
    out: dict[str, int] = {}
    for folder in ("build", "results", "tests/golden", "docs"):
        for root, _, files in os.walk(ROOT / folder):
            if (root + os.sep).startswith(BESIDE):
                continue
            for name in files:
                path = os.path.join(root, name)
                out[path] = os.stat(path).st_mtime_ns
    return out


@pytest.mark.parametrize("module", SCRIPTS)
def test_help_documents_every_option_and_runs_nothing(
    module: str, capsys: pytest.CaptureFixture[str], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)  # relative default outputs would land here
    before = _snapshot()
    with pytest.raises(SystemExit) as exit_:
        importlib.import_module(module).main(["--help"])
    assert exit_.value.code == 0
    text = capsys.readouterr().out
    assert text.startswith(f"usage: python -m {module}")
    assert "issue" not in text.lower()  # no references outside the repository
    section = text.split("options:\n", 1)[1].split("\n\n", 1)[0]  # up to the epilog
    entries = re.split(r"\n(?=  -)", section)
    assert entries[0].strip().startswith("-h, --help")
    for entry in entries[1:]:  # every option but --help: a description and its default
        name, _, words = entry.strip().partition(" ")
        assert len(" ".join(words.split())) > 20, f"{module} {name}: no description"
        assert "default" in words, f"{module} {name}: no default"
    assert _snapshot() == before and not any(tmp_path.iterdir())


@pytest.mark.slow
def test_help_of_the_installed_command_line_runs_nothing() -> None:
    """The same through ``python -m`` (the module's ``__main__`` path)."""
    out = subprocess.run([sys.executable, "-m", "solvers_bench.bench_solvers", "--help"], capture_output=True,
                         text=True, timeout=120, cwd=ROOT)  # fmt: skip
    assert out.returncode == 0 and "--jobs N" in out.stdout and f"(default: {default_jobs()})" in out.stdout


def test_bad_input_is_one_line_and_status_2(capsys: pytest.CaptureFixture[str]) -> None:
    def main() -> int:
        raise InputError("results", "x/summary.csv: no such file")

    assert run_main(main) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "error: results: x/summary.csv: no such file" in err
