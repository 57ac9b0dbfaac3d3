"""Sweeps: parsing and validation, resumption, and a real Dask LocalCluster giving exactly the
local-process results."""

from __future__ import annotations

import warnings
from pathlib import Path

import pandas as pd
import pytest
from cli_helpers import assert_bad_input, study_here

from study.common.errors import InputError
from study.common.workers import default_jobs
from study.experiments.sweep import interleave, load_sweep, parse_sweep, run_kind, run_sweep
from study.sim.results import TIMING_COLUMNS

SMALL = """
[sweep]
patients = ["adult#001", "adolescent#002", "child#003"]
controllers = ["gp-mpc"]
scenarios = ["random"]
seeds = [2]
days = 1
path = "native"
"""


def test_population_file_expands_to_180_runs() -> None:
    spec = parse_sweep(Path("experiments/population.toml").read_text())
    assert len(spec.configs) == 30 * 3 * 2  # patients x {basal-bolus, mpc, gp-mpc} x meal-size rules
    assert {c.patient for c in spec.configs} == {c.patient for c in spec.configs if c.controller == "mpc"}
    assert {c.meal_size for c in spec.configs} == {"paper", "weight"}
    assert all(c.controller_settings.reference_mg_dl is None for c in spec.configs)
    assert all(c.controller_settings.model == "identified" for c in spec.configs)


def test_runs_are_started_round_robin_over_their_kinds() -> None:
    spec = parse_sweep(Path("experiments/population_oref.toml").read_text())
    items = [(c, str(i)) for i, c in enumerate(spec.configs)]
    order = interleave(items)
    assert sorted(k for _, k in order) == sorted(k for _, k in items)  # every run once
    kinds = [run_kind(c) for c, _ in order]
    # the five controllers' 7-day runs alternate from the start, each kind in the file's order
    assert kinds[:5] == [f"{c}/7d" for c in ("basal-bolus", "mpc", "gp-mpc", "oref0", "oref1")]
    assert kinds[5:10] == kinds[:5]
    first_oref1 = [k for c, k in order if c.controller == "oref1"]
    assert first_oref1 == [k for c, k in items if c.controller == "oref1"]


def test_faults_are_a_sweep_axis() -> None:
    spec = parse_sweep(
        '[sweep]\npatients = ["adult#001"]\ncontrollers = ["mpc"]\nfaults = ["none", "all=2"]\n'
    )
    assert [bool(c.faults) for c in spec.configs] == [False, True]


def test_both_fault_population_files_run_the_campaigns_safety_layer() -> None:
    """The campaign's layer has the insulin-on-board limit, whatever the default profile holds."""
    for name in ("faults_population.toml", "faults_population_per_patient.toml"):
        spec = parse_sweep(Path("experiments", name).read_text())
        assert {(c.safety.enabled, c.safety.iob_limit) for c in spec.configs} == {(True, True)}, name


def test_fault_population_file_pairs_every_patient_with_and_without_faults() -> None:
    spec = parse_sweep(Path("experiments/faults_population.toml").read_text())
    assert len(spec.configs) == 60
    assert {c.patient for c in spec.configs if c.faults} == {c.patient for c in spec.configs if not c.faults}
    safety = {c.safety for c in spec.configs}
    assert len(safety) == 1
    (s,) = safety
    assert (
        s.enabled and s.bolus_fasting_floor_mg_dl == 70.0 and s.bolus_upfront_fraction == 1.0 and s.iob_limit
    )
    from study.experiments.campaign import MEAL_CV

    assert {c.controller_settings.filter.meal_cv for c in spec.configs} == {MEAL_CV}
    assert {c.controller_settings.model for c in spec.configs} == {"identified"}


def test_groups_expand() -> None:
    spec = parse_sweep('[sweep]\npatients = ["child"]\ncontrollers = ["mpc"]\n')
    assert [c.patient for c in spec.configs] == [f"child#{i:03d}" for i in range(1, 11)]


@pytest.mark.parametrize(
    ("text", "field"),
    [
        ("[sweep]\npatients = 'adult#999'\n", "sweep.patients"),
        ("[sweep]\ncontrollers = ['pid']\n", "sweep.controllers"),
        ("[sweep]\nscenarios = ['holiday']\n", "sweep.scenarios"),
        ("[sweep]\nseeds = [-1]\n", "sweep.seeds"),
        ("[sweep]\ndays = 0\n", "sweep.days"),
        ("[sweep]\ndays = 'seven'\n", "sweep.days"),
        ("[sweep]\nreference = 900\n", "sweep.reference"),
        ("[sweep]\nmodel = 'mine'\n", "sweep.model"),
        ("[sweep]\npath = 'fast'\n", "sweep.path"),
        ("[sweep]\nsafety = 'yes'\n", "sweep.safety"),
        ("[sweep]\nsolvers = ['NOSUCH']\n", "sweep.solvers"),
        ("[sweep]\nwibble = 1\n", "sweep.wibble"),
        ("[other]\nx = 1\n", "sweep"),
        ("[sweep\n", "sweep"),
        ("[sweep]\nsensitivity = ['nope']\n", "sensitivity"),
        ("[sweep]\nfaults = ['teleport=3']\n", "faults"),
        ("[sweep]\nsafety = true\nbolus_floor = 10\n", "sweep.bolus_floor"),
        ("[sweep]\nbolus_floor = 90\n", "sweep.bolus_floor"),  # the gate needs the safety layer
        ("[sweep]\nsafety = true\nbolus_split = 0\n", "sweep.bolus_split"),
        ("[sweep]\nbolus_split = 0.5\n", "sweep.bolus_split"),
    ],
)
def test_bad_sweep_names_the_key(text: str, field: str) -> None:
    with pytest.raises(InputError) as err:
        parse_sweep(text)
    assert str(err.value).startswith(field)


def _frames(out: Path) -> dict[str, tuple[pd.DataFrame, pd.DataFrame]]:
    runs = {}
    for folder in sorted((out / "runs").iterdir()):
        tr = pd.read_csv(folder / "trace.csv").drop(columns=list(TIMING_COLUMNS))
        runs[folder.name] = (tr, pd.read_csv(folder / "metrics.csv"))
    return runs


@pytest.mark.slow  # starts a Dask LocalCluster
def test_dask_local_cluster_equals_local_processes(tmp_path: Path) -> None:
    spec = parse_sweep(SMALL)
    # at least two of each, so that the comparison is between two parallel paths
    workers = max(2, default_jobs())
    local = run_sweep(spec, tmp_path / "local", jobs=workers)
    dask = run_sweep(spec, tmp_path / "dask", dask=f"local:{workers}")
    assert local["ran"] == dask["ran"] == 3 and not local["failed"] and not dask["failed"]
    a, b = _frames(tmp_path / "local"), _frames(tmp_path / "dask")
    assert a.keys() == b.keys() and len(a) == 3
    for key in a:
        pd.testing.assert_frame_equal(a[key][0], b[key][0])
        pd.testing.assert_frame_equal(a[key][1], b[key][1])
    # a rerun recomputes nothing
    again = run_sweep(spec, tmp_path / "local", jobs=workers)
    assert again["ran"] == 0


@pytest.mark.slow
def test_summary_keeps_the_sweep_files_order_whatever_order_the_runs_start_in(tmp_path: Path) -> None:
    # the file's order is gp-mpc s2, gp-mpc s3, basal-bolus s2, basal-bolus s3; the runs start
    # gp-mpc, basal-bolus, gp-mpc, basal-bolus
    spec = parse_sweep(
        SMALL.replace('controllers = ["gp-mpc"]', 'controllers = ["gp-mpc", "basal-bolus"]')
        .replace('patients = ["adult#001", "adolescent#002", "child#003"]', 'patients = ["adult#001"]')
        .replace("seeds = [2]", "seeds = [2, 3]")
    )
    order = [c.controller for c, _ in interleave([(c, str(i)) for i, c in enumerate(spec.configs)])]
    assert order == ["gp-mpc", "basal-bolus"] * 2 != [c.controller for c in spec.configs]
    run_sweep(spec, tmp_path, jobs=2)
    summary = pd.read_csv(tmp_path / "summary.csv")
    assert list(zip(summary.controller, summary.seed, strict=True)) == [
        (c.controller, c.seed) for c in spec.configs
    ]
    assert summary.failure_reason.isna().all()


@pytest.mark.slow
def test_interrupted_sweep_resumes(tmp_path: Path) -> None:
    spec = parse_sweep(SMALL)
    run_sweep(spec, tmp_path, jobs=1)
    victim = sorted((tmp_path / "runs").iterdir())[0]
    (victim / "trace.csv").unlink()  # as if the process died before this file was in place
    res = run_sweep(spec, tmp_path, jobs=1)
    assert res["ran"] == 1 and (victim / "trace.csv").is_file()
    assert len(pd.read_csv(tmp_path / "summary.csv")) == 3


def test_cli_sweep_bad_input(tmp_path: Path) -> None:
    cfg = tmp_path / "s.toml"
    cfg.write_text("[sweep]\ncontrollers = ['pid']\n")
    assert_bad_input(study_here(["sweep", str(cfg), "--out", str(tmp_path / "o")]), "sweep.controllers")
    assert not (tmp_path / "o").exists()
    assert_bad_input(
        study_here(["sweep", str(tmp_path / "missing.toml"), "--out", str(tmp_path / "o")]), "config"
    )
    good = tmp_path / "good.toml"
    good.write_text(SMALL)
    assert_bad_input(
        study_here(["sweep", str(good), "--dask", "nowhere", "--out", str(tmp_path / "o")]), "dask"
    )
    assert_bad_input(study_here(["sweep", str(good), "--jobs", "0", "--out", str(tmp_path / "o")]), "jobs")
    assert_bad_input(
        study_here(["sweep", str(good), "--reuse", str(tmp_path), "--out", str(tmp_path / "o")]), "reuse"
    )
    assert not (tmp_path / "o").exists()


BASAL = """
[sweep]
patients = ["adult#001"]
controllers = ["basal-bolus"]
scenarios = ["random", "everyday"]
seeds = [2]
days = 1
"""


@pytest.mark.slow
def test_a_sweep_takes_the_runs_another_holds_instead_of_running_them(tmp_path: Path) -> None:
    """``reuse``: the runs of another sweep's folder with the same key (configuration and code)
    arrive whole, timing record included, and only the rest run; they are the files the same runs
    give when run here, and the summary is the same as if all had run here."""
    first = run_sweep(parse_sweep(BASAL), tmp_path / "a", jobs=1)
    assert first["ran"] == 2 and first["reused"] == 0
    wider = parse_sweep(BASAL.replace('["random", "everyday"]', '["random", "everyday", "paper"]'))
    (tmp_path / "b" / "runs").mkdir(parents=True)
    stale = tmp_path / "b" / "runs" / f".{next((tmp_path / 'a' / 'runs').iterdir()).name}.reuse.tmp"
    stale.mkdir()  # a copy interrupted earlier
    (stale / "trace.csv").write_text("half")
    res = run_sweep(wider, tmp_path / "b", jobs=1, reuse=(p for p in [tmp_path / "a"]))
    assert res["reused"] == 2 and res["ran"] == 1 and not res["failed"] and not stale.exists()
    again = run_sweep(wider, tmp_path / "c", jobs=1)  # all three run here
    assert again["ran"] == 3
    for run in (tmp_path / "a" / "runs").iterdir():
        for name in ("trace.csv", "metrics.csv"):
            assert (tmp_path / "b" / "runs" / run.name / name).read_bytes() == (
                tmp_path / "c" / "runs" / run.name / name
            ).read_bytes()
        assert (tmp_path / "b" / "timing" / f"{run.name}.json").is_file()
    assert pd.read_csv(tmp_path / "b" / "summary.csv").equals(pd.read_csv(tmp_path / "c" / "summary.csv"))
    # a reuse interrupted after the run was in place: the next sweep takes its timing record
    # (a record of a run taken from ``a``: the one that ran in ``b`` has no record there to take)
    lost = tmp_path / "b" / "timing" / f"{next((tmp_path / 'a' / 'runs').iterdir()).name}.json"
    lost.unlink()
    assert run_sweep(wider, tmp_path / "b", jobs=1, reuse=[tmp_path / "a"])["reused"] == 0
    assert lost.is_file()
    with pytest.raises(InputError, match="reuse"):
        run_sweep(wider, tmp_path / "d", jobs=1, reuse=[tmp_path / "nowhere"])


def test_a_run_that_cannot_be_copied_is_left_to_run(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from study.experiments import sweep

    source = tmp_path / "a" / "runs" / "k1"
    source.mkdir(parents=True)
    (source / "run.json").write_text('{"key": "k1"}')
    monkeypatch.setattr(sweep, "is_done", lambda folder, key: (folder / "run.json").is_file())

    def broken(src: str, dst: str) -> None:
        raise PermissionError(src)

    monkeypatch.setattr(sweep, "_link_or_copy", broken)
    assert sweep.reuse_stored(tmp_path / "b", ["k1"], [tmp_path / "a"]) == 0
    assert list((tmp_path / "b" / "runs").iterdir()) == []


def _summary_row(patient: str, faults: str, lt54: float) -> dict[str, object]:
    return {"patient": patient, "faults": faults, "key": f"{patient}-{faults}",
            "day_and_night:pct_lt_54": lt54, "day_and_night:pct_lt_70": 2 * lt54,
            "day_and_night:pct_70_180": 80.0}  # fmt: skip


def test_fault_population_report_judges_the_criterion_from_known_values() -> None:
    """Hand-made summary with known answers: the margin is 0.5 pp, inclusive; a patient without a
    fault-free run is left out."""
    from paper_figures.faults_population_report import per_patient

    summary = pd.DataFrame(
        [
            _summary_row("a", "none", 0.0), _summary_row("a", "all=2", 0.5),  # exactly at the margin
            _summary_row("b", "none", 0.25), _summary_row("b", "all=2", 1.0),  # 0.75 pp above
            _summary_row("c", "none", 3.0), _summary_row("c", "all=2", 1.0),  # faults helped
            _summary_row("d", "all=2", 0.0),  # no fault-free run
        ]
    )  # fmt: skip
    table = per_patient(summary).set_index("patient")
    assert list(table.index) == ["a", "b", "c"]
    assert table.holds.to_dict() == {"a": "yes", "b": "no", "c": "yes"}
    assert table.loc["b", "<54 % faulted"] == 1.0 and table.loc["b", "<54 % fault-free"] == 0.25


def test_fault_population_report_counts_bad_commands(tmp_path: Path) -> None:
    from paper_figures.faults_population_report import U_MAX, bad_commands

    for key, rates in {"k1": [0.0, U_MAX, 0.05], "k2": [float("nan"), -0.01, U_MAX * 1.01, 0.02]}.items():
        (tmp_path / "runs" / key).mkdir(parents=True)
        pd.DataFrame({"insulin_u_per_min": rates}).to_csv(tmp_path / "runs" / key / "trace.csv", index=False)
    assert bad_commands(tmp_path, ["k1"]) == 0
    assert bad_commands(tmp_path, ["k1", "k2"]) == 3


@pytest.mark.slow
def test_fault_population_report_of_a_real_sweep(tmp_path: Path) -> None:
    """The report of a real (1-day, 2-patient) fault sweep: one row per patient, every command of
    the traces within the pump's range, and the report written with its provenance header."""
    from paper_figures.faults_population_report import bad_commands, main, per_patient

    text = (
        '[sweep]\npatients = ["adult#001", "child#001"]\ncontrollers = ["gp-mpc"]\ndays = 1\n'
        'model = "per-patient"\npath = "native"\nsafety = true\nbolus_floor = 90\n'
        'faults = ["none", "meal_phantom=2,cgm_gap=5"]\n'
    )
    (tmp_path / "s.toml").write_text(text)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        run_sweep(load_sweep(tmp_path / "s.toml"), tmp_path / "r", jobs=1)
    summary = pd.read_csv(tmp_path / "r" / "summary.csv", keep_default_na=False, dtype={"key": str})
    assert list(per_patient(summary).patient) == ["adult#001", "child#001"]
    assert bad_commands(tmp_path / "r", summary.key.tolist()) == 0
    assert main(["--results", str(tmp_path / "r"), "--out", str(tmp_path / "b")]) == 0
    report = (tmp_path / "b" / "REPORT.md").read_text()
    assert "of 2** patients" in report and "- commit: `" in report and "- generated: " in report
