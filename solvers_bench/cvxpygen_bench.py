"""cvxpygen rows of the solver benchmark: generated code timed on recorded closed-loop steps and
in the closed loop itself, with the columns of the cvxpy and native rows.

For every run (scenario, controller, seed, days) the closed loop is first run with the
high-accuracy reference (native Clarabel, eps 1e-9) and its CFTOC steps recorded. Each generator
that builds then (a) replays those steps in order (``mode = replay``: the same QPs, warm starts
carried from step to step as in the loop) and (b) runs the closed loop itself (``mode = loop``),
each of its steps checked against a reference solve of the same ``(x0, w)``. Success is as on the
cvxpy path (status optimal, ``|u - u_ref| <= U_TOL``); the clinical columns compare the run's
metrics and insulin trace with the reference run's.

Each generator runs in its own process: the compiled modules are all named ``cpg_module`` and the
dynamic loader hands out the first one loaded for every later one of that name, and a generated
solver that crashes (a segmentation fault) then costs its own rows only.

Usage: ``python -m solvers_bench.cvxpygen_bench [--quick] [--out build/bench] [--append REPORT.md]``.
"""

from __future__ import annotations

import argparse
import math
import multiprocessing as mp
import warnings
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from solvers_bench.cvxpygen_path import (
    BUILD_ROOT,
    GENERATORS,
    PROFILES,
    CPGMethodCFTOC,
    GeneratedCFTOC,
    build,
    built_in_place,
    replay,
    toolchain,
    wrap_generated,
)
from solvers_bench.recorded import Recorder, Recording, loop_config, record
from study.common.atomic import append_section, write_csv, write_text
from study.common.report import markdown
from study.control.cftoc import CFTOCBackend
from study.control.native import NativeCFTOC
from study.sim.loop import run_closed_loop

U_TOL = 1e-2  # mU/min: the cvxpy path's success test in the solver benchmark
Run = tuple[str, str, int, int]
QUICK_RUNS: tuple[Run, ...] = (("paper", "gp-mpc", 1, 1),)
FULL_RUNS: tuple[Run, ...] = (("paper", "gp-mpc", 1, 7), ("paper", "mpc", 1, 7))


def _metrics(res: Any) -> dict[str, float]:
    return {f"{r.window}:{r.metric}": float(str(r.value)) for r in res.metrics.itertuples(index=False)}


def _loop(
    rec: Recording, run: Run, solver: str, profile: str, root: Path
) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """The closed loop with generated code; per-step rows and the clinical comparison."""
    holder: list[Recorder] = []
    gen = wrap_generated(solver, profile, root)

    def wrap(backend: CFTOCBackend) -> CFTOCBackend:
        inner = gen(backend)
        assert isinstance(inner, GeneratedCFTOC)
        holder.append(Recorder(inner, inner.problem))
        return holder[-1]

    res = run_closed_loop(loop_config(*run), wrap_cftoc=wrap)
    ref = NativeCFTOC(rec.problem)  # the reference's settings: rec.problem is the high-accuracy one
    rows = []
    for k, (x0, w, sol) in enumerate(zip(holder[0].x0, holder[0].w, holder[0].solutions, strict=True)):
        u_ref = ref.solve(x0, w)
        du = float(np.max(np.abs(sol.u - u_ref.u))) if sol.applied and u_ref.applied else math.nan
        rows.append(
            {
                "step": k,
                "wall_s": sol.wall_time_s,
                "solver_s": sol.solver_time_s,
                "iterations": sol.iterations,
                "status": sol.status,
                "applied": sol.applied,
                "du": du,
            }
        )
    base, got = _metrics(rec.result), _metrics(res)
    diff = max(abs(got[k] - base[k]) for k in base if not (math.isnan(got[k]) and math.isnan(base[k])))
    ins_a, ins_b = res.trace.insulin_u_per_min.to_numpy(), rec.result.trace.insulin_u_per_min.to_numpy()
    div = np.flatnonzero(np.abs(ins_a - ins_b) > 1e-6)
    return rows, {"max_metric_diff": diff, "first_divergent_minute": int(div[0]) if len(div) else -1}


def _cpg_job(job: tuple[str, tuple[Run, ...], str]) -> list[dict[str, Any]]:
    """The recorded steps through ``Problem.solve(method='CPG')`` (its own process: see
    :class:`CPGMethodCFTOC`); no rows if the build is not under the working directory."""
    solver, runs, root_s = job
    out: list[dict[str, Any]] = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for run in runs:
            rec = record(*run)
            built = built_in_place(rec.problem, solver, Path(root_s))
            if built is None or built.code_dir.is_absolute():
                return out
            for profile in PROFILES:
                keys = {"solver": solver, "profile": profile, "run": rec.label, "build_s": built.build_s}
                steps = replay(CPGMethodCFTOC(rec.problem, built, profile), rec.x0, rec.w, rec.u_ref)
                out += [{**keys, "mode": "replay, solve(method='CPG')", **s} for s in steps]
    return out


def _solver_job(job: tuple[str, tuple[Run, ...], str]) -> list[dict[str, Any]]:
    """All rows of one generator (one process): build, then replay and loop for each run/profile."""
    solver, runs, root_s = job
    root = Path(root_s)
    out: list[dict[str, Any]] = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for run in runs:
            rec = record(*run)
            built = build(rec.problem, solver, root)
            if built.module is None:
                return [{"solver": solver, "note": built.reason}]
            for profile in PROFILES:
                keys = {"solver": solver, "profile": profile, "run": rec.label, "build_s": built.build_s}
                steps = replay(GeneratedCFTOC(rec.problem, built, profile), rec.x0, rec.w, rec.u_ref)
                out += [{**keys, "mode": "replay", **s} for s in steps]
                steps, clin = _loop(rec, run, solver, profile, root)
                out += [{**keys, "mode": "loop", **s, **clin} for s in steps]
    return out


def collect(
    runs: tuple[Run, ...], root: Path = BUILD_ROOT, solvers: tuple[str, ...] = tuple(GENERATORS)
) -> pd.DataFrame:
    """Per-step rows of every generator (each in a fresh process; a crash becomes a note row)."""
    rows: list[dict[str, Any]] = []
    ctx = mp.get_context("spawn")
    for solver in solvers:
        try:
            with ProcessPoolExecutor(1, mp_context=ctx) as pool:
                rows += pool.submit(_solver_job, (solver, runs, str(root))).result()
            if any(r.get("solver") == solver and "mode" in r for r in rows):
                with ProcessPoolExecutor(1, mp_context=ctx) as pool:
                    rows += pool.submit(_cpg_job, (solver, runs, str(root))).result()
        except BrokenProcessPool:
            rows.append(
                {
                    "solver": solver,
                    "note": "builds, but its worker process died while solving: "
                    "the generated solver crashed it",
                }
            )
    return pd.DataFrame(rows)


def cvxpygen_rows(steps: pd.DataFrame) -> pd.DataFrame:
    """The summary table: per generator, profile and mode the median / p95 per-step wall time, the
    solver's own median time, success rate, median iterations, largest |u - u_ref| and, for the
    loop, the clinical divergence; generators that did not build or run as rows with the reason."""
    ok = steps[steps["mode"].notna()] if "mode" in steps.columns else steps.iloc[:0]
    notes = steps[steps["note"].notna()] if "note" in steps.columns else steps.iloc[:0]
    table = []
    # when no generator built, there are only note rows: nothing to group (and no profile column)
    groups: Any = ok.groupby(["solver", "profile", "mode"], sort=False) if len(ok) else ()
    for (solver, profile, mode), g in groups:
        success = g.applied.astype(bool) & (g.du <= U_TOL)
        row = {
            "solver": solver,
            "path": "cvxpygen",
            "profile": profile,
            "mode": mode,
            "median_us": g.wall_s.median() * 1e6,
            "p95_us": g.wall_s.quantile(0.95) * 1e6,
            "solver_median_us": g.solver_s.median() * 1e6,
            "success_pct": success.mean() * 100,
            "iter_median": g.iterations.median(),
            "du_max": g.du.max(),
            "steps": len(g),
        }
        if mode == "loop":
            row |= {
                "max_metric_diff": g.max_metric_diff.max(),
                "first_divergent_minute": int(g.first_divergent_minute.max()),
            }
        table.append(row)
    for r in notes.itertuples():
        table.append({"solver": r.solver, "path": "cvxpygen", "note": r.note})
    return pd.DataFrame(table)


def section(table: pd.DataFrame, quick: bool) -> str:
    """The report's Markdown section for the cvxpygen rows."""
    runs = QUICK_RUNS if quick else FULL_RUNS
    fmt = table.round(
        {
            "median_us": 0,
            "p95_us": 0,
            "solver_median_us": 1,
            "success_pct": 1,
            "du_max": 6,
            "max_metric_diff": 4,
        }
    )
    return "\n".join(
        [
            "## Generated code (cvxpygen)",
            "",
            f"- runs: {', '.join(f'{s}/{c}/s{seed} ({d} d)' for s, c, seed, d in runs)}; code generated from the"  # noqa: E501
            " CFTOC's cvxpy problem and compiled into `build/cvxpygen/` by this run; called through the compiled module",  # noqa: E501
            "- `replay`: the reference run's recorded steps in order, through the compiled module;"
            " `replay, solve(method='CPG')`: the same through cvxpygen's documented cvxpy call;"
            " `loop`: the closed loop with the generated solver (compiled module)",
            f"- success: status optimal and |u - u_ref| <= {U_TOL:g} mU/min (as the cvxpy rows); clinical columns"  # noqa: E501
            " against the high-accuracy reference run (native Clarabel, eps 1e-9); `first_divergent_minute` -1: same insulin",  # noqa: E501
            "- solver time: the module's own `cpg_info.time` (parameter map + data update + solve, timed in C++)",  # noqa: E501
            "",
            markdown(fmt.astype(object).where(fmt.notna(), "")) if len(fmt) else "no generator available",
            "",
        ]
    )


def main(argv: list[str] | None = None) -> int:
    """Run the script (see the module docstring); ``argv`` as on the command line."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="one day of `paper` GP-MPC")
    ap.add_argument("--out", type=Path, default=Path("build/bench"))
    ap.add_argument("--append", type=Path, default=None, help="append the section to this report")
    args = ap.parse_args(argv)
    why = toolchain()
    if why:
        table = pd.DataFrame([{"solver": s, "path": "cvxpygen", "note": why} for s in GENERATORS])
    else:
        steps = collect(QUICK_RUNS if args.quick else FULL_RUNS)
        args.out.mkdir(parents=True, exist_ok=True)
        write_csv(steps, args.out / "cvxpygen_steps.csv")
        table = cvxpygen_rows(steps)
    args.out.mkdir(parents=True, exist_ok=True)
    write_csv(table, args.out / "cvxpygen_summary.csv")
    text = section(table, args.quick)
    write_text(text, args.out / "cvxpygen.md")
    append_section(text, args.append)
    print(f"cvxpygen rows -> {args.out}/cvxpygen.md")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
