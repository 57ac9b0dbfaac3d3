"""A reduced nonlinear Lunze model whose Jacobian at the basal state is the linear model.

The paper (section III-B) runs "a reduced order nonlinear version of the Lunze model" in the
Unscented Kalman Filter and its linearisation in the CFTOC problem; the nonlinear model is not
published. This module defines ours: the linear Lunze model ``x' = A x + B u`` (deviations from the
basal state, ``study.control.lunze``) plus one term in row 4, the row that holds ``k_IS``:

.. math::

    \\dot x_4 = (A x + B u)_4 + A_{45}\\, x_5\\, \\varphi(x_g), \\qquad
    \\varphi(x_g) = \\max\\left(\\gamma \\frac{x_g}{G_b}, -1\\right),

so the insulin-dependent uptake ``A_45 x5`` (``A_45 = -a45 k_IS`` < 0; mg/dl/min per unit of
``x5``) becomes ``A_45 x5 max(1 + x_g / G_ref, 0)`` with ``G_ref = Gb / gamma`` (mg/dl): it is
multiplicative in the glucose state ``x_g`` (``x4`` by default, or ``x1``; deviations in mg/dl), as
the plant's utilisation ``Uid = (Vm0 + Vmx X) Gt / (Km0 + Gt)`` is in tissue glucose, and insulin
lowers glucose less at low glucose. The clamp keeps the total uptake factor ``1 + x_g / G_ref`` at
or above 0 for any state (insulin never raises glucose through this term). ``gamma = 0`` switches
the term off (the linear model); physically ``gamma ~ 1``, since tissue glucose is ``~Gb`` at basal.

Optionally the glucose states ``x1`` and ``x_g`` are saturated at ``-Gb`` after each step (absolute
glucose cannot be negative).

The extra term is of second order in the state, and the saturation is inactive near 0, so the
Jacobian of the continuous and of the discrete model at ``x = 0`` is exactly the linear ``A``
(``A_d``): the CFTOC and the GP's training data keep using the linear model.

Discretisation (the form used in identification and for a filter), tick ``Ts`` (5 min) split into
``m`` sub-steps of ``h = Ts / m``:

.. math::

    x \\leftarrow A_h x + B_h u + \\Gamma_h\\, A_{45} x_5 \\varphi(x_g), \\qquad
    [A_h, B_h, \\Gamma_h] \\text{ from } \\exp\\left(\\begin{bmatrix} A & B & e_4 \\\\ 0 & 0 & 0
    \\end{bmatrix} h\\right),

the exact zero-order hold of the linear part (``A_h^m = A_d``, ``sum_k A_h^k B_h = B_d``, whatever
``m``) plus the nonlinear term held over each sub-step and propagated through the linear dynamics
(exponential Euler; at the same cost as explicit Euler ``h e_4 (...)``, and more accurate because the
term acts through the fast glucose modes of rows 1-4 within the sub-step). ``m = 1`` is the default:
on the validation experiment (stored models of adult#001 and child#005, ``x_g = x1``, ``gamma =
1.5``, ``rho = 0.6``) its simulated BG differs from the 30-sub-step reference by at most 0.14 mg/dl
(RMS 0.04; ``m = 2``: 0.06, ``m = 5``: 0.02), against the model's own RMSE of 8-57 mg/dl to the
plant; the NRMSE fit is the same to 0.01 %.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.linalg import expm

from study.control.lunze import NX, ROW_KIS

Array = npt.NDArray[np.float64]

#: Zero-based index of the insulin-action state whose uptake term is made multiplicative (x5).
INSULIN_STATE = 4
#: Glucose states that may scale the uptake: tissue glucose ``x4`` (default) or blood glucose ``x1``.
GLUCOSE_STATES = (ROW_KIS, 0)


def uptake_term(
    x: Array,
    a45: float | Array,
    inv_g_ref: float | Array,
    rho: float | Array = 0.0,
    state: int = ROW_KIS,
) -> Array:
    """The extra rate of ``x4`` (mg/dl/min) at each state of a batch.

    ``A_45 x5 (f - 1) = A_45 x5 xi / (1 + rho (1 + xi))`` with ``xi = max(x_g inv_g_ref, -1)``: the
    deviation of the uptake ``A_45 x5 f`` from the linear uptake ``A_45 x5``.

    Parameters
    ----------
    x : ndarray, shape (n_points, 12)
        States (deviations from basal; ``x1``, ``x4`` in mg/dl).
    a45 : float or ndarray of shape (n_points,)
        The linear model's entry ``A[3, 4]`` (1/min, negative), per point if an array.
    inv_g_ref : float or ndarray of shape (n_points,)
        ``1 / G_ref = gamma / Gb`` (1/(mg/dl)); 0 switches the term off.
    rho : float or ndarray of shape (n_points,)
        ``G_ref / Km`` >= 0 (dimensionless); 0: no saturation at high glucose.
    state : int
        Zero-based index of the glucose state ``x_g`` (3 for ``x4``, 0 for ``x1``).

    Returns
    -------
    ndarray, shape (n_points,)
        The rate added to ``dx4/dt``, mg/dl/min.
    """
    xi = np.maximum(x[:, state] * inv_g_ref, -1.0)
    out: Array = a45 * x[:, INSULIN_STATE] * xi / (1.0 + rho * (1.0 + xi))
    return out


def nonlinear_rate(
    x: Array,
    a45: float | Array,
    inv_g_ref: float | Array,
    rho: float | Array = 0.0,
    state: int = ROW_KIS,
) -> Array:
    """The nonlinear part of the vector field, ``e_4 uptake_term(x)``, shape (n_points, 12) (mg/dl/min
    in column 4, zero elsewhere)."""
    out = np.zeros_like(x)
    out[:, ROW_KIS] = uptake_term(x, a45, inv_g_ref, rho, state)
    return out


@dataclass(frozen=True)
class NonlinearLunze:
    """The discrete nonlinear Lunze model over one tick (see module docstring).

    Attributes
    ----------
    a_h, b_h, g_h : ndarray
        Sub-step ZOH matrices ``A_h`` (12x12), ``B_h`` (12, per mU/min), ``Gamma_h`` (12, per
        mg/dl/min entering row 4).
    a45 : float
        ``A[3, 4]`` of the continuous linear model (1/min).
    inv_g_ref : float
        ``gamma / Gb`` (1/(mg/dl)); 0 is the linear model.
    rho : float
        ``G_ref / Km`` (dimensionless); 0: purely multiplicative.
    state : int
        Glucose state scaling the uptake (3: ``x4``, 0: ``x1``).
    substeps : int
        Sub-steps per tick.
    floor : float or None
        Lower bound (``-Gb``, mg/dl) of ``x1`` and ``x_g`` after each sub-step; None: no saturation.
    """

    a_h: Array
    b_h: Array
    g_h: Array
    a45: float
    inv_g_ref: float
    rho: float
    state: int
    substeps: int
    floor: float | None


def discretise_nonlinear(
    a: Array,
    b: Array,
    gamma: float,
    gb: float,
    rho: float = 0.0,
    ts_min: float = 5.0,
    state: int = ROW_KIS,
    substeps: int = 1,
    saturate: bool = True,
) -> NonlinearLunze:
    """The discrete nonlinear model of the continuous linear ``a`` (12x12, 1/min), ``b`` (12).

    ``gamma`` >= 0 (dimensionless, ``G_ref = Gb / gamma``), ``gb`` basal glucose (mg/dl), ``rho`` >=
    0 (``G_ref / Km``), ``ts_min``
    the tick (min), ``substeps`` >= 1, ``saturate``: floor of the glucose states at ``-gb``.
    """
    if state not in GLUCOSE_STATES:
        raise ValueError(f"state must be one of {GLUCOSE_STATES}")
    if substeps < 1 or gamma < 0.0 or rho < 0.0 or gb <= 0.0:
        raise ValueError("substeps >= 1, gamma >= 0, rho >= 0 and gb > 0 required")
    m = np.zeros((NX + 2, NX + 2))
    m[:NX, :NX] = a
    m[:NX, NX] = b
    m[ROW_KIS, NX + 1] = 1.0
    e = expm(m * (ts_min / substeps))
    return NonlinearLunze(
        a_h=e[:NX, :NX],
        b_h=e[:NX, NX],
        g_h=e[:NX, NX + 1],
        a45=float(a[ROW_KIS, INSULIN_STATE]),
        inv_g_ref=gamma / gb,
        rho=rho,
        state=state,
        substeps=substeps,
        floor=-gb if saturate else None,
    )


def saturate_glucose(x: Array, floor: float | Array | None, state: int) -> Array:
    """``x`` (n_points, 12) with ``x1`` and ``x_g`` raised to ``floor`` (mg/dl) where below (a copy)."""
    if floor is None:
        return x
    out = x.copy()
    for i in {0, state}:
        out[:, i] = np.maximum(out[:, i], floor)
    return out


def step(model: NonlinearLunze, x: Array, u: float | Array) -> Array:
    """One tick from the states ``x`` (n_points, 12) with insulin ``u`` above basal (mU/min, held; a
    float or one value per point): the states after ``Ts``, shape (n_points, 12).

    Meals and boluses are impulses added to ``x`` before the step, as in the linear model.
    """
    u_col = np.reshape(np.asarray(u, dtype=float), (-1, 1))
    for _ in range(model.substeps):
        nl = uptake_term(x, model.a45, model.inv_g_ref, model.rho, model.state)
        x = x @ model.a_h.T + u_col * model.b_h + nl[:, None] * model.g_h
        x = saturate_glucose(x, model.floor, model.state)
    return x
