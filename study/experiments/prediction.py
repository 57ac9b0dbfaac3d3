"""How well the controller's model predicts glucose over a horizon along a closed-loop run.

At every tick the CFTOC receives the filter's state estimate ``x0``; from it the model is
simulated over the horizon with the inputs the loop really applied: the basal-channel insulin the
pump delivered, the announced meals and boluses as the impulses the controller adds, and the GP's
disturbance prediction it was given (zero for MPC). The prediction's end is compared with the
patient's blood glucose one horizon later. The model is the one the run's controller uses, so a
run on the printed model and one on the identified model give the two figures to compare.

The yardstick is persistence: glucose one horizon later predicted to be the CGM reading of the
tick, what the controller knows without a model. A model that does not beat it is no use to the
CFTOC over that horizon. Both are scored at the same ticks (those with an accepted reading and a
full horizon inside the run) against the plant's glucose.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np

from study.control.cftoc import CFTOC, CFTOCBackend, CFTOCConfig, CFTOCSolution, RawSolve
from study.control.lunze import GUT_IN, Array, DiscreteLunze
from study.sim.loop import TS_MIN, ClosedLoopConfig, run_closed_loop


class _StateRecorder:
    """A backend wrapper that keeps the state estimate and disturbance prediction of every solve."""

    def __init__(self, inner: CFTOCBackend, store: list[tuple[Array, Array]]) -> None:
        self.inner = inner
        self.store = store

    @property
    def cfg(self) -> CFTOCConfig:
        """The wrapped problem's settings."""
        return self.inner.cfg

    def solve_raw(self, x0: Array, w: Array) -> RawSolve:
        """The wrapped backend's answer."""
        return self.inner.solve_raw(x0, w)

    def solve(self, x0: Array, w: Array) -> CFTOCSolution:
        """Record, then solve."""
        self.store.append((np.array(x0), np.array(w)))
        return self.inner.solve(x0, w)


@dataclass(frozen=True)
class HorizonErrors:
    """Errors of the predictions made at each tick with a full horizon inside the run (mg/dl).

    ``time_min`` the tick (min since 00:00 of day 1); ``model_mg_dl`` the model's prediction minus
    the plant's glucose one horizon later (NaN at a tick without a solve); ``persistence_mg_dl``
    the tick's CGM reading minus that glucose (NaN where the safety layer accepted no reading).
    """

    time_min: Array
    model_mg_dl: Array
    persistence_mg_dl: Array

    def rmse(self) -> tuple[float, float, int]:
        """Model RMSE, persistence RMSE (mg/dl) and the ticks scored: those with a reading (and so
        with a prediction)."""
        ok = np.isfinite(self.persistence_mg_dl) & np.isfinite(self.model_mg_dl)
        model = float(math.sqrt(np.mean(np.square(self.model_mg_dl[ok]))))
        persistence = float(math.sqrt(np.mean(np.square(self.persistence_mg_dl[ok]))))
        return model, persistence, int(ok.sum())


def horizon_errors(cfg: ClosedLoopConfig, horizon_min: float = 150.0) -> HorizonErrors:
    """The model's and persistence's ``horizon_min``-ahead errors along the run of ``cfg`` (module
    docstring). A tick whose reading the safety layer rejected has no solve and no prediction.

    Raises
    ------
    ValueError
        If the solves do not match the ticks with a reading (solver faults in the run).
    """
    store: list[tuple[Array, Array]] = []
    problems = []

    def wrap(backend: CFTOCBackend) -> CFTOCBackend:
        problems.append(backend)
        return _StateRecorder(backend, store) if len(problems) == 1 else backend

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = run_closed_loop(cfg, wrap_cftoc=wrap)
    tr = res.trace
    # the controller solves at every tick but those whose reading the safety layer rejected
    # (after the first); persistence has no reading there either
    solved = (tr.sensor.to_numpy() == "ok") | (np.arange(len(tr)) == 0)
    if len(store) != int(solved.sum()):
        raise ValueError("horizon_errors needs a run without solver faults (one CFTOC solve per tick)")
    tick_of_solve = np.flatnonzero(solved)
    first = problems[0]
    model: DiscreteLunze = first.model if isinstance(first, CFTOC) else first.cftoc.model  # type: ignore[attr-defined]
    patient = res.patient  # the run's own patient: nothing here looks a name up again
    if patient is None:
        raise RuntimeError("run_closed_loop gives the patient it ran")
    u_mU = tr.insulin_u_per_min.to_numpy() * 1000.0 - patient.basal_u_per_min * 1000.0
    meals, bolus, bg = tr.announced_g.to_numpy(), tr.bolus_u.to_numpy(), tr.bg_mg_dl.to_numpy()
    cgm = np.where(tr.sensor.to_numpy() == "ok", tr.cgm_mg_dl.to_numpy(dtype=float), np.nan)
    steps = round(horizon_min / TS_MIN)
    n = len(tr) - steps
    predicted = np.full(n, np.nan)
    for i, k in enumerate(tick_of_solve[tick_of_solve < n]):
        x = store[i][0].copy()
        w = store[i][1]
        for j in range(steps):
            if j > 0:  # the tick's own impulses are already in x0
                x[GUT_IN] += model.meal_scale * meals[k + j]
                x += model.bolus_impulse * bolus[k + j]
            x = model.a @ x + model.b * u_mU[k + j] + model.bk * (w[j] if j < len(w) else 0.0)
        predicted[k] = float(x[0]) + patient.Gb
    later = bg[steps:]
    return HorizonErrors(tr.time_min.to_numpy(dtype=float)[:n], predicted - later, cgm[:n] - later)


def prediction_rmse(cfg: ClosedLoopConfig, horizon_min: float = 150.0) -> tuple[float, int]:
    """RMSE (mg/dl) of the model's ``horizon_min``-ahead glucose prediction along the run of ``cfg``
    over every tick with a prediction and a full horizon, and the number of those ticks (see
    :func:`horizon_errors`)."""
    errors = horizon_errors(cfg, horizon_min).model_mg_dl
    errors = errors[np.isfinite(errors)]
    return float(math.sqrt(np.mean(np.square(errors)))), len(errors)
