"""Glycaemic metrics of paper Table II, plus LBGI/HBGI and GMI.

All metrics take a glucose series (mg/dl) sampled on a regular grid, so "% time" is the share of
samples. Windows: day-and-night (all samples) and overnight (00:00 <= time of day < 06:00).

* % time < 54, < 60, < 70, in [70, 140], in [70, 180], > 180, > 250, > 300 mg/dl;
* mean, median, SD (population, ddof = 0), CV = SD / mean;
* mean glucose at 07:00 (the samples at exactly 07:00 of each day);
* LBGI, HBGI (Kovatchev et al. 1997): ``f = 1.509 (ln(G)^1.084 - 5.381)``, ``r = 10 f^2``,
  ``LBGI = mean(r [f < 0])``, ``HBGI = mean(r [f > 0])``;
* GMI (Bergenstal et al. 2018): ``GMI[%] = 3.31 + 0.02392 * mean``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

if TYPE_CHECKING:
    import pandas as pd

Array = npt.NDArray[Any]

#: (metric name, paper's row label), in Table II's order, then the extras.
METRICS = (
    ("pct_lt_54", "% time <54 mg/dl"),
    ("pct_lt_60", "% time <60 mg/dl"),
    ("pct_lt_70", "% time <70 mg/dl"),
    ("pct_70_140", "% time 70-140 mg/dl"),
    ("pct_70_180", "% time 70-180 mg/dl"),
    ("pct_gt_180", "% time >180 mg/dl"),
    ("pct_gt_250", "% time >250 mg/dl"),
    ("pct_gt_300", "% time >300 mg/dl"),
    ("mean", "Mean glucose [mg/dl]"),
    ("median", "Median glucose [mg/dl]"),
    ("sd", "SD glucose [mg/dl]"),
    ("cv", "Coefficient of glucose variation"),
    ("mean_at_0700", "Mean glucose at 7:00am [mg/dl]"),
    ("lbgi", "LBGI"),
    ("hbgi", "HBGI"),
    ("gmi", "GMI [%]"),
)
WINDOWS = ("day_and_night", "overnight")


def risk(g: Array) -> tuple[float, float]:
    """LBGI and HBGI of a glucose series (mg/dl).

    Parameters
    ----------
    g : numpy.ndarray
        Glucose samples on a regular grid (mg/dl); values below 1 count as 1.

    Returns
    -------
    tuple of float
        LBGI and HBGI (dimensionless risk indices, module docstring).
    """
    f = 1.509 * (np.log(np.maximum(g, 1.0)) ** 1.084 - 5.381)
    r = 10.0 * f * f
    return float(np.mean(np.where(f < 0, r, 0.0))), float(np.mean(np.where(f > 0, r, 0.0)))


def median(g: Array) -> float:
    """``np.median(g)`` of a 1-D float array, the same value (tested): the middle of the sorted
    values, or the mean of the two middle ones, NaN if any value is NaN. Why not ``np.median``: its
    NaN check imports ``numpy.ma``, a fiftieth of a one-day ``study run``'s process."""
    if len(g) == 0 or bool(np.isnan(g).any()):
        return float("nan")
    s = np.sort(g)
    k = len(s) // 2
    # numpy's mean starts its sum at 0.0, which turns a -0.0 into 0.0: the same here
    return float(0.0 + s[k]) if len(s) % 2 else float((0.0 + s[k - 1] + s[k]) / 2.0)


def glucose_metrics(g: Array, time_min: Array | None = None) -> dict[str, float]:
    """All metrics of one window of glucose ``g`` (mg/dl); ``time_min`` locates 07:00 samples.

    Parameters
    ----------
    g : numpy.ndarray
        Glucose samples on a regular grid (mg/dl).
    time_min : numpy.ndarray, optional
        The samples' times (min since 00:00 of day 1), same length as ``g``; without it
        ``mean_at_0700`` is NaN.

    Returns
    -------
    dict of str to float
        Each metric of :data:`METRICS` by name (% of samples, mg/dl, or dimensionless); all NaN
        for an empty series.
    """
    g = np.asarray(g, dtype=float)
    if len(g) == 0:
        return {name: float("nan") for name, _ in METRICS}

    def pct(mask: Array) -> float:
        return float(100.0 * np.mean(mask))

    lbgi, hbgi = risk(g)
    mean = float(np.mean(g))
    at7 = float("nan")
    if time_min is not None:
        tod = np.asarray(time_min) % 1440
        sel = tod == 7 * 60
        if np.any(sel):
            at7 = float(np.mean(g[sel]))
    return {
        "pct_lt_54": pct(g < 54),
        "pct_lt_60": pct(g < 60),
        "pct_lt_70": pct(g < 70),
        "pct_70_140": pct((g >= 70) & (g <= 140)),
        "pct_70_180": pct((g >= 70) & (g <= 180)),
        "pct_gt_180": pct(g > 180),
        "pct_gt_250": pct(g > 250),
        "pct_gt_300": pct(g > 300),
        "mean": mean,
        "median": median(g),
        "sd": float(np.std(g)),
        "cv": float(np.std(g) / mean),
        "mean_at_0700": at7,
        "lbgi": lbgi,
        "hbgi": hbgi,
        "gmi": 3.31 + 0.02392 * mean,
    }


def overnight_mask(time_min: Array) -> Array:
    """Samples with 00:00 <= time of day < 06:00.

    Parameters
    ----------
    time_min : numpy.ndarray
        Sample times (min since 00:00 of day 1).

    Returns
    -------
    numpy.ndarray
        Boolean mask, True for the overnight samples.
    """
    return (np.asarray(time_min) % 1440) < 6 * 60


#: the columns of :func:`metrics_table` and of ``metrics.csv``
METRICS_COLUMNS = ("window", "metric", "value")


def metrics_rows(time_min: Array, g: Array) -> list[dict[str, Any]]:
    """The rows of :func:`metrics_table` (same arguments), as dicts: what ``study run`` writes
    without importing pandas (:mod:`study.common.csv_rows`)."""
    time_min = np.asarray(time_min)
    g = np.asarray(g, dtype=float)
    night = overnight_mask(time_min)
    rows = []
    for window, sel in (("day_and_night", np.ones_like(night)), ("overnight", night)):
        values = glucose_metrics(g[sel], time_min[sel] if window == "day_and_night" else None)
        rows += [{"window": window, "metric": k, "value": v} for k, v in values.items()]
    return rows


def metrics_table(time_min: Array, g: Array) -> pd.DataFrame:
    """Long table ``window, metric, value`` for day-and-night and overnight.

    Parameters
    ----------
    time_min : numpy.ndarray
        Sample times (min since 00:00 of day 1), e.g. a trace's ``time_min``.
    g : numpy.ndarray
        Glucose at those times (mg/dl), e.g. a trace's ``bg_mg_dl``.

    Returns
    -------
    pandas.DataFrame
        Columns ``window`` (``day_and_night``, ``overnight``), ``metric`` (:data:`METRICS`'s
        names) and ``value``.
    """
    return metrics_frame(metrics_rows(time_min, g))


def metrics_frame(rows: list[dict[str, Any]]) -> pd.DataFrame:
    """:func:`metrics_rows`'s rows as the table :func:`metrics_table` returns (pandas imported
    here, not with the module: ``study run`` writes the rows without it)."""
    import pandas as pd

    return pd.DataFrame(rows, columns=list(METRICS_COLUMNS))


def insulin_per_day(trace: pd.DataFrame, tick_min: float = 5.0) -> float:
    """Insulin delivered per day (U/day) by a closed-loop trace: the basal channel
    (``insulin_u_per_min``, held over each ``tick_min``-minute tick) and the boluses (``bolus_u``),
    ``(sum(insulin) tick_min + sum(bolus)) 1440 / (ticks tick_min)``."""
    total = float((trace.insulin_u_per_min * tick_min).sum() + trace.bolus_u.sum())
    return total * 1440.0 / (len(trace) * tick_min)
