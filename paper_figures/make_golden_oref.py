"""Regenerate tests/golden/oref_metrics.csv from one day of oref0 and of oref1 (make golden).

Nothing else writes this golden file. The runs: adult#001, the ``paper`` meals, seed 1, one day,
the safety layer on, the default profile rules (study/control/oref0/profile.py). Each row:
controller, window, metric, value, atol, why; the metrics of the whole day, and the insulin given
per day.

The runs are deterministic (seeded CGM noise; oref0's JavaScript is exact arithmetic on the same
inputs), so on one machine a rerun reproduces every value exactly (checked: 0 difference between
reruns here). The tolerances are for other machines: oref0 rounds its temp basals to 0.05 U/h and
its SMBs to 0.1 U, so a last-digit difference in the plant's floating point can flip one rounding
and move a few of the day's 288 samples, while a change of the profile rules, the history sent or
the pump model moves these metrics by more.
"""

from __future__ import annotations

import warnings

import pandas as pd

from paper_figures.cli import parse_args, run_main
from paper_figures.paths import GOLDEN_OREF
from study.common.atomic import write_csv
from study.sim.loop import ClosedLoopConfig, ClosedLoopResult, run_closed_loop
from study.sim.metrics import insulin_per_day

CONTROLLERS = ("oref0", "oref1")
#: metric -> (atol, why)
TOLERANCES = {
    "pct": (1.0, "% of 288 samples: 1 pp = 3 samples, room for one flipped rounding of a temp or SMB"),
    "level": (1.5, "mg/dl: 1.5 mg/dl, above a flipped rounding, below a change of any rule"),
    "cv": (0.01, "ratio: 0.01, i.e. about 1.4 mg/dl of SD"),
    "risk": (0.1, "risk index units: 0.1"),
    "gmi": (0.04, "%: GMI is 0.024 x mean, so 1.5 mg/dl of mean"),
    "insulin": (0.5, "U/day: 0.5 U, five flipped 0.1-U SMBs or 10 min at 3 U/h more"),
}


def golden_config(controller: str) -> ClosedLoopConfig:
    """The golden run of ``controller`` (module docstring)."""
    return ClosedLoopConfig(patient="adult#001", controller=controller, scenario="paper", seed=1, days=1)  # type: ignore[arg-type]


def tolerance(metric: str) -> tuple[float, str]:
    """The tolerance row of a metric of the day."""
    if metric.startswith("pct"):
        return TOLERANCES["pct"]
    if metric in ("lbgi", "hbgi"):
        return TOLERANCES["risk"]
    return TOLERANCES[metric] if metric in TOLERANCES else TOLERANCES["level"]


def golden_rows(controller: str, result: ClosedLoopResult) -> list[dict[str, object]]:
    """The golden rows of one run: every metric of the whole day and the insulin per day."""
    day = result.metrics[result.metrics.window == "day_and_night"].dropna()
    values = {str(m): float(v) for m, v in zip(day.metric, day.value, strict=True)}
    values["insulin"] = insulin_per_day(result.trace)
    rows = []
    for metric, value in values.items():
        atol, why = tolerance(metric)
        rows.append({"controller": controller, "window": "day_and_night", "metric": metric,
                     "value": round(value, 6), "atol": atol, "why": why})  # fmt: skip
    return rows


def main(argv: list[str] | None = None) -> int:
    """Run the script (see the module docstring); ``argv`` as on the command line."""
    parse_args(__doc__, __file__, argv, outputs=[GOLDEN_OREF])
    rows: list[dict[str, object]] = []
    for controller in CONTROLLERS:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            rows += golden_rows(controller, run_closed_loop(golden_config(controller)))
    write_csv(pd.DataFrame(rows), GOLDEN_OREF)
    print(f"wrote {GOLDEN_OREF} ({len(rows)} rows)")
    return 0


if __name__ == "__main__":
    raise SystemExit(run_main(main))
