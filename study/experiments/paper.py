"""The paper's experiments and their configurations. Results are keyed by
:func:`study.sim.results.result_key` (configuration + code version), so that a changed configuration or
a changed model reruns exactly the runs that depend on it and nothing else.

A configuration of the study is a named column of the report: how the controller is set up where
the paper is silent or where this suite departs from it. ``printed`` is the controller on the
matrices printed in eq. 9 with the departures that model needs (reference 122 mg/dl, training
points also discarded 6 h after a meal, Table I's hyperparameters); ``identified`` is the paper's
own procedure on this suite's patient: the model identified on the patient's input-output data,
the reference at its fasting glucose, the two training-data rules only, and theta and l_P by
maximum likelihood on a first run (sigma_n from the training data's noise,
:mod:`study.experiments.hyperparameters`).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Literal

from study.control.cftoc import CFTOCConfig
from study.control.gp import GPHyperparameters
from study.control.mpc import ControllerConfig
from study.safety.layer import SafetyConfig
from study.sim.loop import ClosedLoopConfig
from study.sim.results import code_version, result_key

__all__ = [
    "CONFIGURATIONS",
    "CONTROLLERS",
    "EXPERIMENTS",
    "FIGURE_SEED",
    "FIT_SEED",
    "RUNS",
    "SEEDS",
    "STUDY_EXPERIMENTS",
    "PaperConfiguration",
    "StudyRun",
    "code_version",
    "experiment_config",
    "fit_run_config",
    "result_key",
    "study_runs",
]  # fmt: skip

#: experiment name -> scenario. Both use adult#001, the soft terminal and CGM noise.
EXPERIMENTS = {"paper": "paper", "paper-unannounced": "paper-unannounced"}
#: the study's experiments: the two above, and the announced-meal one with the paper's hard
#: terminal y_N = 0 (MPC only, the figures' seed), to count the steps it cannot solve
STUDY_EXPERIMENTS = {**EXPERIMENTS, "paper-hard": "paper"}
CONTROLLERS = ("mpc", "gp-mpc")
RUNS = tuple((e, c) for e in EXPERIMENTS for c in CONTROLLERS)
#: CGM-noise seeds of the study; the figures show FIGURE_SEED; FIT_SEED is the first run that the
#: ML hyperparameters are fitted on (none of the evaluated seeds)
SEEDS = tuple(range(1, 11))
FIGURE_SEED = 1
FIT_SEED = 0


@dataclass(frozen=True)
class PaperConfiguration:
    """One column of the study: controller ``model``, ``reference_mg_dl`` (None: the patient's
    fasting glucose), ``post_meal_holdoff_min`` (0: the paper's two training rules only) and how
    the GP hyperparameters are chosen (``table-i`` or ``ml``, the paper's rule)."""

    name: str
    description: str
    model: Literal["identified", "identified-nonlinear", "paper", "per-patient"]
    reference_mg_dl: float | None
    post_meal_holdoff_min: float
    gp_rule: Literal["table-i", "ml"]


CONFIGURATIONS: dict[str, PaperConfiguration] = {
    "printed": PaperConfiguration(
        "printed", "eq. 9's printed model; reference 122 mg/dl; 6-h post-meal hold-off; Table I",
        "paper", 122.0, 360.0, "table-i",
    ),
    "identified": PaperConfiguration(
        "identified", "the model identified for adult#001; the paper's rules: reference Gb, the two "
        "training rules only, theta and l_P by maximum likelihood, sigma_n from the data",
        "identified", None, 0.0, "ml",
    ),
    "identified-nonlinear": PaperConfiguration(
        "identified-nonlinear", "as `identified`, with the paper's filter arrangement: the identified "
        "reduced nonlinear variant in the UKF, its linearisation at basal in the CFTOC and for the "
        "training data", "identified-nonlinear", None, 0.0, "ml",
    ),
    "identified-table-i": PaperConfiguration(
        "identified-table-i", "as `identified`, but with Table I's hyperparameters (the other rule the "
        "paper prints)", "identified", None, 0.0, "table-i",
    ),
}  # fmt: skip


#: The study's QP path: PIQP through the native fast path compiled from the cvxpy problem. Any QP
#: solver gives the same closed loop here (``make bench-solvers``, docs/solvers.md), and this one is the
#: fastest full-accuracy path, which the ten seeds per configuration need.
STUDY_CFTOC = CFTOCConfig(solver="PIQP", path="native", terminal="soft")


def _settings(
    conf: PaperConfiguration, gp: GPHyperparameters | None, terminal: Literal["soft", "hard"] = "soft"
) -> ControllerConfig:
    base = ControllerConfig(cftoc=replace(STUDY_CFTOC, terminal=terminal))
    return replace(
        base, model=conf.model, reference_mg_dl=conf.reference_mg_dl,
        training=replace(base.training, post_meal_holdoff_min=conf.post_meal_holdoff_min),
        gp=base.gp if gp is None else gp,
    )  # fmt: skip


def experiment_config(
    experiment: str,
    controller: str,
    configuration: str = "printed",
    seed: int = FIGURE_SEED,
    *,
    gp: GPHyperparameters | None = None,
) -> ClosedLoopConfig:
    """The configuration of one run of the paper study; ``gp`` the hyperparameters fitted by the
    paper's rule where the configuration asks for them."""
    if experiment not in STUDY_EXPERIMENTS:
        raise KeyError(f"unknown experiment {experiment!r}")
    conf = CONFIGURATIONS[configuration]
    if conf.gp_rule == "ml" and gp is None:
        raise ValueError(f"configuration {configuration!r} needs the hyperparameters fitted on its first run")
    return ClosedLoopConfig(
        patient="adult#001",
        controller=controller,  # type: ignore[arg-type]
        scenario=STUDY_EXPERIMENTS[experiment],
        seed=seed,
        days=7,
        sensitivity="paper",
        cgm_noise=True,
        controller_settings=_settings(conf, gp, "hard" if experiment == "paper-hard" else "soft"),
        # the paper's controller: no safety layer (it would suspend on low CGM and cap hourly insulin)
        safety=SafetyConfig(enabled=False),
    )


def fit_run_config(configuration: str) -> ClosedLoopConfig:
    """The first run whose training data the ML hyperparameters are fitted on: MPC (it collects
    training points without using them), the announced-meal scenario, seed :data:`FIT_SEED`."""
    conf = CONFIGURATIONS[configuration]
    cfg = experiment_config("paper", "mpc", "printed", FIT_SEED)
    return replace(cfg, controller_settings=_settings(conf, None))


@dataclass(frozen=True)
class StudyRun:
    """One run of the paper study: which experiment, controller, configuration and CGM seed."""

    experiment: str
    controller: str
    configuration: str
    seed: int

    @property
    def label(self) -> str:
        """``configuration/experiment/controller/seed<k>``, the run's folder under the results."""
        return f"{self.configuration}/{self.experiment}/{self.controller}/seed{self.seed}"


def study_runs(configurations: tuple[str, ...] | None = None) -> tuple[StudyRun, ...]:
    """Every run of the study: the announced-meal experiment on all :data:`SEEDS`, the
    unannounced one on the figures' seed, both controllers, for each configuration; and MPC with
    the hard terminal on the figures' seed."""
    confs = tuple(CONFIGURATIONS) if configurations is None else configurations
    runs = []
    for conf in confs:
        for experiment in EXPERIMENTS:
            seeds = SEEDS if experiment == "paper" else (FIGURE_SEED,)
            runs += [StudyRun(experiment, c, conf, s) for c in CONTROLLERS for s in seeds]
        runs.append(StudyRun("paper-hard", "mpc", conf, FIGURE_SEED))
    return tuple(runs)
