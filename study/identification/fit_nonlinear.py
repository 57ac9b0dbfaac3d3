"""Fit of the nonlinear Lunze variant (``study.control.lunze_nonlinear``) to a patient's data.

Parameters: the linear fit's log-multipliers ``s`` (``fit.build``; the steady-state insulin gain is
still closed to the plant's by ``B``, and it is the Jacobian's gain, so it is unchanged by the
nonlinear term) plus ``log gamma`` (``G_ref = Gb / gamma``) and ``log rho`` (``rho = G_ref / Km``,
the saturation of the uptake factor; used only if ``NonlinearFitConfig.saturating``, else
``rho = 0``) and the gastric emptying's ``log Q`` (g of carbohydrate), ``logit r``, ``logit b``,
``logit (d / b)`` (``study.control.lunze_nonlinear.GutEmptying``; those of the configured form
fitted, the others held at the start), i.e. ``theta = [s, log gamma, log rho, gut]``.

Fit: the simulated (stepped; the superposition of ``fit.simulate`` does not apply) BG every 5 min
against the plant's, normalised as in ``fit`` so that the sum of squares is ``(1 - fit)^2``, plus the
linear fit's ridge on ``s`` (towards the printed model) and ``ridge_gamma * (log gamma, log rho -
log RHO0)`` (towards the physical ``gamma = 1`` and the start ``rho``), ``ridge_gut`` times the
gut parameters' distance from their start, and the same stability
penalty on the linear part; a trial whose simulation overflows gets a large constant residual.
Start: the linear identified fit (``s``; optionally with its two gut time constants replaced),
``gamma = 1``, ``rho = RHO0``, the configured gut start, optionally a first stage on the gut route
alone;
``scipy.optimize.least_squares`` (trust-region reflective) with a forward-difference Jacobian
computed as one batched simulation of all perturbed models (deterministic, the same steps as
scipy's ``2-point`` scheme).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.optimize import least_squares

from study.common.errors import InputError
from study.control.lunze import GUT_IN, GUT_OUT, NX, ROW_KIS
from study.control.lunze_nonlinear import (
    CLOCK_WIDTH,
    GUT_FORMS,
    INSULIN_STATE,
    LINEAR_GUT,
    PRODUCTION_SHARE,
    GutEmptying,
    gut_term,
    production_floor,
    substep_matrices,
)
from study.identification.experiment import TICK_MIN
from study.identification.fit import (
    N_PARAMS,
    LunzeModel,
    TickInputs,
    build,
    stability_penalty,
    trial_models,
    vecmat,
)
from study.identification.lsq import BatchedResiduals

Array = npt.NDArray[np.float64]

#: Start of ``rho = G_ref / Km``: the plant's ``Km0 ~ 226 mg/dl`` against a tissue glucose of
#: ``~Gb ~ 120-160 mg/dl``.
RHO0 = 0.6


#: Index of ``log gamma``, ``log rho`` and the first of the four gut parameters in ``theta``.
I_GAMMA, I_RHO, I_GUT = N_PARAMS, N_PARAMS + 1, N_PARAMS + 2
#: Length of ``theta``: ``s``, ``log gamma``, ``log rho``, and ``log Q_g`` (the gut's reference
#: content, g), ``logit r``, ``logit b``, ``logit (d / b)``.
N_THETA = N_PARAMS + 6


def _logit(p: float) -> float:
    return float(np.log(p / (1.0 - p)))


def _sigmoid(z: Array) -> Array:
    out: Array = 1.0 / (1.0 + np.exp(-z))
    return out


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

    ``gut``: the gastric emptying (``study.control.lunze_nonlinear.GutEmptying``; ``"linear"``: no
    gut term); ``gut_q0_g``, ``gut_r0``, ``gut_b0``, ``gut_d0``: its start (reference content in g
    of carbohydrate, slowest relative rate, band edges), ``gut_edges``: fit ``b`` and ``d`` of
    ``"tanh"`` and ``"clock"`` too (else held at the start); ``ridge_gut``: pull of the gut
    parameters (log and logit scale) towards the start.

    ``gut_tau0_min``: the time constants (min) of ``x11`` and ``x12`` at the start (None: the
    linear fit's); ``gut_prefit_nfev``: budget of a first stage that fits the gut route alone.

    The gut default, ``"clock"`` (``Q`` = 1 g held; ``r``, ``b``, ``d`` fitted with the others,
    after a 60-evaluation gut-only stage from time constants of 40 and 30 min), was chosen on the
    validation experiment (adult#001, adult#003, child#005, child#007, child#001, child#004; nfev
    250 from the linear fit; median validation fit 83.4 %, each 92.5 / 91.1 / 74.7 / 82.7 / 84.1 /
    66.5 %) against the variant without a gut term (72.0 %: 75.3 / 68.4 / 72.8 / 71.2 / 77.1 /
    66.5), ``"tanh"`` with ``b, d`` held at 0.7, 0.2 (72.8 %: 78.2 / 72.1 / 71.1 / 73.5 / 77.6 /
    66.6; with ``b, d`` fitted adult#001 78.3, adult#003 72.4), ``"saturating"`` (72.4 %: 75.7 /
    69.8 / 73.2 / 71.5 / 77.2 / 66.5) and ``"clock"`` started from the linear fit's gut with its two
    rates exchanged and no gut stage (adult#001 74.8, adult#003 68.2 %: the fit drove the solid
    stomach's time constant to 2.5 min, where the solid fraction is no clock). The clock's start
    (``r`` 0.3, edges 0.37 and 0.018, time constants 40 and 30 min) rounds the profile fitted to the
    plant's own glucose appearance after isolated meals of 30-100 g (adult#001: ``r`` 0.21, edges
    0.37 and 0.017, 41 and 38 min; appearance fit 68-75 % against 42-44 % for the linear gut).
    ``Q`` = 1 g of carbohydrate: small against any meal, so the ratio is size-free for real meals,
    and only regularises the empty gut.

    ``production``: the production floor (``study.control.lunze_nonlinear.production_floor``; with
    ``saturate``) bounds the share ``production_share`` of the row-4 insulin rate below by the basal
    production, as the plant's ``max(EGP, 0)``; ``production_nfev``: budget of a last stage that
    switches it on from the fit without it (0: on from the start). Why a term: child#005, the one
    patient under 50 % on the fixed test (42.1 %), has a plant whose production is clamped at 0 for
    28 % of that test, mostly after the meal boluses, and the variant is 14.6 mg/dl too low then
    against 5.6 elsewhere; its glucose floor at ``-Gb`` is never reached (the variant's lowest BG is
    19.7 mg/dl), and the strength ``gamma`` of the multiplicative term is already fitted. The
    default (floor on, the whole rate, ``production_share`` 1, a 100-evaluation last stage) was
    chosen on the validation experiment (the same six patients, in the same order; median 87.5 %,
    each 93.1 / 92.0 / 81.7 / 87.7 / 87.3 / 70.1 %) against the same three stages without the floor
    (83.4 %: 93.1 / 92.0 / 74.6 / 82.7 / 84.1 / 66.6; the extra budget alone moves only the adults,
    where the floor never binds), the plants' median split 0.35 in the last stage (86.3 %: 93.1 /
    92.0 / 77.2 / 84.5 / 88.1 / 68.8) and the floor on from the start, without the last stage
    (share 1: 84.7 %, 92.5 / 91.1 / 62.7 / 88.6 / 80.8 / 69.7; share 0.35: 85.9 %, 92.5 / 91.1 /
    62.9 / 84.3 / 87.4 / 68.8: from the start child#005's fit ends in a worse optimum, training fit
    77.5 % with share 0.35 against 83.5 % for the fit without the floor with that floor merely
    switched on, hence the last stage).

    These figures were measured from the linear fit at its former 120-evaluation budget; the linear
    fit now converges (``study.identification.fit``), and the fits the stored variants reach from it
    are in the identification report. The stages keep these budgets, though a budget's end is where
    the machine's rounding put the path: run to convergence instead (relative tolerances 1e-6, each
    stage capped at 3000), adult#001's variant took 3478 evaluations against 375 (415 s of CPU
    against 40), fitted validation better (93.3 against 91.7 %) and predicted the same to 0.01
    mg/dl under numpy's AVX-512 paths off with OpenBLAS's Haswell kernels (the budgeted fit: 0.05
    from that linear start, 0.24 from the stored one).
    At ten times the cost for each of 30 patients, that is not the default yet.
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
    gut: str = "clock"
    gut_q0_g: float = 1.0
    gut_r0: float = 0.3
    gut_b0: float = 0.37
    gut_d0: float = 0.018
    gut_edges: bool = True
    ridge_gut: float = 0.002
    gut_tau0_min: tuple[float, float] | None = (40.0, 30.0)
    gut_prefit_nfev: int = 60
    production: bool = True
    production_share: float = PRODUCTION_SHARE
    production_nfev: int = 100

    def __post_init__(self) -> None:
        if self.state not in (0, ROW_KIS):
            raise InputError("state", f"{self.state}: must be 0 (x1) or 3 (x4)")
        if not (1 <= self.substeps <= 100):
            raise InputError("substeps", f"{self.substeps}: must be in [1, 100]")
        for name in ("nfev", "gut_prefit_nfev", "production_nfev"):
            if not (0 <= getattr(self, name) <= 10000):
                raise InputError(name, f"{getattr(self, name)}: must be in [0, 10000]")
        if self.gut_tau0_min is not None and not all(0.5 <= t <= 1000.0 for t in self.gut_tau0_min):
            raise InputError("gut_tau0_min", f"{self.gut_tau0_min}: time constants in [0.5, 1000] min")
        if self.gut not in GUT_FORMS:
            raise InputError("gut", f"{self.gut!r}: must be one of {', '.join(GUT_FORMS)}")
        if not (self.gut_q0_g > 0.0 and 0.0 < self.gut_r0 < 1.0 and 0.0 < self.gut_d0 < self.gut_b0 < 1.0):
            raise InputError("gut_q0_g", "gut start: q0 > 0, 0 < r0 < 1 and 0 < d0 < b0 < 1 required")
        if not 0.0 < self.production_share <= 1.0:
            raise InputError("production_share", f"{self.production_share}: must be in (0, 1]")

    @property
    def floor_on(self) -> bool:
        """Whether the fitted variant has the production floor: a term of the variant (``term``),
        one of the plant's bounds at zero (``saturate``), and asked for (``production``)."""
        return self.term and self.saturate and self.production

    def start(self) -> Array:
        """``theta[N_PARAMS:]`` at the start: ``gamma = 1``, ``rho = RHO0``, the gut's start."""
        b, d = self.gut_b0, self.gut_d0
        return np.array(
            [0.0, np.log(RHO0), np.log(self.gut_q0_g), _logit(self.gut_r0), _logit(b), _logit(d / b)]
        )

    def nonlinear_free(self) -> list[int]:
        """Indices of ``theta`` fitted besides ``s``."""
        if not self.term:
            return []
        out = [I_GAMMA] + ([I_RHO] if self.saturating else [])
        if self.gut == "saturating":
            out.append(I_GUT)
        elif self.gut == "tanh":
            out += [I_GUT, I_GUT + 1] + ([I_GUT + 2, I_GUT + 3] if self.gut_edges else [])
        elif self.gut == "clock":  # Q only regularises the ratio: held
            out += [I_GUT + 1] + ([I_GUT + 2, I_GUT + 3] if self.gut_edges else [])
        return out


@dataclass(frozen=True)
class NonlinearParams:
    """The nonlinear parameters of ``P`` models (arrays of shape (P,)): ``gamma``, ``rho``, the gut's
    reference content ``q_g`` (g of carbohydrate), ``r``, ``b``, ``d``."""

    gamma: Array
    rho: Array
    q_g: Array
    r: Array
    b: Array
    d: Array

    @staticmethod
    def of(thetas: Array, cfg: NonlinearFitConfig) -> NonlinearParams:
        """From ``theta`` rows (P, N_THETA); terms not fitted by ``cfg`` at their 'off' value."""
        p = len(thetas)
        on = cfg.term
        gut = thetas[:, I_GUT:]
        b = _sigmoid(gut[:, 2])
        return NonlinearParams(
            np.exp(thetas[:, I_GAMMA]) if on else np.zeros(p),
            np.exp(thetas[:, I_RHO]) if on and cfg.saturating else np.zeros(p),
            np.exp(gut[:, 0]) if on and cfg.gut != "linear" else np.full(p, np.inf),
            _sigmoid(gut[:, 1]) if on and cfg.gut in ("tanh", "clock") else np.ones(p),
            b,
            b * _sigmoid(gut[:, 3]),
        )

    def gut(self, i: int, meal_scale: float, form: str) -> GutEmptying:
        """Model ``i``'s gastric emptying (``q_ref`` in ``x12`` units: ``meal_scale`` times grams)."""
        if form == "linear" or not np.isfinite(self.q_g[i]):
            return LINEAR_GUT
        return GutEmptying(
            form, float(meal_scale * self.q_g[i]), float(self.r[i]), float(self.b[i]), float(self.d[i])
        )


@dataclass(frozen=True, kw_only=True)
class Batch:
    """Sub-step matrices of ``P`` models: ``a_h`` (P, 12, 12), ``b_h`` (P, 12), ``g_h`` (P, 12),
    the gut term's column ``g_gut`` (P, 12), the bolus impulse ``b * 1000`` (P, 12), ``meal_scale``
    (P,), ``a45`` (P,), ``inv_g`` (P,), ``rho`` (P,), the linear emptying rate ``k_empty`` (P,), the
    gut's ``1 / Q`` in ``x12`` units ``inv_q`` (P,), its ``r, b, d`` (P,) and the production floor
    ``lo`` (P,; ``study.control.lunze_nonlinear.production_floor``, ``-inf``: none)."""

    a_h: Array
    b_h: Array
    g_h: Array
    g_gut: Array
    bolus: Array
    meal_scale: Array
    a45: Array
    inv_g: Array
    rho: Array
    k_empty: Array
    inv_q: Array
    r: Array
    b: Array
    d: Array
    lo: Array


def batch(
    models: list[LunzeModel],
    prm: NonlinearParams,
    gb: float,
    substeps: int,
    *,
    form: str,
    floor: bool = False,
) -> Batch:
    """Stack the sub-step discretisations of ``models`` with their nonlinear parameters ``prm``;
    ``floor``: with the production floor (``NonlinearFitConfig.floor_on``)."""
    p = len(models)
    a_h, b_h, g_h, g_gut = np.empty((p, NX, NX)), np.empty((p, NX)), np.empty((p, NX)), np.empty((p, NX))
    for i, mdl in enumerate(models):
        a_h[i], b_h[i], g_h[i], g_gut[i] = substep_matrices(mdl.a, mdl.b, TICK_MIN / substeps, form)
    scale = np.array([mdl.meal_scale for mdl in models])
    return Batch(
        a_h=a_h,
        b_h=b_h,
        g_h=g_h,
        g_gut=g_gut,
        bolus=np.array([mdl.b * 1000.0 for mdl in models]),
        meal_scale=scale,
        a45=np.array([mdl.a[ROW_KIS, INSULIN_STATE] for mdl in models]),
        inv_g=np.asarray(prm.gamma, dtype=float) / gb,
        rho=np.asarray(prm.rho, dtype=float),
        k_empty=np.array([-mdl.a[GUT_IN, GUT_IN] for mdl in models]),
        inv_q=1.0 / (scale * prm.q_g),
        r=prm.r,
        b=prm.b,
        d=prm.d,
        lo=np.array([production_floor(mdl.a, gb) if floor else -np.inf for mdl in models]),
    )


def simulate_batch(bt: Batch, inp: TickInputs, cfg: NonlinearFitConfig) -> Array:
    """Simulated BG (mg/dl), shape (P, n_ticks), of the ``P`` models stepped together
    (``study.control.lunze_nonlinear.step`` with per-model matrices).

    The fit's cost is this loop (one Python iteration per sub-step; numpy's per-call overhead, not
    arithmetic, at P ~ 40 models), so each sub-step is one stacked product of the augmented state
    ``[x, u, term, gut term]`` with ``[A_h; B_h; Gamma_h; g_gut]`` (P, 15, 12) and the terms of
    ``uptake_term`` and ``gut_term`` (``"clock"``) written out with their constants hoisted out of the
    loop: the same arithmetic in the same order except the product's summation, so the result equals
    the separate products to rounding (the tests compare it with ``step`` to 1e-9).
    """
    n = len(inp.u)
    p = len(bt.a45)
    columns = [bt.b_h[:, None, :], bt.g_h[:, None, :], bt.g_gut[:, None, :]]
    m = np.concatenate([np.transpose(bt.a_h, (0, 2, 1)), *columns], axis=1)
    v = np.zeros((p, NX + 3))
    y = np.empty((n, p))
    floor = -inp.gb if cfg.saturate else None
    state = cfg.state
    gut_on = cfg.term and cfg.gut != "linear"
    clock = gut_on and cfg.gut == "clock"
    inv_g, a45, lo, rho = bt.inv_g, bt.a45, bt.lo, bt.rho
    share = cfg.production_share
    rho_on = bool(np.any(rho != 0.0))  # rho = 0: the factor's denominator is exactly 1
    lo_on = bool(np.any(np.isfinite(lo)))  # lo = -inf: the floor's correction is exactly 0
    lhi, llo = np.log(bt.b), np.log(bt.d)
    span = 0.5 * (1.0 - bt.r)
    w = CLOCK_WIDTH
    for k in range(n):
        y[k] = v[:, 0]
        if inp.meal_g[k]:
            v[:, GUT_IN] += bt.meal_scale * inp.meal_g[k]
        if inp.bolus_u[k]:
            v[:, :NX] += bt.bolus * inp.bolus_u[k]
        v[:, NX] = inp.u[k]
        for _ in range(cfg.substeps):
            xi = np.maximum(v[:, state] * inv_g, -1.0)
            lin = a45 * v[:, INSULIN_STATE]
            g = xi / (1.0 + rho * (1.0 + xi)) if rho_on else xi
            nl = lin * g
            if lo_on:
                sl = share * lin
                nl += (np.maximum(sl, lo) - sl) * (1.0 + g)
            v[:, NX + 1] = nl
            if clock:
                q = np.maximum(v[:, GUT_IN], 0.0) * bt.inv_q
                x11 = np.maximum(v[:, GUT_OUT], 0.0)
                z = np.log(np.maximum(q / (q + x11 * bt.inv_q + 1.0), 1e-300))
                h = bt.r + span * (np.tanh((z - lhi) / w) - np.tanh((z - llo) / w) + 2.0)
                v[:, NX + 2] = x11 * (h - 1.0)
            elif gut_on:
                v[:, NX + 2] = gut_term(v[:, :NX], bt.k_empty, bt.inv_q, cfg.gut, r=bt.r, b=bt.b, d=bt.d)
            v[:, :NX] = vecmat(v, m)
            if floor is not None:
                for i in {0, state}:
                    np.maximum(v[:, i], floor, out=v[:, i])
    return y.T + inp.gb


def simulate_nonlinear(
    model: LunzeModel,
    gamma: float,
    inp: TickInputs,
    cfg: NonlinearFitConfig = NonlinearFitConfig(),
    *,
    rho: float = 0.0,
    gut: GutEmptying = LINEAR_GUT,
) -> Array:
    """Simulated BG (mg/dl) at each tick of one nonlinear model (``gamma = 0`` and a linear ``gut``:
    the linear model); ``gut.form`` must be ``cfg.gut`` unless ``gut`` is linear."""
    q_g = gut.q_ref / model.meal_scale
    one = np.ones(1)
    prm = NonlinearParams(gamma * one, rho * one, q_g * one, gut.r * one, gut.b * one, gut.d * one)
    form = gut.form if gut.form != "linear" else cfg.gut
    bt = batch([model], prm, inp.gb, cfg.substeps, form=form, floor=cfg.floor_on)
    with np.errstate(over="ignore", invalid="ignore"):
        out: Array = simulate_batch(bt, inp, dataclasses.replace(cfg, gut=form))[0]
    return out


def _residual_rows(
    thetas: Array, data: list[TickInputs], vg: float, bw: float, dc: float, cfg: NonlinearFitConfig
) -> Array:
    """Residual vectors, one row per parameter vector of ``thetas`` (P, N_THETA)."""
    models, eig = trial_models(thetas[:, :N_PARAMS], vg, bw, dc)
    prm = NonlinearParams.of(thetas, cfg)
    parts = []
    for inp in data:
        with np.errstate(over="ignore", invalid="ignore"):
            bt = batch(models, prm, inp.gb, cfg.substeps, form=cfg.gut, floor=cfg.floor_on)
            y = simulate_batch(bt, inp, cfg)
        parts.append((y - inp.bg) / np.linalg.norm(inp.bg - inp.bg.mean()))
    sim = np.concatenate(parts, axis=1)
    # unstable or overflowing trial: a large constant residual
    sim[(eig >= 0.0) | ~np.all(np.isfinite(sim), axis=1)] = 1.0
    dev = thetas[:, N_PARAMS:] - cfg.start()
    return np.column_stack(
        [
            sim,
            cfg.ridge * thetas[:, :N_PARAMS],
            cfg.ridge_gamma * dev[:, :2],
            cfg.ridge_gut * dev[:, 2:],
            stability_penalty(eig, cfg.stability_weight),
        ]
    )


@dataclass(frozen=True, kw_only=True)
class NonlinearFit:
    """Fitted ``theta`` (``N_THETA``), the linear part, ``gamma``, ``rho`` (0 unless saturating), the
    gastric emptying, cost and evaluations."""

    theta: Array
    model: LunzeModel
    gamma: float
    rho: float
    gut: GutEmptying
    cost: float
    nfev: int


def with_gut_rates(s: Array, tau11_min: float, tau12_min: float) -> Array:
    """``s`` with the decay time constants of ``x11`` and ``x12`` set to ``tau11_min`` and
    ``tau12_min`` (min; ``s[0]``, ``s[1]`` of ``fit.build``, relative to the printed rates)."""
    a0 = build(np.zeros(N_PARAMS), 1.0, 1.0, None).a
    out = np.array(s, dtype=float)
    out[0] = np.log(1.0 / tau11_min / -a0[GUT_OUT, GUT_OUT])
    out[1] = np.log(1.0 / tau12_min / -a0[GUT_IN, GUT_IN])
    return out


def _refine(
    base: Array,
    free: Array,
    data: list[TickInputs],
    args: tuple[float, float, float],
    cfg: NonlinearFitConfig,
    nfev: int,
) -> tuple[Array, int]:
    """``base`` (N_THETA) with the entries ``free`` fitted (``least_squares``, at most ``nfev``
    evaluations; a batched forward-difference Jacobian), and the evaluations used."""
    vg, bw, dc = args

    def full(z: Array) -> Array:
        t: Array = base.copy()
        t[free] = z
        return t

    res = BatchedResiduals(
        lambda pts: _residual_rows(np.array([full(p) for p in pts]), data, vg, bw, dc, cfg)
    )
    if not nfev or not len(free):
        return base, 0
    r = least_squares(res.fun, base[free], jac=res.jac, max_nfev=nfev)
    return full(r.x), int(r.nfev)


def fit_nonlinear(
    s0: Array, data: list[TickInputs], vg: float, bw: float, *, dc_target: float, cfg: NonlinearFitConfig
) -> NonlinearFit:
    """Refine the linear fit ``s0`` (log-multipliers) to the nonlinear variant on ``data``: first,
    if ``cfg.gut_prefit_nfev``, the gut route alone (its two rates, the meal gain and the gut
    term's parameters, the rest held at the linear fit), then everything ``cfg`` frees."""
    s_start = np.asarray(s0, dtype=float)
    if cfg.term and cfg.gut_tau0_min is not None:
        s_start = with_gut_rates(s_start, *cfg.gut_tau0_min)
    theta = np.r_[s_start, cfg.start()]
    nl_idx = np.array(cfg.nonlinear_free(), dtype=int)
    args = (vg, bw, dc_target)
    gut_idx = np.array([i for i in cfg.nonlinear_free() if i >= I_GUT], dtype=int)
    staged = cfg.floor_on and cfg.production_nfev > 0
    first = dataclasses.replace(cfg, production=False) if staged else cfg
    theta, n_pre = _refine(theta, np.r_[0, 1, 2, gut_idx], data, args, first, cfg.gut_prefit_nfev)
    free = np.r_[np.arange(N_PARAMS), nl_idx] if cfg.free_linear else nl_idx
    theta, nfev = _refine(theta, free, data, args, first, cfg.nfev)
    if staged:  # the production floor from the fit without it (see NonlinearFitConfig)
        theta, n_floor = _refine(theta, free, data, args, cfg, cfg.production_nfev)
        nfev += n_floor
    cost = float(0.5 * np.sum(_residual_rows(theta[None, :], data, vg, bw, dc_target, cfg)[0] ** 2))
    prm = NonlinearParams.of(theta[None, :], cfg)
    model = build(theta[:N_PARAMS], vg, bw, dc_target)
    gut = prm.gut(0, model.meal_scale, cfg.gut) if cfg.term else LINEAR_GUT
    return NonlinearFit(
        theta=theta,
        model=model,
        gamma=float(prm.gamma[0]),
        rho=float(prm.rho[0]),
        gut=gut,
        cost=cost,
        nfev=nfev + n_pre,
    )
