"""Grey-box fit of the Lunze structure (paper eq. 9) to a patient's input-output data.

Model, as the controller uses it (``study.control.lunze``): deviations from the basal state,
``x1 = BG - Gb`` (mg/dl), insulin ``u`` above basal (mU/min) held over each 5-min tick, a meal of
``G`` g an impulse ``meal_scale * G`` into ``x12``, a bolus of ``U`` units an impulse
``B * 1000 U``; zero-order-hold discretisation (``expm``) at 5 min.

Parametrisation (every parameter is a log-multiplier ``s`` of the printed value, so the start
``s = 0`` is the printed model and the ridge term pulls towards it):

* the printed sparsity pattern and signs: each non-zero entry of rows 1-8 (glucose and insulin
  action) is ``A_ij = A0_ij exp(s_ij)``, so signs cannot flip and the diagonal stays negative;
  ``k_IS`` remains the multiplier of entry (4, 5) and ``u_kIS`` enters row 4;
* the subcutaneous route: decay of ``x9`` and ``x10``, the ``x9 -> x10`` transfer and the two
  input entries ``B_9, B_10``;
* the gut route: the decays of ``x12`` and ``x11`` (the ``x12 -> x11`` transfer tied to the
  ``x12`` decay, mass conserving as printed) and the meal-input gain, parametrised as the total
  glucose appearance per gram relative to ``0.9 * 1000 / (Vg BW)`` mg/dl, so that shape and size
  are separate parameters;
* the steady-state insulin gain ``C (-A)^-1 B`` is closed exactly to the plant's measured gain
  (``study.patient.gain.insulin_gain``) by scaling ``B``: transient-rich data do not pin the slow
  modes, and the controller's steady-state input (eq. 7) rests on this number.

Stability: the feed-forward chains are stable by their negative diagonals; the coupled glucose
block is held Hurwitz by a penalty on the largest real part of ``eig(A)`` above ``-MARGIN``, and the
fitted model is checked.

Fit (``scipy.optimize.least_squares``, trust-region reflective, forward-difference Jacobian;
deterministic), two candidates from two starts, chosen between by the caller on validation data:

* ``printed``: the simulated (not one-step-ahead) BG every 5 min against the plant's, normalised
  so that the sum of squares is ``(1 - fit)^2`` (NRMSE fit), from the printed model;
* ``fir``: first the best linear approximation of the plant on the training data, finite impulse
  responses (``lags`` ticks) from meals, boluses and insulin by linear least squares (free of the
  structure: it shows what any linear model with that memory reaches); then the Lunze structure
  fitted to those three responses (the insulin one as a step response) from the printed model, a
  short smooth problem that moves the slow time constants far from the printed ones; then the
  same time-domain refinement.

Both parametric stages add a ridge on ``s``: ``ridge_bla * s`` the response stage, ``ridge * s`` the
time-domain stage (:class:`FitConfig`).

Smoothness: the residuals are computed by products of powers of ``A_d`` (:func:`simulate_many`,
:func:`impulse_responses`), smooth in the parameters to rounding. The modal form
``V diag(lambda^k) V^-1`` used before was faster for one model, but its rounding grows with the
condition number of ``V`` (up to 1e8 for fitted models): it differed from stepping by 3e-7 mg/dl on
child#003's training days, a noise of about 1e-9 relative, the size of the finite-difference steps
(``sqrt(eps)`` relative). The Jacobians were then noise in the flat directions, the fits stalled
where that noise stopped them, and the noise, hence the stopping point, was the machine's:
child#003 re-identified with numpy's AVX-512 paths off and OpenBLAS's Haswell kernels ended at a
training cost of 0.04169 against the stored model's 0.04104 (predictions 1.4-1.6 mg/dl RMSE
apart). The response and time-domain stages' Jacobians are one batched evaluation of the point
and its forward neighbours (``study.identification.lsq``).

Termination: the time-domain refinement runs until ``least_squares`` converges (its relative
tolerances ``tol`` on the cost, the step and the gradient); the evaluation budget ``nfev_time`` is
a cap, not the rule (no stored fit reaches it; the slowest, adult#008's ``fir`` start, took 5522
evaluations). A fit stopped by a
budget ends wherever its path is at that count, and the path depends on the machine's floating
point (numpy's vector code paths, the BLAS kernel): the same data gave models whose predicted
glucose differed by 0.4 mg/dl RMSE across two CPU variants. Converged fits end at the same minimum
to within that minimum's flatness, which is what a model is compared by
(``study.identification.compare``). The response fit (stage 2) gives the ``fir`` start, so it
converges too: with its former 100-evaluation budget the start, and then the time-domain fit's
minimum, depended on the machine (adolescent#001's converged ``fir`` fit ended at a training cost
of 0.0274 on one CPU variant and 0.0177 on another)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.linalg import expm
from scipy.optimize import least_squares

from study.common.errors import InputError
from study.control.lunze import GUT_IN, GUT_OUT, NX, continuous_model
from study.identification.experiment import TICK_MIN, Experiment
from study.identification.lsq import BatchedResiduals

Array = npt.NDArray[np.float64]

#: Largest real part (1/min) the fitted continuous A may have: slowest time constant 5000 min.
MARGIN = 2e-4

_A0, _B0, _, _ = continuous_model(1.0)
#: Free entries of rows 1-8 (glucose and insulin action), in row-major order.
BLOCK = tuple((i, j) for i in range(8) for j in range(NX) if _A0[i, j] != 0.0)
#: Free entries of the subcutaneous route.
SC_ENTRIES = ((8, 8), (9, 8), (9, 9))
N_GUT = 3  # x11 decay, x12 decay (and transfer), meal gain
N_SC = len(SC_ENTRIES) + 2  # plus B_9, B_10
#: The steady-state gain may sit within +-DC_BAND of the plant's measured gain (a tanh of the last
#: parameter), inside the required 10 %.
DC_BAND = 0.09
N_PARAMS = N_GUT + N_SC + len(BLOCK) + 1


@dataclass(frozen=True)
class LunzeModel:
    """A continuous Lunze model: ``a`` (12x12, 1/min), ``b`` (12, per mU/min per min) and
    ``meal_scale`` (mg/dl into ``x12`` per g)."""

    a: Array
    b: Array
    meal_scale: float

    @property
    def dc_gain(self) -> float:
        """Steady-state glucose change per mU/min: ``-C A^-1 B`` (mg/dl per mU/min)."""
        return float(-np.linalg.solve(self.a, self.b)[0])

    @property
    def max_real_eig(self) -> float:
        """Largest real part of the eigenvalues of ``a`` (1/min); negative means stable."""
        return float(np.max(np.linalg.eigvals(self.a).real))


def meal_scale_for(a: Array, appearance_mg_dl_per_g: float) -> float:
    """``meal_scale`` giving a total appearance in ``x1`` of ``appearance`` mg/dl per g."""
    gut_gain = a[0, GUT_OUT] * (a[GUT_OUT, GUT_IN] / -a[GUT_OUT, GUT_OUT]) / -a[GUT_IN, GUT_IN]
    return float(appearance_mg_dl_per_g / gut_gain)


def printed_model(vg_dl_per_kg: float, bw_kg: float) -> LunzeModel:
    """Eq. 9 as printed, with the meal scaling of ``study.control.lunze.discretise``."""
    return LunzeModel(_A0.copy(), _B0.copy(), meal_scale_for(_A0, 900.0 / (vg_dl_per_kg * bw_kg)))


def build(s: Array, vg_dl_per_kg: float, bw_kg: float, dc_target: float | None) -> LunzeModel:
    """The model of parameter vector ``s`` (see module docstring)."""
    a = _A0.copy()
    b = _B0.copy()
    a[GUT_OUT, GUT_OUT] *= np.exp(s[0])
    a[GUT_IN, GUT_IN] *= np.exp(s[1])
    a[GUT_OUT, GUT_IN] *= np.exp(s[1])
    k = N_GUT
    for i, j in SC_ENTRIES:
        a[i, j] *= np.exp(s[k])
        k += 1
    b[8] *= np.exp(s[k])
    b[9] *= np.exp(s[k + 1])
    k += 2
    for i, j in BLOCK:
        a[i, j] *= np.exp(s[k])
        k += 1
    if dc_target is not None:
        dc = float(-np.linalg.solve(a, b)[0])
        if dc < 0.0:
            b = b * (dc_target * (1.0 + DC_BAND * np.tanh(s[k])) / dc)
    scale = meal_scale_for(a, np.exp(s[2]) * 900.0 / (vg_dl_per_kg * bw_kg))
    return LunzeModel(a, b, scale)


@dataclass(frozen=True)
class TickInputs:
    """An experiment on the model's 5-min grid: mean insulin above basal (mU/min) per tick, meal
    grams and bolus units per tick, and the plant's BG at each tick (mg/dl)."""

    u: Array
    meal_g: Array
    bolus_u: Array
    bg: Array
    gb: float


def tick_inputs(exp: Experiment) -> TickInputs:
    """Aggregate a per-minute experiment to the 5-min ticks (events at ``minute // 5``)."""
    n = exp.minutes // TICK_MIN
    u = (exp.basal[: n * TICK_MIN].reshape(n, TICK_MIN).mean(axis=1) - exp.basal_ref) * 1000.0
    meal_g = np.zeros(n)
    bolus_u = np.zeros(n)
    for m, g in exp.meals:
        if m // TICK_MIN < n:
            meal_g[m // TICK_MIN] += g
    for m, units in exp.boluses:
        if m // TICK_MIN < n:
            bolus_u[m // TICK_MIN] += units
    return TickInputs(u, meal_g, bolus_u, exp.bg[: n * TICK_MIN : TICK_MIN].copy(), exp.gb)


def discrete(model: LunzeModel, ts_min: float = TICK_MIN) -> tuple[Array, Array]:
    """ZOH discretisation ``(A_d, B_d)`` via the augmented matrix exponential."""
    m = np.zeros((NX + 1, NX + 1))
    m[:NX, :NX] = model.a
    m[:NX, NX] = model.b
    e = expm(m * ts_min)
    return e[:NX, :NX], e[:NX, NX]


#: ``x @ A`` for a stack of row vectors and matrices: ``numpy.vecmat`` (numpy >= 2.2) is about 40 %
#: faster than ``matmul`` on the (P, n) x (P, n, 12) products of the stepped simulations (n = 12 here,
#: 15 in the nonlinear variant's), their
#: largest cost; ``matmul`` on a row vector is the same product on older numpy.
_vecmat = getattr(np, "vecmat", None)


def vecmat(v: Array, m: Array) -> Array:
    """``v[p] @ m[p]`` for each ``p``: ``v`` (P, n), ``m`` (P, n, k) -> (P, k)."""
    out: Array = _vecmat(v, m) if _vecmat is not None else np.matmul(v[:, None, :], m)[:, 0, :]
    return out


def discrete_many(models: list[LunzeModel], ts_min: float = TICK_MIN) -> tuple[Array, Array]:
    """:func:`discrete` of ``P`` models in one call: ``A_d`` (P, 12, 12) and ``B_d`` (P, 12)."""
    aug = np.zeros((len(models), NX + 1, NX + 1))
    for i, model in enumerate(models):
        aug[i, :NX, :NX], aug[i, :NX, NX] = model.a, model.b
    e = expm(aug * ts_min)
    return e[:, :NX, :NX], e[:, :NX, NX]


def _input_columns(model: LunzeModel, bd: Array) -> Array:
    """The state kicks (12, 3) of a 1 g meal, a 1 U bolus and 1 mU/min held over a tick."""
    return np.column_stack([model.meal_scale * np.eye(NX)[GUT_IN], model.b * 1000.0, bd])


def impulse_responses_many(models: list[LunzeModel], n: int) -> Array:
    """BG responses (mg/dl), shape (P, n, 3), of ``P`` models at lags ``0..n-1`` ticks to a 1 g
    meal, a 1 U bolus (impulses at lag 0) and 1 mU/min held over the tick at lag 0: ``C A_d^i v``
    (the last lagged by one tick: the held input acts from the next tick).

    The powers ``A_d^i v`` come by doubling (``[v, A_d v, ..., A_d^(2m-1) v]`` is the first ``m``
    columns and ``A_d^m`` times them): products only, smooth in the parameters to rounding (see the
    module docstring on the modal form).
    """
    power, bd = discrete_many(models)
    cols = np.array([_input_columns(model, b) for model, b in zip(models, bd, strict=True)])
    blocks = cols[None]  # (lags, P, NX, 3)
    while len(blocks) < n:
        blocks = np.concatenate([blocks, np.matmul(power, blocks)])
        power = np.matmul(power, power)
    h = np.transpose(blocks[:n, :, 0, :], (1, 0, 2)).copy()
    h[:, :, 2] = np.concatenate([np.zeros((len(models), 1)), h[:, : n - 1, 2]], axis=1)
    return h


def impulse_responses(model: LunzeModel, n: int) -> tuple[Array, Array, Array]:
    """One model's meal, bolus and insulin responses (:func:`impulse_responses_many`)."""
    h = impulse_responses_many([model], n)[0]
    return h[:, 0], h[:, 1], h[:, 2]


#: Ticks per block of :func:`simulate_many`: the recursion runs over blocks, the ticks inside a block
#: are products (16 measured fastest of 8, 16 and 32 for 38 models and 10 days).
BLOCK_TICKS = 16


def simulate_many(models: list[LunzeModel], inp: TickInputs) -> Array:
    """Simulated BG (mg/dl), shape (P, n_ticks), of ``P`` models together:
    ``x[k+1] = A_d x[k] + d[k]`` with ``d[k] = A_d (impulses at k) + B_d u[k]``, ``BG = Gb + x1``.

    By products of powers of ``A_d``, not in modal form, so that the result is smooth in the
    parameters to rounding (see the module docstring on the modal form), and by blocks of ``L =``
    :data:`BLOCK_TICKS` ticks, so that the Python-level recursion has ``n / L`` steps: with
    ``X_b = x[bL]``,

    ``X_{b+1} = A_d^L X_b + sum_j A_d^(L-1-j) d[bL+j]`` and
    ``x1[bL+i] = r_i X_b + sum_{j<i} r_(i-1-j) d[bL+j]`` (``r_m``: the first row of ``A_d^m``),

    the sums being one batched matrix product each over all blocks. It equals stepping tick by tick
    to rounding (the tests compare the two to 1e-9 mg/dl), and a batch of the 38 points of a
    finite-difference Jacobian costs about twice what one model does.
    """
    n, p, size = len(inp.u), len(models), BLOCK_TICKS
    blocks = -(-n // size)
    a, bd = discrete_many(models)
    kick = np.zeros((p, 3, NX))  # the state kicks of 1 mU/min over a tick, 1 g of meal, 1 U of bolus
    for i, model in enumerate(models):
        kick[i, 1, GUT_IN], kick[i, 2] = model.meal_scale, model.b * 1000.0
    kick[:, 0] = bd
    kick[:, 1:] = np.matmul(kick[:, 1:], np.transpose(a, (0, 2, 1)))  # impulses enter before A_d
    power = np.empty((size + 1, p, NX, NX))
    power[0] = np.eye(NX)
    for m in range(size):
        power[m + 1] = np.matmul(a, power[m])
    rows = power[:size, :, 0, :]  # rows[m] = first row of A_d^m, (L, P, NX)
    # The drive d[k] = sum_c w_c[k] kick_c is rank one per input, so both block sums are products
    # of the inputs (shared by all models) with small per-model matrices: the responses
    # h_c[m] = r_m kick_c as a Toeplitz block, and A_d^(L-1-j) kick_c.
    h = np.einsum("mpk,pck->pcm", rows, kick)
    toeplitz = np.zeros((p, 3, size, size))
    for j in range(size - 1):
        toeplitz[:, :, j, j + 1 :] = h[:, :, : size - 1 - j]
    tail = np.einsum("jpmk,pck->pcjm", power[size - 1 :: -1][:size], kick)
    w = np.zeros((3, blocks * size))
    w[0, :n], w[1, :n], w[2, :n] = inp.u, inp.meal_g, inp.bolus_u
    w = w.reshape(3, blocks, size).transpose(1, 0, 2).reshape(blocks, 3 * size)
    y = np.matmul(w, toeplitz.reshape(p, 3 * size, size))
    inflow = np.matmul(w, tail.reshape(p, 3 * size, NX))
    x = np.zeros((blocks, p, NX))
    step = np.transpose(power[size], (0, 2, 1))
    for b in range(blocks - 1):
        np.add(vecmat(x[b], step), inflow[:, b], out=x[b + 1])
    y += np.matmul(np.ascontiguousarray(np.transpose(x, (1, 0, 2))), np.transpose(rows, (1, 2, 0)))
    out: Array = y.reshape(p, blocks * size)[:, :n] + inp.gb
    return out


def simulate(model: LunzeModel, inp: TickInputs) -> Array:
    """Simulated BG (mg/dl) of one model at each tick (:func:`simulate_many`)."""
    out: Array = simulate_many([model], inp)[0]
    return out


#: Relative cost reduction below which a restart of the time-domain fit ends it (see ``_time_fit``).
RESTART_GAIN = 1e-6

#: Cap of each stage's evaluations (batched, see ``study.identification.lsq``): most converged fits
#: need fewer than 2000 (adult#001's stored fit: 447 for the response stage and 1726 for the
#: time-domain stage from its ``fir`` start); a fit that reaches it is recorded as not converged.
#: Why 10000, not the 2000 it was: at 2000 the fits of ten patients stopped unconverged (both
#: starts of adult#003 and adult#008; the printed starts of adult#009 and child#007, which the
#: choice then passed over for the converged ``fir`` fits, validating worse: 46.2 against 49.8 %
#: and 1.7 against 21.1 %; the ``fir`` starts of adolescent#002, #004, #008, adult#005, #006 and
#: child#008). Run on, every one converged, within 2351-5522 evaluations (adult#008's ``fir``
#: start the slowest), at a cost of up to two minutes of CPU each.
NFEV_TIME_CAP = 10000


@dataclass(frozen=True)
class FitConfig:
    """Fit settings.

    ``lags``: length (ticks) of the non-parametric impulse responses of stage 1; ``ridge``: weight
    of the pull of the log-multipliers towards the printed model in stage 3, ``ridge_bla`` in stage
    2; ``nfev_bla`` / ``nfev_time``: function-evaluation budgets of stage 2 (responses) and stage 3
    (time domain; caps, see the module docstring); ``tol``: ``ftol = xtol = gtol`` of both (scipy's
    default, explicit here because the stored models are defined by it).

    Why stage 2 has its own, ten times stronger ridge: it only makes the ``fir`` start, and with the
    time-domain stage's ridge its minimum was flat. Run to convergence from the same data on two
    CPU variants (this machine's defaults; numpy's AVX-512 paths off with OpenBLAS's Haswell
    kernels), adolescent#009's start ended 0.125 apart in ``s`` at costs 2e-5 relative apart
    (tightening the tolerances to 1e-12 still left 0.05), and the time-domain fits from the two
    starts ended in different minima (validation 86.04 against 86.44 %). With 0.02 the two starts
    agree to 7.5e-4 (adult#002: 2e-4) and the stage converges in 72 instead of 539 evaluations.
    Not cured by it: child#004, whose response fit wants a slower mode than the stability margin
    allows, ends on the penalty's edge, where its starts still differ by 0.015.
    """

    lags: int = 288
    ridge: float = 0.002
    ridge_bla: float = 0.02
    nfev_bla: int = NFEV_TIME_CAP
    nfev_time: int = NFEV_TIME_CAP
    tol: float = 1e-8
    stability_weight: float = 1e4

    def __post_init__(self) -> None:
        if not (12 <= self.lags <= 1152):
            raise InputError("lags", f"{self.lags}: must be in [12, 1152] ticks")
        for name in ("ridge", "ridge_bla"):
            if not (0.0 <= getattr(self, name) <= 10.0):
                raise InputError(name, f"{getattr(self, name)}: must be in [0, 10]")
        for name in ("nfev_bla", "nfev_time"):
            if not (0 <= getattr(self, name) <= 100_000):
                raise InputError(name, f"{getattr(self, name)}: must be in [0, 100000]")
        if not (1e-15 <= self.tol <= 1e-2):
            raise InputError("tol", f"{self.tol}: must be in [1e-15, 1e-2]")


def _lagged(signal: Array, lags: int) -> Array:
    """Regressor matrix: column ``l`` is ``signal`` delayed by ``l + 1`` ticks."""
    n = len(signal)
    out = np.zeros((n, lags))
    for lag in range(lags):
        out[lag + 1 :, lag] = signal[: n - lag - 1]
    return out


@dataclass(frozen=True)
class Responses:
    """Non-parametric impulse responses at lags ``1..L`` ticks (mg/dl per g, per U, per mU/min)."""

    meal: Array
    bolus: Array
    insulin: Array


def fir_responses(inp: TickInputs, lags: int) -> Responses:
    """Stage 1: the best linear (finite-impulse-response) approximation of the plant on ``inp``,
    by linear least squares of ``BG - Gb`` on the lagged meals, boluses and insulin."""
    x = np.hstack([_lagged(inp.meal_g, lags), _lagged(inp.bolus_u, lags), _lagged(inp.u, lags)])
    theta = np.asarray(np.linalg.lstsq(x, inp.bg - inp.gb, rcond=None)[0], dtype=np.float64)
    return Responses(theta[:lags], theta[lags : 2 * lags], theta[2 * lags :])


def simulate_fir(resp: Responses, inp: TickInputs) -> Array:
    """BG (mg/dl) of the FIR responses on ``inp`` (the linear reference, not a controller model)."""
    lags = len(resp.meal)
    y = (
        _lagged(inp.meal_g, lags) @ resp.meal
        + _lagged(inp.bolus_u, lags) @ resp.bolus
        + _lagged(inp.u, lags) @ resp.insulin
    )
    return y + inp.gb


def trial_models(ss: Array, vg: float, bw: float, dc: float) -> tuple[list[LunzeModel], Array]:
    """The models of parameter vectors ``ss`` (P, N_PARAMS) and their largest real eigenvalues."""
    models = [build(s, vg, bw, dc) for s in ss]
    return models, np.array([m.max_real_eig for m in models])


def stability_penalty(eig: Array, weight: float) -> Array:
    """The residual (P, 1) of the largest real eigenvalues ``eig`` above ``-MARGIN``."""
    out: Array = np.maximum(eig + MARGIN, 0.0)[:, None] * weight
    return out


def _bla_rows(ss: Array, fir: Responses, vg: float, bw: float, dc: float, cfg: FitConfig) -> Array:
    """Stage 2 residuals, one row per parameter vector of ``ss`` (P, N_PARAMS): the model's meal and
    bolus impulse responses and insulin step response against the FIR's, each normalised by its own
    norm (so each counts as a fit); an unstable trial gets residuals of one (no simulation) and
    the stability penalty."""
    models, eig = trial_models(ss, vg, bw, dc)
    stable = eig < 0.0
    lags = len(fir.meal)
    parts = np.ones((len(ss), 3, lags))
    if stable.any():
        h = impulse_responses_many([m for m, ok in zip(models, stable, strict=True) if ok], lags + 1)[:, 1:]
        h[:, :, 2] = np.cumsum(h[:, :, 2], axis=1)
        for c, ref in enumerate((fir.meal, fir.bolus, np.cumsum(fir.insulin))):
            parts[stable, c] = (h[:, :, c] - ref) / np.linalg.norm(ref)
    penalty = stability_penalty(eig, cfg.stability_weight)
    return np.hstack([parts.reshape(len(ss), 3 * lags), cfg.ridge_bla * ss, penalty])


def _residual_rows(
    ss: Array, data: list[TickInputs], vg: float, bw: float, dc: float, cfg: FitConfig
) -> Array:
    """Stage 3 residuals, one row per parameter vector of ``ss`` (P, N_PARAMS): simulated BG against
    the plant's, normalised to ``(1 - fit)``; an unstable trial gets a large constant residual
    (no simulation)."""
    models, eig = trial_models(ss, vg, bw, dc)
    stable = eig < 0.0
    parts = []
    for inp in data:
        sim = np.ones((len(ss), len(inp.u)))
        if stable.any():
            denom = np.linalg.norm(inp.bg - inp.bg.mean())
            y = simulate_many([m for m, ok in zip(models, stable, strict=True) if ok], inp)
            sim[stable] = (y - inp.bg) / denom
        parts.append(sim)
    return np.hstack([*parts, cfg.ridge * ss, stability_penalty(eig, cfg.stability_weight)])


@dataclass(frozen=True, kw_only=True)
class FitResult:
    """The fitted parameters, model, cost, function evaluations, the start it came from and
    whether the time-domain stage converged (False: it stopped at its budget)."""

    s: Array
    model: LunzeModel
    cost: float
    nfev: int
    start: str
    converged: bool


def _converged(res: BatchedResiduals, x0: Array, cap: int, tol: float) -> tuple[Array, int, bool]:
    """``least_squares`` of ``res`` from ``x0`` run to convergence: the parameters, the evaluations
    and whether it converged within ``cap`` evaluations.

    ``least_squares`` stops when one step reduces the cost by less than ``tol`` of it, which in a
    narrow curved valley also happens before the minimum, once the trust region has shrunk. So the
    fit is restarted from where it stopped, with a fresh trust region, until a restart lowers the
    cost by less than :data:`RESTART_GAIN` of it.
    """
    x, nfev, cost = x0, 0, math.inf
    while nfev < cap:
        r = least_squares(res.fun, x, jac=res.jac, max_nfev=cap - nfev, ftol=tol, xtol=tol, gtol=tol)
        nfev += int(r.nfev)
        gain = cost - float(r.cost)
        x, cost = r.x, min(cost, float(r.cost))
        if r.status > 0 and gain <= RESTART_GAIN * cost:
            return x, nfev, True
    return x, nfev, False


def _time_fit(
    s0: Array, data: list[TickInputs], vg: float, bw: float, dc: float, cfg: FitConfig
) -> tuple[Array, int, bool]:
    """Stage 3 from ``s0`` (a batched forward-difference Jacobian, ``study.identification.lsq``):
    the parameters, evaluations and whether it converged."""
    if not cfg.nfev_time:
        return s0, 0, False
    res = BatchedResiduals(lambda ss: _residual_rows(ss, data, vg, bw, dc, cfg))
    return _converged(res, s0, cfg.nfev_time, cfg.tol)


def fit(data: list[TickInputs], vg: float, bw: float, dc_target: float, *, cfg: FitConfig) -> list[FitResult]:
    """The candidate fits (see module docstring): the time-domain fit from the printed model
    (``start = "printed"``) and from the structure fitted to the FIR responses (``"fir"``). The
    caller chooses between them on validation data."""
    out = []
    s_printed, n_printed, ok_printed = _time_fit(np.zeros(N_PARAMS), data, vg, bw, dc_target, cfg)
    starts = [("printed", s_printed, n_printed, ok_printed)]
    if cfg.nfev_bla:
        fir = fir_responses(data[0], cfg.lags)
        # the start of the fir fit is a fit too: converged, so that it is the same on every machine
        res = BatchedResiduals(lambda ss: _bla_rows(ss, fir, vg, bw, dc_target, cfg))
        s1, n1, ok1 = _converged(res, np.zeros(N_PARAMS), cfg.nfev_bla, cfg.tol)
        s_fir, n_fir, ok_fir = _time_fit(s1, data, vg, bw, dc_target, cfg)
        starts.append(("fir", s_fir, n_fir + n1, ok_fir and ok1))
    for label, s, nfev, ok in starts:
        cost = float(0.5 * np.sum(_residual_rows(s[None, :], data, vg, bw, dc_target, cfg)[0] ** 2))
        model = build(s, vg, bw, dc_target)
        out.append(FitResult(s=s, model=model, cost=cost, nfev=nfev, start=label, converged=ok))
    return out
