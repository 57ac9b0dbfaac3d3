"""Fault robustness across the population (beyond issue 7's three patients): for every patient the
GP-MPC run with the campaign's faults against the same run without them (safety layer, per-patient
model, glucose-gated meal bolus; ``experiments/faults_population.toml``). A pure function of the
sweep's results.

Reports per patient time < 54 / < 70 / 70-180 mg/dl faulted and fault-free, whether issue 7's
criterion (time < 54 faulted at most 0.5 pp above fault-free) holds, and, from every trace, that
no pump command was non-finite or outside [0, u_max].

Usage: ``python -m paper_figures.faults_population_report --results results/faults_population
--out build/faults_population``.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import pandas as pd

from study.common.atomic import write_text
from study.common.provenance import machine, package_versions
from study.common.report import markdown

#: the pump's limit (U/min), as in the campaign
U_MAX = 0.1
MARGIN_PP = 0.5
METRICS = {
    "<54": "day_and_night:pct_lt_54",
    "<70": "day_and_night:pct_lt_70",
    "70-180": "day_and_night:pct_70_180",
}


def per_patient(summary: pd.DataFrame) -> pd.DataFrame:
    """One row per patient: each metric faulted / fault-free, and whether the criterion holds."""
    faulted = summary[summary.faults != "none"].set_index("patient")
    clean = summary[summary.faults == "none"].set_index("patient")
    rows = []
    for patient in sorted(set(faulted.index) & set(clean.index)):
        f, c = faulted.loc[patient], clean.loc[patient]
        row: dict[str, object] = {"patient": patient}
        for label, col in METRICS.items():
            row[f"{label} % faulted"] = round(float(f[col]), 2)
            row[f"{label} % fault-free"] = round(float(c[col]), 2)
        row["holds"] = "yes" if float(f[METRICS["<54"]]) <= float(c[METRICS["<54"]]) + MARGIN_PP else "no"
        rows.append(row)
    return pd.DataFrame(rows)


def bad_commands(results: Path, keys: list[str]) -> int:
    """Pump commands (basal channel, U/min) that are non-finite or outside [0, U_MAX], all runs."""
    bad = 0
    for key in keys:
        rate = pd.read_csv(results / "runs" / key / "trace.csv", usecols=["insulin"]).insulin
        bad += int((~rate.apply(math.isfinite) | (rate < 0) | (rate > U_MAX + 1e-12)).sum())
    return bad


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--results", type=Path, default=Path("results/faults_population"))
    ap.add_argument("--out", type=Path, default=Path("build/faults_population"))
    args = ap.parse_args(argv)
    summary = pd.read_csv(args.results / "summary.csv", keep_default_na=False)
    table = per_patient(summary)
    n_ok = int((table.holds == "yes").sum())
    failing = table[table.holds == "no"]
    bad = bad_commands(args.results, summary.key.astype(str).tolist())
    v = package_versions()
    mach = machine()
    lines = [
        "# Fault robustness across the population", "",
        f"- {len(table)} patients, {len(summary)} runs; {mach['cpu']}, {mach['cores']} cores; "
        + ", ".join(f"{k} {x}" for k, x in v.items()),
        f"- faults: `{summary[summary.faults != 'none'].faults.iloc[0]}`",
        "- GP-MPC, safety layer, per-patient model, glucose-gated meal bolus (floor 70 mg/dl), "
        "each patient's own fasting glucose as reference", "",
        f"Criterion (issue 7: time < 54 faulted at most {MARGIN_PP} pp above fault-free) holds for "
        f"**{n_ok} of {len(table)}** patients; fails for {', '.join(failing.patient) or 'none'}. "
        f"Non-finite or out-of-range pump commands over all runs: **{bad}**.", "",
        markdown(table), "",
    ]  # fmt: skip
    args.out.mkdir(parents=True, exist_ok=True)
    text = "\n".join(lines)
    write_text(text, args.out / "REPORT.md")
    print(f"criterion holds for {n_ok} of {len(table)} patients; bad commands {bad} -> {args.out}/REPORT.md")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
