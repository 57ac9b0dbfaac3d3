"""Regenerate tests/golden/paper_metrics.csv from the four paper runs in results/ (make golden).

Nothing else writes the golden file. Each row: experiment, controller, window, metric, value, atol,
why; besides one row per run and metric, one row per paper claim (``controller`` =
``gp-mpc - mpc``) holds the paired difference GP-MPC - MPC with a tolerance below its size.

The runs are deterministic (seeded CGM noise, fixed scenario), so on one machine a rerun
reproduces every value to rounding. The
tolerances are therefore not for randomness: they absorb floating-point differences between BLAS
builds and solver releases (interior-point iterates differ in the last digits, and over 2016 steps a
few 5-min samples can cross a threshold), while catching any change of the model, filter, GP,
postprocessing or CFTOC, each of which moves these metrics by more.
"""

from __future__ import annotations

import pandas as pd

from paper_figures.cli import parse_args
from paper_figures.paths import GOLDEN, run_dir
from study.common.atomic import write_csv
from study.common.tables import read_frame
from study.experiments.claims import CLAIMS
from study.experiments.paper import RUNS

#: the ``controller`` of a paired-difference row (GP-MPC minus MPC, same experiment and window)
DIFFERENCE = "gp-mpc - mpc"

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


def difference_rows(values: dict[tuple[str, str, str, str], float]) -> list[dict[str, object]]:
    """One row per claim of :data:`~study.experiments.claims.CLAIMS`: the paired difference GP-MPC -
    MPC, with a tolerance below its size, so that no rerun within tolerance can flip the claim.

    The tolerance is the metric's own or half the difference, whichever is smaller: on its own,
    the metric's tolerance on each of two values can exceed their difference (70-180 % day and
    night: 85.71 vs 84.97 with 0.5 pp each).
    """
    rows = []
    for claim in CLAIMS:
        mpc = values[claim.experiment, "mpc", claim.window, claim.metric]
        gp = values[claim.experiment, "gp-mpc", claim.window, claim.metric]
        diff = claim.difference(mpc, gp)
        own, _ = tolerance(claim.window, claim.metric)
        atol = float(f"{min(own, abs(diff) / 2):.3g}")
        rows.append(
            {
                "experiment": claim.experiment,
                "controller": DIFFERENCE,
                "window": claim.window,
                "metric": claim.metric,
                "value": round(diff, 6),
                "atol": atol,
                "why": f"claim {claim.name} (GP-MPC {claim.direction}): paired difference in {claim.unit},"
                f" atol = min(the metric's {own:g}, half the difference) so its sign cannot flip",
            }
        )
    return rows


def main(argv: list[str] | None = None) -> int:
    """Run the script (see the module docstring); ``argv`` as on the command line."""
    parse_args(__doc__, __file__, argv, outputs=[GOLDEN], inputs=[run_dir(e, c) for e, c in RUNS])
    rows: list[dict[str, object]] = []
    values: dict[tuple[str, str, str, str], float] = {}
    for experiment, controller in RUNS:
        path = run_dir(experiment, controller) / "metrics.csv"
        metrics = read_frame(path, ("window", "metric", "value")).dropna()
        for r in metrics.itertuples(index=False):
            atol, why = tolerance(str(r.window), str(r.metric))
            value = float(str(r.value))
            values[experiment, controller, str(r.window), str(r.metric)] = value
            rows.append(
                {
                    "experiment": experiment,
                    "controller": controller,
                    "window": r.window,
                    "metric": r.metric,
                    "value": round(value, 6),
                    "atol": atol,
                    "why": why,
                }
            )
    rows += difference_rows(values)
    write_csv(pd.DataFrame(rows), GOLDEN)
    print(f"wrote {GOLDEN} ({len(rows)} rows)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
