"""Where the fast path's overhead goes: recorded closed-loop steps replayed through the native path,
the wall time of one step attributed with ``time.perf_counter_ns`` checkpoints.

Each solver gets two :class:`~study.control.native.NativeCFTOC` on the same problem, fed the same
recorded steps in lockstep (which of the two goes first alternates per step, so both see the same
load): one is called as the controller calls it (``solve``, timed from outside: the headline
figure, wall minus the solver's own time), the other runs :func:`staged_step`, the same steps as
``NativeCFTOC.solve`` with a checkpoint between stages. The stages (medians over the steps, us):

- ``params``: the parameter vector ``[x0; w]`` written into the map's buffer (ours)
- ``map``: the parameter map, one stacked mat-vec and one add (ours; BLAS dispatch)
- ``update``: the solver's update call with this step's vectors (the binding's argument conversion
  and the solver's own update work, e.g. PIQP's re-equilibration, which its timers do not count
  as solve time; ``update_solver`` is the part the solver itself times, where it does)
- ``binding``: the solve call's wall time minus the solver's own time (the binding: argument
  parsing, result conversion; not ours)
- ``extract``: the plan copied out, the finiteness check and the shifted warm start (ours)
- ``result``: the :class:`~study.control.cftoc.RawSolve` built (ours)
- ``check``: :func:`~study.control.cftoc.checked`, the applied-or-not decision (ours, kept)
- ``glue``: the outside-timed call's overhead minus the stages' sum (the method calls, the ``try``,
  attribute look-ups; ours), after removing the checkpoints' own cost

Usage: ``python -m solvers_bench.overhead [--days 4] [--out build/bench] [--append REPORT.md]``.
"""

from __future__ import annotations

import argparse
import math
import time
import warnings
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd

from solvers_bench.profiles import native_settings
from solvers_bench.recorded import Recording, record
from study.common.atomic import append_section, write_csv, write_text
from study.common.report import markdown
from study.control.cftoc import CFTOC, CFTOCSolution, RawSolve, checked
from study.control.native import NativeCFTOC, available

SOLVERS = ("PIQP", "PROXQP", "DAQP", "CLARABEL", "OSQP")
STAGES = ("params", "map", "update", "binding", "extract", "result", "check", "glue")
#: who owns each stage, and what it is (one sentence per row of the report)
OWNER = {
    "params": "ours: x0 and w written into the parameter buffer (two slice assignments)",
    "map": "ours: the parameter map as one stacked mat-vec plus one in-place add (numpy/BLAS dispatch)",
    "update": "the solver's binding and its own update work (e.g. PIQP re-equilibrates on every update,"
    " DAQP refreshes its LDP form); ours only in what we pass, which is now only what changes",
    "binding": "the solver's Python binding: the solve call's wall time minus the time the solver"
    " reports (argument conversion, result objects; DAQP builds a dict and arrays per call)",
    "extract": "ours: the plan copied out of the solver's buffer, its finiteness check and the"
    " shifted warm start",
    "result": "ours: the RawSolve record (a frozen dataclass)",
    "check": "ours, kept: checked(), the one place that decides whether a plan may be applied",
    "glue": "ours: method calls, the try block and attribute look-ups between the stages",
}


def staged_step(
    nc: NativeCFTOC, x0: np.ndarray, w: np.ndarray, ns: Callable[[], int] = time.perf_counter_ns
) -> tuple[list[int], CFTOCSolution, float]:
    """``nc.solve(x0, w)`` stage by stage (the same statements as ``NativeCFTOC.solve_raw`` and
    :func:`checked`), with a checkpoint after each stage: the checkpoints (8), the solution and the
    solver's own time (s)."""
    t0 = ns()
    m = nc._map
    p = m.p
    p[: nc._nx] = x0
    p[nc._nx : nc._k] = w
    t1 = ns()
    q, b, g = m.evaluate()
    t2 = ns()
    nc._last, nc._has_last = None, False
    ad = nc.adapter
    ad.load(q, b, g)
    t3 = ns()
    ok, x, solver_s, iters = ad.run(nc._warm)
    t4 = ns()
    nc._has_last = True
    nc.last_vectors = m.views
    u = x[nc._u_slice].copy()
    nc._warm = x[nc._shift] if ok and math.isfinite(u.dot(u)) else None
    t5 = ns()
    raw = RawSolve(u, ok, "optimal" if ok else "native: failed", 0.0, solver_s, iters)
    t6 = ns()
    sol = checked(raw, nc.cfg.N)
    t7 = ns()
    return [t0, t1, t2, t3, t4, t5, t6, t7], sol, float(solver_s)


def _solver_update_s(nc: NativeCFTOC) -> float:
    """The part of the update the solver times itself (s), where it reports one."""
    ad = nc.adapter
    if nc.solver == "PIQP":
        return float(ad._info.update_time)  # type: ignore[attr-defined]
    if nc.solver == "PROXQP":
        return float(ad._info.setup_time) * 1e-6  # type: ignore[attr-defined]
    if nc.solver == "DAQP":
        return float(ad._ret[3]["setup_time"])  # type: ignore[attr-defined]
    return math.nan


def checkpoint_cost_ns(n: int = 20000) -> float:
    """Median cost of one ``perf_counter_ns`` checkpoint."""
    ns = time.perf_counter_ns
    d = []
    for _ in range(n):
        a = ns()
        b = ns()
        d.append(b - a)
    return float(np.median(d))


def probe(rec: Recording, solver: str, profile: str = "default", passes: int = 1) -> pd.DataFrame:
    """One row per replayed step: the outside-timed overhead and each stage (us)."""
    pr = rec.problem
    cfg = replace(pr.cfg, solver=solver, path="native", solver_options=native_settings(profile))

    def make() -> NativeCFTOC:
        return NativeCFTOC(CFTOC(pr.model, pr.u_basal, cfg, pr.reference_offset))

    real, staged = make(), make()
    ns = time.perf_counter_ns
    tick = checkpoint_cost_ns()
    rows = []
    for rep in range(passes):
        for k in range(len(rec)):
            x0, w = rec.x0[k], rec.w[k]
            for first in (0, 1) if (k + rep) % 2 else (1, 0):
                if first == 0:
                    a = ns()
                    sol = real.solve(x0, w)
                    wall_ns = ns() - a
                else:
                    ts, sol_s, solver_s = staged_step(staged, x0, w)
            d = np.diff(ts) - tick  # each stage without its closing checkpoint
            solver_us = solver_s * 1e6
            stage = {"params": d[0], "map": d[1], "update": d[2], "binding": d[3] - solver_us * 1e3,
                     "extract": d[4], "result": d[5], "check": d[6]}  # fmt: skip
            row = {k_: v / 1e3 for k_, v in stage.items()}
            overhead = wall_ns / 1e3 - sol.solver_time_s * 1e6
            row["glue"] = overhead - sum(row.values())
            raw_overhead = sol.wall_time_s * 1e6 - sol.solver_time_s * 1e6
            row |= {"overhead": overhead, "raw_overhead": raw_overhead, "solver": sol.solver_time_s * 1e6,
                    "update_solver": _solver_update_s(staged) * 1e6,
                    "same": bool(np.array_equal(sol.u, sol_s.u, equal_nan=True)),
                    "applied": sol.applied}  # fmt: skip
            rows.append(row)
    return pd.DataFrame(rows)


def table(frames: dict[str, pd.DataFrame]) -> pd.DataFrame:
    """Per solver the medians of the overhead, the solver's time and the stages (us), and the
    spread of the overhead (interquartile range)."""
    out = []
    for solver, df in frames.items():
        row: dict[str, object] = {"solver": solver, "steps": len(df)}
        row["overhead"] = df.overhead.median()
        row["overhead_iqr"] = df.overhead.quantile(0.75) - df.overhead.quantile(0.25)
        row["solver_time"] = df.solver.median()
        row |= {s: df[s].median() for s in STAGES}
        row["update_solver"] = df.update_solver.median()
        row["ours"] = df[["params", "map", "extract", "result", "check", "glue"]].sum(axis=1).median()
        row["not_ours"] = df[["update", "binding"]].sum(axis=1).median()
        row["same_u"] = bool(df.same.all())
        out.append(row)
    return pd.DataFrame(out)


def section(tab: pd.DataFrame, days: int, passes: int) -> str:
    """The report section: the table and who owns each stage."""
    fmt = tab.round(2)
    lines = [
        "## The fast path's overhead, stage by stage (`solvers_bench.overhead`)", "",
        f"Recorded `paper` GP-MPC steps ({days} day(s), {passes} pass(es)) replayed hot through the"
        " native path at the default profile; medians per step in us. `overhead` is the wall time of"
        " `NativeCFTOC.solve` timed by the caller minus the solver's own time (`overhead_iqr`: its"
        " interquartile range over the steps); the stages come from a second instance fed the same"
        " steps in lockstep with a `perf_counter_ns` checkpoint after each stage (the checkpoints' own"
        " cost removed); `glue` is the outside-timed overhead minus the stages. `update_solver` is the"
        " part of `update` the solver times itself (PIQP `update_time`, ProxQP `setup_time`, DAQP"
        " `setup_time`, which reads 0 after an update). `same_u`: both instances gave bitwise the same"
        " plan on every step. Clarabel's own time is our timer around its `solve()`, so its `binding` is"
        " reading its result (status text, a fresh x array); OSQP's binding builds its result object in"
        " Python.", "",
        markdown(fmt), "",
        "Who owns each stage:", "",
        *[f"- `{s}`: {OWNER[s]}." for s in STAGES], "",
    ]  # fmt: skip
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Run the probe (see the module docstring); ``argv`` as on the command line."""
    ap = argparse.ArgumentParser(prog="python -m solvers_bench.overhead", description=__doc__.splitlines()[0])
    ap.add_argument("--days", type=int, default=4, help="days of `paper` GP-MPC to record (288 steps a day)")
    ap.add_argument("--passes", type=int, default=1, help="times each recorded step is replayed")
    ap.add_argument("--solvers", nargs="*", default=list(SOLVERS), help="solvers to probe")
    ap.add_argument("--out", type=Path, default=None, help="write overhead.md and overhead_steps.csv here")
    ap.add_argument("--append", type=Path, default=None, help="append the section to this report")
    args = ap.parse_args(argv)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rec = record("paper", "gp-mpc", 1, args.days)
    solvers = [s for s in args.solvers if s in available()]
    frames = {s: probe(rec, s, passes=args.passes) for s in solvers}
    tab = table(frames)
    text = section(tab, args.days, args.passes)
    print(text)
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        write_text(text, args.out / "overhead.md")
        steps = pd.concat([df.assign(solver_name=s) for s, df in frames.items()], ignore_index=True)
        write_csv(steps, args.out / "overhead_steps.csv")
    append_section(text, args.append)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
