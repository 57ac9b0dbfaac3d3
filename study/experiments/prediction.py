"""How well the controller's model predicts glucose over a horizon along a closed-loop run.

At every tick the CFTOC receives the filter's state estimate ``x0`` and the GP's disturbance
prediction ``w`` (zero for MPC); from them the model is simulated over the horizon, and the
prediction's end is compared with the patient's blood glucose one horizon later. Which inputs the
simulation uses is the question asked:

* ``"plan"`` (the default): what the CFTOC knows at the tick. Its own input plan (its first move
  is the command; the rate delivered is held when the solve gave no plan), no meal or bolus after
  the tick (the tick's own are already in ``x0``). This is the prediction the CFTOC optimises.
* ``"applied"``: the inputs the loop really applied over the horizon, future announced meals and
  boluses included. It isolates the model from the unknown future, which suits comparing two
  models on the same run (the printed against the identified); it is not a forecast.

The yardstick is persistence: glucose one horizon later predicted to be the CGM reading of the
tick, what the controller knows without a model. Both are scored at the same ticks (those with an
accepted reading, a solve and a full horizon inside the run) against the plant's glucose.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt

from study.common.errors import check_choice
from study.control.cftoc import CFTOC, CFTOCBackend, CFTOCConfig, CFTOCSolution, RawSolve
from study.control.lunze import GUT_IN, Array, DiscreteLunze
from study.sim.loop import TS_MIN, ClosedLoopConfig, run_closed_loop

#: the inputs a prediction is simulated with (module docstring)
INPUTS = ("plan", "applied")


class _StateRecorder:
    """A backend wrapper that keeps the state estimate, the disturbance prediction and the plan of
    every solve."""

    def __init__(self, inner: CFTOCBackend, store: list[tuple[Array, Array, Array]]) -> None:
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
        """Solve, and record what the solve was given and the plan it gave."""
        sol = self.inner.solve(x0, w)
        self.store.append((np.array(x0), np.array(w), np.array(sol.u, dtype=float)))
        return sol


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
        """Model RMSE, persistence RMSE (mg/dl) and the ticks scored: those with a reading and a
        prediction."""
        ok = np.isfinite(self.persistence_mg_dl) & np.isfinite(self.model_mg_dl)
        model = float(math.sqrt(np.mean(np.square(self.model_mg_dl[ok]))))
        persistence = float(math.sqrt(np.mean(np.square(self.persistence_mg_dl[ok]))))
        return model, persistence, int(ok.sum())


def horizon_errors(
    cfg: ClosedLoopConfig, horizon_min: float = 150.0, inputs: Literal["plan", "applied"] = "plan"
) -> HorizonErrors:
    """The model's and persistence's ``horizon_min``-ahead errors along the run of ``cfg``, the
    model simulated with ``inputs`` (module docstring). A tick whose reading the safety layer
    rejected has no solve and no prediction.

    Raises
    ------
    ValueError
        If the solves recorded do not match the trace's solved ticks (solver faults in the run).
    """
    return horizon_errors_by_inputs(cfg, horizon_min, (inputs,))[inputs]


def horizon_errors_by_inputs(
    cfg: ClosedLoopConfig, horizon_min: float, inputs: tuple[str, ...] = INPUTS
) -> dict[str, HorizonErrors]:
    """:func:`horizon_errors` for each of ``inputs``, from one run of ``cfg``."""
    for name in inputs:
        check_choice("inputs", name, INPUTS)
    store: list[tuple[Array, Array, Array]] = []
    problems = []

    def wrap(backend: CFTOCBackend) -> CFTOCBackend:
        problems.append(backend)
        return _StateRecorder(backend, store) if len(problems) == 1 else backend

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = run_closed_loop(cfg, wrap_cftoc=wrap)
    tr = res.trace
    # the ticks the controller solved at, as its trace says (a skipped solve is "no_cgm:...")
    solved = ~tr.solver_status.astype(str).str.startswith("no_cgm").to_numpy()
    if len(store) != int(solved.sum()):
        raise ValueError("horizon_errors needs a run without solver faults (one CFTOC solve per solved tick)")
    first = problems[0]
    model: DiscreteLunze = first.model if isinstance(first, CFTOC) else first.cftoc.model  # type: ignore[attr-defined]
    patient = res.patient  # the run's own patient: nothing here looks a name up again
    if patient is None:
        raise RuntimeError("run_closed_loop gives the patient it ran")
    u_mU = tr.insulin_u_per_min.to_numpy() * 1000.0 - patient.basal_u_per_min * 1000.0
    meals, bolus, bg = tr.announced_g.to_numpy(), tr.bolus_u.to_numpy(), tr.bg_mg_dl.to_numpy()
    steps = round(horizon_min / TS_MIN)
    n = len(tr) - steps
    later = bg[steps:]
    cgm = np.where(tr.sensor.to_numpy() == "ok", tr.cgm_mg_dl.to_numpy(dtype=float), np.nan)
    out = {}
    for name in inputs:
        predicted = _predictions(model, store, np.flatnonzero(solved), n=n, steps=steps, inputs=name,
                                 u_mU=u_mU, meals=meals, bolus=bolus)  # fmt: skip
        out[name] = HorizonErrors(tr.time_min.to_numpy(dtype=float)[:n], predicted + patient.Gb - later,
                                  cgm[:n] - later)  # fmt: skip
    return out


def _predictions(
    model: DiscreteLunze,
    store: list[tuple[Array, Array, Array]],
    ticks: npt.NDArray[np.intp],
    *,
    n: int,
    steps: int,
    inputs: str,
    u_mU: Array,
    meals: Array,
    bolus: Array,
) -> Array:
    """The glucose deviation predicted ``steps`` ahead at each of the first ``n`` ticks (NaN where
    no solve was recorded), the solve at ``ticks[i]`` being ``store[i]``."""
    predicted = np.full(n, np.nan)
    for (x0, w, plan), k in zip(store, ticks, strict=True):
        if k >= n:
            break
        if inputs == "applied":
            u, meal_g, bolus_u = u_mU[k : k + steps], meals[k : k + steps], bolus[k : k + steps]
        else:  # what the CFTOC knows: its plan (its last move held past its end; the rate delivered,
            # held, when the solve gave none), nothing announced after the tick
            u = np.full(steps, u_mU[k])
            if len(plan) and np.all(np.isfinite(plan)):
                u = np.r_[plan[:steps], np.full(max(steps - len(plan), 0), plan[-1])]
            meal_g, bolus_u = np.zeros(steps), np.zeros(steps)
        predicted[k] = _simulate(model, x0, w, u, meal_g, bolus_u)
    return predicted


def _simulate(model: DiscreteLunze, x0: Array, w: Array, u: Array, meal_g: Array, bolus_u: Array) -> float:
    """Glucose deviation (mg/dl) after ``len(u)`` steps from ``x0``; the first step's impulses are
    already in ``x0``, the disturbance is ``w`` over its length and zero after."""
    x = x0.copy()
    for j in range(len(u)):
        if j > 0:
            x[GUT_IN] += model.meal_scale * meal_g[j]
            x += model.bolus_impulse * bolus_u[j]
        x = model.a @ x + model.b * u[j] + model.bk * (w[j] if j < len(w) else 0.0)
    return float(x[0])


def prediction_rmse(cfg: ClosedLoopConfig, horizon_min: float = 150.0) -> tuple[float, int]:
    """RMSE (mg/dl) of the model's ``horizon_min``-ahead glucose prediction along the run of ``cfg``
    with the inputs really applied (module docstring: the comparison of two models on one run), over
    every tick with a prediction and a full horizon, and the number of those ticks."""
    errors = horizon_errors(cfg, horizon_min, inputs="applied").model_mg_dl
    errors = errors[np.isfinite(errors)]
    return float(math.sqrt(np.mean(np.square(errors)))), len(errors)
