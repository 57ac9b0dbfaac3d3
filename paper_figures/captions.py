"""Captions of the figures: per figure, one sentence on what the paper's figure shows and one on what
ours shows, for the reports to print under each image (``caption(name)``).

``paper`` is None for the figures the paper does not have (population and solver benchmark).
"""

from __future__ import annotations

from dataclasses import dataclass

from study.common.errors import InputError


@dataclass(frozen=True)
class Caption:
    """``figure``: the image's file stem; ``paper``: what the paper's figure shows (None: the paper
    has no such figure); ``ours``: what our figure shows."""

    figure: str
    paper: str | None
    ours: str

    def __post_init__(self) -> None:
        for name in ("figure", "ours"):
            if not getattr(self, name).strip():
                raise InputError(f"caption.{name}", "must be a non-empty sentence")
        if self.paper is not None and not self.paper.strip():
            raise InputError("caption.paper", "must be a non-empty sentence or None")

    def text(self) -> str:
        """The two sentences as one Markdown paragraph."""
        paper = self.paper if self.paper is not None else "The paper has no such figure."
        return f"*Paper:* {paper} *Ours:* {self.ours}"


_ALL = (
    Caption(
        "fig1_block_diagram",
        "The block diagram of the proposed controller: an Unscented Kalman Filter, the Gaussian Process"
        " and a Model Predictive Controller (the image itself is missing from the paper's source).",
        "The loop of one control tick as this suite runs it: meals (eaten, and announced with their bolus"
        " G/CR), the virtual patient, the CGM, the safety layer's sensor, rate and bolus guards (off in"
        " the paper's runs), the pump, and the GP-MPC (UKF, training data and their postprocessing, GP,"
        " CFTOC).",
    ),
    Caption(
        "fig2_training_data",
        "The training data of the Gaussian Process, kept and discarded (meal or out of range), its"
        " prediction with its variance, and the diurnal insulin-sensitivity rhythm k_IS(t).",
        "The week of the GP-MPC run with announced meals: training points by fate, the GP's first-step"
        " prediction +- 2 sigma at every tick, and k_IS(t), above close-ups of the whole 2.5-h prediction"
        " the CFTOC used at 03:00 on days 2, 4 and 6, recomputed from the stored kept points.",
    ),
    Caption(
        "fig3_announced",
        "Blood glucose (upper panel) and insulin (lower panel) of GP-MPC and MPC over the seven days with"
        " announced meals.",
        "BG with the 70-180 mg/dl band and the reference, the meal boluses in U, and the basal-rate insulin"
        " in mU/min of MPC and GP-MPC over the seven days with announced meals (adult#001, CGM seed 1).",
    ),
    Caption(
        "fig4_announced_closeup",
        "A close-up of day 5 of the announced-meal run, GP-MPC against MPC.",
        "The same three panels for day 5 alone, on a time-of-day axis.",
    ),
    Caption(
        "fig5_unannounced",
        "GP-MPC and MPC over the seven days with the 60 g breakfast of day 3 unannounced (orange"
        " triangle), so that no bolus is given for it.",
        "BG, meal boluses and basal-rate insulin of both controllers over the seven days with the 60 g"
        " breakfast of day 3 unannounced (orange triangle; no bolus on the bolus strip at that time).",
    ),
    Caption(
        "fig6_unannounced_closeup",
        "A close-up of the period after the unannounced meal, showing that the controller behaves as"
        " before on the following day.",
        "The same panels from 06:00 of day 3 to the end of day 4, the unannounced breakfast marked.",
    ),
    Caption(
        "cvga",
        None,
        "The control variability grid of the 30 virtual patients: each run at its minimum and maximum BG"
        " with the zones A-E shaded, a patient's MPC and GP-MPC runs joined, and the runs per zone.",
    ),
    Caption(
        "paired",
        None,
        "Per patient, time < 70 mg/dl and time 70-180 mg/dl (% of the 7 days) under MPC and under GP-MPC,"
        " coloured by patient group, with each controller's median.",
    ),
    Caption(
        "agp",
        None,
        "The ambulatory glucose profile of each controller over the 30 patients: median and 25-75 % and"
        " 5-95 % bands of BG by time of day.",
    ),
)
CAPTIONS: dict[str, Caption] = {c.figure: c for c in _ALL}


def caption(figure: str) -> str:
    """The caption paragraph of ``figure`` (an image's file stem, e.g. ``fig2_training_data``)."""
    if figure not in CAPTIONS:
        raise InputError("figure", f"{figure!r} is not one of {sorted(CAPTIONS)}")
    return CAPTIONS[figure].text()
