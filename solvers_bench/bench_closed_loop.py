"""Benchmark: the whole 7-day GP-MPC closed loop on ``paper`` (adult#001), through cvxpy.

Prints the median wall time of several runs and where the time goes (plant, filter, training-data
extraction, GP, CFTOC, and the rest: CGM, pump, bookkeeping). Issue 3's target: <= 5 s.
Usage: ``python -m solvers_bench.bench_closed_loop [--repeats N] [--solver NAME] [--controller C]``.
"""

from __future__ import annotations

import argparse
import statistics
import warnings

from study.experiments.paper import experiment_config
from study.sim.loop import run_closed_loop


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--solver", default="CLARABEL")
    ap.add_argument("--controller", default="gp-mpc", choices=["mpc", "gp-mpc"])
    ap.add_argument("--path", default="cvxpy", choices=["cvxpy", "native"])
    args = ap.parse_args()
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
