"""The paper's rule for the GP hyperparameters (section IV-B): lambda is the rhythm's period
(1440 min), l_E makes 3-day-old points correlate at 90 % (``exp(-3 * 1440 / l_E) = 0.9``, so
4.1e4 min), theta and l_P are fitted by maximum likelihood on training data and then fixed, and
sigma_n is "adapted to the noise level" of the training data.

Procedure here: a first run (MPC, which collects training points without using them, on a seed of
its own so that no evaluated run is fitted on) gives the kept training points; sigma_n is their
noise SD by the von Neumann estimator ``sqrt(mean((y_{k+1} - y_k)^2) / 2)`` over consecutive
points 5 min apart (the disturbance follows a 24-h rhythm, so over 5 min it barely moves and the
differences are noise); with sigma_n fixed, theta and l_P maximise the marginal likelihood
(:func:`study.control.gp.fit_theta_lp`).
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pandas as pd

from study.common.errors import InputError
from study.control.gp import GPHyperparameters, fit_theta_lp

#: lambda (min): the period of the insulin-sensitivity rhythm
PERIOD_MIN = 1440.0
#: l_E (min) such that points 3 days apart correlate at 90 %
L_E_MIN = -3 * 1440.0 / math.log(0.9)


def noise_sd(times_min: np.ndarray, values: np.ndarray, spacing_min: float = 5.0) -> float:
    """Von Neumann estimate of the noise SD from consecutive points ``spacing_min`` apart."""
    t, y = np.asarray(times_min, dtype=float), np.asarray(values, dtype=float)
    pairs = np.isclose(np.diff(t), spacing_min)
    if pairs.sum() < 10:
        raise InputError(
            "training data", f"{int(pairs.sum())} consecutive kept points: too few to measure noise"
        )
    d = np.diff(y)[pairs]
    return float(math.sqrt(np.mean(d * d) / 2.0))


def fit_by_paper_rule(trace: pd.DataFrame, base: GPHyperparameters | None = None) -> GPHyperparameters:
    """Hyperparameters by the paper's rule (module docstring) from a run's trace: the kept
    training points (``train_kept``, ``train_time_min``, ``train_value_mg_dl_per_min``); ``base``
    gives the start of the fit (default Table I)."""
    base = GPHyperparameters() if base is None else base
    kept = trace[trace.train_kept.astype(bool)]
    t, y = kept.train_time_min.to_numpy(dtype=float), kept.train_value_mg_dl_per_min.to_numpy(dtype=float)
    hp = replace(base, period_min=PERIOD_MIN, l_e_min=L_E_MIN, sigma_n=noise_sd(t, y))
    return fit_theta_lp(t, y, hp)
