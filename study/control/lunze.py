"""The paper's human Lunze model (eq. 9) and its zero-order-hold discretisation.

States are deviations from the patient's basal steady state; ``x1`` is blood glucose minus the
reference (mg/dl), the input ``u`` is insulin above basal in mU/min, and the sensitivity input
``u_kIS`` enters state 4, the state whose row holds ``k_IS`` (paper eq. 2: ``B^kIS = e_4``).

Discretisation (Ts = 5 min): with the augmented matrix ``M = [[A, B, B^kIS], [0, 0, 0]]``,
``expm(M Ts) = [[A_d, B_d, B^kIS_d], [0, I]]`` (inputs held constant over the step).

Announced meals and boluses are impulses at a control tick, because they happen within one minute
while the model steps 5 minutes:

* a meal of G grams adds ``meal_scale * G`` to ``x12``. The gut chain
  ``x12' = -0.0077 x12``, ``x11' = -0.078 x11 + 0.0078 x12``, ``x1' += 0.024 x11`` turns an impulse
  ``x12(0)`` into a total glucose appearance in ``x1`` of ``0.024 * 0.0078 / (0.078 * 0.0077) * x12(0)``
  mg/dl. Requiring it to equal ``0.9 G 1000 / (Vg BW)`` mg/dl (90 % of the carbohydrate reaches the
  glucose space of ``Vg * BW`` dl, the bioavailability ``f = 0.9`` of the UVA/Padova model) gives
  ``meal_scale = 0.9 * 1000 / (Vg BW) / (0.024 * 0.0078 / (0.078 * 0.0077))`` (mg/dl per g);
* a bolus of U units adds ``B * 1000 U`` (the integral of ``B u`` for a 1-min pulse of 1000 U mU).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

Array = npt.NDArray[np.float64]

if TYPE_CHECKING:
    from study.control.lunze_nonlinear import NonlinearLunze

#: Number of model states.
NX = 12
#: Zero-based index of the state whose row holds k_IS (the paper's row i* = 4).
ROW_KIS = 3
#: Zero-based index of the gut state that receives meals (x12) and the one feeding glucose (x11).
GUT_IN, GUT_OUT = 11, 10
#: Rate from x11 into x1 (1/min).
GUT_TO_GLUCOSE = 0.024

# Paper eq. 9, as printed (k_IS = 1 in row 4, column 5).
_A_ROWS = [
    [-0.70, 0.32, 0.38, 0, 0, 0, 0, 0, 0, 0, 0.024, 0],
    [0.50, -0.56, 0, 0, -0.010, 5.11, -5.63, 5.62, 0, -0.030, 0, 0],
    [1.45, 0, -2.75, 1.30, 0, 0, 0, 0, 0, 0, 0, 0],
    [0, 0, 0.20, -0.20, -0.025, 0, 0, 0, 0, 0, 0, 0],
    [0, 0, 0, 0, -0.091, 0, 0, 0, 0, 0.075, 0, 0],
    [-0.0009, 0, 0, 0, -0.0005, -0.08, 0, 0, 0, -0.0015, 0, 0],
    [0, 0, 0, 0, 0, 0.007, -0.015, 0, 0, 0, 0, 0],
    [0, 0, 0, 0, -0.0009, 0, 0, -0.04, 0, -0.0028, 0, 0],
    [0, 0, 0, 0, 0, 0, 0, 0, -0.025, 0, 0, 0],
    [0, 0, 0, 0, 0, 0, 0, 0, 0.011, -0.011, 0, 0],
    [0, 0, 0, 0, 0, 0, 0, 0, 0, 0, -0.078, 0.0078],
    [0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, -0.0077],
]
_B = [0, 0, 0, 0, 0, 0, 0, 0, 0.0216, 0.0014, 0, 0]


def continuous_model(k_is: float = 1.0) -> tuple[Array, Array, Array, Array]:
    """``A(k_IS)``, ``B``, ``B^kIS`` and ``C`` of paper eq. 9 (continuous time, per minute)."""
    a = np.array(_A_ROWS, dtype=float)
    a[ROW_KIS, 4] *= k_is
    b = np.array(_B, dtype=float)
    bk = np.zeros(NX)
    bk[ROW_KIS] = 1.0
    c = np.zeros(NX)
    c[0] = 1.0
    return a, b, bk, c


@dataclass(frozen=True)
class DiscreteLunze:
    """The discretised controller model ``x+ = A_d x + B_d u + B^kIS_d u_kIS`` (paper eq. 3).

    Attributes
    ----------
    ts_min : float
        Sample time, minutes.
    a, b, bk, c : ndarray
        ``A_d`` (12x12), ``B_d`` (12, per mU/min), ``B^kIS_d`` (12, per mg/dl/min), ``C`` (12).
    meal_scale : float
        mg/dl added to ``x12`` per gram of announced carbohydrate.
    bolus_impulse : ndarray
        State jump per unit of bolus insulin (``B * 1000``).
    ra_mg_per_min_per_x11 : float
        Rate of glucose appearance (mg/min) per unit of ``x11``: ``0.024 Vg BW``.
    nonlinear : NonlinearLunze or None
        The reduced nonlinear model the filter steps instead of ``A_d, B_d``
        (:mod:`study.control.lunze_nonlinear`; its Jacobian at basal is ``A_d, B_d``, which the
        CFTOC and the training data keep using, as in the paper), or None: the filter is linear.
    """

    ts_min: float
    a: Array
    b: Array
    bk: Array
    c: Array
    meal_scale: float
    bolus_impulse: Array
    ra_mg_per_min_per_x11: float
    nonlinear: NonlinearLunze | None = None

    @property
    def dc_gain(self) -> float:
        """Steady-state glucose change per mU/min of insulin: ``C (I - A_d)^-1 B_d`` (mg/dl per mU/min)."""
        return float(self.c @ np.linalg.solve(np.eye(NX) - self.a, self.b))


def discretise(
    ts_min: float = 5.0, vg_dl_per_kg: float = 1.9152, bw_kg: float = 102.32, insulin_gain_scale: float = 1.0
) -> DiscreteLunze:
    """Zero-order-hold discretisation of eq. 9 at ``ts_min`` (``scipy.linalg.expm``).

    ``vg_dl_per_kg`` and ``bw_kg`` set the meal scaling and the Ra conversion (defaults: adult#001).
    ``insulin_gain_scale`` multiplies ``B`` (a per-patient model: the DC gain becomes
    ``-7.40 * scale``); 1 is the paper's model.
    """
    a, b, _, _ = continuous_model(1.0)
    gut_gain = GUT_TO_GLUCOSE * (-a[GUT_OUT, GUT_IN] / a[GUT_OUT, GUT_OUT]) / (-a[GUT_IN, GUT_IN])
    meal_scale = 0.9 * 1000.0 / (vg_dl_per_kg * bw_kg) / gut_gain
    return discretise_matrices(
        a, b * insulin_gain_scale, ts_min, meal_scale, vg_dl_per_kg=vg_dl_per_kg, bw_kg=bw_kg
    )


def steady_state_input_gain(model: DiscreteLunze) -> tuple[float, float]:
    """Steady-state input of paper eq. 7, ``[[A_d - I, B_d], [C, 0]] [x_ss; u_ss] = [-B^kIS_d w; r]``.

    Returns ``(g, h)`` with ``u_ss = g w + h r`` (mU/min): ``g`` per unit of disturbance
    (mg/dl/min) and ``h`` per mg/dl of glucose offset ``r`` of the target from the linearisation
    point (``r = reference - Gb``; 0 when the reference is the patient's basal glucose, as in the
    paper). The system is linear, so any steady state is this combination.
    """
    lhs = np.zeros((NX + 1, NX + 1))
    lhs[:NX, :NX] = model.a - np.eye(NX)
    lhs[:NX, NX] = model.b
    lhs[NX, :NX] = model.c
    sol_w = np.linalg.solve(lhs, np.r_[-model.bk, 0.0])
    sol_r = np.linalg.solve(lhs, np.r_[np.zeros(NX), 1.0])
    return float(sol_w[NX]), float(sol_r[NX])


def discretise_matrices(
    a: Array, b: Array, ts_min: float, meal_scale: float, *, vg_dl_per_kg: float, bw_kg: float
) -> DiscreteLunze:
    """Zero-order-hold discretisation of a given continuous Lunze model (e.g. an identified one).

    ``a`` (12x12, 1/min) and ``b`` (12) must keep the structure of eq. 9 where the controller
    relies on it: ``k_IS`` in row 4, column 5 (``u_kIS`` enters row 4), the gut chain
    ``x12 -> x11 -> x1``. ``meal_scale`` is mg/dl into ``x12`` per g; the Ra conversion is
    ``a[0, 10] Vg BW`` (mg/min per unit of ``x11``).
    """
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    if a.shape != (NX, NX) or b.shape != (NX,):
        raise ValueError(f"a must be {NX}x{NX} and b of length {NX}")
    bk = np.zeros(NX)
    bk[ROW_KIS] = 1.0
    c = np.zeros(NX)
    c[0] = 1.0
    m = np.zeros((NX + 2, NX + 2))
    m[:NX, :NX] = a
    m[:NX, NX] = b
    m[:NX, NX + 1] = bk
    # scipy.linalg imported where a model is discretised, not with the module: a basal-bolus or
    # oref run imports this module's constants and never loads scipy
    from scipy.linalg import expm

    e = expm(m * ts_min)
    return DiscreteLunze(
        ts_min=ts_min,
        a=e[:NX, :NX],
        b=e[:NX, NX],
        bk=e[:NX, NX + 1],
        c=c,
        meal_scale=float(meal_scale),
        bolus_impulse=b * 1000.0,
        ra_mg_per_min_per_x11=float(a[0, GUT_OUT]) * vg_dl_per_kg * bw_kg,
    )
