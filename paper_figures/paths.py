"""Where results and artefacts live (instead of relative ``../data`` paths)."""

from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "results"
BUILD = ROOT / "build" / "paper"
GOLDEN = ROOT / "tests" / "golden" / "paper_metrics.csv"
GOLDEN_OREF = ROOT / "tests" / "golden" / "oref_metrics.csv"
GOLDEN_BENCHMARK = ROOT / "tests" / "golden" / "benchmark_quick.csv"
#: the tuning table of the run that chose the clinical profile (``make tuning`` rewrites it from its
#: ``tuning.json``), committed beside the profile it chose, so that every held-out report has it
TUNING_RECORD = ROOT / "experiments" / "tuning_record.csv"


def run_dir(experiment: str, controller: str) -> Path:
    """Folder of one closed-loop run: ``results/<experiment>/<controller>``."""
    return RESULTS / experiment / controller
