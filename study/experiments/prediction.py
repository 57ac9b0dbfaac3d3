"""How well the controller's model predicts glucose over the MPC's horizon along a closed-loop run.

At every tick the CFTOC receives the filter's state estimate ``x0``; from it the model is
simulated over the horizon (``N Ts`` = 150 min) with the inputs the loop really applied: the
basal-channel insulin the pump delivered, the announced meals and boluses as the impulses the
controller adds, and the GP's disturbance prediction it was given (zero for MPC). The prediction's
end is compared with the patient's blood glucose 150 min later; the RMSE over all ticks with a full
horizon inside the run is the figure. The model is the one the run's controller uses, so a run on
the printed model and one on the identified model give the two figures to compare.
"""

from __future__ import annotations

import math
import warnings

import numpy as np

from study.control.cftoc import CFTOC, CFTOCBackend, CFTOCConfig, CFTOCSolution, RawSolve
from study.control.lunze import Array, DiscreteLunze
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


def prediction_rmse(cfg: ClosedLoopConfig, horizon_min: float = 150.0) -> tuple[float, int]:
    """RMSE (mg/dl) of the model's ``horizon_min``-ahead glucose prediction along the run of ``cfg``
    (module docstring), and the number of ticks it is taken over. The run must solve the CFTOC at
    every tick (no sensor faults) so that each tick has its state estimate."""
    store: list[tuple[Array, Array]] = []
    problems = []

    def wrap(backend: CFTOCBackend) -> CFTOCBackend:
        problems.append(backend)
        return _StateRecorder(backend, store) if len(problems) == 1 else backend

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = run_closed_loop(cfg, wrap_cftoc=wrap)
    tr = res.trace
    if len(store) != len(tr):
        raise ValueError("prediction_rmse needs a run that solves the CFTOC at every tick")
    first = problems[0]
    model: DiscreteLunze = first.model if isinstance(first, CFTOC) else first.cftoc.model  # type: ignore[attr-defined]
    patient = res.patient  # the run's own patient: nothing here looks a name up again
    if patient is None:
        raise RuntimeError("run_closed_loop gives the patient it ran")
    u_mU = tr.insulin_u_per_min.to_numpy() * 1000.0 - patient.basal_u_per_min * 1000.0
    meals, bolus, bg = tr.announced_g.to_numpy(), tr.bolus_u.to_numpy(), tr.bg_mg_dl.to_numpy()
    steps = round(horizon_min / TS_MIN)
    errors = []
    for k in range(len(tr) - steps):
        x = store[k][0].copy()
        w = store[k][1]
        for j in range(steps):
            if j > 0:  # the tick's own impulses are already in x0
                x[11] += model.meal_scale * meals[k + j]
                x += model.bolus_impulse * bolus[k + j]
            x = model.a @ x + model.b * u_mU[k + j] + model.bk * (w[j] if j < len(w) else 0.0)
        errors.append(float(x[0] + patient.Gb) - bg[k + steps])
    return float(math.sqrt(np.mean(np.square(errors)))), len(errors)
