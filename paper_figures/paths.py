"""Where results and artefacts live (instead of relative ``../data`` paths)."""

from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "results"
BUILD = ROOT / "build" / "paper"
GOLDEN = ROOT / "tests" / "golden" / "paper_metrics.csv"
GOLDEN_OREF = ROOT / "tests" / "golden" / "oref_metrics.csv"
GOLDEN_BENCHMARK = ROOT / "tests" / "golden" / "benchmark_quick.csv"


def run_dir(experiment: str, controller: str) -> Path:
    """Folder of one closed-loop run: ``results/<experiment>/<controller>``."""
    return RESULTS / experiment / controller
