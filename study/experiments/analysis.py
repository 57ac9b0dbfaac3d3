"""Measurements on stored runs that the paper study reports beside Table II: spreads over seeds,
insulin suspended after boluses, infeasible steps of the hard terminal, and the effect of the
unannounced meal as the paper means it. Pure functions of traces and metrics tables."""

from __future__ import annotations

import numpy as np
import pandas as pd

#: Minutes of a control tick (the trace has one row per tick).
TICK_MIN = 5


def seed_spread(metrics: pd.DataFrame, by: tuple[str, ...] = ("configuration", "controller")) -> pd.DataFrame:
    """Mean, SD (ddof 1), min and max over seeds of every metric.

    ``metrics`` has columns ``seed``, ``window``, ``metric``, ``value`` and the grouping columns
    ``by``; one row per group, window and metric in the result, with ``n`` the number of seeds.
    """
    keys = [*by, "window", "metric"]
    grouped = metrics.groupby(keys, sort=False).value
    out = grouped.agg(mean="mean", sd="std", min="min", max="max", n="count").reset_index()
    return out


def zero_insulin_after_boluses(trace: pd.DataFrame, hours: float = 3.0) -> float:
    """Mean minutes of zero basal-channel insulin in the ``hours`` after each bolus (min per
    bolus; NaN without boluses). A tick counts ``TICK_MIN`` minutes; overlapping windows count a
    tick once per bolus, so the figure is per bolus."""
    t = trace.time_min.to_numpy(dtype=float)
    zero = trace.insulin_u_per_min.to_numpy(dtype=float) <= 1e-12
    starts = t[trace.bolus_u.to_numpy(dtype=float) > 0]
    if len(starts) == 0:
        return float("nan")
    minutes = [TICK_MIN * int(np.sum(zero & (t >= s) & (t < s + 60.0 * hours))) for s in starts]
    return float(np.mean(minutes))


def infeasible_steps(trace: pd.DataFrame) -> int:
    """Ticks on which the primary CFTOC was not solved to optimality (its status is not
    ``optimal``; a softened fallback shows as ``<status>->soft``)."""
    return int((trace.solver_status != "optimal").sum())


def _window(trace: pd.DataFrame, start_min: float, end_min: float) -> pd.DataFrame:
    return trace[(trace.time_min >= start_min) & (trace.time_min < end_min)]


def unannounced_effect(
    announced: pd.DataFrame,
    unannounced: pd.DataFrame,
    meal_min: float,
    hours: tuple[float, float] = (0.0, 24.0),
    *,
    after: tuple[float, float] = (0.0, 6.0),
) -> dict[str, float | list[float]]:
    """The unannounced meal's effect on the next day, measured as the paper means it.

    ``meal_min`` is the unannounced meal's start (min); ``hours`` the window of the next day
    (hours after its 00:00; default the whole day). In that window: the controller's own insulin
    (basal channel, U; boluses excluded, they are the same in both runs) and the mean GP
    prediction (mg/dl/min), announced vs unannounced. And the training points from ``after`` hours
    after the meal (default its first 6 h, the time a meal's glucose takes to be absorbed in the
    plant) that the ``|u_kIS| > 2`` rule did not catch: their count and values.
    """
    day0 = (meal_min // 1440 + 1) * 1440
    start, end = day0 + 60.0 * hours[0], day0 + 60.0 * hours[1]
    out: dict[str, float | list[float]] = {}
    insulin = {}
    for name, tr in (("announced", announced), ("unannounced", unannounced)):
        win = _window(tr, start, end)
        insulin[name] = float(win.insulin_u_per_min.sum() * TICK_MIN)
        out[f"controller_insulin_u_{name}"] = insulin[name]
        out[f"gp_mean_{name}"] = float(win.gp_mean_mg_dl_per_min.mean())
    out["controller_insulin_change_pct"] = 100.0 * (insulin["unannounced"] / insulin["announced"] - 1.0)
    t = unannounced.train_time_min
    pts = unannounced[(t >= meal_min + 60 * after[0]) & (t < meal_min + 60 * after[1])]
    kept = pts[pts.train_kept.astype(bool)]
    out["points_after_meal"] = float(len(pts))
    out["points_discarded_range"] = float((pts.train_reason == "range").sum())
    out["corrupted_points_kept"] = float(len(kept))
    out["corrupted_values_kept"] = [round(float(v), 3) for v in kept.train_value_mg_dl_per_min]
    return out
