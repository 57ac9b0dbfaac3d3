"""The suite's speed against its targets, measured in one run: the closed loop, the plant alone, and a
whole ``study run`` process from start to exit.

What it measures (each a median of ``--repeats`` runs, after one warm-up run that is not counted):

- the 7-day closed loop on the ``paper`` days (adult#001, seed 1, safety layer on, the identified
  model, PIQP on the native path) for GP-MPC, MPC and basal-bolus, in this process: the run's
  wall time (:attr:`~study.sim.loop.ClosedLoopResult.wall_time_s`: setting up and running the
  loop, not the interpreter's start), PIQP's own solve time in the same run (the trace's
  ``solver_time_s``, the time PIQP reports) and their ratio, and the time per block;
- the 7-day open-loop plant (``solvers_bench.bench_plant``'s configuration: three meals a day with
  their boluses, noisy CGM);
- ``study run --days 1`` as a new process (``python -m study run``), wall time from start to exit,
  for basal-bolus and for GP-MPC on the native path with PIQP: as ``make`` installs the checkout
  (``cached``: the dependencies' bytecode compiled at install, the package's by ``make``'s
  compile step, which this script runs first), and as an install that compiled none of the
  package (``no bytecode written``: ``PYTHONDONTWRITEBYTECODE=1``, the ``study`` package a copy
  without bytecode, so each of its modules is compiled in memory at every start). Both read the
  compiled QP from a cache folder of this script's own (``STUDY_CACHE_DIR``), which the warm-up
  run fills, as a checkout's ``build/cache`` is filled by its first run; one more row, ``gp-mpc,
  cached, QP compiled``, gives every run an empty cache folder: a first run, which imports cvxpy
  to compile its QP;
- the import of the closed loop (``import study.sim.loop``) and of cvxpy alone, as new processes.

Each row carries its target where one is set and whether it is met. Timings mean something only on
a quiet machine; the ratios are less sensitive to load, as both sides slow together.

Usage: ``python -m solvers_bench.speed [--repeats 5] [--out build/speed]``.
"""

from __future__ import annotations

import argparse
import math
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

import study
from solvers_bench.bench_plant import seven_day_config
from solvers_bench.bench_solvers import HelpFormatter
from study.common.atomic import make_folder, write_csv, write_text
from study.common.errors import InputError
from study.common.provenance import header_lines
from study.common.report import markdown
from study.sim.open_loop import simulate_open_loop

ROOT = Path(__file__).resolve().parents[1]
LOOP_CONTROLLERS = ("gp-mpc", "mpc", "basal-bolus")
#: the targets this suite sets itself (s; ratio for ``loop_over_solver``)
TARGETS = {
    ("loop_s", "gp-mpc"): 0.35,
    ("loop_over_solver", "gp-mpc"): 2.5,
    ("plant_s", "open loop"): 0.1,
    ("process_s", "basal-bolus, cached"): 1.0,
    ("process_s", "gp-mpc, cached"): 1.0,
    ("process_s", "basal-bolus, no bytecode written"): 1.5,
    ("process_s", "gp-mpc, no bytecode written"): 1.5,
}


@dataclass(frozen=True)
class Row:
    """One measured quantity: its name, what it was measured on, the median and the spread."""

    quantity: str
    subject: str
    median: float
    low: float
    high: float
    note: str = ""


def _stats(quantity: str, subject: str, values: list[float], note: str = "") -> Row:
    return Row(quantity, subject, statistics.median(values), min(values), max(values), note)


def loop_rows(repeats: int) -> list[Row]:
    """The 7-day closed loops (module docstring): wall time, PIQP's own time, ratio, blocks."""
    native = study.ControllerConfig(cftoc=study.CFTOCConfig(solver="PIQP", path="native"))
    rows = []
    for ctrl in LOOP_CONTROLLERS:
        cfg = study.ClosedLoopConfig(patient="adult#001", controller=ctrl, scenario="paper", days=7, seed=1,
                                     controller_settings=native)  # fmt: skip
        study.run_closed_loop(cfg)  # warm-up: the model, the compiled QP, the patient's gains cached
        walls, solver, phases = [], [], []
        for _ in range(repeats):
            res = study.run_closed_loop(cfg)
            walls.append(res.wall_time_s)
            solver.append(float(res.trace.solver_time_s.fillna(0.0).sum()))
            phases.append(res.phase_time_s)
        rows.append(_stats("loop_s", ctrl, walls))
        if ctrl != "basal-bolus":
            rows.append(_stats("solver_s", ctrl, solver, "PIQP's own reported solve time, same runs"))
            ratios = [w / s if s > 0 else math.nan for w, s in zip(walls, solver, strict=True)]
            rows.append(_stats("loop_over_solver", ctrl, ratios, "NaN where PIQP reported no time"))
        for name in phases[0]:
            rows.append(_stats("block_s", f"{ctrl}: {name}", [p[name] for p in phases]))
    return rows


def plant_rows(repeats: int) -> list[Row]:
    """The 7-day open-loop plant (module docstring)."""
    cfg = seven_day_config()
    simulate_open_loop(cfg)
    walls = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        simulate_open_loop(cfg)
        walls.append(time.perf_counter() - t0)
    return [_stats("plant_s", "open loop", walls)]


def _process_s(args: list[str], env: dict[str, str], cwd: Path) -> float:
    """Wall time (s) of ``python ARGS`` started in ``cwd`` (not the checkout: ``-m`` and ``-c`` put
    the working folder first on the path, which would import the checkout's ``study``)."""
    t0 = time.perf_counter()
    done = subprocess.run([sys.executable, *args], env=env, cwd=cwd, capture_output=True, text=True,
                          check=False)  # fmt: skip
    wall = time.perf_counter() - t0
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(args)} failed: {done.stderr.strip()[-300:]}")
    return wall


def process_rows(repeats: int) -> list[Row]:
    """Whole processes (module docstring): ``study run --days 1`` and the two imports."""
    runs = {
        "basal-bolus": ["--controller", "basal-bolus"],
        "gp-mpc": ["--controller", "gp-mpc", "--path", "native", "--solver", "PIQP"],
    }
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        # the package without bytecode, found before the installed one
        no_cache = shutil.ignore_patterns("__pycache__")
        shutil.copytree(ROOT / "study", Path(tmp) / "src" / "study", ignore=no_cache)
        fresh = os.pathsep.join(filter(None, [str(Path(tmp) / "src"), os.environ.get("PYTHONPATH")]))
        envs = {
            "cached": dict(os.environ),
            "no bytecode written": {**os.environ, "PYTHONDONTWRITEBYTECODE": "1", "PYTHONPATH": fresh},
        }
        # make's compile step (the Makefile's COMPILED rule), so that "cached" is what make installs
        compiled = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
        compile_all = [sys.executable, "-m", "compileall", "-q", str(ROOT / "study")]
        subprocess.run(compile_all, env=compiled, check=True)
        where = "import study, sys; sys.stdout.write(study.__file__)"
        for how, env in envs.items():
            # which copy of the package each environment imports, checked rather than assumed
            origin = subprocess.run([sys.executable, "-c", where], env=env, cwd=tmp, capture_output=True,
                                    text=True, check=True).stdout  # fmt: skip
            if (how == "cached") == origin.startswith(tmp):
                raise RuntimeError(f"{how}: imports study from {origin}")
            env = {**env, "STUDY_CACHE_DIR": str(Path(tmp) / f"cache-{how}")}
            for name, extra in runs.items():
                out = str(Path(tmp) / name)
                args = ["-m", "study", "run", "--days", "1", *extra, "--out", out, "--force"]
                _process_s(args, env, Path(tmp))
                walls = [_process_s(args, env, Path(tmp)) for _ in range(repeats)]
                rows.append(_stats("process_s", f"{name}, {how}", walls, "study run --days 1, start to exit"))
            if how == "cached":
                cold_out = str(Path(tmp) / "cold")
                args = ["-m", "study", "run", "--days", "1", *runs["gp-mpc"], "--out", cold_out, "--force"]
                walls = []
                for i in range(repeats):
                    cold = {**env, "STUDY_CACHE_DIR": str(Path(tmp) / f"cold-{i}")}
                    walls.append(_process_s(args, cold, Path(tmp)))
                rows.append(_stats("process_s", "gp-mpc, cached, QP compiled", walls,
                                   "study run --days 1 with an empty QP cache"))  # fmt: skip
            for module in ("study.sim.loop", "cvxpy"):
                walls = [_process_s(["-c", f"import {module}"], env, Path(tmp)) for _ in range(repeats)]
                rows.append(_stats("import_s", f"{module}, {how}", walls, "a new process, start to exit"))
    return rows


def table(rows: list[Row]) -> pd.DataFrame:
    """The rows with their targets (where set) and whether each is met."""
    frame = pd.DataFrame([r.__dict__ for r in rows])
    frame["target"] = [TARGETS.get((r.quantity, r.subject), float("nan")) for r in rows]
    pairs = zip(frame["median"], frame["target"], strict=True)
    frame["met"] = ["" if pd.isna(t) else ("yes" if m <= t else "no") for m, t in pairs]
    return frame


def report(frame: pd.DataFrame, repeats: int) -> str:
    """REPORT.md's text: the targets first, then every row."""
    shown = frame.copy()
    for col in ("median", "low", "high", "target"):
        shown[col] = shown[col].round(3)
    targets = shown[shown.met != ""][["quantity", "subject", "median", "target", "met"]]
    return "\n".join([
        "# Speed against the suite's targets", "",
        *header_lines(),
        f"- `python -m solvers_bench.speed --repeats {repeats}`: medians of {repeats} runs after one warm-up"
        " (the module docstring says what each row measures); seconds unless the quantity is a ratio",
        "", "## Targets", "", markdown(targets), "",
        "## Every measurement (median, lowest and highest of the runs)", "",
        markdown(shown.drop(columns=["target", "met"])), "",
    ])  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    """Run the script (see the module docstring); ``argv`` as on the command line. Bad input
    (:class:`InputError`) is one line on stderr and status 2, before anything is measured."""
    ap = argparse.ArgumentParser(prog="python -m solvers_bench.speed", description=__doc__,
                                 formatter_class=HelpFormatter)  # fmt: skip
    ap.add_argument("--repeats", type=int, default=5, metavar="N", help="runs to take the median of (>= 1)")
    ap.add_argument("--out", type=Path, default=Path("build/speed"), help="folder of REPORT.md and speed.csv")
    args = ap.parse_args(argv)
    try:
        if args.repeats < 1:
            raise InputError("repeats", f"{args.repeats}: a whole number >= 1")
        make_folder(args.out)  # before minutes of measuring: an --out that cannot be made fails at once
    except InputError as exc:
        print(f"speed: error: {exc}", file=sys.stderr)
        return 2
    frame = table([*loop_rows(args.repeats), *plant_rows(args.repeats), *process_rows(args.repeats)])
    write_csv(frame, args.out / "speed.csv")
    write_text(report(frame, args.repeats), args.out / "REPORT.md")
    print(markdown(frame[frame.met != ""][["quantity", "subject", "median", "target", "met"]].round(3)))
    print(f"wrote {args.out}/REPORT.md")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
