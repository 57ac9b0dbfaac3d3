"""Every row of Table II, the paper's direction (GP-MPC higher, lower or equal to MPC) beside
ours, so that the rows where the reproduction disagrees are found by code, not by reading.

Directions are compared at the paper's printed precision (one decimal): a difference that rounds
to 0.0 is ``equal``. Ours are taken on the mean over seeds, and per seed, so that the report can say
on how many seeds our direction is the paper's.
"""

from __future__ import annotations

from collections.abc import Mapping

import pandas as pd

Direction = str  # "higher", "lower" or "equal"


def direction(mpc: float, gp_mpc: float, decimals: int = 1) -> Direction:
    """GP-MPC against MPC at ``decimals`` places: ``higher``, ``lower`` or ``equal``."""
    diff = round(gp_mpc, decimals) - round(mpc, decimals)
    if abs(diff) < 0.5 * 10.0**-decimals:
        return "equal"
    return "higher" if diff > 0 else "lower"


def direction_table(
    metrics: pd.DataFrame, paper: Mapping[tuple[str, str], tuple[float, float]], decimals: int = 1
) -> pd.DataFrame:
    """One row per (window, metric) the paper prints.

    ``metrics`` has columns ``controller`` (``mpc``/``gp-mpc``), ``seed``, ``window``, ``metric``,
    ``value``; ``paper`` maps (window, metric) to the paper's (MPC, GP-MPC). Columns of the result:
    ``window``, ``metric``, ``paper`` (direction), ``ours`` (direction of the seed means),
    ``agree``, ``seeds_agreeing`` and ``seeds``.
    """
    wide = metrics.pivot_table(index=["window", "metric", "seed"], columns="controller", values="value")
    rows = []
    for (window, metric), (p_mpc, p_gp) in paper.items():
        per_seed = pd.DataFrame(wide.xs((window, metric), level=("window", "metric")))
        mpc, gp = per_seed["mpc"].to_numpy(dtype=float), per_seed["gp-mpc"].to_numpy(dtype=float)
        ours = direction(float(mpc.mean()), float(gp.mean()), decimals)
        theirs = direction(p_mpc, p_gp, decimals)
        seeds = [direction(float(a), float(b), decimals) for a, b in zip(mpc, gp, strict=True)]
        rows.append({
            "window": window, "metric": metric, "paper": theirs, "ours": ours, "agree": ours == theirs,
            "seeds_agreeing": sum(s == theirs for s in seeds), "seeds": len(seeds),
        })  # fmt: skip
    return pd.DataFrame(rows)
