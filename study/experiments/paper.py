"""The paper's experiments and their configurations. Results are keyed by
:func:`study.sim.results.result_key` (configuration + code version), so that a changed configuration or
a changed model reruns exactly the runs that depend on it and nothing else."""

from __future__ import annotations

from study.control.cftoc import CFTOCConfig
from study.control.mpc import ControllerConfig
from study.safety.layer import SafetyConfig
from study.sim.loop import ClosedLoopConfig
from study.sim.results import code_version, result_key

__all__ = ["CONTROLLERS", "EXPERIMENTS", "RUNS", "code_version", "experiment_config", "result_key"]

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
        sensitivity="paper",
        cgm_noise=True,
        controller_settings=ControllerConfig(cftoc=CFTOCConfig(solver="CLARABEL", terminal="soft")),
        # the paper's controller: no safety layer (it would suspend on low CGM and cap hourly insulin)
        safety=SafetyConfig(enabled=False),
    )
