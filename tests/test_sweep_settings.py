"""Sweeps: controller settings from the file's tables and ``--set``, failed runs kept in the
summary with their reason, and progress lines."""

from __future__ import annotations

import io
import warnings
from pathlib import Path

import pandas as pd
import pytest

from study.common.errors import InputError
from study.experiments.sweep import check_sweep_out, load_sweep, parse_sweep, run_sweep

BASE = '[sweep]\npatients = ["adult#001"]\ncontrollers = ["mpc"]\nscenarios = ["random"]\ndays = 1\npath = "native"\n'


def test_tables_set_the_controller_of_every_run() -> None:
    tables = "[cftoc]\nN = 12\nR = 50\nterminal = 'hard'\n[gp]\ntheta = 0.08\n[safety]\nenabled = true\n"
    spec = parse_sweep(BASE + tables)
    (cfg,) = spec.configs
    s = cfg.controller_settings
    assert (s.cftoc.N, s.cftoc.R, s.gp.theta) == (12, 50.0, 0.08)
    assert all(c.safety.enabled for c in spec.configs)
    assert s.cftoc.terminal == "hard"


def test_overrides_apply_after_the_tables() -> None:
    spec = parse_sweep(BASE + "[cftoc]\nN = 12\n", overrides={"cftoc.N": "14", "filter.r_mg_dl": "9"})
    s = spec.configs[0].controller_settings
    assert (s.cftoc.N, s.filter.r_mg_dl) == (14, 9.0)


@pytest.mark.parametrize(
    ("tables", "message"),
    [
        ("[cftoc]\nNn = 12\n", "cftoc.Nn: unknown field of CFTOCConfig; allowed: N, Q, R"),
        ("[ctoc]\nN = 12\n", "ctoc: unknown table; allowed: sweep, cftoc, gp, filter, training, safety"),
        ("[cftoc]\nsolver = 'PIQP'\n", "cftoc.solver: a sweep's solvers are its sweep.solvers axis"),
        ("[cftoc]\nN = 'twelve'\n", "cftoc.N: 'twelve': must be a whole number"),
        ("[safety]\nenabled = false\nbolus_fasting_floor_mg_dl = 70.0\n", "safety.bolus_fasting_floor_mg_dl"),
    ],
)
def test_bad_tables_name_the_field(tables: str, message: str) -> None:
    with pytest.raises(InputError) as err:
        parse_sweep(BASE + tables)
    assert str(err.value).startswith(message), str(err.value)


def test_native_path_needs_a_native_solver() -> None:
    with pytest.raises(InputError, match=r"^cftoc\.path: no native path for SCS"):
        parse_sweep(BASE + 'solvers = ["SCS"]\n')


@pytest.mark.slow
def test_a_failed_run_stays_in_the_summary_with_its_reason(tmp_path: Path) -> None:
    """A profile file that vanishes between parsing and running: that run fails, the other runs."""
    profile = tmp_path / "k.csv"
    profile.write_text("hour,k_is\n0,1.0\n12,0.8\n")
    (tmp_path / "s.toml").write_text(BASE + f'sensitivity = ["paper", "{profile}"]\n')
    spec = load_sweep(tmp_path / "s.toml")
    profile.unlink()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = run_sweep(spec, tmp_path / "out", jobs=1, stream=io.StringIO())
    assert res["ran"] == 2 and len(res["failed"]) == 1
    summary = pd.read_csv(tmp_path / "out" / "summary.csv", keep_default_na=False)
    assert len(summary) == 2
    ok, bad = summary[summary.sensitivity == "paper"].iloc[0], summary[summary.sensitivity != "paper"].iloc[0]
    assert ok.failure_reason == "" and float(ok["day_and_night:mean"]) > 0
    assert "InputError" in bad.failure_reason and "sensitivity" in bad.failure_reason
    assert bad["day_and_night:mean"] == ""


def test_a_sweep_reports_progress_in_plain_lines_when_not_a_terminal(tmp_path: Path) -> None:
    stream = io.StringIO()
    spec = parse_sweep(BASE + "seeds = [1, 2]\n")
    run_sweep(spec, tmp_path / "s", jobs=1, stream=stream)
    lines = stream.getvalue().splitlines()
    assert lines[0].startswith("[sweep] 1/2 done") and lines[-1].startswith("[sweep] 2/2 done")
    assert "elapsed" in lines[-1]


def test_sweep_out_refused_unless_resume(tmp_path: Path) -> None:
    (tmp_path / "o" / "runs").mkdir(parents=True)
    with pytest.raises(InputError, match="--resume"):
        check_sweep_out(tmp_path / "o", resume=False)
    check_sweep_out(tmp_path / "o", resume=True)
    (tmp_path / "o" / "notes.txt").write_text("x")
    with pytest.raises(InputError, match="not a sweep's"):
        check_sweep_out(tmp_path / "o", resume=True)
