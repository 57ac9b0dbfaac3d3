"""The plant's own linearisation at the basal state, the baseline an identified model must beat.

``A = df/dx``, ``B_u = df/du``, ``B_d = df/dD`` of ``study.patient.plant.make_rhs`` at the basal
steady state (``D = 0``, ``u = u2ss``, ``k_IS = 1``; no meal in progress, so the gastric emptying
rate is ``kmax``) by central finite differences (relative step 1e-6), output ``BG = Gp / Vg``.
It is simulated on the experiment's own per-minute inputs (ZOH at 1 min), so that it sees exactly
what the plant saw: carbohydrate in mg/min, insulin above basal in pmol/(kg min).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.linalg import expm

from study.identification.experiment import TICK_MIN, Experiment
from study.patient.patients import N_STATES, Patient
from study.patient.plant import make_rhs

Array = npt.NDArray[np.float64]

_REL_STEP = 1e-6


@dataclass(frozen=True)
class Linearisation:
    """``x' = A x + b_u u + b_d D``, ``BG - Gb = c x`` (x: deviation of the 13 plant states)."""

    a: Array
    b_u: Array
    b_d: Array
    c: Array
    bw_kg: float

    @property
    def dc_gain(self) -> float:
        """Steady-state BG change per mU/min of insulin (1 mU/min = 6 / BW pmol/(kg min))."""
        return float(-self.c @ np.linalg.solve(self.a, self.b_u)) * 6.0 / self.bw_kg


def linearise(p: Patient) -> Linearisation:
    """Central-difference Jacobian of the plant of patient ``p`` at its basal state."""
    rhs = make_rhs(p)
    x0 = np.array(p.x0, dtype=float)

    def f(x: Array, d: float, u: float) -> Array:
        return np.array(rhs(list(x), d, u, 0.0, 1.0))

    a = np.zeros((N_STATES, N_STATES))
    for j in range(N_STATES):
        h = _REL_STEP * max(1.0, abs(x0[j]))
        e = np.zeros(N_STATES)
        e[j] = h
        a[:, j] = (f(x0 + e, 0.0, p.u2ss) - f(x0 - e, 0.0, p.u2ss)) / (2 * h)
    hu = _REL_STEP * max(1.0, p.u2ss)
    b_u = (f(x0, 0.0, p.u2ss + hu) - f(x0, 0.0, p.u2ss - hu)) / (2 * hu)
    # the meal input is one-sided: D < 0 does not exist, and f is linear in D at D = 0
    b_d = (f(x0, 1.0, p.u2ss) - f(x0, 0.0, p.u2ss)) / 1.0
    c = np.zeros(N_STATES)
    c[3] = 1.0 / p.Vg
    return Linearisation(a, b_u, b_d, c, p.BW)


def simulate_linearisation(lin: Linearisation, exp: Experiment) -> Array:
    """BG (mg/dl) of the linearisation at each 5-min tick of ``exp`` (minute ``5 k``)."""
    n = N_STATES
    m = np.zeros((n + 2, n + 2))
    m[:n, :n] = lin.a
    m[:n, n] = lin.b_u
    m[:n, n + 1] = lin.b_d
    e = expm(m)
    ad, bu, bd = e[:n, :n], e[:n, n], e[:n, n + 1]
    bolus = np.zeros(exp.minutes)
    for minute, units in exp.boluses:
        bolus[minute] += units
    u = (exp.basal + bolus - exp.basal_ref) * 6000.0 / lin.bw_kg
    drive = np.outer(u, bu) + np.outer(exp.cho * 1000.0, bd)
    x = np.zeros(n)
    out = np.empty(exp.minutes // TICK_MIN)
    for t in range(len(out) * TICK_MIN):
        if t % TICK_MIN == 0:
            out[t // TICK_MIN] = lin.c @ x
        x = ad @ x + drive[t]
    return out + exp.gb
