"""Regenerate tests/golden/benchmark_quick.csv from the benchmark's quick tier (make golden), or,
with ``--check``, compare a quick tier's results with it (make benchmark-quick): exit status 1 and
one line per metric beyond its tolerance.

Nothing else writes this golden file. It reads a results folder of
``study sweep experiments/benchmark_quick.toml`` (one patient per cohort, three scenarios, every
controller, one day; ``make golden`` runs the sweep first) and writes, per run (patient, scenario,
controller, seed), every metric of the benchmark's long table with a tolerance and its reason.

The runs are deterministic (seeded CGM noise and meals; oref0's JavaScript is exact arithmetic on
the same inputs; the native QP path is the same arithmetic on the same inputs), so on one machine a
rerun reproduces every value exactly. The tolerances are for other machines: a last-digit
difference in the plant's floating point can flip one of oref0's roundings (temp basals to
0.05 U/h, SMBs to 0.1 U) or an MPC's active set at one tick, and so move a few of the day's 288
glucose samples across a threshold; a change of a controller's rules, a scenario or the safety
layer is what the tolerances are there to catch.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import pandas as pd

from paper_figures.benchmark_report import METRICS, long_table
from paper_figures.cli import parse_args, run_main
from paper_figures.paths import GOLDEN_BENCHMARK
from study.common.atomic import write_csv
from study.common.tables import read_frame

#: the columns that name a run of the quick tier
RUN_COLUMNS = ("patient", "scenario", "controller", "seed")
#: metric -> (atol, why)
TOLERANCES = {
    "pct": (1.0, "% of the day's 288 samples: 1 pp = 3 samples, room for one flipped rounding or active set"),
    "cv_pct": (1.0, "% (CV): 1 pp of CV, about 1.4 mg/dl of SD at a mean of 140 mg/dl"),
    "mean_glucose_mg_dl": (1.5, "mg/dl: above a flipped rounding's effect on the day's mean"),
    "risk": (0.1, "risk index units: 0.1, the size a few samples near 70 or 180 mg/dl move it"),
    "insulin_u_per_day": (0.5, "U/day: 0.5 U, five flipped 0.1-U SMBs or 10 min at 3 U/h more"),
}


def tolerance(metric: str) -> tuple[float, str]:
    """The tolerance and its reason for a column of the long table."""
    if metric.startswith("time_"):
        return TOLERANCES["pct"]
    if metric in ("lbgi", "hbgi"):
        return TOLERANCES["risk"]
    return TOLERANCES[metric]


def golden_rows(runs: pd.DataFrame) -> pd.DataFrame:
    """One row per run and metric: the run's labels, ``metric``, ``value``, ``atol`` and ``why``."""
    rows = []
    for r in runs.sort_values(list(RUN_COLUMNS)).itertuples(index=False):
        for metric in METRICS:
            atol, why = tolerance(metric)
            rows.append({**{c: getattr(r, c) for c in RUN_COLUMNS}, "metric": metric,
                         "value": round(float(getattr(r, metric)), 6), "atol": atol, "why": why})  # fmt: skip
    return pd.DataFrame(rows)


def off_tolerance(fresh: pd.DataFrame, golden: pd.DataFrame) -> list[str]:
    """One line per golden row whose run is missing from ``fresh`` or whose value moved beyond its
    ``atol`` (both tables as :func:`golden_rows` writes them)."""
    keys = [*RUN_COLUMNS, "metric"]
    values = fresh.set_index(keys).value
    off = []
    for r in golden.itertuples(index=False):
        where = "/".join(str(getattr(r, k)) for k in keys)
        index = tuple(getattr(r, k) for k in keys)
        gold, atol = float(r.value), float(r.atol)  # type: ignore[arg-type]
        if index not in values.index:
            off.append(f"{where}: missing")
        elif abs(float(values[index]) - gold) > atol:
            off.append(f"{where}: {float(values[index]):.3f} vs golden {gold:.3f} +- {atol}")
    return off


def _options(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--results", type=Path, default=Path("results/benchmark-quick"), metavar="FOLDER",
                    help="results folder of the quick tier's sweep")  # fmt: skip
    ap.add_argument("--check", action="store_true",
                    help="compare with the golden file instead of writing it")  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    """Run the script (see the module docstring); ``argv`` as on the command line."""
    args = parse_args(__doc__, __file__, argv, outputs=[GOLDEN_BENCHMARK], add=_options)
    rows = golden_rows(long_table(args.results))
    if args.check:
        off = off_tolerance(rows, read_frame(GOLDEN_BENCHMARK, ("metric", "value", "atol"), field="golden"))
        for line in off:
            print(f"beyond tolerance: {line}", file=sys.stderr)
        print(f"{len(off)} of {len(rows)} golden metrics beyond tolerance ({GOLDEN_BENCHMARK.name})")
        return 1 if off else 0
    write_csv(rows, GOLDEN_BENCHMARK)
    print(f"wrote {GOLDEN_BENCHMARK} ({len(rows)} rows)")
    return 0


if __name__ == "__main__":
    raise SystemExit(run_main(main))
