"""The numbers the paper publishes (Tables I and II), for side-by-side comparison. Data, not results."""

from __future__ import annotations

#: Table I.
TABLE_I = {"theta": 0.071, "period_min": 1440.0, "l_p": 0.549, "l_e_min": 4.1e4, "sigma_n": 0.2}

#: Table II, announced meals: metric -> (MPC day-and-night, GP-MPC day-and-night, MPC overnight,
#: GP-MPC overnight); None where the paper prints "---".
TABLE_II: dict[str, tuple[float | None, float | None, float | None, float | None]] = {
    "pct_lt_54": (0.0, 0.0, 0.0, 0.0),
    "pct_lt_60": (0.3, 0.0, 1.1, 0.0),
    "pct_lt_70": (2.4, 0.3, 7.8, 1.0),
    "pct_70_140": (45.6, 47.4, 79.0, 76.1),
    "pct_70_180": (72.1, 75.2, 91.5, 98.8),
    "pct_gt_180": (24.8, 24.0, 0.0, 0.0),
    "pct_gt_250": (0.2, 1.0, 0.0, 0.0),
    "pct_gt_300": (0.0, 0.0, 0.0, 0.0),
    "mean": (146.4, 149.2, 109.5, 120.6),
    "median": (141.0, 141.0, 109.0, 123.0),
    "sd": (44.9, 40.9, 26.3, 22.3),
    "cv": (0.3, 0.3, 0.2, 0.2),
    "mean_at_0700": (134.1, 125.3, None, None),
}
