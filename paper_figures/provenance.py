"""Which code made a results folder's runs: the reports' provenance of their results."""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from study.common.tables import load_json


def results_commit(results: Path, runs: pd.DataFrame) -> str | None:
    """The commit that produced the runs (``run.json``'s ``git_commit``; several joined by commas if
    the sweep was resumed across commits), for the report's provenance; None if none recorded."""
    commits = sorted({
        str(load_json(path).get("git_commit", ""))
        for path in (results / "runs" / k / "run.json" for k in runs.key) if path.is_file()
    } - {""})  # fmt: skip
    return ", ".join(commits) or None
