"""GP-MPC study suite: reproduction of Ortmann et al. (ACC 2019) and a closed-loop QP solver benchmark.

The public API is this namespace: ``import study`` and compose a run from its names, e.g.
``study.run_closed_loop(study.ClosedLoopConfig(patient="adult#001", scenario="everyday"))``.
Every name is defined in a submodule and documented there; ``study.__all__`` lists them by area:

* simulation: :func:`run_closed_loop` with :class:`ClosedLoopConfig` and :class:`ClosedLoopResult`,
  :func:`simulate_open_loop` with :class:`OpenLoopConfig` (or :class:`OpenLoopRun`, one minute at a
  time), and the :class:`PlantConfig` and
  :class:`FaultSpec` a run is configured with;
* patients and devices: :class:`Patient` (from the table by name, from a row or file of one's own,
  or changed with ``replace``), :func:`load_patient`, :func:`patient_names`; the :class:`Sensor`
  and :class:`InsulinPump` protocols a user's devices follow;
* scenarios: :func:`get_scenario`, the :class:`Scenario` classes of the library, :class:`Meal`,
  :class:`Bolus`;
* controllers: the :class:`Controller` protocol with :class:`PatientContext`, :class:`Tick` and
  :class:`Command`, the :class:`Forecaster` protocol (with :class:`Forecast`) that a controller
  with a model implements for the safety layer, and :func:`register_controller` for one's own;
  :class:`MPCController` with :class:`ControllerConfig` and :class:`CFTOCConfig`, and the
  :class:`Estimator` protocol it is given (:class:`DisturbanceEstimator`, the UKF, by default, or
  :class:`TrueStateEstimator`);
  :class:`BasalBolusController` with :class:`BasalBolusConfig`; OpenAPS's :class:`OrefController`
  with :class:`OrefConfig`; the controller profiles of the MPC (``paper``, ``clinical``):
  :func:`get_profile` gives a :class:`ControllerProfile`, :func:`apply_profile` applies one;
* safety: :class:`SafetyConfig`;
* metrics: :func:`glucose_metrics`, :func:`metrics_table`, :func:`risk`, :func:`overnight_mask`.

The names are imported on first use (PEP 562), so that ``import study`` and the command line's
start-up do not pay for numpy, pandas and cvxpy before a name is asked for.
"""

from __future__ import annotations

import importlib

__version__ = "0.1.0"

# typing.TYPE_CHECKING without importing typing, which would be most of this module's import time;
# type checkers take any constant of this name as true
TYPE_CHECKING = False

# the type checkers' and readers' view of the lazy names below (never executed at run time);
# tests/test_public_api.py checks that it, _LAZY and __all__ name the same objects
if TYPE_CHECKING:
    from typing import Any

    from study.control.basal_bolus import BasalBolusConfig, BasalBolusController
    from study.control.cftoc import CFTOCConfig
    from study.control.estimator import DisturbanceEstimator, Estimator, TrueStateEstimator
    from study.control.interface import Command, Controller, Forecast, Forecaster, PatientContext, Tick
    from study.control.mpc import ControllerConfig, MPCController
    from study.control.oref0.controller import OrefController
    from study.control.oref0.profile import OrefConfig
    from study.patient.patients import Patient, load_patient, patient_names
    from study.patient.plant import PlantConfig
    from study.safety.config import SafetyConfig
    from study.sim.faults import FaultSpec
    from study.sim.loop import ClosedLoopConfig, ClosedLoopResult, register_controller, run_closed_loop
    from study.sim.metrics import glucose_metrics, metrics_table, overnight_mask, risk
    from study.sim.open_loop import OpenLoopConfig, OpenLoopRun, simulate_open_loop
    from study.sim.profiles import ControllerProfile, apply_profile, get_profile
    from study.sim.rig import InsulinPump, Sensor
    from study.sim.scenario import Bolus, Meal
    from study.sim.scenarios import (
        CarbErrors,
        Everyday,
        Fasting,
        LateBolus,
        MealSlot,
        MissedBolus,
        Paper,
        PaperUnannounced,
        RandomMeals,
        Scenario,
        ScenarioEvents,
        get_scenario,
    )

#: public name -> the module that defines it, grouped by area as in the API reference
_LAZY: dict[str, str] = {
    # simulation
    "run_closed_loop": "study.sim.loop",
    "ClosedLoopConfig": "study.sim.loop",
    "ClosedLoopResult": "study.sim.loop",
    "simulate_open_loop": "study.sim.open_loop",
    "OpenLoopConfig": "study.sim.open_loop",
    "OpenLoopRun": "study.sim.open_loop",
    "PlantConfig": "study.patient.plant",
    "FaultSpec": "study.sim.faults",
    # patients and devices
    "Patient": "study.patient.patients",
    "load_patient": "study.patient.patients",
    "patient_names": "study.patient.patients",
    "Sensor": "study.sim.rig",
    "InsulinPump": "study.sim.rig",
    # scenarios
    "get_scenario": "study.sim.scenarios",
    "Scenario": "study.sim.scenarios",
    "ScenarioEvents": "study.sim.scenarios",
    "Paper": "study.sim.scenarios",
    "PaperUnannounced": "study.sim.scenarios",
    "RandomMeals": "study.sim.scenarios",
    "Everyday": "study.sim.scenarios",
    "MealSlot": "study.sim.scenarios",
    "CarbErrors": "study.sim.scenarios",
    "MissedBolus": "study.sim.scenarios",
    "LateBolus": "study.sim.scenarios",
    "Fasting": "study.sim.scenarios",
    "Meal": "study.sim.scenario",
    "Bolus": "study.sim.scenario",
    # controllers
    "Controller": "study.control.interface",
    "PatientContext": "study.control.interface",
    "Tick": "study.control.interface",
    "Command": "study.control.interface",
    "Forecast": "study.control.interface",
    "Forecaster": "study.control.interface",
    "register_controller": "study.sim.loop",
    "MPCController": "study.control.mpc",
    "ControllerConfig": "study.control.mpc",
    "Estimator": "study.control.estimator",
    "DisturbanceEstimator": "study.control.estimator",
    "TrueStateEstimator": "study.control.estimator",
    "CFTOCConfig": "study.control.cftoc",
    "BasalBolusController": "study.control.basal_bolus",
    "BasalBolusConfig": "study.control.basal_bolus",
    "OrefController": "study.control.oref0.controller",
    "OrefConfig": "study.control.oref0.profile",
    "ControllerProfile": "study.sim.profiles",
    "get_profile": "study.sim.profiles",
    "apply_profile": "study.sim.profiles",
    # safety
    "SafetyConfig": "study.safety.config",
    # metrics
    "glucose_metrics": "study.sim.metrics",
    "metrics_table": "study.sim.metrics",
    "risk": "study.sim.metrics",
    "overnight_mask": "study.sim.metrics",
}

# literal, so that type checkers see the re-exports; the same names as _LAZY (tested), in its order
# (by area, as the API reference's pages), not sorted
__all__ = [  # noqa: RUF022
    # simulation
    "run_closed_loop",
    "ClosedLoopConfig",
    "ClosedLoopResult",
    "simulate_open_loop",
    "OpenLoopConfig",
    "OpenLoopRun",
    "PlantConfig",
    "FaultSpec",
    # patients and devices
    "Patient",
    "load_patient",
    "patient_names",
    "Sensor",
    "InsulinPump",
    # scenarios
    "get_scenario",
    "Scenario",
    "ScenarioEvents",
    "Paper",
    "PaperUnannounced",
    "RandomMeals",
    "Everyday",
    "MealSlot",
    "CarbErrors",
    "MissedBolus",
    "LateBolus",
    "Fasting",
    "Meal",
    "Bolus",
    # controllers
    "Controller",
    "PatientContext",
    "Tick",
    "Command",
    "Forecast",
    "Forecaster",
    "register_controller",
    "MPCController",
    "ControllerConfig",
    "Estimator",
    "DisturbanceEstimator",
    "TrueStateEstimator",
    "CFTOCConfig",
    "BasalBolusController",
    "BasalBolusConfig",
    "OrefController",
    "OrefConfig",
    "ControllerProfile",
    "get_profile",
    "apply_profile",
    # safety
    "SafetyConfig",
    # metrics
    "glucose_metrics",
    "metrics_table",
    "risk",
    "overnight_mask",
]


def __getattr__(name: str) -> Any:
    """Import a public name's module on first use and keep the name here (PEP 562)."""
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'study' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # the next access is a plain attribute, without this function
    return value


def __dir__() -> list[str]:
    """The public names, imported or not, and the version (for ``dir`` and completion); not the
    helpers this module imports for itself."""
    return sorted([*__all__, "__version__"])
