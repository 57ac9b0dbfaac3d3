"""Fit of the nonlinear Lunze variant (``study.control.lunze_nonlinear``) to a patient's data.

Parameters: the linear fit's log-multipliers ``s`` (``fit.build``; the steady-state insulin gain is
still closed to the plant's by ``B``, and it is the Jacobian's gain, so it is unchanged by the
nonlinear term) plus ``log gamma`` (``G_ref = Gb / gamma``) and ``log rho`` (``rho = G_ref / Km``,
the saturation of the uptake factor; used only if ``NonlinearFitConfig.saturating``, else
``rho = 0``), i.e. ``theta = [s, log gamma, log rho]``.

Fit: the simulated (stepped; the superposition of ``fit.simulate`` does not apply) BG every 5 min
against the plant's, normalised as in ``fit`` so that the sum of squares is ``(1 - fit)^2``, plus the
linear fit's ridge on ``s`` (towards the printed model) and ``ridge_gamma * (log gamma, log rho -
log RHO0)`` (towards the physical ``gamma = 1`` and the start ``rho``), and the same stability
penalty on the linear part; a trial whose simulation overflows gets a large constant residual.
Start: the linear identified fit (``s``), ``gamma = 1``, ``rho = RHO0``;
``scipy.optimize.least_squares`` (trust-region reflective) with a forward-difference Jacobian
computed as one batched simulation of all perturbed models (deterministic, the same steps as
scipy's ``2-point`` scheme).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.linalg import expm
from scipy.optimize import least_squares

from study.common.errors import InputError
from study.control.lunze import GUT_IN, NX, ROW_KIS
from study.control.lunze_nonlinear import INSULIN_STATE, saturate_glucose, uptake_term
from study.identification.experiment import TICK_MIN
from study.identification.fit import MARGIN, N_PARAMS, LunzeModel, TickInputs, build

Array = npt.NDArray[np.float64]

#: Start of ``rho = G_ref / Km``: the plant's ``Km0 ~ 226 mg/dl`` against a tissue glucose of
#: ``~Gb ~ 120-160 mg/dl``.
RHO0 = 0.6


@dataclass(frozen=True)
class NonlinearFitConfig:
    """Settings of the nonlinear refinement.

    Defaults chosen on the validation experiment (adult#001, adult#003, child#001, child#004,
    child#005, child#007; nfev 250): the uptake scaled by blood glucose ``x1`` with ``rho = 0``
    (median validation fit 72.0 %) against ``x4`` (69.0 %) and ``x1`` with a fitted ``rho``
    (71.8 %, one parameter more for no gain); the linear part refined alone with the same budget
    reaches a median of 21.4 %, so the gain is the nonlinearity's.

    ``term``: False fits the linear part alone with the same stepping and budget (the control
    experiment: how much of a gain is the refinement, not the nonlinearity);
    ``state``: glucose state scaling the uptake (3: ``x4``, 0: ``x1``); ``saturating``: fit
    ``rho`` (Michaelis-Menten factor) instead of ``rho = 0``; ``substeps`` per 5-min
    tick; ``saturate``: floor of the glucose states at ``-Gb``; ``ridge`` on ``s`` (as the linear
    fit), ``ridge_gamma`` on ``log gamma``; ``nfev``: evaluation budget (one batched Jacobian counts
    as one); ``free_linear``: refine ``s`` too (else only ``gamma``).
    """

    term: bool = True
    state: int = 0
    saturating: bool = False
    substeps: int = 1
    saturate: bool = True
    ridge: float = 0.002
    ridge_gamma: float = 0.002
    nfev: int = 250
    free_linear: bool = True
    stability_weight: float = 1e4

    def __post_init__(self) -> None:
        if self.state not in (0, ROW_KIS):
            raise InputError("state", f"{self.state}: must be 0 (x1) or 3 (x4)")
        if not (1 <= self.substeps <= 100):
            raise InputError("substeps", f"{self.substeps}: must be in [1, 100]")
        if not (0 <= self.nfev <= 10000):
            raise InputError("nfev", f"{self.nfev}: must be in [0, 10000]")


@dataclass(frozen=True)
class Batch:
    """Sub-step matrices of ``P`` models: ``a_h`` (P, 12, 12), ``b_h`` (P, 12), ``g_h`` (P, 12),
    the bolus impulse ``b * 1000`` (P, 12), ``meal_scale`` (P,), ``a45`` (P,), ``inv_g`` (P,),
    ``rho`` (P,)."""

    a_h: Array
    b_h: Array
    g_h: Array
    bolus: Array
    meal_scale: Array
    a45: Array
    inv_g: Array
    rho: Array


def batch(models: list[LunzeModel], gammas: Array, rhos: Array, gb: float, substeps: int) -> Batch:
    """Stack the sub-step discretisations of ``models`` with their ``gammas`` and ``rhos``."""
    p = len(models)
    a_h, b_h, g_h = np.empty((p, NX, NX)), np.empty((p, NX)), np.empty((p, NX))
    for i, mdl in enumerate(models):
        m = np.zeros((NX + 2, NX + 2))
        m[:NX, :NX] = mdl.a
        m[:NX, NX] = mdl.b
        m[ROW_KIS, NX + 1] = 1.0
        e = expm(m * (TICK_MIN / substeps))
        a_h[i], b_h[i], g_h[i] = e[:NX, :NX], e[:NX, NX], e[:NX, NX + 1]
    return Batch(
        a_h,
        b_h,
        g_h,
        np.array([mdl.b * 1000.0 for mdl in models]),
        np.array([mdl.meal_scale for mdl in models]),
        np.array([mdl.a[ROW_KIS, INSULIN_STATE] for mdl in models]),
        np.asarray(gammas, dtype=float) / gb,
        np.asarray(rhos, dtype=float),
    )


def simulate_batch(bt: Batch, inp: TickInputs, cfg: NonlinearFitConfig) -> Array:
    """Simulated BG (mg/dl), shape (P, n_ticks), of the ``P`` models stepped together
    (``study.control.lunze_nonlinear.step`` with per-model matrices)."""
    n = len(inp.u)
    p = len(bt.a45)
    x = np.zeros((p, NX))
    y = np.empty((p, n))
    floor = -inp.gb if cfg.saturate else None
    a_t = np.ascontiguousarray(np.transpose(bt.a_h, (0, 2, 1)))
    for k in range(n):
        y[:, k] = x[:, 0]
        if inp.meal_g[k]:
            x[:, GUT_IN] += bt.meal_scale * inp.meal_g[k]
        if inp.bolus_u[k]:
            x += bt.bolus * inp.bolus_u[k]
        for _ in range(cfg.substeps):
            nl = uptake_term(x, bt.a45, bt.inv_g, bt.rho, cfg.state)
            x = np.matmul(x[:, None, :], a_t)[:, 0, :] + inp.u[k] * bt.b_h + nl[:, None] * bt.g_h
            x = saturate_glucose(x, floor, cfg.state)
    return y + inp.gb


def simulate_nonlinear(
    model: LunzeModel,
    gamma: float,
    inp: TickInputs,
    cfg: NonlinearFitConfig = NonlinearFitConfig(),
    rho: float = 0.0,
) -> Array:
    """Simulated BG (mg/dl) at each tick of one nonlinear model (``gamma = 0``: the linear model)."""
    bt = batch([model], np.array([gamma]), np.array([rho]), inp.gb, cfg.substeps)
    with np.errstate(over="ignore", invalid="ignore"):
        out: Array = simulate_batch(bt, inp, cfg)[0]
    return out


def _theta_models(
    thetas: Array, vg: float, bw: float, dc: float, cfg: NonlinearFitConfig
) -> tuple[list[LunzeModel], Array, Array]:
    rhos = np.exp(thetas[:, N_PARAMS + 1]) if cfg.saturating else np.zeros(len(thetas))
    gammas = np.exp(thetas[:, N_PARAMS]) if cfg.term else np.zeros(len(thetas))
    return [build(t[:N_PARAMS], vg, bw, dc) for t in thetas], gammas, rhos


def _residual_rows(
    thetas: Array, data: list[TickInputs], vg: float, bw: float, dc: float, cfg: NonlinearFitConfig
) -> Array:
    """Residual vectors, one row per parameter vector of ``thetas`` (P, N_PARAMS + 1)."""
    models, gammas, rhos = _theta_models(thetas, vg, bw, dc, cfg)
    eig = np.array([m.max_real_eig for m in models])
    parts = []
    for inp in data:
        with np.errstate(over="ignore", invalid="ignore"):
            y = simulate_batch(batch(models, gammas, rhos, inp.gb, cfg.substeps), inp, cfg)
        parts.append((y - inp.bg) / np.linalg.norm(inp.bg - inp.bg.mean()))
    sim = np.concatenate(parts, axis=1)
    # unstable or overflowing trial: a large constant residual
    sim[(eig >= 0.0) | ~np.all(np.isfinite(sim), axis=1)] = 1.0
    penalty = np.maximum(eig + MARGIN, 0.0) * cfg.stability_weight
    return np.column_stack(
        [
            sim,
            cfg.ridge * thetas[:, :N_PARAMS],
            cfg.ridge_gamma * (thetas[:, N_PARAMS:] - [0.0, np.log(RHO0)]),
            penalty,
        ]
    )


@dataclass(frozen=True)
class NonlinearFit:
    """Fitted ``theta = [s, log gamma, log rho]``, the linear part, ``gamma``, ``rho`` (0 unless
    saturating), cost and evaluations."""

    theta: Array
    model: LunzeModel
    gamma: float
    rho: float
    cost: float
    nfev: int


def fit_nonlinear(
    s0: Array, data: list[TickInputs], vg: float, bw: float, dc_target: float, cfg: NonlinearFitConfig
) -> NonlinearFit:
    """Refine the linear fit ``s0`` (log-multipliers) to the nonlinear variant on ``data``."""
    nonlin = ([N_PARAMS, N_PARAMS + 1] if cfg.saturating else [N_PARAMS]) if cfg.term else []
    nl_idx = np.array(nonlin, dtype=int)
    free = np.r_[np.arange(N_PARAMS), nl_idx] if cfg.free_linear else nl_idx
    base = np.r_[np.asarray(s0, dtype=float), 0.0, np.log(RHO0)]

    def full(z: Array) -> Array:
        t: Array = base.copy()
        t[free] = z
        return t

    def fun(z: Array) -> Array:
        out: Array = _residual_rows(full(z)[None, :], data, vg, bw, dc_target, cfg)[0]
        return out

    def jac(z: Array) -> Array:
        eps = np.sqrt(np.finfo(float).eps)
        h = eps * np.maximum(1.0, np.abs(z))
        pts = np.repeat(z[None, :], len(z) + 1, axis=0)
        pts[1:][np.arange(len(z)), np.arange(len(z))] += h
        h = pts[1:][np.arange(len(z)), np.arange(len(z))] - z  # the steps actually taken
        rows = _residual_rows(np.array([full(p) for p in pts]), data, vg, bw, dc_target, cfg)
        out: Array = ((rows[1:] - rows[0]) / h[:, None]).T
        return out

    z0 = base[free]
    if cfg.nfev:
        r = least_squares(fun, z0, jac=jac, max_nfev=cfg.nfev)
        z, nfev = r.x, int(r.nfev)
    else:
        z, nfev = z0, 0
    theta = full(z)
    cost = float(0.5 * np.sum(fun(z) ** 2))
    rho = float(np.exp(theta[N_PARAMS + 1])) if cfg.saturating and cfg.term else 0.0
    gamma = float(np.exp(theta[N_PARAMS])) if cfg.term else 0.0
    model = build(theta[:N_PARAMS], vg, bw, dc_target)
    return NonlinearFit(theta, model, gamma, rho, cost, nfev)
