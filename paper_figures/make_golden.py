"""Regenerate ``tests/golden/paper_metrics.csv`` from ``results/`` (``make golden``; nothing else
writes it).

Each row: experiment, controller, window, metric, value, atol, why. The runs are deterministic (seeded
CGM noise, fixed scenario), so on one machine a rerun reproduces every value to rounding. The
tolerances are therefore not for randomness: they absorb floating-point differences between BLAS
builds and solver releases (interior-point iterates differ in the last digits, and over 2016 steps a
few 5-min samples can cross a threshold), while catching any change of the model, filter, GP,
postprocessing or CFTOC, each of which moves these metrics by more.
"""

from __future__ import annotations

import pandas as pd

from paper_figures.paths import GOLDEN, run_dir
from study.common.atomic import write_csv
from study.experiments.paper import RUNS

#: metric -> (atol, why)
TOLERANCES = {
    "pct": (0.5, "% of 2016 samples: 0.5 pp = 10 samples, room for samples crossing a threshold"),
    "pct_night": (1.0, "% of 504 overnight samples: 1 pp = 5 samples"),
    "level": (1.0, "mg/dl: 1 mg/dl, far above rounding, below any model change seen"),
    "cv": (0.01, "ratio: 0.01, i.e. about 1.4 mg/dl of SD"),
    "risk": (0.1, "risk index units: 0.1"),
    "gmi": (0.03, "%: GMI is 0.024 x mean, so 1 mg/dl of mean"),
}


def tolerance(window: str, metric: str) -> tuple[float, str]:
    """The tolerance row for a metric."""
    if metric.startswith("pct"):
        return TOLERANCES["pct_night" if window == "overnight" else "pct"]
    if metric in ("lbgi", "hbgi"):
        return TOLERANCES["risk"]
    if metric == "cv":
        return TOLERANCES["cv"]
    if metric == "gmi":
        return TOLERANCES["gmi"]
    return TOLERANCES["level"]


def main() -> None:
    rows = []
    for experiment, controller in RUNS:
        metrics = pd.read_csv(run_dir(experiment, controller) / "metrics.csv").dropna()
        for r in metrics.itertuples(index=False):
            atol, why = tolerance(str(r.window), str(r.metric))
            rows.append(
                {
                    "experiment": experiment,
                    "controller": controller,
                    "window": r.window,
                    "metric": r.metric,
                    "value": round(float(str(r.value)), 6),
                    "atol": atol,
                    "why": why,
                }
            )
    write_csv(pd.DataFrame(rows), GOLDEN)
    print(f"wrote {GOLDEN} ({len(rows)} rows)")


if __name__ == "__main__":
    main()
