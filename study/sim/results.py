"""Writing and reading the result files of a closed-loop run.

A run folder holds ``trace.csv`` (one row per 5-min tick), ``metrics.csv`` (window, metric, value)
and ``run.json`` (full configuration, meals, seed, versions, commit). Every file is written
atomically. The same configuration gives identical files, except the two timing columns of
``trace.csv`` (``solve_time_s``, ``solver_time_s``), which measure the machine.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path
from typing import Any

import pandas as pd

from study.common.atomic import write_csv, write_json
from study.common.provenance import git_commit, package_versions
from study.common.tables import read_frame
from study.sim.loop import ClosedLoopConfig, ClosedLoopResult

#: Columns that every trace must have (issue 3), with their units in the README.
TRACE_COLUMNS = (
    "time_min", "bg", "cgm", "insulin", "bolus", "cho", "announced", "k_is", "gp_mean", "gp_std",
    "train_value", "train_kept", "solver_status", "solve_time_s",
)  # fmt: skip
TIMING_COLUMNS = ("solve_time_s", "solver_time_s")


def config_dict(cfg: ClosedLoopConfig) -> dict[str, Any]:
    """The configuration as plain JSON-able data."""
    return json.loads(json.dumps(dataclasses.asdict(cfg), default=str))


def code_version(root: Path | None = None) -> str:
    """SHA-256 (16 hex digits) of every file of the ``study`` package (``root``, by default the
    installed one), code and data, by path, and of the versions of Python and the numerical
    packages: everything a run executes (a run imports nothing else of the repository)."""
    root = Path(__file__).resolve().parent.parent if root is None else root
    h = hashlib.sha256()
    for path in sorted(p for p in root.rglob("*") if p.is_file() and "__pycache__" not in p.parts):
        h.update(str(path.relative_to(root)).encode())
        h.update(path.read_bytes())
    h.update(json.dumps(package_versions(), sort_keys=True).encode())
    return h.hexdigest()[:16]


def result_key(cfg: ClosedLoopConfig) -> str:
    """Hash (16 hex digits) of the run's full configuration and the code version: the name under
    which its results are stored, so that a rerun of an unchanged configuration recomputes nothing."""
    blob = json.dumps({"config": config_dict(cfg), "code": code_version()}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def write_run(result: ClosedLoopResult, cfg: ClosedLoopConfig, folder: Path) -> None:
    """Write ``trace.csv``, ``metrics.csv`` and ``run.json`` into ``folder``."""
    write_csv(result.trace, folder / "trace.csv")
    write_csv(result.metrics, folder / "metrics.csv")
    write_json(
        {
            "config": config_dict(cfg),
            "seed": cfg.seed,
            "meals": [dataclasses.asdict(m) for m in result.meals],
            "versions": package_versions(),
            "git_commit": git_commit(),
        },
        folder / "run.json",
    )


def read_trace(path: Path) -> pd.DataFrame:
    """Read a ``trace.csv`` and check its schema (:class:`InputError` naming the file if not)."""
    return read_frame(path, TRACE_COLUMNS, field="trace")
