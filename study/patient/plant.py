"""The Dalla Man (UVA/Padova) type 1 diabetes model, as simglucose 0.2.11 implements it.

States (simglucose order, per kg of body weight): ``Qsto1, Qsto2, Qgut`` (mg), ``Gp, Gt`` (mg/kg),
``Ip`` (pmol/kg), ``X`` (pmol/l, insulin action relative to basal), ``I1, Id`` (pmol/l),
``Il`` (pmol/kg), ``Isc1, Isc2`` (pmol/kg), ``Gs`` (mg/kg). Inputs: carbohydrate ``CHO`` in g/min
and insulin in U/min, both held constant over each minute. Blood glucose is ``Gp / Vg`` and the
sensor sees ``Gs / Vg`` (mg/dl).

The equations (Dalla Man et al. 2007, simglucose's form), which :func:`make_rhs` evaluates::

    Qsto1' = -kmax Qsto1 + D
    Qsto2' =  kmax Qsto1 - kgut(Qsto, Dbar) Qsto2
    Qgut'  =  kgut Qsto2 - kabs Qgut
    Ra     =  f kabs Qgut / BW
    EGP    =  kp1 - kp2 Gp - k_IS kp3 Id
    Gp'    =  max(EGP, 0) + Ra - Fsnc - E(Gp) - k1 Gp + k2 Gt
    Gt'    = -(Vm0 + k_IS Vmx X) Gt / (Km0 + Gt) + k1 Gp - k2 Gt
    Ip'    = -(m2 + m4) Ip + m1 Il + ka1 Isc1 + ka2 Isc2
    X'     = -p2u X + p2u (Ip / Vi - Ib)
    I1'    = -ki (I1 - Ip / Vi);    Id' = -ki (Id - I1)
    Il'    = -(m1 + m30) Il + m2 Ip
    Isc1'  =  u - (ka1 + kd) Isc1;  Isc2' = kd Isc1 - ka2 Isc2
    Gs'    = -ksc Gs + ksc Gp

Diurnal insulin sensitivity (paper eq. 8) scales ``Vmx`` and ``kp3`` by ``k_IS``, held over the
minute like the inputs.

Integration: classical fourth-order Runge-Kutta with a fixed step of ``1 / substeps`` minute
(default 1, h = 1 min, one step per input interval so no step straddles an input change). The
model's fastest eigenvalue is about -0.9 /min (liver/plasma insulin exchange), so ``|lambda h| < 1`` is
inside RK4's stability region (``|lambda h| < 2.78``). Against simglucose's adaptive DOPRI5 (scipy
``ode`` defaults, rtol 1e-6) over 24 h with meals and boluses, the largest BG difference measured is
0.006 mg/dl at h = 1 min, 0.0017 at 0.5 min and 0.0005 at 0.25 min (adolescent/adult/child#001); the
test holds it to 0.05 mg/dl. The right-hand side is written in plain Python floats, because for 13
states NumPy's per-call overhead would dominate: a 7-day run is 10 080 RK4 steps.

The gastric-emptying nonlinearity keeps simglucose's convention: ``Dbar = Qsto(meal start) +
food eaten since`` in mg, reset when a new eating episode begins (simglucose issue #41).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from study.common.errors import InputError
from study.patient.patients import PatientParams

#: simglucose's meal-eating rate, g/min.
EAT_RATE_G_PER_MIN = 5.0

#: Index of the states that simglucose guards against going negative (derivative zeroed at x < 0).
GUARDED = (3, 4, 5, 9, 10, 11, 12)
#: Index of ``X``, a deviation from basal, which may be negative by construction.
X_INDEX = 6

Rhs = Callable[[Sequence[float], float, float, float, float], list[float]]


def make_rhs(p: PatientParams) -> Rhs:
    """Build the model's right-hand side ``f(x, cho_mg_per_min, insulin_pmol_kg_min, Dbar, k_is)``:
    the equations of the module docstring, in plain floats (one closure over the patient's
    constants)."""
    f = _scalar_rhs(p)

    def rhs(x: Sequence[float], d: float, u: float, dbar: float, k_is: float) -> list[float]:
        return list(f(x, d, u, dbar, k_is))

    return rhs


def make_rk4(p: PatientParams) -> Callable[[Sequence[float], float, float, float, float, float], list[float]]:
    """Build ``rk4(x, cho_mg_per_min, insulin_pmol_kg_min, Dbar, k_is, h)``: one classical RK4 step
    of ``h`` min of :func:`make_rhs`'s equations, the hot path of every simulation. Written out
    state by state, so that no stage builds a list: the same operations in the same order as
    ``x + h/6 (k1 + 2 (k2 + k3) + k4)`` with ``k2 = f(x + h/2 k1)`` and so on, hence the same
    floats to the last bit, with a tuple per stage instead of a list comprehension over ``zip``
    (which profiled as a large share of the step; ``make bench-speed`` measures the plant)."""
    f = _scalar_rhs(p)

    # fmt: off
    def rk4(x: Sequence[float], d: float, u: float, dbar: float, k_is: float, h: float) -> list[float]:
        h2 = h / 2.0
        h6 = h / 6.0
        x0, x1, x2, x3, x4, x5, x6, x7, x8, x9, x10, x11, x12 = x
        a0, a1, a2, a3, a4, a5, a6, a7, a8, a9, a10, a11, a12 = f(x, d, u, dbar, k_is)
        b0, b1, b2, b3, b4, b5, b6, b7, b8, b9, b10, b11, b12 = f((
            x0 + h2 * a0, x1 + h2 * a1, x2 + h2 * a2, x3 + h2 * a3, x4 + h2 * a4,
            x5 + h2 * a5, x6 + h2 * a6, x7 + h2 * a7, x8 + h2 * a8, x9 + h2 * a9,
            x10 + h2 * a10, x11 + h2 * a11, x12 + h2 * a12,
        ), d, u, dbar, k_is)
        c0, c1, c2, c3, c4, c5, c6, c7, c8, c9, c10, c11, c12 = f((
            x0 + h2 * b0, x1 + h2 * b1, x2 + h2 * b2, x3 + h2 * b3, x4 + h2 * b4,
            x5 + h2 * b5, x6 + h2 * b6, x7 + h2 * b7, x8 + h2 * b8, x9 + h2 * b9,
            x10 + h2 * b10, x11 + h2 * b11, x12 + h2 * b12,
        ), d, u, dbar, k_is)
        e0, e1, e2, e3, e4, e5, e6, e7, e8, e9, e10, e11, e12 = f((
            x0 + h * c0, x1 + h * c1, x2 + h * c2, x3 + h * c3, x4 + h * c4,
            x5 + h * c5, x6 + h * c6, x7 + h * c7, x8 + h * c8, x9 + h * c9,
            x10 + h * c10, x11 + h * c11, x12 + h * c12,
        ), d, u, dbar, k_is)
        return [
            x0 + h6 * (a0 + 2.0 * (b0 + c0) + e0), x1 + h6 * (a1 + 2.0 * (b1 + c1) + e1),
            x2 + h6 * (a2 + 2.0 * (b2 + c2) + e2), x3 + h6 * (a3 + 2.0 * (b3 + c3) + e3),
            x4 + h6 * (a4 + 2.0 * (b4 + c4) + e4), x5 + h6 * (a5 + 2.0 * (b5 + c5) + e5),
            x6 + h6 * (a6 + 2.0 * (b6 + c6) + e6), x7 + h6 * (a7 + 2.0 * (b7 + c7) + e7),
            x8 + h6 * (a8 + 2.0 * (b8 + c8) + e8), x9 + h6 * (a9 + 2.0 * (b9 + c9) + e9),
            x10 + h6 * (a10 + 2.0 * (b10 + c10) + e10), x11 + h6 * (a11 + 2.0 * (b11 + c11) + e11),
            x12 + h6 * (a12 + 2.0 * (b12 + c12) + e12),
        ]
    # fmt: on

    return rk4


def _scalar_rhs(
    p: PatientParams,
) -> Callable[[Sequence[float], float, float, float, float], tuple[float, ...]]:
    """The equations of the module docstring as ``f(x, d, u, Dbar, k_is)`` returning the 13
    derivatives as a tuple (one closure over the patient's constants, shared by :func:`make_rhs` and
    :func:`make_rk4`)."""
    kmax, kmin, kabs, b, dd = p.kmax, p.kmin, p.kabs, p.b, p.d
    f_bw = p.f * p.kabs / p.BW
    kp1, kp2, kp3 = p.kp1, p.kp2, p.kp3
    fsnc, ke1, ke2, k1, k2 = p.Fsnc, p.ke1, p.ke2, p.k1, p.k2
    vm0, vmx, km0 = p.Vm0, p.Vmx, p.Km0
    m1, m2, m4, m30 = p.m1, p.m2, p.m4, p.m30
    ka1, ka2, kd, vi, ib = p.ka1, p.ka2, p.kd, p.Vi, p.Ib
    p2u, ki, ksc = p.p2u, p.ki, p.ksc
    half_span = (kmax - kmin) / 2.0

    def f(x: Sequence[float], d: float, u: float, dbar: float, k_is: float) -> tuple[float, ...]:
        q1, q2, qg, gp, gt, ip, xx, i1, idd, il, isc1, isc2, gs = x
        if dbar > 0.0:
            qsto = q1 + q2
            aa = 5.0 / (2.0 * dbar * (1.0 - b))
            cc = 5.0 / (2.0 * dbar * dd)
            kgut = kmin + half_span * (
                math.tanh(aa * (qsto - b * dbar)) - math.tanh(cc * (qsto - dd * dbar)) + 2.0
            )
        else:
            kgut = kmax
        egp = kp1 - kp2 * gp - k_is * kp3 * idd
        et = ke1 * (gp - ke2) if gp > ke2 else 0.0
        dgp = (egp if egp > 0.0 else 0.0) + f_bw * qg - fsnc - et - k1 * gp + k2 * gt
        uid = (vm0 + k_is * vmx * xx) * gt / (km0 + gt)
        dgt = -uid + k1 * gp - k2 * gt
        dip = -(m2 + m4) * ip + m1 * il + ka1 * isc1 + ka2 * isc2
        it = ip / vi
        dil = -(m1 + m30) * il + m2 * ip
        disc1 = u - (ka1 + kd) * isc1
        disc2 = kd * isc1 - ka2 * isc2
        dgs = ksc * (gp - gs)
        return (
            -kmax * q1 + d,
            kmax * q1 - kgut * q2,
            kgut * q2 - kabs * qg,
            dgp if gp >= 0.0 else 0.0,
            dgt if gt >= 0.0 else 0.0,
            dip if ip >= 0.0 else 0.0,
            p2u * (it - ib - xx),
            -ki * (i1 - it),
            -ki * (idd - i1),
            dil if il >= 0.0 else 0.0,
            disc1 if isc1 >= 0.0 else 0.0,
            disc2 if isc2 >= 0.0 else 0.0,
            dgs if gs >= 0.0 else 0.0,
        )

    return f


def _plain(v: float) -> float:
    """``v`` as a Python float if it is a subclass of one (``numpy.float64``: the same double, so
    the same arithmetic to the last bit), else as it is. Why: arithmetic on a numpy scalar costs
    several times a float's, and one numpy input (in the closed loop, a rate held at the
    insulin-on-board cap, computed from the CGM reading, a numpy scalar) turns every state into one
    for the rest of the run: 31 against 12 us a step, the plant's week from 0.1 to 0.3 s."""
    return float(v) if isinstance(v, float) else v


@dataclass(frozen=True)
class PlantConfig:
    """Integration settings: ``substeps`` RK4 steps per one-minute input interval."""

    substeps: int = 1

    def __post_init__(self) -> None:
        if isinstance(self.substeps, bool) or not (
            isinstance(self.substeps, int) and 1 <= self.substeps <= 64
        ):
            raise InputError("plant.substeps", f"{self.substeps!r}: must be a whole number in [1, 64]")


class Plant:
    """One virtual patient, stepped one minute at a time.

    Parameters
    ----------
    params : PatientParams
        The patient.
    config : PlantConfig
        Integration settings.
    x0 : sequence of float, optional
        Initial state (default: the patient's basal state from the parameter table).
    """

    def __init__(
        self, params: PatientParams, config: PlantConfig = PlantConfig(), x0: Sequence[float] | None = None
    ) -> None:
        self.params = params
        self._rk4 = make_rk4(params)
        self._h = 1.0 / config.substeps
        self._substeps = config.substeps
        self.x: list[float] = [_plain(v) for v in (params.x0 if x0 is None else x0)]
        self._u_scale = _plain(6000.0 / params.BW)  # U/min -> pmol/(kg min)
        self._last_qsto = self.x[0] + self.x[1]
        self._food_taken_g = 0.0
        self._last_cho = 0.0

    @property
    def bg(self) -> float:
        """Blood (plasma) glucose ``Gp / Vg`` in mg/dl."""
        return self.x[3] / self.params.Vg

    @property
    def sensor_glucose(self) -> float:
        """Subcutaneous glucose ``Gs / Vg`` in mg/dl, what a CGM reads before noise."""
        return self.x[12] / self.params.Vg

    def step(self, cho_g_per_min: float, insulin_u_per_min: float, k_is: float = 1.0) -> None:
        """Advance one minute with carbohydrate (g/min), insulin (U/min) and k_IS held constant."""
        if (
            type(cho_g_per_min) is not float
            or type(insulin_u_per_min) is not float
            or type(k_is) is not float
        ):
            cho_g_per_min, k_is = _plain(cho_g_per_min), _plain(k_is)
            insulin_u_per_min = _plain(insulin_u_per_min)
        if cho_g_per_min > 0.0 and self._last_cho <= 0.0:
            self._last_qsto = self.x[0] + self.x[1]
            self._food_taken_g = 0.0
        if cho_g_per_min > 0.0 or self._last_cho > 0.0:
            self._food_taken_g += cho_g_per_min
        self._last_cho = cho_g_per_min
        dbar = self._last_qsto + self._food_taken_g * 1000.0
        d = cho_g_per_min * 1000.0
        u = insulin_u_per_min * self._u_scale
        rk4, h = self._rk4, self._h
        x = self.x
        for _ in range(self._substeps):
            x = rk4(x, d, u, dbar, k_is, h)
        # The derivative guard cannot stop a discrete step from overshooting zero; clip to what the
        # guard intends (never active in the reference runs).
        for i in GUARDED:
            if x[i] < 0.0:
                x[i] = 0.0
        self.x = x
