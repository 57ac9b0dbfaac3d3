"""Benchmark: 7-day open-loop adult#001 run with three meals a day and CR boluses.

Prints the median wall time of several runs of the plant alone (RK4, 1-min step, noisy CGM, no
controller). Timings mean something only on a quiet machine.
"""

from __future__ import annotations

import argparse
import statistics
import time

from study.patient.patients import load_patient
from study.sim.open_loop import OpenLoopConfig, simulate_open_loop
from study.sim.scenario import Bolus, Meal

#: (minute of day, grams): breakfast, lunch, dinner.
DAILY_MEALS = ((8 * 60, 50.0), (13 * 60, 80.0), (19 * 60, 70.0))


def seven_day_config() -> OpenLoopConfig:
    """adult#001, 7 days, three meals a day with boluses G / CR at meal start, noisy CGM."""
    p = load_patient("adult#001")
    meals = tuple(Meal(d * 1440 + t, g) for d in range(7) for t, g in DAILY_MEALS)
    boluses = tuple(Bolus(m.minute, m.grams / p.CR) for m in meals)
    return OpenLoopConfig(
        patient=p.name, days=7, meals=meals, boluses=boluses, sensitivity="paper", cgm_seed=1
    )


def main(argv: list[str] | None = None) -> None:
    """Run the script (see the module docstring); ``argv`` as on the command line."""
    ap = argparse.ArgumentParser(
        prog="python -m solvers_bench.bench_plant", description=__doc__,
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )  # fmt: skip
    ap.add_argument("--repeats", type=int, default=7, metavar="N", help="runs to take the median of (>= 1)")
    args = ap.parse_args(argv)
    if args.repeats < 1:
        ap.error(f"argument --repeats: {args.repeats}: a whole number >= 1")
    cfg = seven_day_config()
    times = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        frame = simulate_open_loop(cfg)
        times.append(time.perf_counter() - t0)
    print(
        f"7-day open-loop adult#001 ({len(frame)} minutes, RK4 h = 1 min): "
        f"median {statistics.median(times):.3f} s over {args.repeats} runs "
        f"(min {min(times):.3f}, max {max(times):.3f})"
    )


if __name__ == "__main__":
    main()
