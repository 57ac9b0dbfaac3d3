"""``study run`` / ``study sweep``: no result lost by accident, settings from the command line,
help texts that are true."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import pytest
from cli_helpers import assert_bad_input, study, study_here

from study.sim.results import claim

ONE_DAY = ("run", "--controller", "mpc", "--days", "1", "--cgm-noise", "off")


@pytest.mark.slow
def test_second_run_into_the_same_folder_is_refused_and_the_first_is_intact(tmp_path: Path) -> None:
    out = tmp_path / "deep" / "er" / "gp"  # parents are created
    first = study([*ONE_DAY, "--out", str(out)])
    assert first.returncode == 0, first.stderr
    before = {f.name: f.read_bytes() for f in out.iterdir()}
    assert set(before) == {"trace.csv", "metrics.csv", "run.json"}
    second = study([*ONE_DAY, "--seed", "2", "--out", str(out)])
    assert_bad_input(second, "out")
    assert "--force" in second.stderr
    assert {f.name: f.read_bytes() for f in out.iterdir()} == before
    forced = study([*ONE_DAY, "--seed", "2", "--out", str(out), "--force"])
    assert forced.returncode == 0, forced.stderr
    assert json.loads((out / "run.json").read_text())["config"]["seed"] == 2
    assert sorted(p.name for p in out.parent.iterdir()) == ["gp"]  # no temporary or lock file left


@pytest.mark.slow
def test_a_folder_being_written_refuses_a_second_writer(tmp_path: Path) -> None:
    """The claim is a real lock held by another process: the CLI refuses before it runs."""
    out = tmp_path / "busy"
    holder = subprocess.Popen(
        [sys.executable, "-c", f"from pathlib import Path; from study.sim.results import claim\n"
         f"with claim(Path({str(out)!r})):\n    print('held', flush=True); input()"],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert holder.stdout is not None and holder.stdout.readline().strip() == "held"
        r = study([*ONE_DAY, "--out", str(out)])
        assert_bad_input(r, "out")
        assert "another run is writing" in r.stderr and not out.exists()
    finally:
        holder.communicate("\n", timeout=30)
    with claim(out):  # released when the holder ended
        pass


@pytest.mark.slow
def test_set_reaches_the_controller_and_run_json(tmp_path: Path) -> None:
    out = tmp_path / "n12"
    r = study([*ONE_DAY, "--set", "cftoc.N=12", "--set", "cftoc.R=50", "--set", "gp.theta=0.08",
               "--set", "cftoc.solver=clarabel", "--out", str(out)])  # fmt: skip
    assert r.returncode == 0, r.stderr
    config = json.loads((out / "run.json").read_text())["config"]
    cftoc = config["controller_settings"]["cftoc"]
    assert (cftoc["N"], cftoc["R"], config["controller_settings"]["gp"]["theta"]) == (12, 50.0, 0.08)
    assert cftoc["solver"] == "CLARABEL"  # one source of truth for the solver: the CFTOC settings
    assert cftoc["path"] == "native"  # the path chosen for the solver --set named


@pytest.mark.parametrize(
    ("argv", "solver", "path"),
    [
        ([], "PIQP", "native"),
        (["--solver", "clarabel"], "CLARABEL", "native"),
        (["--path", "cvxpy"], "PIQP", "cvxpy"),
        (["--set", "cftoc.solver=SCS"], "SCS", "cvxpy"),  # no native adapter
        (["--set", "cftoc.path=cvxpy"], "PIQP", "cvxpy"),
        (["--set", "cftoc.solver_options.max_iter=50"], "PIQP", "cvxpy"),  # the solver's own option names
    ],
)
def test_the_qp_path_follows_the_solver_unless_named(argv: list[str], solver: str, path: str) -> None:
    from study.cli.main import build_parser
    from study.cli.run import _run_config

    args = build_parser().parse_args(["run", "--controller", "gp-mpc", "--out", "unused", *argv])
    cftoc = _run_config(args).controller_settings.cftoc
    assert (cftoc.solver, cftoc.path) == (solver, path)


@pytest.mark.parametrize(
    ("setting", "field", "says"),
    [
        ("cftoc.Nn=12", "cftoc.Nn", "allowed: N, Q, R, u_max_mU_per_min, terminal"),
        ("cftoc.N=twelve", "cftoc.N", "whole number"),
        ("cftoc.N=0", "cftoc.N", "[1, 500]"),
        ("gpp.theta=1", "gpp", "allowed: reference_mg_dl, model, cftoc, gp, filter, training, basal_bolus"),
        ("cftoc=1", "cftoc", "is a section"),
        ("safety.enabled=maybe", "safety.enabled", "true or false"),
        ("use_gp=false", "use_gp", "unknown field of ControllerConfig"),
        ("N12", "set", "SECTION.FIELD=VALUE"),
        ("safety.bolus_fasting_floor_mg_dl=80", "safety.bolus_fasting_floor_mg_dl", "safety layer off"),
    ],
)
def test_bad_setting_is_one_line_naming_the_field(
    tmp_path: Path, setting: str, field: str, says: str
) -> None:
    extra = ("--safety", "off") if "floor" in setting else ()
    r = study_here([*ONE_DAY, *extra, "--set", setting, "--out", str(tmp_path / "o")])
    assert_bad_input(r, field)
    assert says in r.stderr and not (tmp_path / "o").exists()


def _parsers() -> list[tuple[str, argparse.ArgumentParser]]:
    from study.cli.main import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return [("study", parser), *((f"study {n}", p) for n, p in sub.choices.items())]


def test_every_option_says_what_it_does_and_its_default() -> None:
    for name, parser in _parsers():
        for action in parser._actions:
            if isinstance(action, argparse._HelpAction | argparse._SubParsersAction):
                continue
            text = action.help or ""
            assert len(text) > 15, (name, action.dest)
            takes_value = action.nargs != 0 and action.option_strings
            if takes_value and not action.required:
                assert "default" in text, (name, action.dest, text)
            if action.choices and action.option_strings:
                assert all(str(c) in text for c in action.choices), (name, action.dest, text)


def test_help_never_runs_the_job(tmp_path: Path) -> None:
    for name, _ in _parsers():
        r = subprocess.run(
            [sys.executable, "-m", *name.split(), "--help"], capture_output=True, text=True, cwd=tmp_path
        )
        assert r.returncode == 0 and r.stdout.startswith("usage"), (name, r.stderr)
    r = study(["run", "--controller", "mpc", "--out", str(tmp_path / "x"), "--help"])
    assert r.returncode == 0 and not (tmp_path / "x").exists()
    assert list(tmp_path.iterdir()) == []


def test_profiles_prints_clock_times() -> None:
    r = study(["profiles"])
    assert r.returncode == 0
    assert "paper: 00:00 k_IS 1.18, 04:00 k_IS 0.7, 10:00 k_IS 1, 20:00 k_IS 1.18" in r.stdout


def test_settings_lists_every_field_with_its_default() -> None:
    r = study_here(["settings"])
    assert r.returncode == 0
    for line in ("cftoc.N = 30  (whole number)", "gp.theta = 0.071  (number)", "filter.r_mg_dl = 8.0  (number)",
                 "training.max_abs = 2.0  (number)", "safety.enabled = True  (true or false)"):  # fmt: skip
        assert line in r.stdout.splitlines()


SMALL = '[sweep]\npatients = ["adult#001"]\ncontrollers = ["mpc"]\nscenarios = ["random"]\ndays = 1\npath = "native"\n'


@pytest.mark.slow
def test_sweep_folder_is_refused_unless_resume(tmp_path: Path) -> None:
    sweep = tmp_path / "s.toml"
    sweep.write_text(SMALL)
    out = tmp_path / "a" / "b"
    first = study(["sweep", str(sweep), "--out", str(out), "--jobs", "1"])
    assert first.returncode == 0, first.stderr
    assert "1 ran now" in first.stdout
    assert_bad_input(study(["sweep", str(sweep), "--out", str(out)]), "out")
    again = study(["sweep", str(sweep), "--out", str(out), "--resume"])
    assert (
        again.returncode == 0
        and "nothing to run: all stored" in again.stdout
        and "median" not in again.stdout
    )
    dry = study(["sweep", str(sweep), "--out", str(out), "--resume", "--dry-run"])
    assert "1 runs, 1 already stored" in dry.stdout
