"""Benchmark: oref0 / oref1 in the closed loop beside basal-bolus, per call and per run.

Runs adult#001 on the ``paper`` meals (seed 1, safety layer on, the default profile rules) for
basal-bolus, oref0 and oref1, for 1 day and for ``--days`` days, and prints: the start-up time of
the Node process; the round-trip latency of a call to oref0 (median, 95th percentile, max) and the
part of it spent in oref0's own code (glucose status, ``lib/iob``, ``lib/meal``,
``determine-basal``); the wall time of each closed loop; the 1-day clinical figures; and the same
latency with the last 24 h of history sent instead of only the history the answer needs (the
answers are the same). Timings mean something only on a quiet machine. Needs Node and oref0
(``make node_modules/.installed``).
"""

from __future__ import annotations

import argparse
import statistics
import time
import warnings
from typing import Any

from study.control.oref0 import NodeBridge, OrefController, unavailable_reason
from study.experiments.sweep import with_settings
from study.sim.loop import ClosedLoopConfig, ClosedLoopResult, build_controller, run_closed_loop


def _pct(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(q * len(ordered)))]


def run(controller: str, days: int, history: str = "needed") -> tuple[ClosedLoopResult, Any]:
    """One closed loop (adult#001, paper, seed 1) and the controller object it used."""
    cfg = ClosedLoopConfig(patient="adult#001", controller=controller, scenario="paper", seed=1, days=days)  # type: ignore[arg-type]
    if controller.startswith("oref"):
        cfg = with_settings(cfg, {"oref.history": history})
    made: list[Any] = []

    def factory(ctx: Any, c: ClosedLoopConfig, backend: Any) -> Any:
        made.append(build_controller(ctx, c, backend))
        return made[0]

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return run_closed_loop(cfg, controller_factory=factory), made[0]


def latency_line(label: str, ctl: OrefController) -> str:
    """Round trip and oref0's own time per call (ms)."""
    rt = [s * 1000.0 for s in ctl.latencies_s]
    parts = {
        k: statistics.median(m.get(k, 0.0) for m in ctl.server_ms)
        for k in ("glucose", "iob", "meal", "determine")
    }
    return (
        f"{label}: {len(rt)} calls, round trip median {statistics.median(rt):.2f} ms, "
        f"p95 {_pct(rt, 0.95):.2f}, max {max(rt):.1f}; in oref0 (medians) glucose {parts['glucose']:.2f}, "
        f"iob {parts['iob']:.2f}, "
        f"meal {parts['meal']:.2f}, determine-basal {parts['determine']:.2f} ms"
    )  # fmt: skip


def metrics_line(controller: str, result: ClosedLoopResult) -> str:
    """70-180, < 70, < 54, mean and insulin per day of one run."""
    m = result.metrics.set_index(["window", "metric"]).value["day_and_night"]
    tr = result.trace
    days = len(tr) * 5 / 1440
    insulin = ((tr.insulin * 5).sum() + tr.bolus.sum()) / days
    return (
        f"{controller:12s} 70-180 {m['pct_70_180']:5.1f} %, <70 {m['pct_lt_70']:4.1f} %, "
        f"<54 {m['pct_lt_54']:4.1f} %, mean {m['mean']:5.1f} mg/dl, "
        f"insulin {insulin:5.1f} U/day, loop {result.wall_time_s:5.1f} s"
    )  # fmt: skip


def main(argv: list[str] | None = None) -> None:
    """Run the script (see the module docstring); ``argv`` as on the command line."""
    ap = argparse.ArgumentParser(
        prog="python -m solvers_bench.oref0_bench", description=__doc__,
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )  # fmt: skip
    ap.add_argument("--days", type=int, default=7, metavar="N", help="length of the long runs, 1-7 days")
    args = ap.parse_args(argv)
    if not 1 <= args.days <= 7:
        ap.error(f"argument --days: {args.days}: a whole number in [1, 7]")
    why = unavailable_reason()
    if why is not None:
        ap.exit(2, f"oref0_bench: {why}\n")
    t0 = time.perf_counter()
    NodeBridge().close()
    print(f"Node process start-up with oref0 loaded: {(time.perf_counter() - t0) * 1000:.0f} ms")
    print("1 day, adult#001, paper meals, seed 1:")
    for controller in ("basal-bolus", "oref0", "oref1"):
        result, ctl = run(controller, 1)
        print("  " + metrics_line(controller, result))
        if isinstance(ctl, OrefController):
            print("    " + latency_line(f"{controller} per call", ctl))
    _, full = run("oref1", 1, history="24h")
    print("    " + latency_line("oref1 per call with 24 h of history sent", full))
    print(f"{args.days} days, same patient and meals:")
    for controller in ("basal-bolus", "oref0", "oref1"):
        result, ctl = run(controller, args.days)
        print("  " + metrics_line(controller, result))
        if isinstance(ctl, OrefController):
            print("    " + latency_line(f"{controller} per call", ctl))


if __name__ == "__main__":
    main()
