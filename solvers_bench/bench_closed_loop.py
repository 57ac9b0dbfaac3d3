"""Benchmark: the whole 7-day closed loop of the paper study (adult#001, announced meals).

Runs the paper's controller (no safety layer) with the chosen solver, either through cvxpy or on the
native fast path (study.control.native), several times, and prints the median wall time and where
the time goes (plant, filter, training-data extraction, GP, CFTOC, and the rest: CGM, pump,
bookkeeping). Timings mean something only on a quiet machine.
"""

from __future__ import annotations

import argparse
import statistics
import warnings

from solvers_bench.bench_solvers import HelpFormatter
from study.experiments.paper import experiment_config
from study.sim.loop import run_closed_loop

SOLVERS = ("CLARABEL", "PIQP", "PROXQP", "OSQP", "DAQP")


def parser() -> argparse.ArgumentParser:
    """The command line; ``--help`` describes every option and runs nothing."""
    ap = argparse.ArgumentParser(prog="python -m solvers_bench.bench_closed_loop", description=__doc__,
                                 formatter_class=HelpFormatter)  # fmt: skip
    ap.add_argument(
        "--repeats", type=int, default=5, metavar="N", help="closed-loop runs to take the median of"
    )
    ap.add_argument("--solver", default="CLARABEL", choices=SOLVERS, help="QP solver of the CFTOC")
    ap.add_argument(
        "--controller",
        default="gp-mpc",
        choices=["mpc", "gp-mpc"],
        help="gp-mpc learns the disturbance with the GP; mpc is the nominal controller",
    )
    ap.add_argument("--path", default="cvxpy", choices=["cvxpy", "native"],
                    help="cvxpy: the CFTOC through cvxpy's parametrised problem; native: the QP matrices "
                    "built once and the solver called directly")  # fmt: skip
    return ap


def main(argv: list[str] | None = None) -> None:
    """Run the script (see the module docstring); ``argv`` as on the command line."""
    args = parser().parse_args(argv)
    if args.repeats < 1:
        parser().error(f"argument --repeats: {args.repeats}: a whole number >= 1")
    # the paper study's configuration (the paper's controller: no safety layer), with this solver/path
    cfg = experiment_config("paper", args.controller).with_cftoc(solver=args.solver, path=args.path)
    walls, phases = [], []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        for _ in range(args.repeats):
            res = run_closed_loop(cfg)
            walls.append(res.wall_time_s)
            phases.append(res.phase_time_s)
    med = statistics.median(walls)
    print(
        f"7-day {args.controller} closed loop, paper scenario, {args.solver} ({args.path} path): "
        f"median {med:.2f} s over {args.repeats} runs (min {min(walls):.2f}, max {max(walls):.2f})"
    )
    names = list(phases[0])
    parts = {n: statistics.median(p[n] for p in phases) for n in names}
    parts["other"] = med - sum(parts.values())
    steps = 7 * 288
    for n, v in parts.items():
        print(f"  {n:9s} {v:6.2f} s  {100 * v / med:5.1f} %  {1e3 * v / steps:6.3f} ms/step")


if __name__ == "__main__":
    main()
