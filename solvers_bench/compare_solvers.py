"""Does every QP solver the CLI accepts give the CFTOC's own command and the same closed loop?

Runs GP-MPC on two configurations with each of CLARABEL, PIQP, PROXQP, OSQP and DAQP, through
cvxpy (the solver's own defaults) and natively (the fast path's defaults), and reports per solver
and path:

* the share of ticks whose command is the CFTOC's own first input (``command_source == "cftoc"``;
  the rest are the loop's fallbacks after a solver's failure or iteration limit);
* 70-180, < 70 and > 180 (day and night) minus CLARABEL's through cvxpy, in percentage points;
* the steps whose status was not ``optimal`` and the median solve time per step.

Configurations: ``paper``, the paper study as ``make figures`` runs it (adult#001, printed model,
CGM noise seed 1, no safety layer), and ``cli-default``, ``study run``'s default configuration on
the same days (identified model, safety layer on). Writes ``OUT/AGREEMENT.md`` and
``OUT/agreement.csv``; ``--days`` shortens the runs (the tests use two days).
"""

from __future__ import annotations

import argparse
import dataclasses
import warnings
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import pandas as pd

from study.common.atomic import make_folder, write_csv, write_text
from study.common.provenance import header_lines
from study.common.workers import default_jobs
from study.experiments.paper import experiment_config
from study.sim.loop import ClosedLoopConfig, run_closed_loop

SOLVERS = ("CLARABEL", "PIQP", "PROXQP", "OSQP", "DAQP")
PATHS = ("cvxpy", "native")
CONFIGURATIONS = ("paper", "cli-default")
#: What each solver must reach: the CFTOC's own command on this share of ticks (%), and the
#: clinical metrics within this many points of CLARABEL's.
OWN_COMMAND_PCT = 99.0
METRIC_PTS = 0.1
METRICS = {"pct_70_180": "70-180", "pct_lt_70": "< 70", "pct_gt_180": "> 180"}


def configuration(name: str, days: int) -> ClosedLoopConfig:
    """The GP-MPC run of configuration ``name`` (see the module docstring), ``days`` long."""
    paper = experiment_config("paper", "gp-mpc")
    if name == "paper":
        return dataclasses.replace(paper, days=days)
    if name == "cli-default":
        return ClosedLoopConfig(
            patient=paper.patient, controller="gp-mpc", scenario="paper", seed=1, days=days
        )
    raise ValueError(f"unknown configuration {name!r}: allowed are {', '.join(CONFIGURATIONS)}")


def one_run(job: tuple[str, str, str, int]) -> dict[str, object]:
    """One closed loop: its command shares, statuses, metrics and solve times."""
    conf, solver, path, days = job
    cfg = configuration(conf, days).with_cftoc(solver=solver, path=path)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = run_closed_loop(cfg)
    tr = res.trace
    m = res.metrics.set_index(["window", "metric"]).value
    row: dict[str, object] = {
        "configuration": conf,
        "solver": solver,
        "path": path,
        "days": days,
        "ticks": len(tr),
        "own_command_pct": 100.0 * float((tr.command_source == "cftoc").mean()),
        "not_optimal_steps": int((tr.solver_status != "optimal").sum()),
        "median_solve_ms": 1e3 * float(tr.solve_time_s.median()),
    }
    for key in METRICS:
        row[key] = float(m["day_and_night", key])
    return row


def agreement(days: int = 7, jobs: int = 1, configurations: tuple[str, ...] = CONFIGURATIONS) -> pd.DataFrame:
    """Every configuration x solver x path (one row each), with the differences from CLARABEL's
    cvxpy run of the same configuration and whether each meets the targets."""
    runs = [(c, s, p, days) for c in configurations for s in SOLVERS for p in PATHS]
    with ProcessPoolExecutor(jobs) as pool:
        rows = list(pool.map(one_run, runs))
    frame = pd.DataFrame(rows)
    ref = frame[(frame.solver == "CLARABEL") & (frame.path == "cvxpy")].set_index("configuration")
    for key in METRICS:
        frame[f"d_{key}_pts"] = frame[key] - frame.configuration.map(ref[key])
    worst = frame[[f"d_{k}_pts" for k in METRICS]].abs().max(axis=1)
    frame["meets_targets"] = (frame.own_command_pct >= OWN_COMMAND_PCT) & (worst <= METRIC_PTS)
    return frame


def report(frame: pd.DataFrame) -> str:
    """The Markdown report of :func:`agreement`'s table."""
    lines = ["# Solver agreement in the closed loop", "", *header_lines(), ""]
    lines += [
        f"GP-MPC, adult#001, `paper` scenario, {int(frame.days.iloc[0])} days. Target: the CFTOC's own "
        f"command on >= {OWN_COMMAND_PCT:g} % of ticks and 70-180, < 70, > 180 within {METRIC_PTS:g} points "
        "of CLARABEL's through cvxpy. `paper`: the paper study as `make figures` runs it; `cli-default`: "
        "`study run`'s other defaults (identified model, safety layer on), with each row's solver and path.",
        "",
        "| configuration | solver | path | own command % | d 70-180 | d < 70 | d > 180 | not optimal | "
        "median solve ms | meets |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in frame.itertuples(index=False):
        lines.append(
            f"| {r.configuration} | {r.solver} | {r.path} | {r.own_command_pct:.1f} "
            f"| {r.d_pct_70_180_pts:+.2f} | {r.d_pct_lt_70_pts:+.2f} | {r.d_pct_gt_180_pts:+.2f} "
            f"| {r.not_optimal_steps} | "
            f"{r.median_solve_ms:.2f} | {'yes' if r.meets_targets else 'no'} |"
        )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    """Run the script (see the module docstring); ``argv`` as on the command line."""
    ap = argparse.ArgumentParser(
        prog="python -m solvers_bench.compare_solvers", description=__doc__.splitlines()[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )  # fmt: skip
    ap.add_argument("--days", type=int, default=7, metavar="N", help="length of each closed loop (1-7 days)")
    ap.add_argument("--jobs", type=int, default=default_jobs(), metavar="N",
                    help="closed-loop runs in parallel processes (>= 1)")  # fmt: skip
    ap.add_argument("--out", type=Path, default=Path("build/solvers"), metavar="FOLDER",
                    help="where to write AGREEMENT.md and agreement.csv")  # fmt: skip
    args = ap.parse_args(argv)
    if args.jobs < 1:
        ap.error(f"argument --jobs: {args.jobs}: a whole number >= 1")
    if not 1 <= args.days <= 7:
        ap.error(f"argument --days: {args.days}: a whole number of days in [1, 7]")
    out = make_folder(args.out)
    frame = agreement(args.days, args.jobs)
    write_csv(frame, out / "agreement.csv")
    text = report(frame)
    write_text(text, out / "AGREEMENT.md")
    print(text, end="")


if __name__ == "__main__":
    main()
