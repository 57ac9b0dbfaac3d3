"""Objects a user builds: a :class:`Patient` of one's own runs wherever a table patient
does, a user's sensor, pump and controller run in the closed loop, the MPC is given its estimator,
and the patient table is read in one place only (below the command line nothing resolves a name)."""

from __future__ import annotations

import ast
import csv
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import study
from study.common.errors import InputError
from study.common.tables import data_file, read_csv_table
from study.control.interface import Command, Forecast, Forecaster, PatientContext, Tick
from study.patient import patients
from study.patient.patients import Patient, load_patient
from study.safety.config import SafetyConfig
from study.sim.loop import ClosedLoopConfig, patient_context, register_controller, run_closed_loop
from study.sim.open_loop import OpenLoopConfig, simulate_open_loop
from study.sim.results import config_dict, result_key
from study.sim.rig import InsulinPump, Sensor

STUDY = Path(study.__file__).parent
TIMING = ["solve_time_s", "solver_time_s"]


def _table_row(name: str) -> dict[str, str]:
    """The patient's row of both shipped tables, as a user's file would hold it."""
    params = {r["Name"]: r for r in read_csv_table(data_file("vpatient_params.csv")).rows}
    quest = {r["Name"]: r for r in read_csv_table(data_file("Quest.csv")).rows}
    return {**params[name], **{k: v for k, v in quest[name].items() if k != "Name"}}


def _trace(cfg: ClosedLoopConfig) -> pd.DataFrame:
    return run_closed_loop(cfg).trace.drop(columns=TIMING)


def test_a_patient_from_the_table_row_is_the_table_patient() -> None:
    for name in ("adolescent#003", "adult#001", "child#010"):
        assert Patient.from_row(_table_row(name)) == load_patient(name) == Patient.named(name)
    assert study.Patient is Patient is patients.PatientParams  # the earlier name is an alias


@pytest.mark.slow
def test_modified_patient_runs_its_own_plant_and_equals_a_row_with_that_value(tmp_path: Path) -> None:
    """adult#001 with Vmx x 0.8 as a Patient: its trace differs from the table's adult#001 and is
    the same as that of a row (a user's CSV file) holding that value."""
    base = Patient.named("adult#001")
    weaker = base.replace(Vmx=0.8 * base.Vmx)
    row = _table_row("adult#001")
    row["Vmx"] = repr(0.8 * base.Vmx)
    path = tmp_path / "my_patients.csv"
    with path.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(row))
        writer.writeheader()
        writer.writerow(row)
    from_file = Patient.from_csv(path, "adult#001")
    assert from_file == weaker and from_file.Vmx != base.Vmx

    cfg = ClosedLoopConfig(patient="adult#001", controller="mpc", days=1)
    table = _trace(cfg)
    modified = _trace(replace(cfg, patient=weaker))
    pd.testing.assert_frame_equal(modified, _trace(replace(cfg, patient=from_file)))
    # less insulin-dependent uptake: higher glucose, the same meals
    assert modified.bg_mg_dl.mean() > table.bg_mg_dl.mean() + 1.0
    pd.testing.assert_frame_equal(table, _trace(replace(cfg, patient=base)))  # the object = the name


def test_open_loop_takes_a_patient() -> None:
    base = Patient.named("child#002")
    by_name = simulate_open_loop(OpenLoopConfig(patient="child#002", days=0.5))
    pd.testing.assert_frame_equal(by_name, simulate_open_loop(OpenLoopConfig(patient=base, days=0.5)))
    other = simulate_open_loop(OpenLoopConfig(patient=base.replace(kp3=1.2 * base.kp3), days=0.5))
    assert not np.allclose(other.bg_mg_dl, by_name.bg_mg_dl)


def test_replace_and_rows_refuse_what_is_not_a_patient(tmp_path: Path) -> None:
    base = Patient.named("adult#001")
    with pytest.raises(InputError, match="'vmx' is not a patient parameter"):
        base.replace(vmx=0.02)
    row = _table_row("adult#001")
    del row["kp3"]
    with pytest.raises(InputError, match="missing columns kp3"):
        Patient.from_row(row)
    with pytest.raises(InputError, match="BW = 'heavy' is not a number"):
        Patient.from_row({**_table_row("adult#001"), "BW": "heavy"})
    with pytest.raises(InputError, match="0 rows named"):
        Patient.from_csv(data_file("Quest.csv"), "nobody#001")  # type: ignore[arg-type]
    with pytest.raises(InputError, match="patient"):
        ClosedLoopConfig(patient=42)  # type: ignore[arg-type]


def test_result_key_of_a_table_patient_is_unchanged_and_a_users_holds_its_parameters() -> None:
    by_name = ClosedLoopConfig(patient="adult#001")
    as_object = ClosedLoopConfig(patient=Patient.named("adult#001"))
    assert config_dict(as_object) == config_dict(by_name) and config_dict(by_name)["patient"] == "adult#001"
    assert result_key(as_object) == result_key(by_name)
    assert "estimator" not in config_dict(by_name)["controller_settings"]  # as stored results have it
    base = Patient.named("adult#001")
    weaker = replace(by_name, patient=base.replace(Vmx=0.8 * base.Vmx))
    assert config_dict(weaker)["patient"]["Vmx"] == pytest.approx(0.8 * base.Vmx)
    assert result_key(weaker) != result_key(by_name)
    true_state = replace(
        by_name, controller_settings=replace(by_name.controller_settings, estimator="true-state")
    )
    assert config_dict(true_state)["controller_settings"]["estimator"] == "true-state"
    assert config_dict(replace(by_name, sensor=BiasedSensor))["sensor"].endswith("test_patient.BiasedSensor")


class BiasedSensor:
    """A user's sensor: noise-free, reads 20 mg/dl high, samples every minute."""

    built: list[tuple[int, int | None]] = []  # noqa: RUF012

    def __init__(self, minutes: int, seed: int | None) -> None:
        BiasedSensor.built.append((minutes, seed))
        self.reads = 0

    def read(self, minute: int, sensor_glucose: float) -> float:
        self.reads += 1
        return sensor_glucose + 20.0


class HalfPump:
    """A user's pump: delivers half of the basal asked for, boluses in full."""

    def deliver(self, basal_u_per_min: float, bolus_u: float = 0.0) -> float:
        return 0.5 * max(basal_u_per_min, 0.0) + max(bolus_u, 0.0)


class BasalOnly:
    """A user's controller: the patient's basal rate, always."""

    def __init__(self, ctx: PatientContext) -> None:
        self.rate = ctx.basal_u_per_min
        self.phase_time_s: dict[str, float] = {}

    def step(self, tick: Tick) -> Command:
        return Command(self.rate, "user")


register_controller("test-basal-only", lambda ctx, cfg, backend: BasalOnly(ctx))


def test_a_users_sensor_class_runs_in_the_closed_loop() -> None:
    assert isinstance(BiasedSensor(1, None), Sensor) and isinstance(HalfPump(), InsulinPump)
    BiasedSensor.built.clear()
    cfg = ClosedLoopConfig(controller="basal-bolus", days=1, cgm_noise=False)
    plain, biased = run_closed_loop(cfg).trace, run_closed_loop(replace(cfg, sensor=BiasedSensor)).trace
    assert BiasedSensor.built == [(1440, None)]
    # the same plant at the first tick, read 20 mg/dl high by the user's sensor
    assert biased.cgm_mg_dl.iloc[0] == pytest.approx(plain.cgm_mg_dl.iloc[0] + 20.0, abs=1e-9)
    assert not np.allclose(biased.bg_mg_dl, plain.bg_mg_dl)  # the controller saw it: corrections differ


def test_a_users_controller_runs_in_the_closed_loop() -> None:
    cfg = ClosedLoopConfig(controller="test-basal-only", days=1, pump=HalfPump())
    res = run_closed_loop(cfg)
    basal = Patient.named("adult#001").basal_u_per_min
    assert (res.trace.command_source == "user").all()
    assert res.trace.insulin_u_per_min.iloc[1] == pytest.approx(
        0.5 * basal, rel=1e-9
    )  # the user's pump delivered


class ForecastsLowAtNight:
    """A user's controller with a model of its own: basal always, a forecast of 60 mg/dl before
    06:00 and of 150 after (a :class:`~study.control.interface.Forecaster`), and its own count
    of the ticks in the trace's ``iob`` column."""

    def __init__(self, ctx: PatientContext) -> None:
        self.rate = ctx.basal_u_per_min
        self.phase_time_s: dict[str, float] = {}
        self.night = False
        self.ticks = 0

    def step(self, tick: Tick) -> Command:
        self.night = (tick.time_min % 1440) < 360
        self.ticks += 1
        return Command(
            self.rate, "user", diagnostics={"iob_u": float(self.ticks), "controller_reason": "mine"}
        )

    def forecast(self) -> Forecast:
        glucose = 60.0 if self.night else 150.0
        return Forecast(glucose_mg_dl=glucose, low_mg_dl=glucose)


def test_the_safety_layer_reads_a_users_forecast_and_the_trace_its_diagnostics() -> None:
    """The forecast suspend acts on what the user's controller forecasts (suspends at night,
    nothing by day), and its diagnostics land in their trace columns; a controller without a
    forecast (the basal-only one) leaves the forecast columns NaN."""
    cfg = ClosedLoopConfig(days=1, safety=SafetyConfig(enabled=True))
    assert isinstance(ForecastsLowAtNight(patient_context(Patient.named("adult#001"), cfg)), Forecaster)
    tr = run_closed_loop(cfg, controller_factory=lambda ctx, c, b: ForecastsLowAtNight(ctx)).trace
    night = (tr.time_min % 1440) < 360
    assert (tr.insulin_u_per_min[night] == 0.0).all() and tr.safety[night].str.endswith("_suspend").all()
    assert (tr.insulin_u_per_min[~night] > 0.0).all() and (tr.safety[~night] == "").all()
    np.testing.assert_array_equal(tr.glucose_pred_mg_dl, np.where(night, 60.0, 150.0))
    np.testing.assert_array_equal(tr.iob_u, np.arange(1, len(tr) + 1, dtype=float))
    assert (
        tr.controller_reason == "mine"
    ).all() and tr.gp_mean_mg_dl_per_min.isna().all()  # the rest: defaults
    plain = run_closed_loop(replace(cfg, controller="test-basal-only")).trace
    assert plain.glucose_pred_mg_dl.isna().all() and plain.glucose_forecast_low_mg_dl.isna().all()


def test_a_diagnostic_that_is_not_a_controller_column_is_refused_by_name() -> None:
    class Typo(BasalOnly):
        def step(self, tick: Tick) -> Command:
            return Command(self.rate, "user", diagnostics={"iob_units": 1.0})

    with pytest.raises(ValueError, match=r"Command.diagnostics: iob_units is not a controller column"):
        run_closed_loop(ClosedLoopConfig(days=1), controller_factory=lambda ctx, c, b: Typo(ctx))

    class WrongKind(BasalOnly):
        def step(self, tick: Tick) -> Command:
            return Command(self.rate, "user", diagnostics={"iob_u": "1.5"})

    with pytest.raises(ValueError, match=r"Command.diagnostics: iob_u = '1.5' is not a number"):
        run_closed_loop(ClosedLoopConfig(days=1), controller_factory=lambda ctx, c, b: WrongKind(ctx))


def test_a_forecast_that_is_not_a_forecast_is_refused_by_the_controllers_name() -> None:
    class Sloppy(BasalOnly):
        def forecast(self) -> float:
            return 120.0

    with pytest.raises(TypeError, match=r"Sloppy.forecast\(\) returned float, not a Forecast"):
        run_closed_loop(ClosedLoopConfig(days=1), controller_factory=lambda ctx, c, b: Sloppy(ctx))


@pytest.mark.slow
def test_mpc_with_the_true_state_estimator_runs_and_differs_from_the_ukf() -> None:
    cfg = ClosedLoopConfig(controller="mpc", days=1)
    ukf = _trace(cfg)
    true_state = _trace(
        replace(cfg, controller_settings=replace(cfg.controller_settings, estimator="true-state"))
    )
    assert (true_state.command_source == "cftoc").mean() > 0.9
    assert not np.allclose(true_state.insulin_u_per_min, ukf.insulin_u_per_min)
    # its glucose is the plant's at every accepted tick; the UKF's is not
    ok = true_state.sensor == "ok"
    np.testing.assert_allclose(true_state.glucose_est_mg_dl[ok], true_state.bg_mg_dl[ok], atol=1e-9)
    assert np.abs(ukf.glucose_est_mg_dl - ukf.bg_mg_dl).max() > 1.0


def _calls(tree: ast.AST) -> set[str]:
    """Names called in ``tree``: ``f(...)`` as ``f``, ``a.b(...)`` as ``a.b`` and as ``b``."""
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Call):
            f = node.func
            if isinstance(f, ast.Name):
                out.add(f.id)
            elif isinstance(f, ast.Attribute):
                out.add(f.attr)
                if isinstance(f.value, ast.Name):
                    out.add(f"{f.value.id}.{f.attr}")
    return out


#: where a name may become a patient: the command lines, and the entry points of a run, which
#: resolve the configuration's name once and pass the object down
NAME_LOOKUPS = {"load_patient", "Patient.named", "PatientParams.named"}
RUN_ENTRIES = {"study/sim/loop.py", "study/sim/open_loop.py", "study/envs/glucose.py"}
COMMAND_LINES = ("study/cli/", "study/identification/cli.py")


def test_patient_parameters_are_read_from_the_table_in_one_place_only() -> None:
    """An AST scan of ``study/``: the table's files are named, and ``_table`` used, only in
    ``study/patient/patients.py``; a name is turned into a patient (``load_patient``,
    ``Patient.named``) only there and at the command lines; ``resolve_patient`` (a name or a
    Patient) only at the entry points of a run."""
    home = "study/patient/patients.py"
    offenders: list[str] = []
    for path in sorted(STUDY.rglob("*.py")):
        rel = path.relative_to(STUDY.parent).as_posix()
        if rel == home:
            continue
        source = path.read_text()
        tree = ast.parse(source)
        strings = {
            n.value for n in ast.walk(tree) if isinstance(n, ast.Constant) and isinstance(n.value, str)
        }
        # the table's cache, imported from its module or reached as an attribute (another module's
        # own function of that name is not it)
        names = {n.attr for n in ast.walk(tree) if isinstance(n, ast.Attribute)}
        names |= {a.name for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)
                  and (n.module or "").endswith("patients") for a in n.names}  # fmt: skip
        if any(s.endswith(("vpatient_params.csv", "Quest.csv")) for s in strings) or "_table" in names:
            offenders.append(f"{rel}: reads the patient table")
        if _calls(tree) & NAME_LOOKUPS and not rel.startswith(COMMAND_LINES):
            offenders.append(f"{rel}: turns a name into a patient")
        if "resolve_patient" in _calls(tree) and rel not in RUN_ENTRIES:
            offenders.append(f"{rel}: resolves a patient below a run's entry point")
    assert not offenders, offenders


@pytest.mark.slow
def test_a_run_of_a_patient_not_in_the_table_never_reads_the_table(monkeypatch: pytest.MonkeyPatch) -> None:
    """At run time: a user's patient whose name is not in the table runs the closed loop (MPC on
    the per-patient model, whose insulin gain is measured on that patient's plant; the safety
    layer's guards, measured likewise) and the open loop, with the table unreadable."""
    base = Patient.named("adult#004")
    mine = base.replace(name="user#001", Vmx=1.1 * base.Vmx)

    def no_table() -> None:
        raise AssertionError("the patient table was read")

    monkeypatch.setattr(patients, "_table", no_table)
    cfg = ClosedLoopConfig(patient=mine, controller="mpc", days=1, sensor=BiasedSensor)
    cfg = replace(cfg, controller_settings=replace(cfg.controller_settings, model="per-patient"))
    res = run_closed_loop(cfg)
    assert res.patient is mine and math.isfinite(res.trace.bg_mg_dl.mean())
    assert (res.trace.command_source == "cftoc").mean() > 0.9
    frame = simulate_open_loop(OpenLoopConfig(patient=mine, days=0.25))
    assert len(frame) == 360
    with pytest.raises(AssertionError, match="the patient table was read"):
        run_closed_loop(replace(cfg, patient="adult#004"))  # the check itself: a name does read it


def test_identification_and_the_environment_take_a_patient() -> None:
    """The identification experiments run the plant of the patient they are given (a changed
    one too), and the gymnasium environment takes a Patient as it takes a name."""
    from study.identification.experiment import DesignConfig, designed_experiment

    base = Patient.named("adult#002")
    design = DesignConfig(days=1, seed=3)
    plain = designed_experiment(base, design)
    changed = designed_experiment(base.replace(Vmx=0.8 * base.Vmx), design)
    assert plain.patient == changed.patient == "adult#002" and plain.basal_ref == changed.basal_ref
    assert changed.bg.mean() > plain.bg.mean()
    pytest.importorskip("gymnasium")
    from study.envs.glucose import GlucoseEnv

    env = GlucoseEnv(patient=base.replace(name="user#002"), scenario="paper", seed=1, days=1)
    _obs, info = env.reset()
    assert env.patient == "user#002" and info["bg_mg_dl"] == pytest.approx(base.Gb)


def test_devices_as_data_rows_run_as_their_names() -> None:
    from study.devices.pump import load_pump
    from study.devices.sensor import load_sensor

    cfg = ClosedLoopConfig(controller="basal-bolus", days=1, sensor="Dexcom", pump="Cozmo")
    rows = replace(cfg, sensor=load_sensor("Dexcom"), pump=load_pump("Cozmo"))
    pd.testing.assert_frame_equal(_trace(cfg), _trace(rows))
    assert config_dict(rows)["sensor"]["kind"] == "SensorParams"
    with pytest.raises(InputError, match="sensor"):
        ClosedLoopConfig(sensor=BiasedSensor(1440, None))  # an instance: give its factory (the class)


def test_patients_full_writes_rows_that_read_back_to_the_same_patients() -> None:
    from cli_helpers import study_here

    done = study_here(["patients", "--full"])
    assert done.returncode == 0, done.stderr
    rows = list(csv.DictReader(done.stdout.splitlines()))
    assert len(rows) == 30
    for row in rows:
        assert Patient.from_row(row) == Patient.named(row["Name"])


def test_a_patient_file_on_the_command_line_runs_the_users_row(tmp_path: Path) -> None:
    """``study run --patient-file`` runs the named row of the user's file (adult#001 with Vmx x 0.8,
    under its own name): the trace of the same Patient built in Python; a name the file lacks or
    a file that is not there is one line and exit status 2, with nothing written."""
    from cli_helpers import assert_bad_input, study_here

    base = Patient.named("adult#001")
    mine = base.replace(name="mine", Vmx=0.8 * base.Vmx)
    path = tmp_path / "mine.csv"
    with path.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(mine.to_row()))
        writer.writeheader()
        writer.writerow({k: repr(v) if isinstance(v, float) else v for k, v in mine.to_row().items()})
    out = tmp_path / "run"
    args = ["run", "--controller", "basal-bolus", "--days", "1", "--patient-file", str(path)]
    done = study_here([*args, "--patient", "mine", "--out", str(out)])
    assert done.returncode == 0, done.stderr
    from_cli = pd.read_csv(out / "trace.csv").drop(columns=TIMING)
    in_python = _trace(ClosedLoopConfig(patient=mine, controller="basal-bolus", days=1))
    # the same run: equal to the ten significant digits trace.csv is written with
    np.testing.assert_allclose(from_cli.bg_mg_dl.to_numpy(), in_python.bg_mg_dl.to_numpy(), rtol=1e-9, atol=0)
    assert (
        from_cli.bg_mg_dl.mean()
        != _trace(ClosedLoopConfig(patient=base, controller="basal-bolus", days=1)).bg_mg_dl.mean()
    )
    # a name the file lacks, a file that is not there, a file without --patient (not adult#001's row)
    for bad in (
        ["--patient", "nobody"],
        ["--patient", "mine", "--patient-file", str(tmp_path / "no.csv")],
        [],
    ):
        assert_bad_input(study_here([*args, *bad, "--out", str(tmp_path / "bad")]), "patient")
    assert not (tmp_path / "bad").exists()
