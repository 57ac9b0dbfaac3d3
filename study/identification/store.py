"""Per-patient identified models as data: ``study/data/models/<patient>.json``.

The record holds the continuous ``A``, ``B`` and ``meal_scale`` the controller loads
(``study.control.models.controller_model``), the experiment seeds and fit settings that regenerate
it, the fit figures (validation and fixed test for the printed, identified and Jacobian models),
the code version and the git commit.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from study.common.atomic import write_json
from study.common.errors import InputError
from study.common.provenance import git_commit, machine, package_versions
from study.control.models import model_path


def write_model(record: dict[str, Any], models_dir: str | Path | None = None) -> Path:
    """Write ``record`` (from ``identify.identify``) atomically, with provenance; return the path."""
    path = model_path(str(record["patient"]), models_dir)
    # the machine too: the fit's floating point, and so its last digits, depend on the CPU and BLAS
    commit = git_commit(outputs=path.parent)
    prov = {"git_commit": commit, "versions": package_versions(), "machine": machine()}
    write_json({**record, "provenance": prov}, path)
    return path


def read_model(patient: str, models_dir: str | Path | None = None) -> dict[str, Any]:
    """Read the stored record of ``patient``."""
    path = model_path(patient, models_dir)
    if not path.is_file():
        raise InputError("patient", f"no identified model for {patient!r} at {path}")
    data: dict[str, Any] = json.loads(path.read_text())
    return data
