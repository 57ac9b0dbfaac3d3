"""Controller profiles: named sets of departures from the paper's configuration of the MPC.

A profile is what a researcher picks with ``study run --profile`` or a sweep file's ``profile``
key. ``paper`` is the configuration the paper specifies (and ``make figures`` uses): the identified
model, the reference at the patient's fasting glucose, Table I's hyperparameters. ``clinical``
lists each departure with the reason it is one; which values it holds is decided by the tuning
protocol (:mod:`study.experiments.tuning`) on tuning data only, never on the held-out days it is
reported on.

A profile configures the MPC and the GP-MPC and the safety layer around them. The baselines
(basal-bolus, oref0, oref1) have settings of their own that no profile touches: applied to them a
profile changes nothing and their configuration keeps the label ``paper``, so a sweep over both
profiles runs each baseline once.

Settings are dotted paths as ``study run --set`` takes them (:func:`with_settings`):
``safety.FIELD`` for the safety layer, every other path for the controller's
:class:`~study.control.mpc.ControllerConfig`. A user's explicit settings are applied after the
profile, so they win.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

from study.common.errors import InputError

if TYPE_CHECKING:
    from study.sim.loop import ClosedLoopConfig

#: the controllers a profile configures
PROFILED_CONTROLLERS = ("mpc", "gp-mpc")


@dataclass(frozen=True)
class Setting:
    """One setting of a profile: its dotted ``path`` (as ``--set``), its ``value`` and the
    ``reason`` for it."""

    path: str
    value: Any
    reason: str


@dataclass(frozen=True)
class ControllerProfile:
    """A named configuration of the MPC.

    Parameters
    ----------
    name : str
        What ``--profile`` and a sweep's ``profile`` key call it.
    summary : str
        What it is, in one line.
    own : tuple of Setting
        Its own settings; for a profile built on ``paper``, its departures from the paper.
    base : str or None
        The profile it builds on (its settings are applied first); None for the paper's.
    """

    name: str
    summary: str
    own: tuple[Setting, ...] = ()
    base: str | None = None

    def settings(self) -> dict[str, Any]:
        """Every setting the profile applies, its base's first (dotted path -> value)."""
        inherited = PROFILES[self.base].settings() if self.base else {}
        return inherited | {s.path: s.value for s in self.own}


#: Where the suite's defaults are not the paper's rule, the ``paper`` profile sets the rule.
PAPER = ControllerProfile(
    "paper",
    "the configuration the paper specifies, as make figures runs it",
    (
        Setting(
            "training.post_meal_holdoff_min",
            0.0,
            "the paper's two training-data rules only (TrainingConfig's 6-h hold-off is the "
            "suite's extension for the printed model)",
        ),
    ),
)

#: The clinical profile's departures from ``paper``: the choice of the tuning protocol
#: (:mod:`study.experiments.tuning`, which holds every candidate value) on its tuning data.
CLINICAL = ControllerProfile(
    "clinical",
    "the paper's controller tuned on tuning days for clinical targets (study settings lists how)",
    (
        Setting(
            "training.post_meal_holdoff_min",
            360.0,
            "GP training points within 6 h of an announced meal left out, where the controller "
            "model's meal response leaves a biased residual (study.control.training): more time "
            "in range on the tuning days with the same patient-scenario cells over the "
            "hypoglycaemia limits (no candidate of the search had none, so the rule's fallback "
            "chose: fewest such cells, then most time in range). Every other lever left more "
            "cells over the limits, the insulin-on-board limit off, the lower set points, the "
            "offset horizon, the bolus calculator's insulin-on-board subtraction and the CFTOC's "
            "low-glucose cost among them, so the safety layer keeps the paper's insulin-on-board "
            "limit (make tuning's record)",
        ),
    ),
    base="paper",
)


def ablation_name(setting: Setting) -> str:
    """The name of the profile that is ``paper`` with one departure of ``clinical`` alone."""
    return f"paper+{setting.path}"


#: Each departure of ``clinical`` alone on ``paper`` (``paper+PATH``), the runs of its ablation:
#: the held-out report measures each departure's effect as GP-MPC under it minus GP-MPC under
#: ``paper``. With a single departure that profile is ``clinical`` under another name.
ABLATIONS: dict[str, ControllerProfile] = {
    ablation_name(s): ControllerProfile(
        ablation_name(s), f"paper with clinical's {s.path} alone (its ablation)", (s,), base="paper"
    )
    for s in CLINICAL.own
}
PROFILES: dict[str, ControllerProfile] = {"paper": PAPER, "clinical": CLINICAL} | ABLATIONS
PROFILE_NAMES = tuple(PROFILES)
#: The profile of ``study run`` and of a sweep file that names none: a user running the suite's
#: controller for its own sake gets the tuned one; ``make figures`` builds the paper's
#: configurations itself (``study.experiments.paper``) and a sweep reproducing the paper says
#: ``profile = "paper"``.
DEFAULT_PROFILE = "clinical"


def get_profile(name: str) -> ControllerProfile:
    """The profile called ``name``.

    Parameters
    ----------
    name : str
        A name of :data:`PROFILES` (``paper``, ``clinical``, and ``paper+PATH`` for each departure
        of ``clinical``, :data:`ABLATIONS`).

    Returns
    -------
    ControllerProfile
        The profile.

    Raises
    ------
    InputError
        Field ``profile``, naming the allowed names, for any other name.
    """
    try:
        return PROFILES[name]
    except (KeyError, TypeError):
        raise InputError("profile", f"{name!r}: allowed are {', '.join(PROFILE_NAMES)}") from None


def with_settings(cfg: ClosedLoopConfig, assignments: Mapping[str, Any]) -> ClosedLoopConfig:
    """``cfg`` with settings (dotted paths, from ``--set``, a sweep file's tables or a profile)
    applied: ``safety.FIELD`` to the safety layer's configuration, every other path to the
    controller's (``ControllerConfig``: ``cftoc.N``, ``gp.theta``, ``model``...). The
    configurations validate the result themselves."""
    from study.common.settings import apply_settings

    safety = {k.split(".", 1)[1]: v for k, v in assignments.items() if k.startswith("safety.")}
    if "safety" in assignments:
        raise InputError("safety", "is a section: set its fields, e.g. safety.max_u_per_hour=3")
    rest = {k: v for k, v in assignments.items() if not k.startswith("safety.")}
    return replace(
        cfg,
        controller_settings=apply_settings(cfg.controller_settings, rest),
        safety=apply_settings(cfg.safety, safety, "safety."),
    )


def apply_profile(cfg: ClosedLoopConfig, name: str) -> ClosedLoopConfig:
    """``cfg`` with the departures of profile ``name`` applied and ``profile`` set to its name, for
    the MPC and the GP-MPC; any other controller's configuration unchanged (label ``paper``: see
    the module docstring).

    Parameters
    ----------
    cfg : ClosedLoopConfig
        A configuration at the paper's settings (a profile's departures replace those fields).
    name : str
        A name of :data:`PROFILES`.

    Returns
    -------
    ClosedLoopConfig
        The new configuration; ``cfg`` is unchanged.
    """
    profile = get_profile(name)
    if cfg.controller not in PROFILED_CONTROLLERS:
        return replace(cfg, profile="paper")
    return replace(with_settings(cfg, profile.settings()), profile=profile.name)
