"""The closed loop: virtual patient (with k_IS(t) and CGM noise) minute by minute, controller every
``Ts`` minutes (paper section V), in the order of the block diagram::

    meals -> patient -> CGM (+ sensor faults) -> safety: screen -> controller -> safety: limit -> pump

At each tick the safety layer screens the CGM reading once; the meal announced since the last tick
gets its bolus ``G / CR`` (the patient's carbohydrate ratio) through the safety layer's bolus
guard; the controller sees only the screened reading, the announcement, the bolus and what the pump
delivered; its request passes the safety layer's rate checks; the pump then holds that rate until
the next tick and delivers the bolus within the tick's minute. Unannounced meals give neither bolus
nor announcement; a meal announced late (``Meal.announce_delay_min``) is eaten from its start and
told, with its bolus, at the first tick at or after the announcement. The meals come from the
scenario library (:mod:`study.sim.scenarios`). Seeds: one ``seed`` per run feeds, through
``numpy.random.SeedSequence``, independent streams for the CGM noise, the random meals and the
faults.
"""

from __future__ import annotations

import math
import time
from collections import Counter
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field, replace
from functools import cached_property
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from study.common.errors import InputError, check_choice
from study.control.basal_bolus import BasalBolusController
from study.control.cftoc import CFTOC, CFTOCBackend
from study.control.estimator import Estimator, TrueStateEstimator
from study.control.interface import (
    NO_FORECAST,
    Command,
    Controller,
    Forecast,
    Forecaster,
    PatientContext,
    Tick,
)
from study.control.lunze import discretise
from study.control.models import controller_model
from study.control.mpc import BackendFactory, ControllerConfig, MPCController, cvxpy_backend
from study.control.native import native_backend
from study.control.oref0.bridge import NodeBridge, unavailable_reason
from study.control.oref0.controller import OrefController
from study.devices.pump import Pump
from study.patient.gain import guard_drop_per_unit, insulin_gain
from study.patient.patients import Patient, mean_adult_weight_kg, resolve_patient
from study.patient.plant import PlantConfig
from study.patient.sensitivity import load_profile
from study.safety.layer import SafetyConfig, SafetyLayer
from study.sim.faults import (
    CGMFaults,
    FaultPlan,
    FaultSpec,
    FaultyBridge,
    FaultyCFTOC,
    apply_meal_faults,
    draw_plan,
    faulted_meals,
)
from study.sim.metrics import metrics_frame, metrics_rows
from study.sim.profiles import PROFILE_NAMES
from study.sim.rig import PumpSpec, SensorSpec, build_rig, check_devices
from study.sim.scenario import Meal, intake_per_minute
from study.sim.scenarios import get_scenario
from study.sim.trace import TraceRecorder, trace_frame

if TYPE_CHECKING:
    import pandas as pd

TS_MIN = 5
CONTROLLERS = ("mpc", "gp-mpc", "basal-bolus", "oref0", "oref1")
#: the controllers computed by oref0's JavaScript in Node
OREF_CONTROLLERS = ("oref0", "oref1")
#: the controllers that read no controller model: standard therapy and oref0's
BASELINE_CONTROLLERS = ("basal-bolus", *OREF_CONTROLLERS)
MEAL_SIZES = ("paper", "weight")

#: ``wrap_cftoc``: wraps each CFTOC backend the controller builds (e.g. to record its steps)
BackendWrapper = Callable[[CFTOCBackend], CFTOCBackend]
#: ``controller_factory``: builds a controller of one's own from the patient's context
ControllerFactory = Callable[[PatientContext, "ClosedLoopConfig", BackendFactory], Controller]
#: controllers registered by name through the Python API (:func:`register_controller`)
_REGISTERED: dict[str, ControllerFactory] = {}


def register_controller(name: str, factory: ControllerFactory) -> None:
    """Make a controller of one's own a kind of :class:`ClosedLoopConfig` (``controller=name``),
    usable by :func:`run_closed_loop`, sweeps and the benchmark like the built-in ones.

    The registry lives in the Python process: a local sweep's worker processes inherit it (they
    are forked from the registering process); a Dask worker must register the same name itself.
    A stored result's key holds the name, not the factory's code: give a changed controller a new
    name (or a new results folder), or a resumed sweep keeps the old one's runs.

    Parameters
    ----------
    name : str
        The controller's name in configurations, sweeps and reports; not a built-in one.
    factory : callable
        ``factory(context, cfg, backend)`` builds the controller (a
        :class:`~study.control.interface.Controller`) from the patient's context, the run's
        configuration and the CFTOC backend factory (as ``run_closed_loop``'s
        ``controller_factory``).
    """
    if not isinstance(name, str) or not name or name in CONTROLLERS:
        raise InputError("controller", f"{name!r}: a new name, not one of {', '.join(CONTROLLERS)}")
    _REGISTERED[name] = factory


def controller_names() -> tuple[str, ...]:
    """The built-in controllers, then the registered ones (:func:`register_controller`)."""
    return CONTROLLERS + tuple(_REGISTERED)


@dataclass(frozen=True)
class ClosedLoopConfig:
    """One closed-loop run.

    Parameters
    ----------
    patient : str or Patient
        A name of the patient table (``adult#001``...; :func:`~study.patient.patients.patient_names`)
        or a :class:`~study.patient.patients.Patient` of one's own (:meth:`Patient.from_row`,
        :meth:`Patient.replace`...); a name is looked up once, when the run starts, and the
        object is what the run's plant, controller and safety layer are given.
    controller : str
        The kind of controller: ``mpc``, ``gp-mpc``, ``basal-bolus``, ``oref0``, ``oref1``
        (OpenAPS's algorithm, temp basals only or with SMB and UAM; its profile rules are
        ``controller_settings.oref``) or a name given to :func:`register_controller`; everything about how
        the MPC is set up and solved (model, reference, horizon, weights, terminal, solver, QP
        path, options, GP, filter, training rules) is in ``controller_settings`` and nowhere else.
    scenario : str
        A name of the scenario library (``study scenarios``; :func:`~study.sim.scenarios.get_scenario`).
    seed : int
        The run's one seed (a whole number >= 0), from which the CGM noise, the random meals and
        the faults draw their independent streams (:func:`seed_streams`).
    days : int
        Length of the run (whole days, 1 to 365, within what the scenario allows).
    sensitivity : str
        A k_IS profile (``study profiles``) or a CSV file with columns ``hour,k_is``.
    meal_size : {"paper", "weight"}
        The scenario's meal sizes as they are (``paper``, an adult's), or scaled by the patient's
        body weight relative to the cohort's mean adult weight (``weight``; see
        :func:`meal_size_factor`), what is announced with what is eaten.
    cgm_noise : bool
        False gives a noise-free sensor.
    sensor : str, SensorParams or callable
        A sensor of ``data/sensor_params.csv`` (``Dexcom``, ``GuardianRT`` or ``Navigator``), a
        parameter row of one's own, or a user's ``factory(minutes, seed)`` (e.g. a class) that
        builds an object with ``read(minute, sensor_glucose)`` (:class:`~study.sim.rig.Sensor`);
        ``seed`` is None when ``cgm_noise`` is false.
    pump : str, PumpLimits or InsulinPump
        A pump of ``data/pumps.csv`` (``Insulet`` or ``Cozmo``), its limits, or a user's object
        with ``deliver(basal_u_per_min, bolus_u)`` (:class:`~study.sim.rig.InsulinPump`).
    controller_settings : ControllerConfig
        The MPC's settings (also the basal-bolus baseline's, in ``basal_bolus``, and oref0's, in
        ``oref``).
    safety : SafetyConfig
        The safety layer's rules.
    plant : PlantConfig
        The plant's integration settings.
    faults : FaultSpec
        How many sensor, solver and meal faults to inject (none by default).
    profile : str
        The controller profile the settings were built from (:mod:`study.sim.profiles`:
        ``paper`` or ``clinical``), a label for reports: the settings themselves are what the run
        uses, so build a profiled configuration with :func:`~study.sim.profiles.apply_profile`.
    """

    patient: str | Patient = "adult#001"
    controller: str = "gp-mpc"
    scenario: str = "paper"
    seed: int = 1
    days: int = 7
    sensitivity: str = "paper"
    meal_size: Literal["paper", "weight"] = "paper"
    cgm_noise: bool = True
    sensor: SensorSpec = "GuardianRT"
    pump: PumpSpec = "Insulet"
    controller_settings: ControllerConfig = field(default_factory=ControllerConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    plant: PlantConfig = field(default_factory=PlantConfig)
    faults: FaultSpec = field(default_factory=FaultSpec)
    profile: str = "paper"

    def __post_init__(self) -> None:
        check_choice("profile", self.profile, PROFILE_NAMES)
        if not isinstance(self.patient, str | Patient):
            raise InputError("patient", f"{self.patient!r}: a name of the table or a Patient")
        check_devices(self.sensor, self.pump)
        check_choice("controller", self.controller, controller_names())
        check_choice("meal_size", self.meal_size, MEAL_SIZES)
        if isinstance(self.days, bool) or not (isinstance(self.days, int) and 1 <= self.days <= 365):
            raise InputError("days", f"{self.days!r}: must be a whole number of days in [1, 365]")
        get_scenario(self.scenario).check_days(self.days)
        if isinstance(self.seed, bool) or not (isinstance(self.seed, int) and 0 <= self.seed < 2**63):
            raise InputError("seed", f"{self.seed!r}: must be a whole number >= 0")
        if not isinstance(self.cgm_noise, bool):
            raise InputError("cgm_noise", f"{self.cgm_noise!r}: true or false")
        meal_faults = sum(n for k, n in self.faults.counts if k.startswith("meal_"))
        if meal_faults:  # counted on the run's own meals: some scenarios skip meals or whole days
            meal_rng = np.random.default_rng(seed_streams(self.seed)[1])
            n = len(get_scenario(self.scenario).events(self.days, meal_rng).meals)
            if meal_faults > n:
                raise InputError("faults", f"{meal_faults} meal faults, but {n} meals (one fault per meal)")

    @property
    def patient_name(self) -> str:
        """The patient's name (a label: the table's name, or the one a user's patient was given)."""
        return self.patient if isinstance(self.patient, str) else self.patient.name

    def with_cftoc(self, **changes: Any) -> ClosedLoopConfig:
        """This configuration with the CFTOC settings changed (solver, path, terminal, N...).

        Parameters
        ----------
        **changes
            Fields of :class:`~study.control.cftoc.CFTOCConfig` and their new values, e.g.
            ``solver="OSQP", path="native"``.

        Returns
        -------
        ClosedLoopConfig
            A new configuration; this one is unchanged.
        """
        cs = self.controller_settings
        return replace(self, controller_settings=replace(cs, cftoc=replace(cs.cftoc, **changes)))


@dataclass(frozen=True, eq=False)
class ClosedLoopResult:
    """What a closed-loop run gives: the trace and the metrics as tables (:attr:`trace`,
    :attr:`metrics`), built from the rows the run recorded when first read.

    Parameters
    ----------
    trace_rows : list of dict
        One row per control tick, each with every column of ``trace.csv`` (the outputs page).
    metrics_rows : list of dict
        The rows of :func:`~study.sim.metrics.metrics_table` on the plasma glucose.
    meals : tuple of Meal
        The meals of the run, after meal faults.
    wall_time_s : float
        The run's wall time (s).
    phase_time_s : dict of str to float
        Wall time per block (s): ``plant`` and the controller's blocks.
    command_shares : dict of str to float
        Share of ticks by command source (%): ``cftoc`` and each fallback.
    controller_record : dict
        What the controller records of itself (oref0's profile with its rules; empty for the
        others).
    patient : Patient or None
        The patient the run simulated (the configuration's, looked up if it was a name).

    Notes
    -----
    The tables are pandas frames made on first use, not by the run: ``study run`` writes the rows
    as CSV without pandas (:mod:`study.common.csv_rows`, the same bytes), whose import is about a
    fifth of a one-day run's process. A pickled result carries the rows only (the frames are made
    again on first use). Results compare by identity (``eq=False``): rows hold NaN, which equals
    nothing, so field-wise equality would call a result unequal to its own copy.
    """

    trace_rows: list[dict[str, Any]]
    metrics_rows: list[dict[str, Any]]
    meals: tuple[Meal, ...]
    wall_time_s: float
    phase_time_s: dict[str, float] = field(default_factory=dict)
    command_shares: dict[str, float] = field(default_factory=dict)
    controller_record: dict[str, Any] = field(default_factory=dict)
    patient: Patient | None = None

    def __getstate__(self) -> dict[str, Any]:
        return {k: v for k, v in self.__dict__.items() if k not in ("trace", "metrics")}

    @cached_property
    def trace(self) -> pd.DataFrame:
        """One row per control tick: the columns of ``trace.csv`` (the outputs page), in order."""
        return trace_frame(self.trace_rows)

    @cached_property
    def metrics(self) -> pd.DataFrame:
        """The long table of :func:`~study.sim.metrics.metrics_table` on the plasma glucose."""
        return metrics_frame(self.metrics_rows)

    def metric(self, metric: str, window: str = "day_and_night") -> float:
        """One value of :attr:`metrics`, e.g. ``metric("pct_70_180")`` (%), without building the
        table.

        Parameters
        ----------
        metric : str
            A metric's name (:data:`~study.sim.metrics.METRICS`).
        window : str
            ``day_and_night`` (the default) or ``overnight``.

        Returns
        -------
        float
            The value, in the metric's unit.

        Raises
        ------
        KeyError
            For a name or window that is not one of the table's rows.
        """
        for row in self.metrics_rows:
            if row["window"] == window and row["metric"] == metric:
                return float(row["value"])
        raise KeyError(f"no metric {metric!r} in window {window!r}")


@dataclass(frozen=True)
class Schedule:
    """What happens when: meals (after meal faults), announcements, unannounced meals and the
    scenario's own boluses (U) per tick, carbohydrate eaten and k_IS per minute, and the fault plan."""

    meals: tuple[Meal, ...]
    announced: dict[int, float]
    unannounced: dict[int, float]
    boluses: dict[int, float]
    cho: list[float]
    k_is: list[float]
    faults: FaultPlan
    #: the tick at a faulted meal's start -> its fault's kind (for the trace's ``fault`` column)
    meal_faults: dict[int, str] = field(default_factory=dict)


def seed_streams(seed: int) -> tuple[np.random.SeedSequence, np.random.SeedSequence, np.random.SeedSequence]:
    """The run's independent random streams from its ``seed``: CGM noise, meals, faults."""
    cgm, meals, faults = np.random.SeedSequence(seed).spawn(3)
    return cgm, meals, faults


def _tick_of(minute: int) -> int:
    """The first control tick at or after ``minute``."""
    return -(-minute // TS_MIN) * TS_MIN


def meal_size_factor(patient: Patient) -> float:
    """The ``weight`` rule: the patient's body weight over the mean adult weight of the cohort
    (86.1 kg). Why weight: the paper's meal ranges (40-90 g) are an adult's, about 1 g of
    carbohydrate per kg per main meal, and a child's energy, hence carbohydrate, needs scale with
    body mass; the adults' mean keeps the adults' meals as the paper has them on average."""
    return patient.BW / mean_adult_weight_kg()


def build_schedule(cfg: ClosedLoopConfig, meal_ss: np.random.SeedSequence, fault_ss: np.random.SeedSequence,
                   patient: Patient) -> Schedule:  # fmt: skip
    """The run's events from its configuration, seed streams and patient (its weight scales the
    meals under ``meal_size="weight"``); announced meals (and their boluses) are given at the
    first tick at or after their announcement (the start, unless the scenario announces late),
    the scenario's own boluses at the first tick at or after theirs."""
    minutes = cfg.days * 1440
    scale = meal_size_factor(patient) if cfg.meal_size == "weight" else 1.0
    events = get_scenario(cfg.scenario).events(cfg.days, np.random.default_rng(meal_ss), grams_scale=scale)
    fault_rng = np.random.default_rng(fault_ss)
    plan = draw_plan(cfg.faults, minutes, TS_MIN, fault_rng)
    meals = apply_meal_faults(events.meals, plan, fault_rng)
    meal_faults = {
        _tick_of(events.meals[i].minute): kind for i, kind in faulted_meals(len(events.meals), plan)
    }
    announced: dict[int, float] = {}
    for m in meals:
        tick = _tick_of(m.announced_minute)
        if m.told_grams > 0 and tick < minutes:
            announced[tick] = announced.get(tick, 0.0) + m.told_grams
    unannounced = {_tick_of(m.minute): m.grams for m in meals if not m.announced and m.eaten}
    boluses: dict[int, float] = {}
    for b in events.boluses:
        if _tick_of(b.minute) < minutes:
            boluses[_tick_of(b.minute)] = boluses.get(_tick_of(b.minute), 0.0) + b.units
    k_is = load_profile(cfg.sensitivity).at_minutes(np.arange(minutes)).tolist()
    cho = intake_per_minute(meals, minutes).tolist()
    return Schedule(meals=meals, announced=announced, unannounced=unannounced, boluses=boluses, cho=cho,
                    k_is=k_is, faults=plan, meal_faults=meal_faults)  # fmt: skip


def patient_context(params: Patient, cfg: ClosedLoopConfig) -> PatientContext:
    """What the controller is told of the patient."""
    return PatientContext(
        name=params.name, basal_u_per_min=params.basal_u_per_min, fasting_mg_dl=params.Gb,
        carb_ratio_g_per_u=params.CR, correction_factor_mg_dl_per_u=params.CF, weight_kg=params.BW,
        glucose_volume_dl_per_kg=params.Vg, ts_min=TS_MIN,
        u_max_u_per_min=cfg.controller_settings.cftoc.u_max_mU_per_min / 1000.0,
        total_daily_insulin_u=params.TDI,
    )  # fmt: skip


def build_controller(ctx: PatientContext, cfg: ClosedLoopConfig, backend: BackendFactory,
                     wrap_bridge: Callable[[Any], Any] | None = None, *, patient: Patient | None = None,
                     true_glucose: Callable[[], float] | None = None) -> Controller:  # fmt: skip
    """The run's controller: the basal-bolus baseline, or the MPC / GP-MPC on the configured
    model (identified for the patient, the printed one, or the printed one with ``B`` scaled to the
    patient's insulin gain measured on the plant of ``patient``), or oref0 / oref1 (a Node process
    running OpenAPS's code, killed when the run ends; ``wrap_bridge(bridge)``, if given, wraps each
    Node bridge it starts, e.g. to inject faults).

    The identified model is read by the patient's name (``study/data/models/<name>.json``): a
    patient changed with :meth:`Patient.replace` keeps its name, hence its base patient's
    identified model (identified on the unchanged plant; a mismatch a real device would have
    too). ``patient`` is needed by the ``per-patient`` model only, ``true_glucose()`` (the
    plant's glucose now, mg/dl) by the ``true-state`` estimator only."""
    settings = cfg.controller_settings
    if cfg.controller == "basal-bolus":
        return BasalBolusController(ctx, settings.basal_bolus)
    if cfg.controller in OREF_CONTROLLERS:
        why = unavailable_reason()
        if why is not None:
            raise InputError("controller", f"{cfg.controller}: {why}")

        def bridge(timeout_s: float) -> Any:
            return NodeBridge(timeout_s) if wrap_bridge is None else wrap_bridge(NodeBridge(timeout_s))

        return OrefController(ctx, settings.oref, smb=cfg.controller == "oref1", bridge_factory=bridge)
    vg, bw = ctx.glucose_volume_dl_per_kg, ctx.weight_kg
    if settings.model in ("identified", "identified-nonlinear"):
        model = controller_model(settings.model, ctx.name, vg, bw, ts_min=TS_MIN)
    else:
        scale = 1.0
        if settings.model == "per-patient":
            if patient is None:
                raise InputError("model", "per-patient: build_controller needs the patient")
            scale = insulin_gain(patient) / discretise().dc_gain
        model = discretise(TS_MIN, vg, bw, scale)
    estimator: Estimator | None = None
    if settings.estimator == "true-state":
        if true_glucose is None:
            raise InputError("estimator", "true-state: build_controller needs the plant's glucose")
        estimator = TrueStateEstimator(model, ctx.fasting_mg_dl, true_glucose)
    reference = ctx.fasting_mg_dl if settings.reference_mg_dl is None else settings.reference_mg_dl
    return MPCController(model, ctx.basal_u_per_min, ctx.fasting_mg_dl, reference, cfg=settings,
                         use_gp=cfg.controller == "gp-mpc", backend=backend, estimator=estimator)  # fmt: skip


def backend_factory(cfg: ClosedLoopConfig, plan: FaultPlan, now: Callable[[], int],
                    wrap: BackendWrapper | None) -> BackendFactory:  # fmt: skip
    """The configured QP path, wrapped by the fault injector (if the plan has solver faults) and by
    ``wrap`` (if given), in that order."""
    base: BackendFactory = native_backend if cfg.controller_settings.cftoc.path == "native" else cvxpy_backend

    def make(problem: CFTOC) -> CFTOCBackend:
        backend = base(problem)
        if plan.solver:
            backend = FaultyCFTOC(backend, plan, now)
        return wrap(backend) if wrap is not None else backend

    return make


class ClosedLoop:
    """The components of one run, stepped minute by minute (see module docstring)."""

    def __init__(self, cfg: ClosedLoopConfig, wrap_cftoc: BackendWrapper | None = None,
                 controller_factory: ControllerFactory | None = None) -> None:  # fmt: skip
        self.cfg = cfg
        params = resolve_patient(cfg.patient)  # the run's one look-up of a name; below, the object
        self.params = params
        self.minutes = cfg.days * 1440
        cgm_ss, meal_ss, fault_ss = seed_streams(cfg.seed)
        self.schedule = build_schedule(cfg, meal_ss, fault_ss, params)
        self.now = 0
        ctx = patient_context(params, cfg)
        plan = self.schedule.faults
        backend = backend_factory(cfg, plan, lambda: self.now, wrap_cftoc)
        controller_factory = controller_factory or _REGISTERED.get(cfg.controller)
        if controller_factory is not None:
            self.controller = controller_factory(ctx, cfg, backend)
        else:
            wrap = (lambda b: FaultyBridge(b, plan, lambda: self.now)) if plan.solver else None
            self.controller = build_controller(ctx, cfg, backend, wrap, patient=params,
                                               true_glucose=lambda: self.plant.bg)  # fmt: skip
        # the safety layer's forecast rules read a controller's model only if it has one
        self.forecaster = self.controller if isinstance(self.controller, Forecaster) else None
        seed = int(cgm_ss.generate_state(1)[0]) if cfg.cgm_noise else None
        rig = build_rig(params, self.minutes, seed, sensor=cfg.sensor, pump=cfg.pump, plant=cfg.plant)
        self.plant, self.cgm, self.pump = rig.plant, rig.cgm, rig.pump
        self.cgm_faults = CGMFaults(self.schedule.faults)
        needs_drop = cfg.safety.enabled and (cfg.safety.bolus_fasting_floor_mg_dl > 0 or cfg.safety.iob_limit)
        drop = guard_drop_per_unit(params, cfg.safety.drop_rule) if needs_drop else math.inf
        self.safety = SafetyLayer(
            cfg.safety, ctx.u_max_u_per_min, TS_MIN, drop_per_unit_mg_dl=drop, fasting_mg_dl=params.Gb,
            basal_u_per_min=params.basal_u_per_min, carb_ratio_g_per_u=params.CR,
        )  # fmt: skip
        self.recorder = TraceRecorder()
        self.plant_s = 0.0
        self.without_meal = self.meal_effect = math.nan

    def tick(self, t: int, delivered: float, last_bolus: float = 0.0) -> tuple[float, float]:
        """One control tick at minute ``t``: the rate to hold (U/min) and the bolus to give now (U);
        ``delivered`` the basal-channel rate of the last period (U/min), ``last_bolus`` the bolus
        the pump delivered at the last tick (U)."""
        self.now = t
        sched, safety = self.schedule, self.safety
        reading = self.cgm_faults.apply(t, self.cgm.read(t, self.plant.sensor_glucose))
        screened = safety.screen(float(t), reading)
        grams = sched.announced.get(t, 0.0)
        bolus = safety.meal_bolus(t, grams / self.params.CR, grams) if grams > 0 else 0.0
        release = safety.bolus_due(t, self.without_meal, self.meal_effect)
        # the person's own bolus (a scenario's): past the safety layer, but the controller is told
        bolus += release.units + sched.boluses.get(t, 0.0)
        cmd: Command = self.controller.step(Tick(
            float(t), screened.value, screened.verdict, announced_g=grams, bolus_u=bolus,
            delivered_u_per_min=delivered, not_eaten_g=release.not_eaten_g,
            not_eaten_announced_min=float(release.announced_min), last_bolus_delivered_u=last_bolus,
        ))  # fmt: skip
        forecast = self.forecaster.forecast() if self.forecaster is not None else NO_FORECAST
        if not isinstance(forecast, Forecast):
            raise TypeError(f"{type(self.controller).__name__}.forecast() returned "
                            f"{type(forecast).__name__}, not a Forecast")  # fmt: skip
        rate, reason = safety.command(cmd.rate_u_per_min, forecast.glucose_mg_dl, forecast.low_mg_dl)
        self.without_meal = forecast.without_meal_next_mg_dl
        self.meal_effect = forecast.meal_effect_next_mg_dl
        bolus += safety.extra_bolus(cmd.bolus_u)
        # a meal's fault is recorded at the meal's start; a sensor or solver fault there comes first
        fault = sched.faults.solver.get(t) or self.cgm_faults.kind(t) or sched.meal_faults.get(t, "")
        self.recorder.tick(t, bg=self.plant.bg, reading=reading, announced_g=grams,
                           unannounced_g=sched.unannounced.get(t, 0.0), k_is=sched.k_is[t], cmd=cmd,
                           forecast=forecast, sensor=screened.verdict, safety=release.reason or reason,
                           fault=fault)  # fmt: skip
        return rate, bolus

    def run(self, progress: Callable[[int, int], None] | None = None) -> None:
        """All minutes of the run; ``progress(tick, ticks)`` after each control tick if given."""
        rate, bolus, delivered, last_bolus = self.params.basal_u_per_min, 0.0, 0.0, 0.0
        n_ticks = self.minutes // TS_MIN
        sched, pump = self.schedule, self.pump
        # the suite's own pump is a function of its inputs alone, and the rate changes only at a
        # tick: its basal delivery is asked once a tick (a pump of one's own, every minute)
        pure = type(pump) is Pump
        for t in range(self.minutes):
            on_tick = t % TS_MIN == 0
            if on_tick:
                rate, bolus = self.tick(t, delivered, last_bolus)
                if progress is not None:
                    progress(t // TS_MIN + 1, n_ticks)
            if on_tick or not pure:
                delivered = pump.deliver(rate)
            delivered_bolus = pump.deliver(0.0, bolus) if on_tick else 0.0
            if on_tick:
                last_bolus = delivered_bolus
            self.recorder.minute(delivered / TS_MIN, delivered_bolus, sched.cho[t])
            t0 = time.perf_counter()
            self.plant.step(sched.cho[t], delivered + delivered_bolus, sched.k_is[t])
            self.plant_s += time.perf_counter() - t0


def run_closed_loop(
    cfg: ClosedLoopConfig,
    progress: Callable[[int, int], None] | None = None,
    wrap_cftoc: BackendWrapper | None = None,
    controller_factory: ControllerFactory | None = None,
) -> ClosedLoopResult:
    """Run one closed loop (see module docstring).

    Parameters
    ----------
    cfg : ClosedLoopConfig
        The run: patient, controller and its settings, scenario, days, seed, devices, safety.
    progress : callable, optional
        ``progress(step, total)`` is called at every control tick (ticks done, ticks in the run).
    wrap_cftoc : callable, optional
        ``wrap_cftoc(backend)`` wraps each CFTOC backend the controller builds (e.g. to record
        its inputs) and must return a :class:`~study.control.cftoc.CFTOCBackend`.
    controller_factory : callable, optional
        ``controller_factory(context, cfg, backend)`` builds one's own controller (a
        :class:`~study.control.interface.Controller`) from the patient's
        :class:`~study.control.interface.PatientContext`, this configuration and the CFTOC
        backend factory, instead of the configured one. A controller with a ``close()`` (oref0's
        Node process) is closed when the run ends, however it ends.

    Returns
    -------
    ClosedLoopResult
        The trace, the metrics, the meals and the timings.
    """
    t_start = time.perf_counter()
    loop = ClosedLoop(cfg, wrap_cftoc, controller_factory)
    close = getattr(loop.controller, "close", None)
    try:
        loop.run(progress)
    finally:
        if callable(close):
            close()
    rows = loop.recorder.rows()
    if len(rows) != loop.minutes // TS_MIN:
        raise RuntimeError("the trace must have one row per tick")
    metrics = metrics_rows(np.array([r["time_min"] for r in rows]), np.array([r["bg_mg_dl"] for r in rows]))
    phases = {"plant": loop.plant_s, **loop.controller.phase_time_s}
    record = getattr(loop.controller, "record", None)
    return ClosedLoopResult(rows, metrics, loop.schedule.meals, time.perf_counter() - t_start, phases,
                            command_shares(r["command_source"] for r in rows),
                            controller_record=record() if callable(record) else {},
                            patient=loop.params)  # fmt: skip


def command_shares(sources: Iterable[Any]) -> dict[str, float]:
    """Share of ticks by command source (%, to 4 decimals), by source name: ``count / ticks 100``
    rounded as numpy rounds (``np.round``, the rule of the pandas ``value_counts`` it replaces)."""
    counts = Counter(map(str, sources))
    total = sum(counts.values())
    return {k: float(np.round(counts[k] / total * 100.0, 4)) for k in sorted(counts)}
