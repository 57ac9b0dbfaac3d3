"""Fault robustness across the population: every patient's GP-MPC run with the fault campaign's
faults against the same run without them.

The sweep (experiments/faults_population.toml: the campaign's controller, identified model, safety
layer, glucose-gated meal bolus) is run by
`study sweep experiments/faults_population.toml --out results/faults_population`
(`make faults-population` runs both). The report gives per patient the time < 54, < 70 and 70-180
mg/dl faulted and fault-free, whether the criterion (time < 54 faulted at most 0.5 pp above
fault-free) holds, and, read from every trace, how many pump commands were non-finite or outside
[0, u_max]. A pure function of the sweep's results folder.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import pandas as pd

from paper_figures.cli import parse_args, run_main
from study.common.atomic import write_text
from study.common.provenance import header_lines
from study.common.report import markdown
from study.common.tables import read_frame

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
        rate = read_frame(results / "runs" / key / "trace.csv", ("insulin_u_per_min",)).insulin_u_per_min
        bad += int((~rate.apply(math.isfinite) | (rate < 0) | (rate > U_MAX + 1e-12)).sum())
    return bad


def _options(ap: argparse.ArgumentParser) -> None:
    ap.add_argument(
        "--results",
        type=Path,
        default=Path("results/faults_population"),
        metavar="FOLDER",
        help="results folder of the fault sweep (holds summary.csv and runs/)",
    )
    ap.add_argument("--out", type=Path, default=Path("build/faults_population"), metavar="FOLDER",
                    help="where to write REPORT.md")  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    """Run the script (see the module docstring); ``argv`` as on the command line."""
    args = parse_args(__doc__, __file__, argv, add=_options)
    summary = read_frame(
        args.results / "summary.csv",
        ("patient", "faults", "key", "model", *METRICS.values()),
        text_columns=("key", "faults", "model"),
    )
    summary["faults"] = summary.faults.fillna("none").astype(str)
    table = per_patient(summary)
    n_ok = int((table.holds == "yes").sum())
    failing = table[table.holds == "no"]
    bad = bad_commands(args.results, summary.key.astype(str).tolist())
    lines = [
        "# Fault robustness across the population", "",
        *header_lines(),
        f"- {len(table)} patients, {len(summary)} runs (results: `{args.results}`)",
        f"- faults: `{summary[summary.faults != 'none'].faults.iloc[0]}`",
        f"- GP-MPC, safety layer, {' / '.join(sorted(set(summary.model.astype(str))))} model, "
        "glucose-gated meal bolus (floor 70 mg/dl), "
        "each patient's own fasting glucose as reference", "",
        f"Criterion (time < 54 faulted at most {MARGIN_PP} pp above fault-free) holds for "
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
    raise SystemExit(run_main(main))
