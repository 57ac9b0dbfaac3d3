"""Sweeps: parsing and validation, resumption, and a real Dask LocalCluster giving exactly the
local-process results."""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import pytest
from cli_helpers import assert_bad_input, study

from study.errors import InputError
from study.results import TIMING_COLUMNS
from study.sweep import parse_sweep, run_sweep

SMALL = """
[sweep]
patients = ["adult#001", "adolescent#002", "child#003"]
controllers = ["gp-mpc"]
scenarios = ["random"]
seeds = [2]
days = 1
path = "native"
"""


def test_population_file_expands_to_60_runs() -> None:
    spec = parse_sweep(Path("experiments/population.toml").read_text())
    assert len(spec.configs) == 60
    assert {c.patient for c in spec.configs} == {c.patient for c in spec.configs if c.controller == "mpc"}
    assert all(c.controller_settings.reference_mg_dl is None for c in spec.configs)


def test_faults_are_a_sweep_axis() -> None:
    spec = parse_sweep(
        '[sweep]\npatients = ["adult#001"]\ncontrollers = ["mpc"]\nfaults = ["none", "all=2"]\n'
    )
    assert [bool(c.faults) for c in spec.configs] == [False, True]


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


def test_dask_local_cluster_equals_local_processes(tmp_path: Path) -> None:
    spec = parse_sweep(SMALL)
    local = run_sweep(spec, tmp_path / "local", jobs=2)
    dask = run_sweep(spec, tmp_path / "dask", dask="local:2")
    assert local["ran"] == dask["ran"] == 3 and not local["failed"] and not dask["failed"]
    a, b = _frames(tmp_path / "local"), _frames(tmp_path / "dask")
    assert a.keys() == b.keys() and len(a) == 3
    for key in a:
        pd.testing.assert_frame_equal(a[key][0], b[key][0])
        pd.testing.assert_frame_equal(a[key][1], b[key][1])
    # a rerun recomputes nothing
    again = run_sweep(spec, tmp_path / "local", jobs=2)
    assert again["ran"] == 0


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
    assert_bad_input(study("sweep", str(cfg), "--out", str(tmp_path / "o")), "sweep.controllers")
    assert not (tmp_path / "o").exists()
    assert_bad_input(study("sweep", str(tmp_path / "missing.toml"), "--out", str(tmp_path / "o")), "config")
    good = tmp_path / "good.toml"
    good.write_text(SMALL)
    assert_bad_input(study("sweep", str(good), "--dask", "nowhere", "--out", str(tmp_path / "o")), "dask")
    assert_bad_input(study("sweep", str(good), "--jobs", "0", "--out", str(tmp_path / "o")), "jobs")
    assert not (tmp_path / "o").exists()
