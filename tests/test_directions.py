"""Directions of Table II rows against hand-made cases."""

from __future__ import annotations

import pandas as pd

from study.experiments.directions import direction, direction_table


def test_direction_at_the_papers_precision() -> None:
    assert direction(141.0, 141.0) == "equal"
    assert direction(0.30, 0.34) == "equal"  # both print as 0.3
    assert direction(134.1, 125.3) == "lower" and direction(72.1, 75.2) == "higher"
    assert direction(0.04, 0.06) == "higher"  # 0.0 vs 0.1


def test_direction_table_flags_disagreeing_rows_and_counts_seeds() -> None:
    rows = []
    for seed, (m, g) in enumerate([(80.0, 82.0), (80.0, 81.0), (80.0, 79.0)], start=1):
        rows += [
            ("mpc", seed, "day_and_night", "pct_70_180", m),
            ("gp-mpc", seed, "day_and_night", "pct_70_180", g),
        ]
        rows += [("mpc", seed, "overnight", "mean", 110.0), ("gp-mpc", seed, "overnight", "mean", 100.0)]
    metrics = pd.DataFrame(rows, columns=["controller", "seed", "window", "metric", "value"])
    paper = {("day_and_night", "pct_70_180"): (72.1, 75.2), ("overnight", "mean"): (109.5, 120.6)}
    t = direction_table(metrics, paper).set_index(["window", "metric"])
    tir = t.loc[("day_and_night", "pct_70_180")]
    assert (tir.paper, tir.ours, bool(tir.agree), tir.seeds_agreeing, tir.seeds) == (
        "higher",
        "higher",
        True,
        2,
        3,
    )
    night = t.loc[("overnight", "mean")]
    assert (night.paper, night.ours, bool(night.agree), night.seeds_agreeing) == ("higher", "lower", False, 0)
