"""Table II: results with announced meals, each cell "ours (paper)"."""

import pandas as pd

from paper_figures.cli import parse_args, run_main
from paper_figures.paper_values import TABLE_II
from paper_figures.paths import BUILD, run_dir
from paper_figures.plotting import load_run
from paper_figures.tables import write_table
from study.common.atomic import write_csv
from study.sim.metrics import METRICS

COLUMNS = (
    ("day_and_night", "mpc"),
    ("day_and_night", "gp-mpc"),
    ("overnight", "mpc"),
    ("overnight", "gp-mpc"),
)
HEADERS = ("Day and night MPC", "Day and night GP-MPC", "Overnight MPC", "Overnight GP-MPC")


def main(argv: list[str] | None = None) -> None:
    """Run the script (see the module docstring); ``argv`` as on the command line."""
    parse_args(
        __doc__,
        __file__,
        argv,
        inputs=[run_dir("paper", "mpc"), run_dir("paper", "gp-mpc")],
        outputs=[
            BUILD / "table2_results.md",
            BUILD / "table2_results.csv",
            BUILD / "table2_results_long.csv",
        ],
    )
    runs = {c: load_run("paper", c) for c in ("mpc", "gp-mpc")}
    labels = dict(METRICS)
    rows, raw = [], []
    for metric, paper in TABLE_II.items():
        digits = 2 if metric == "cv" else 1
        row = {"Metric": labels[metric]}
        for (window, ctrl), header, ref in zip(COLUMNS, HEADERS, paper, strict=True):
            ours = runs[ctrl].metric(metric, window)
            row[header] = "---" if ref is None else f"{ours:.{digits}f} ({ref:g})"
            raw.append({"metric": metric, "window": window, "controller": ctrl, "ours": ours, "paper": ref})
        rows.append(row)
    write_table(
        pd.DataFrame(rows), "table2_results", 'Table II: results with announced meals, "ours (paper)"'
    )
    write_csv(pd.DataFrame(raw), BUILD / "table2_results_long.csv")


if __name__ == "__main__":
    raise SystemExit(run_main(main))
