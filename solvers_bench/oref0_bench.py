"""Benchmark: oref0 / oref1 in the closed loop beside basal-bolus, per call and per run.

Runs adult#001 on the ``paper`` meals (seed 1, safety layer on, the default profile rules) for
basal-bolus, oref0 and oref1, for 1 day and for ``--days`` days, and prints: the start-up time of
the Node process; the round-trip latency of a call to oref0 (median, 95th percentile, max) and the
part of it spent in oref0's own code (glucose status, ``lib/iob``, ``lib/meal``,
``determine-basal``); the wall time of each closed loop; the 1-day clinical figures; and the same
latency with the last 24 h of history sent instead of only the history the answer needs (the
answers are the same); with ``--profile``, where oref0's time goes: the requests of the 1-day oref1
run replayed into a fresh bridge under Node's CPU profiler, the functions with the most self time.
Timings mean something only on a quiet machine. Needs Node and oref0
(``make node_modules/.installed``).
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import statistics
import subprocess
import tempfile
import time
import warnings
from pathlib import Path
from typing import Any, ClassVar

import pandas as pd

from study.common.atomic import append_section, make_folder, write_csv, write_text
from study.common.report import markdown
from study.control.oref0 import NodeBridge, OrefController, find_node, find_oref0, unavailable_reason
from study.control.oref0.bridge import BRIDGE_JS
from study.sim.loop import ClosedLoopConfig, ClosedLoopResult, build_controller, run_closed_loop
from study.sim.metrics import insulin_per_day
from study.sim.profiles import with_settings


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


def latency_row(controller: str, days: int, result: ClosedLoopResult, ctl: Any) -> dict[str, Any]:
    """One row of the report's table: the run's figures and, for oref0/oref1, its call latency (ms)."""
    m = result.metrics.set_index(["window", "metric"]).value["day_and_night"]
    row: dict[str, Any] = {
        "controller": controller,
        "days": days,
        "loop_s": round(result.wall_time_s, 2),
        "pct_70_180": round(float(m["pct_70_180"]), 1),
        "pct_lt_70": round(float(m["pct_lt_70"]), 1),
        "mean_mg_dl": round(float(m["mean"]), 1),
    }
    if isinstance(ctl, OrefController):
        st = call_stats(ctl)
        row |= {
            "calls": st["calls"],
            "call_median_ms": round(st["median"], 2),
            "call_p95_ms": round(st["p95"], 2),
            "call_max_ms": round(st["max"], 1),
            "determine_basal_median_ms": round(st["determine"], 2),
        }
    return row


def call_stats(ctl: OrefController) -> dict[str, float]:
    """Per call (ms): the round trip's median, 95th percentile and max, and the median of oref0's
    own time in each library (glucose, iob, meal, determine); ``calls`` the number of calls."""
    rt = [s * 1000.0 for s in ctl.latencies_s]
    own = {
        k: statistics.median(m.get(k, 0.0) for m in ctl.server_ms)
        for k in ("glucose", "iob", "meal", "determine")
    }
    return {"calls": len(rt), "median": statistics.median(rt), "p95": _pct(rt, 0.95), "max": max(rt), **own}


def report_section(rows: list[dict[str, Any]], startup_ms: float, node: str) -> str:
    """The Markdown section appended to the solver report."""
    frame = pd.DataFrame(rows)
    return "\n".join(
        [
            "## oref0 and oref1 in the closed loop, beside basal-bolus",
            "",
            "adult#001, `paper` meals, seed 1, safety layer on, one process, measured in one run of "
            "`python -m solvers_bench.oref0_bench`: the wall time of each closed loop and, per call to "
            "oref0 through the Node bridge, the round trip (median, 95th percentile, max) and oref0's own "
            f"`determine-basal` time. Node {node}, start-up with oref0 loaded: {startup_ms:.0f} ms.",
            "",
            markdown(frame.astype(object).where(frame.notna(), "")),
            "",
        ]
    )


def latency_line(label: str, ctl: OrefController) -> str:
    """Round trip and oref0's own time per call (ms)."""
    st = call_stats(ctl)
    return (
        f"{label}: {st['calls']} calls, round trip median {st['median']:.2f} ms, "
        f"p95 {st['p95']:.2f}, max {st['max']:.1f}; in oref0 (medians) glucose {st['glucose']:.2f}, "
        f"iob {st['iob']:.2f}, meal {st['meal']:.2f}, determine-basal {st['determine']:.2f} ms"
    )  # fmt: skip


class RecordingBridge(NodeBridge):
    """A bridge that keeps every request it sends (for the CPU profile's replay)."""

    requests: ClassVar[list[dict[str, Any]]] = []

    def call(self, request: dict[str, Any], *, timeout_s: float | None = None) -> dict[str, Any]:
        """Keep the request, then send it."""
        RecordingBridge.requests.append(request)
        return super().call(request, timeout_s=timeout_s)


def cpu_profile(top: int = 12) -> list[str]:
    """Replay a 1-day oref1 run's requests under ``node --cpu-prof``: the ``top`` functions by self
    time, as lines ``share % ms function file:line``."""
    RecordingBridge.requests = []
    cfg = ClosedLoopConfig(patient="adult#001", controller="oref1", days=1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        run_closed_loop(cfg, controller_factory=lambda ctx, c, b: OrefController(
            ctx, c.controller_settings.oref, smb=True, bridge_factory=RecordingBridge))  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp:
        lines = "".join(json.dumps({**r, "id": i}) + "\n" for i, r in enumerate(RecordingBridge.requests))
        argv = [str(find_node()), "--cpu-prof", f"--cpu-prof-dir={tmp}", str(BRIDGE_JS), str(find_oref0())]
        env = {**os.environ, "TZ": "UTC"}
        subprocess.run(argv, input=lines, text=True, capture_output=True, check=True, env=env)
        prof = json.loads(next(Path(tmp).glob("*.cpuprofile")).read_text())
    nodes = {n["id"]: n["callFrame"] for n in prof["nodes"]}
    self_us: collections.Counter[str] = collections.Counter()
    for node_id, dt in zip(prof["samples"], prof["timeDeltas"], strict=True):
        f = nodes[node_id]
        where = "/".join(f["url"].split("/")[-2:])
        self_us[f"{f['functionName'] or '(anonymous)'} {where}:{f['lineNumber'] + 1}"] += dt
    total = sum(self_us.values())
    return [f"{100 * us / total:5.1f} % {us / 1000:7.0f} ms  {name}" for name, us in self_us.most_common(top)]


def metrics_line(controller: str, result: ClosedLoopResult) -> str:
    """70-180, < 70, < 54, mean and insulin per day of one run."""
    m = result.metrics.set_index(["window", "metric"]).value["day_and_night"]
    insulin = insulin_per_day(result.trace)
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
    ap.add_argument("--out", type=Path, default=None, metavar="FOLDER",
                    help="also write FOLDER/oref0_latency.csv and FOLDER/oref0.md")  # fmt: skip
    ap.add_argument("--append", type=Path, default=None, metavar="REPORT",
                    help="append the Markdown section to this report (if it exists)")  # fmt: skip
    ap.add_argument(
        "--profile",
        action="store_true",
        help="also print where oref0's time goes (CPU profile of a replayed day)",
    )
    args = ap.parse_args(argv)
    if not 1 <= args.days <= 7:
        ap.error(f"argument --days: {args.days}: a whole number in [1, 7]")
    why = unavailable_reason()
    if why is not None:
        ap.exit(2, f"oref0_bench: {why}\n")
    t0 = time.perf_counter()
    with NodeBridge() as bridge:
        startup_ms = (time.perf_counter() - t0) * 1000
        node = bridge.node_version
    print(f"Node {node} ({find_node()}), process start-up with oref0 loaded: {startup_ms:.0f} ms")
    print("1 day, adult#001, paper meals, seed 1:")
    rows = []
    for controller in ("basal-bolus", "oref0", "oref1"):
        result, ctl = run(controller, 1)
        rows.append(latency_row(controller, 1, result, ctl))
        print("  " + metrics_line(controller, result))
        if isinstance(ctl, OrefController):
            print("    " + latency_line(f"{controller} per call", ctl))
    _, full = run("oref1", 1, history="24h")
    print("    " + latency_line("oref1 per call with 24 h of history sent", full))
    if args.profile:
        print("where the time of a replayed oref1 day goes (self time, Node's CPU profiler):")
        for line in cpu_profile():
            print("  " + line)
    print(f"{args.days} days, same patient and meals:")
    for controller in ("basal-bolus", "oref0", "oref1"):
        result, ctl = run(controller, args.days)
        rows.append(latency_row(controller, args.days, result, ctl))
        print("  " + metrics_line(controller, result))
        if isinstance(ctl, OrefController):
            print("    " + latency_line(f"{controller} per call", ctl))
    if args.out is not None:
        make_folder(args.out)
        write_csv(pd.DataFrame(rows), args.out / "oref0_latency.csv")
        text = report_section(rows, startup_ms, node)
        write_text(text, args.out / "oref0.md")
        append_section(text, args.append)
        print(f"report section -> {args.out / 'oref0.md'}")


if __name__ == "__main__":
    main()
