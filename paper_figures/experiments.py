"""The paper's experiments, their configurations, and the key that identifies their results.

A result is keyed by a hash of its full configuration and of the code version (the content of every
file of the ``study`` package, code and data), so that a changed configuration or a changed model
reruns exactly the runs that depend on it and nothing else.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

from study.controller import ControllerConfig
from study.loop import ClosedLoopConfig
from study.results import config_dict
from study.safety import SafetyConfig

#: experiment name -> scenario. Both use adult#001, seed 1, CLARABEL, soft terminal, CGM noise.
EXPERIMENTS = {"paper": "paper", "paper-unannounced": "paper-unannounced"}
CONTROLLERS = ("mpc", "gp-mpc")
RUNS = tuple((e, c) for e in EXPERIMENTS for c in CONTROLLERS)


def experiment_config(experiment: str, controller: str) -> ClosedLoopConfig:
    """The configuration of one run of the paper study."""
    if experiment not in EXPERIMENTS:
        raise KeyError(f"unknown experiment {experiment!r}")
    return ClosedLoopConfig(
        patient="adult#001",
        controller=controller,  # type: ignore[arg-type]
        scenario=EXPERIMENTS[experiment],
        seed=1,
        days=7,
        solver="CLARABEL",
        terminal="soft",
        sensitivity="paper",
        cgm_noise=True,
        # the paper's controller: no safety layer (it would suspend on low CGM and cap hourly insulin)
        controller_settings=ControllerConfig(safety=SafetyConfig(enabled=False)),
    )


def code_version() -> str:
    """SHA-256 of every file of the ``study`` package (sorted by path)."""
    root = Path(__file__).resolve().parent.parent / "study"
    h = hashlib.sha256()
    for path in sorted(p for p in root.rglob("*") if p.is_file() and "__pycache__" not in p.parts):
        h.update(str(path.relative_to(root)).encode())
        h.update(path.read_bytes())
    return h.hexdigest()[:16]


def result_key(cfg: ClosedLoopConfig) -> str:
    """Hash of the configuration and the code version."""
    blob = json.dumps({"config": config_dict(cfg), "code": code_version()}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]
