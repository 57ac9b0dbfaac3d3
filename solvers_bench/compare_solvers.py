"""Do CLARABEL, PIQP, PROXQP and OSQP give the same closed loop on the paper study?

Runs MPC and GP-MPC on the ``paper`` study (adult#001, 7 days, CGM noise seed 1, the paper's
controller as ``make figures`` runs it) with each solver
through cvxpy at its default settings, and prints, per solver, the largest difference of any
Table II metric from CLARABEL's (percentage points for the % rows, mg/dl for the rest), the number
of steps whose status was not optimal, and the median per-step solve time.
Prints a Markdown table to stdout.
"""

from __future__ import annotations

import argparse
import warnings
from concurrent.futures import ProcessPoolExecutor

import pandas as pd

from study.common.workers import default_jobs
from study.experiments.paper import experiment_config
from study.sim.loop import run_closed_loop

SOLVERS = ("CLARABEL", "PIQP", "PROXQP", "OSQP")
CONTROLLERS = ("mpc", "gp-mpc")


def _one(job: tuple[str, str]) -> tuple[str, str, pd.DataFrame, int, float]:
    solver, controller = job
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = run_closed_loop(experiment_config("paper", controller).with_cftoc(solver=solver, path="cvxpy"))
    tr = res.trace
    return (
        solver,
        controller,
        res.metrics,
        int((tr.solver_status != "optimal").sum()),
        float(tr.solve_time_s.median()),
    )


def main(argv: list[str] | None = None) -> None:
    """Run the script (see the module docstring); ``argv`` as on the command line."""
    ap = argparse.ArgumentParser(
        prog="python -m solvers_bench.compare_solvers", description=__doc__,
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )  # fmt: skip
    ap.add_argument(
        "--jobs",
        type=int,
        default=default_jobs(),
        metavar="N",
        help="closed-loop runs in parallel processes (>= 1)",
    )
    args = ap.parse_args(argv)
    if args.jobs < 1:
        ap.error(f"argument --jobs: {args.jobs}: a whole number >= 1")
    jobs = [(s, c) for s in SOLVERS for c in CONTROLLERS]
    with ProcessPoolExecutor(args.jobs) as pool:
        results = list(pool.map(_one, jobs))
    metrics = {(s, c): m.set_index(["window", "metric"]).value for s, c, m, _, _ in results}
    header = "| solver | controller | max metric diff vs CLARABEL | metric | non-optimal steps |"
    print(header + " median solve (ms) |")
    print("|---|---|---|---|---|---|")
    for s, c, _, bad, t in results:
        diff = (metrics[s, c] - metrics["CLARABEL", c]).abs()
        worst: tuple[str, str] = diff.idxmax()  # type: ignore[assignment]
        print(f"| {s} | {c} | {diff.max():.3f} | {worst[1]} ({worst[0]}) | {bad} | {1e3 * t:.2f} |")


if __name__ == "__main__":
    main()
