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

Optionally (``saturate``) the variant keeps two of the plant's bounds at zero: the glucose states
``x1`` and ``x_g`` are saturated at ``-Gb`` after each step (absolute glucose cannot be negative), and
the production floor: the plant's endogenous production ``EGP = kp1 - kp2 Gp - kp3 Id`` is clamped
at ``max(EGP, 0)``, so after a large bolus insulin stops lowering glucose through the liver. The
insulin rate of row 4, ``v = A_45 x5`` (the ``k_IS`` entry, which in the plant scales both the
uptake ``Vmx`` and the production's ``kp3``), has a part ``s v`` bounded below by the basal
production (``lo``, :func:`production_floor`; ``s`` = :data:`PRODUCTION_SHARE`, 1: all of it,
chosen on validation against the plants' median split 0.35) and an unbounded rest:

.. math::

    \\dot x_4 = (A x + B u)_4 - v + (1 + \\xi) \\left((1 - s) v + \\max(s v, lo)\\right), \\qquad
    \\xi = \\max\\left(\\gamma \\frac{x_g}{G_b}, -1\\right)

(``rho = 0``); while the floor is inactive the insulin rate is ``v (1 + xi)``, the term above.
The glucose factor ``1 + xi`` multiplies the floored rate, so the bound on the rate itself is
``(1 + xi) lo``: ``lo`` at basal glucose, larger above it and smaller below it. The plant's
suppressible production ``kp1 - kp2 Gp`` runs the other way (larger at low glucose); the form kept
is the one chosen on validation (``study.identification.fit_nonlinear.NonlinearFitConfig``), the
bound applied after the factor, ``max(s v (1 + xi), lo)``, was not compared.

A second term acts on the gut route (:class:`GutEmptying`). The plant's (UVA/Padova) gastric
emptying runs at ``kmax`` while the stomach holds more than ``b`` or less than ``d`` of the last
meal and slows to ``kmin`` between, a ``tanh`` profile of the content relative to the meal's size:
its meal response has a plateau and a second peak near 4 h, which two linear gut states cannot
produce, and the same shape for every meal size. The model has no state that remembers the meal's
size; the form kept (``"clock"``) needs none: ``x12`` is the solid stomach (ground into ``x11`` at
a constant rate) and ``x11`` the liquid stomach, whose outflow into glucose is ``x11`` times a
``tanh`` profile ``h(rho)`` of the solid fraction ``rho = x12 / (x12 + x11 + Q)``. After a meal
``rho`` falls from 1 at a pace set by the grinding alone, whatever the meal's size, so it is the
clock the plant reads from its content relative to ``D``: full speed at first, ``r`` times it
while ``lo < rho < hi``, full speed again when the solid stomach is nearly empty. ``Q`` (1 g of
carbohydrate) only regularises the empty gut. The alternatives compared
(``study.identification.fit_nonlinear.NonlinearFitConfig``): ``"saturating"``, ``x12`` emptied at
``k x12 / (1 + x12 / Q)``, and ``"tanh"``, the plant's profile against a fitted fixed content ``Q``
in place of the meal's size. The gut does not depend on insulin: the term is the same wherever the
variant is stepped.

The uptake and gut terms are of second order in the state, and the saturations (the glucose floor
and the production floor) are inactive near 0, so the
Jacobian of the continuous and of the discrete model at ``x = 0`` is exactly the linear ``A``
(``A_d``): the CFTOC and the GP's training data keep using the linear model.

Discretisation (the form used in identification and for a filter), tick ``Ts`` (5 min) split into
``m`` sub-steps of ``h = Ts / m``:

.. math::

    x \\leftarrow A_h x + B_h u + \\Gamma_h\\, u_4(x)
    + \\Gamma^g_h (\\phi(x_{12}) - k x_{12}), \\qquad
    [A_h, B_h, \\Gamma_h] \\text{ from } \\exp\\left(\\begin{bmatrix} A & B & e_4 \\\\ 0 & 0 & 0
    \\end{bmatrix} h\\right),

(``u_4(x)`` the row-4 term, :func:`uptake_term`, with the production floor; the bracket also
holding the gut direction ``v`` beside ``e_4`` for ``Gamma^g_h``), the exact
zero-order hold of the linear part (``A_h^m = A_d``, ``sum_k A_h^k B_h = B_d``, whatever
``m``) plus the nonlinear term held over each sub-step and propagated through the linear dynamics
(exponential Euler; at the same cost as explicit Euler ``h e_4 (...)``, and more accurate because the
term acts through the fast glucose modes of rows 1-4 within the sub-step). ``m = 1`` is the default:
on the validation experiment (stored models of adult#001 and child#005, ``x_g = x1``, ``gamma =
1.5``, ``rho = 0.6``) its simulated BG differs from the 30-sub-step reference by at most 0.14 mg/dl
(RMS 0.04; ``m = 2``: 0.06, ``m = 5``: 0.02), against the model's own RMSE of 8-57 mg/dl to the
plant; the NRMSE fit is the same to 0.01 %.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from study.control.lunze import GUT_IN, GUT_OUT, NX, ROW_KIS

Array = npt.NDArray[np.float64]

#: Zero-based index of the insulin-action state whose uptake term is made multiplicative (x5).
INSULIN_STATE = 4
#: Glucose states that may scale the uptake: tissue glucose ``x4`` (default) or blood glucose ``x1``.
GLUCOSE_STATES = (ROW_KIS, 0)


#: Basal glucose production relative to the glucose in plasma, ``EGP_b / (Vg Gb)`` (1/min): the median
#: over the 30 UVA/Padova patients of their own parameters (0.0074-0.0174; adult#001 0.0086, child#005
#: 0.0101), the level of :func:`production_floor`; the plant's physiology, like the ``Km0`` behind
#: ``RHO0``.
BASAL_TURNOVER = 0.0104
#: Share ``s`` of the row-4 insulin rate that the production floor bounds: 1, the whole rate. Chosen
#: on the validation experiment (``study.identification.fit_nonlinear.NonlinearFitConfig``) against
#: the plants' own split of insulin's steady-state action between production and uptake, ``kp3 / (kp3
#: + Vmx Gtb / (Km0 + Gtb))`` (``EGP`` falls by ``kp3 dI``, the uptake rises by ``Vmx dX Gt / (Km0 +
#: Gt)`` with ``dX = dI`` at steady state; median over the 30 patients 0.35, range 0.10-0.72): the
#: row-4 entry is only one of the model's insulin routes (``x5`` and ``x10`` reach glucose through
#: row 2 too, unbounded), so bounding all of it fits better than the plant's split. Like
#: :data:`BASAL_TURNOVER` a constant, not fitted: the floor follows from the stored ``A`` and ``Gb``,
#: and the record stores only whether it is on and its share (the fit's configuration).
PRODUCTION_SHARE = 1.0


def uptake_term(
    x: Array,
    a45: float | Array,
    inv_g_ref: float | Array,
    rho: float | Array = 0.0,
    *,
    state: int = ROW_KIS,
    lo: float | Array = -np.inf,
    share: float | Array = PRODUCTION_SHARE,
) -> Array:
    """The extra rate of ``x4`` (mg/dl/min) at each state of a batch.

    With ``v = A_45 x5`` (the linear insulin rate), ``xi = max(x_g inv_g_ref, -1)`` and the glucose
    factor ``f = 1 + xi / (1 + rho (1 + xi))``, the row-4 insulin rate is ``f ((1 - s) v + max(s v,
    lo))``: the share ``s`` of it that is insulin's suppression of production cannot go below ``lo``
    (:func:`production_floor`; the plant's ``max(EGP, 0)``), the rest (uptake) is unbounded, and the
    whole is scaled by glucose. The term returned is its deviation from ``v``, written as ``v xi / (1
    + rho (1 + xi)) + (max(s v, lo) - s v) f``, so that while the floor is inactive (and always with
    ``lo = -inf``) it is bit for bit the term without the floor.

    Parameters
    ----------
    x : ndarray, shape (n_points, 12)
        States (deviations from basal; ``x1``, ``x4`` in mg/dl).
    a45 : float or ndarray of shape (n_points,)
        The linear model's entry ``A[3, 4]`` (1/min, negative), per point if an array.
    inv_g_ref : float or ndarray of shape (n_points,)
        ``1 / G_ref = gamma / Gb`` (1/(mg/dl)); 0 switches the glucose factor off.
    rho : float or ndarray of shape (n_points,)
        ``G_ref / Km`` >= 0 (dimensionless); 0: no saturation at high glucose.
    state : int
        Zero-based index of the glucose state ``x_g`` (3 for ``x4``, 0 for ``x1``).
    lo : float or ndarray of shape (n_points,)
        Lower bound (mg/dl/min, < 0) of the production part ``s v``; ``-inf``: no bound.
    share : float or ndarray of shape (n_points,)
        ``s`` in (0, 1], the production's share of the insulin rate (:data:`PRODUCTION_SHARE`).

    Returns
    -------
    ndarray, shape (n_points,)
        The rate added to ``dx4/dt``, mg/dl/min.
    """
    xi = np.maximum(x[:, state] * inv_g_ref, -1.0)
    sat = 1.0 + rho * (1.0 + xi)
    lin = a45 * x[:, INSULIN_STATE]
    out: Array = lin * xi / sat + (np.maximum(share * lin, lo) - share * lin) * (1.0 + xi / sat)
    return out


def production_floor(a: Array, gb: float, turnover: float = BASAL_TURNOVER) -> float:
    """The lower bound ``lo`` (mg/dl/min, < 0) of the production part of the row-4 insulin rate.

    The plant's production ``EGP = kp1 - kp2 Gp - kp3 Id`` is clamped at ``max(EGP, 0)``: once a
    large bolus has suppressed it to zero, more insulin no longer lowers glucose through the liver.
    child#005's plant is there 28 % of the fixed test, mostly in the hours after the meal boluses
    while glucose is still high, and the variant without the floor is 14.6 mg/dl too low then against
    5.6 elsewhere; the plant run without the clamp differs from itself by an NRMSE fit of 62.8 % on
    the fixed test (86.6 % on validation), the largest plant nonlinearity after the bilinear uptake
    (``Vmx X Gt``, the existing factor) and the Michaelis-Menten saturation. Insulin cannot suppress
    more than the basal production, ``turnover Gb`` mg/dl/min in blood glucose; the row-4 rate reaches
    glucose through the glucose block, so the bound is carried over by the steady-state gains to
    ``x1`` of a constant rate into row 1 and into row 4 (``g_i = (-A^-1)_{1 i}``): ``lo = -turnover Gb
    g_1 / g_4`` (at basal glucose; :func:`uptake_term` applies the glucose factor to the floored
    rate). ``-inf`` (no bound) if ``A`` is singular or a gain is not positive. ``lo < 0``: the floor
    is inactive near basal, so the Jacobian there stays the linear part; hence ``turnover`` > 0.
    """
    if not turnover > 0.0:
        raise ValueError("turnover must be > 0 (a bound at 0 would be active at basal)")
    try:
        g = -np.linalg.inv(a)[0]
    except np.linalg.LinAlgError:
        return float("-inf")
    if not (np.all(np.isfinite(g)) and g[ROW_KIS] > 0.0 and g[0] > 0.0):
        return float("-inf")
    return float(-turnover * gb * g[0] / g[ROW_KIS])


def nonlinear_rate(
    x: Array,
    a45: float | Array,
    inv_g_ref: float | Array,
    rho: float | Array = 0.0,
    *,
    state: int = ROW_KIS,
) -> Array:
    """The uptake term's part of the vector field, ``e_4 uptake_term(x)`` without the production floor
    (``lo = -inf``) and the gut term, shape (n_points, 12) (mg/dl/min in column 4, zero elsewhere)."""
    out = np.zeros_like(x)
    out[:, ROW_KIS] = uptake_term(x, a45, inv_g_ref, rho, state=state)
    return out


#: Forms of the gastric emptying ``x12 -> x11`` (see :class:`GutEmptying`).
GUT_FORMS = ("linear", "saturating", "tanh", "clock")


@dataclass(frozen=True)
class GutEmptying:
    """The emptying flux ``phi(x12)`` of the stomach state ``x12`` into ``x11`` (mg/dl/min).

    The linear model empties at ``k x12`` (``k = -A[11, 11]``, 1/min); ``phi`` replaces it, with
    ``phi'(0) = k`` so that the Jacobian at the empty stomach is the linear model's:

    * ``"linear"``: ``phi = k x12`` (no term; the form of records without a gut block);
    * ``"saturating"``: ``phi = k x12 / (1 + x12 / Q)``, zero-order (at most ``k Q``) once the stomach
      holds much more than ``Q``, as a stomach that passes chyme at a limited rate;
    * ``"tanh"``: ``phi = k x12 h(x12 / Q) / h(0)`` with Dalla Man's emptying profile
      ``h(q) = r + (1 - r) / 2 (tanh(alpha (q - b)) - tanh(beta (q - d)) + 2)``, ``alpha = 2.5 / (1 -
      b)``, ``beta = 2.5 / d``: full speed above ``b Q`` and below ``d Q``, ``r`` times it between,
      the plant's plateau and second peak, with a fixed reference content ``Q`` in place of the
      plant's last meal size (the model has no state to remember it);
    * ``"clock"``: ``x12`` is the solid and ``x11`` the liquid stomach; the outflow of ``x11``
      (``-A[10, 10] x11``, and ``A[0, 10] x11`` into glucose) is multiplied by
      :func:`clock_profile` of the solid fraction ``rho = x12 / (x12 + x11 + Q)``: ``r`` for ``d <
      rho < b``, 1 outside, a profile in time after each meal that does not depend on its size.

    Attributes
    ----------
    form : str
        One of :data:`GUT_FORMS`.
    q_ref : float
        ``Q``, in units of ``x12`` (mg/dl: ``meal_scale`` times grams); ``inf`` switches the
        ``"saturating"`` and ``"tanh"`` terms off.
    r : float
        Slowest relative rate of ``"tanh"`` and ``"clock"`` in (0, 1]; 1 switches the term off.
    b, d : float
        Upper and lower edges (``0 < d < b < 1``) of the slow band: fractions of ``Q`` for
        ``"tanh"``, solid fractions ``rho`` for ``"clock"``.
    """

    form: str = "linear"
    q_ref: float = float("inf")
    r: float = 1.0
    b: float = 0.7
    d: float = 0.2

    def __post_init__(self) -> None:
        if self.form not in GUT_FORMS:
            raise ValueError(f"gut form must be one of {GUT_FORMS}")
        if not (self.q_ref > 0.0 and 0.0 < self.r <= 1.0 and 0.0 < self.d < self.b < 1.0):
            raise ValueError("q_ref > 0, 0 < r <= 1 and 0 < d < b < 1 required")


#: No gut term: the emptying of the linear model (the variant's previous form).
LINEAR_GUT = GutEmptying()


def tanh_profile(q: Array, r: float | Array, b: float | Array, d: float | Array) -> Array:
    """Dalla Man's relative emptying rate ``h(q)`` (dimensionless; see :class:`GutEmptying`)."""
    span = 0.5 * (1.0 - r)
    out: Array = r + span * (np.tanh(2.5 / (1.0 - b) * (q - b)) - np.tanh(2.5 / d * (q - d)) + 2.0)
    return out


#: Width (in ``ln rho``) of the clock profile's two edges (each spans a factor ``e^(2 w) ~ 1.6`` of the
#: solid fraction): the width fitted to adult#001's plant appearance after isolated meals (0.21),
#: rounded up, a little smoother for the filter's sigma points.
CLOCK_WIDTH = 0.25


def clock_profile(rho: Array, r: float | Array, hi: float | Array, lo: float | Array) -> Array:
    """Relative emptying rate of ``"clock"`` at solid fraction ``rho`` (dimensionless; exactly 1 at
    ``rho = 0``): ``r`` for ``lo < rho < hi``, 1 outside, edges of width :data:`CLOCK_WIDTH` in
    ``ln rho``."""
    z = np.log(np.maximum(rho, 1e-300))
    span = 0.5 * (1.0 - r)
    w = CLOCK_WIDTH
    out: Array = r + span * (np.tanh((z - np.log(hi)) / w) - np.tanh((z - np.log(lo)) / w) + 2.0)
    return out


def gut_term(
    x: Array,
    k: float | Array,
    inv_q_ref: float | Array,
    form: str,
    *,
    r: float | Array = 1.0,
    b: float | Array = 0.7,
    d: float | Array = 0.2,
) -> Array:
    """The gut flux's deviation from the linear one (mg/dl/min), at the states ``x`` (n_points, 12).

    ``"saturating"``, ``"tanh"``: ``phi(x12) - k x12`` (<= 0) with ``k = -A[11, 11]``; ``"clock"``:
    ``x11 (h(rho) - 1)`` with ``rho = x12 / (x12 + x11 + Q)`` (the direction
    :func:`gut_direction` carries ``-A[10, 10]`` and ``A[0, 10]``, so ``k`` is unused). The gut
    states are clipped at 0 (an empty gut; sigma points may go below), so the term is ``O(x^2)`` at
    0 (for ``"clock"``: ``O(|x| (|x| / Q)^(2 / w))``) and its Jacobian there is zero. ``k`` (1/min),
    ``inv_q_ref = 1 / Q`` (1/(mg/dl); 0: off) and ``r, b, d`` may be one value per point.
    """
    xp = np.maximum(x[:, GUT_IN], 0.0)
    q = xp * inv_q_ref
    if form == "saturating":
        out: Array = -k * xp * q / (1.0 + q)
        return out
    if form == "tanh":
        out = k * xp * (tanh_profile(q, r, b, d) / tanh_profile(np.zeros_like(q), r, b, d) - 1.0)
        return out
    if form == "clock":
        x11 = np.maximum(x[:, GUT_OUT], 0.0)
        rho = q / (q + x11 * inv_q_ref + 1.0)
        out = x11 * (clock_profile(rho, r, b, d) - 1.0)
        return out
    return np.zeros_like(xp)


def gut_direction(a: Array, form: str = "tanh") -> Array:
    """The state direction of the gut term: for an emptying of ``x12`` (``"saturating"``,
    ``"tanh"``) ``-1`` in ``x12`` and ``A[10, 11] / -A[11, 11]`` in ``x11`` (the linear transfer
    ratio, so the term moves content along the same route); for ``"clock"`` (a rate factor on the
    outflow of ``x11``) ``A[10, 10]`` in ``x11`` and ``A[0, 10]`` in ``x1``."""
    v = np.zeros(NX)
    if form == "clock":
        v[GUT_OUT] = a[GUT_OUT, GUT_OUT]
        v[0] = a[0, GUT_OUT]
        return v
    v[GUT_IN] = -1.0
    v[GUT_OUT] = a[GUT_OUT, GUT_IN] / -a[GUT_IN, GUT_IN]
    return v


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
    gut : GutEmptying
        The gastric emptying (``"linear"``: none, the previous form of the variant).
    g_gut : ndarray
        Sub-step ZOH column (12) of the emptying term, which leaves ``x12`` and enters ``x11``
        scaled by the linear transfer ratio ``A[10, 11] / -A[11, 11]``.
    k_empty : float
        ``-A[11, 11]``, the linear emptying rate (1/min).
    lo : float
        The production floor (:func:`production_floor`, mg/dl/min) of the production part of the
        row-4 insulin rate; ``-inf``: none.
    share : float
        The production's share of the row-4 insulin rate (:data:`PRODUCTION_SHARE`).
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
    gut: GutEmptying = LINEAR_GUT
    g_gut: Array = field(default_factory=lambda: np.zeros(NX))
    k_empty: float = 0.0
    lo: float = float("-inf")
    share: float = PRODUCTION_SHARE


def substep_matrices(
    a: Array, b: Array, h_min: float, form: str = "tanh"
) -> tuple[Array, Array, Array, Array]:
    """``A_h, B_h, Gamma_h`` (row-4 term) and the gut term's column over a sub-step of ``h_min``:
    one ``expm`` of ``[[A, B, e_4, v], [0, 0, 0, 0]] h`` (``v``: :func:`gut_direction`)."""
    m = np.zeros((NX + 3, NX + 3))
    m[:NX, :NX] = a
    m[:NX, NX] = b
    m[ROW_KIS, NX + 1] = 1.0
    m[:NX, NX + 2] = gut_direction(a, form)
    from scipy.linalg import expm  # here, not with the module (see study.control.lunze.discretise_matrices)

    e = expm(m * h_min)
    return e[:NX, :NX], e[:NX, NX], e[:NX, NX + 1], e[:NX, NX + 2]


def discretise_nonlinear(
    a: Array,
    b: Array,
    *,
    gamma: float,
    gb: float,
    rho: float = 0.0,
    ts_min: float = 5.0,
    state: int = ROW_KIS,
    substeps: int = 1,
    saturate: bool = True,
    gut: GutEmptying = LINEAR_GUT,
    production: bool = True,
    share: float = PRODUCTION_SHARE,
) -> NonlinearLunze:
    """The discrete nonlinear model of the continuous linear ``a`` (12x12, 1/min), ``b`` (12).

    ``gamma`` >= 0 (dimensionless, ``G_ref = Gb / gamma``), ``gb`` basal glucose (mg/dl), ``rho`` >=
    0 (``G_ref / Km``), ``ts_min`` the tick (min), ``substeps`` >= 1, ``saturate``: the plant's
    bounds at zero, the floor of the glucose states at ``-gb`` and, if ``production``, the
    production floor of the insulin rate (:func:`production_floor`); ``gut``: the gastric emptying
    (default: linear, the variant without a gut term); ``share``: the production's share of the
    insulin rate. ``production`` and ``share`` default to the fit's defaults
    (``NonlinearFitConfig.production``, ``.production_share``); the loader
    (``study.control.models``) passes each record's own.
    """
    if state not in GLUCOSE_STATES:
        raise ValueError(f"state must be one of {GLUCOSE_STATES}")
    if substeps < 1 or gamma < 0.0 or rho < 0.0 or gb <= 0.0 or not 0.0 < share <= 1.0:
        raise ValueError("substeps >= 1, gamma >= 0, rho >= 0, gb > 0 and share in (0, 1] required")
    a_h, b_h, g_h, g_gut = substep_matrices(a, b, ts_min / substeps, gut.form)
    return NonlinearLunze(
        a_h=a_h,
        b_h=b_h,
        g_h=g_h,
        a45=float(a[ROW_KIS, INSULIN_STATE]),
        inv_g_ref=gamma / gb,
        rho=rho,
        state=state,
        substeps=substeps,
        floor=-gb if saturate else None,
        gut=gut,
        g_gut=g_gut,
        k_empty=float(-a[GUT_IN, GUT_IN]),
        lo=production_floor(a, gb) if saturate and production else float("-inf"),
        share=share,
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
    g = model.gut
    for _ in range(model.substeps):
        nl = uptake_term(
            x, model.a45, model.inv_g_ref, rho=model.rho, state=model.state, lo=model.lo, share=model.share
        )
        x_next = x @ model.a_h.T + u_col * model.b_h + nl[:, None] * model.g_h
        if g.form != "linear":
            phi = gut_term(x, model.k_empty, 1.0 / g.q_ref, g.form, r=g.r, b=g.b, d=g.d)
            x_next += phi[:, None] * model.g_gut
        x = saturate_glucose(x_next, model.floor, model.state)
    return x
