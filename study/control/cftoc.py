"""The constrained finite-time optimal control problem of the (GP-)MPC (paper eq. 5-7), in cvxpy.

    min_U  sum_{k=0}^{N-1} Q y_k^2 + R (u_k - u_ss_k)^2   [+ rho |y_N|  (soft terminal)]
    s.t.   x_{k+1} = A_d x_k + B_d u_k + B^kIS_d w_k,  x_0 = x(t),  y_k = C x_k,
           y_N = 0  (hard terminal),   -u_basal <= u_k <= u_max - u_basal

with ``w_k`` the GP's prediction of ``u_kIS`` and ``u_ss_k = g w_k + h r`` from eq. 7 (``g``, ``h``
from :func:`study.control.lunze.steady_state_input_gain`). Units: ``u`` mU/min above basal, ``x`` deviations
from the patient's basal state, ``y = C x - r`` mg/dl above the reference, where
``r = reference - Gb`` (0 when the reference is the patient's fasting glucose, the paper's choice).
The problem is built once with ``cp.Parameter`` for ``x_0`` and ``w`` and is DPP, so a re-solve
skips canonicalisation.

Two equivalent forms (same solution, tested):

``condensed`` (default)
    The states are eliminated: ``y = Phi x_0 + G_u U + G_w W``; N decision variables. The QP is then
    30x30 with box constraints and re-solves are about 3x faster through cvxpy.
``state-space``
    States as variables with the dynamics as equality constraints (the paper's form as written).

The hard terminal ``y_N = 0`` is infeasible on many steps of this plant (glucose below the
reference at night, insulin cannot go below 0; DESIGN.md measured 29 %). The default softens it by
an exact L1 penalty ``rho |y_N|``: for rho larger than the terminal constraint's multiplier the soft
solution equals the hard one whenever the hard one is feasible (tested). rho = 1e5, because the
multipliers measured on reachable states reach 1.15e4 (median 3.3e3), so DESIGN.md's 1e3 was not
exact; 3e4 and 1e5 gave identical closed loops on ``paper``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Literal

import cvxpy as cp
import numpy as np

from study.common.errors import InputError
from study.control.lunze import NX, Array, DiscreteLunze, steady_state_input_gain

#: cvxpy statuses after which the solution is applied. Anything else (including
#: ``optimal_inaccurate`` and ``user_limit``, which cvxpy reports with a solution present) is not.
APPLIED_STATUSES = frozenset({cp.OPTIMAL})

#: Solvers for which cvxpy's warm-start path is not used. cvxpy 1.9.3's PROXQP interface re-solves a
#: cached problem with ``QP.update(ub=...)``, a keyword proxsuite 0.8 rejects (TypeError); without
#: warm start cvxpy builds a new ProxQP object each solve, which works.
NO_CVXPY_WARM_START = frozenset({"PROXQP"})


@dataclass(frozen=True)
class CFTOCConfig:
    """CFTOC settings (paper section II-B): horizon ``N``, weights ``Q`` and ``R``, ``u_max`` (mU/min).

    ``terminal`` is ``"soft"`` (exact L1 penalty with weight ``soft_weight``) or ``"hard"`` (the
    paper's ``y_N = 0``). ``solver`` is any installed cvxpy QP solver name; ``solver_options`` are
    passed to it.
    """

    N: int = 30
    Q: float = 1.0
    R: float = 10.0
    u_max_mU_per_min: float = 100.0
    terminal: Literal["soft", "hard"] = "soft"
    soft_weight: float = 1e5
    form: Literal["condensed", "state-space"] = "condensed"
    solver: str = "CLARABEL"
    solver_options: tuple[tuple[str, object], ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        if not (1 <= self.N <= 500):
            raise InputError("cftoc.N", f"{self.N}: must be in [1, 500]")
        if self.terminal not in ("soft", "hard"):
            raise InputError("terminal", f"{self.terminal!r}: allowed are soft, hard")
        if self.form not in ("condensed", "state-space"):
            raise InputError("cftoc.form", f"{self.form!r}: allowed are condensed, state-space")
        if not (self.Q > 0 and self.R > 0 and self.soft_weight > 0 and self.u_max_mU_per_min > 0):
            raise InputError("cftoc", "Q, R, soft_weight and u_max must be positive")


@dataclass(frozen=True)
class CFTOCSolution:
    """Result of one solve: the input plan ``u`` (mU/min above basal, N values, NaN if none), the
    cvxpy ``status``, whether it may be ``applied``, the wall time of the solve call and the solver's
    own reported time (s; NaN if it reports none) and iteration count (-1 if unknown)."""

    u: Array
    status: str
    applied: bool
    wall_time_s: float
    solver_time_s: float
    iterations: int


def prediction_matrices(model: DiscreteLunze, N: int) -> tuple[Array, Array, Array]:
    """``Phi`` (N+1, 12), ``G_u`` (N+1, N), ``G_w`` (N+1, N) with ``y = Phi x0 + G_u U + G_w W``."""
    phi = np.zeros((N + 1, NX))
    gu = np.zeros((N + 1, N))
    gw = np.zeros((N + 1, N))
    powers = [np.eye(NX)]
    for _ in range(N):
        powers.append(model.a @ powers[-1])
    cb = [model.c @ p @ model.b for p in powers]
    cbk = [model.c @ p @ model.bk for p in powers]
    for k in range(N + 1):
        phi[k] = model.c @ powers[k]
        for j in range(k):
            gu[k, j] = cb[k - 1 - j]
            gw[k, j] = cbk[k - 1 - j]
    return phi, gu, gw


class CFTOC:
    """The parametric CFTOC problem, built once.

    Parameters
    ----------
    model : DiscreteLunze
        Controller model.
    u_basal_mU_per_min : float
        The patient's basal rate (mU/min): the input bounds are relative to it.
    cfg : CFTOCConfig
        Problem settings.
    reference_offset_mg_dl : float
        ``r = reference - Gb`` (mg/dl).
    """

    def __init__(
        self,
        model: DiscreteLunze,
        u_basal_mU_per_min: float,
        cfg: CFTOCConfig = CFTOCConfig(),
        reference_offset_mg_dl: float = 0.0,
    ) -> None:
        if cfg.solver not in cp.installed_solvers():
            raise InputError(
                "solver",
                f"{cfg.solver!r} is not an installed cvxpy solver ({', '.join(cp.installed_solvers())})",
            )
        self.cfg = cfg
        self.model = model
        self.u_basal = u_basal_mU_per_min
        self.g_ss, h_ss = steady_state_input_gain(model)
        r = reference_offset_mg_dl
        self.reference_offset = r
        u_off = h_ss * r
        N = cfg.N
        self.x0 = cp.Parameter(NX, name="x0")
        self.w = cp.Parameter(N, name="w")
        self.u = cp.Variable(N, name="u")
        u_ss = self.g_ss * self.w + u_off
        cons = [self.u >= -u_basal_mU_per_min, self.u <= cfg.u_max_mU_per_min - u_basal_mU_per_min]
        if cfg.form == "condensed":
            # y = Phi x0 + G_u U + G_w W; the running cost expanded in U so that cvxpy sees a fixed
            # Hessian and a linear term affine in the parameters (no auxiliary variables):
            # Q|y|^2 + R|U - g W|^2 = U^T H U + (M_x x0 + M_w W)^T U + const.
            phi, gu, gw = prediction_matrices(model, N)
            gr = gu[:N]
            hess = cfg.Q * gr.T @ gr + cfg.R * np.eye(N)
            m_x = 2.0 * cfg.Q * gr.T @ phi[:N]
            m_w = 2.0 * (cfg.Q * gr.T @ gw[:N] - cfg.R * self.g_ss * np.eye(N))
            m_0 = 2.0 * (-cfg.Q * r * gr.sum(axis=0) - cfg.R * u_off * np.ones(N))
            hess_sym = cp.psd_wrap(0.5 * (hess + hess.T))
            running = cp.quad_form(self.u, hess_sym) + (m_x @ self.x0 + m_w @ self.w + m_0) @ self.u
            y_term = phi[N] @ self.x0 + gu[N] @ self.u + gw[N] @ self.w - r
        else:
            x = cp.Variable((NX, N + 1), name="x")
            cons += [x[:, 0] == self.x0]
            cons += [
                x[:, k + 1] == model.a @ x[:, k] + model.b * self.u[k] + model.bk * self.w[k]
                for k in range(N)
            ]
            y_run, y_term = model.c @ x[:, :N] - r, model.c @ x[:, N] - r
            running = cfg.Q * cp.sum_squares(y_run) + cfg.R * cp.sum_squares(self.u - u_ss)
        cost = running
        if cfg.terminal == "hard":
            cons.append(y_term == 0)
        else:
            cost = cost + cfg.soft_weight * cp.abs(y_term)
        self.problem = cp.Problem(cp.Minimize(cost), cons)
        if not self.problem.is_dpp():
            raise RuntimeError("the CFTOC must be DPP")
        self._options = dict(cfg.solver_options)
        self._warm = cfg.solver not in NO_CVXPY_WARM_START

    def solve(self, x0: Array, w: Array) -> CFTOCSolution:
        """Solve for state ``x0`` (12,) and disturbance prediction ``w`` (N,)."""
        self.x0.value = np.asarray(x0, dtype=float)
        self.w.value = np.asarray(w, dtype=float)
        t0 = time.perf_counter()
        try:
            self.problem.solve(solver=self.cfg.solver, warm_start=self._warm, **self._options)
            status = str(self.problem.status)
        except cp.error.SolverError as exc:
            status = f"solver_error: {str(exc).splitlines()[0][:80]}"
        wall = time.perf_counter() - t0
        u = self.u.value
        applied = status in APPLIED_STATUSES and u is not None and bool(np.all(np.isfinite(u)))
        stats = self.problem.solver_stats if status in APPLIED_STATUSES or u is not None else None
        solver_time = float("nan")
        iters = -1
        if stats is not None:
            if stats.solve_time:
                solver_time = float(stats.solve_time)
            if stats.num_iters is not None:
                iters = int(stats.num_iters)
        plan = np.asarray(u, dtype=float) if applied else np.full(self.cfg.N, np.nan)
        return CFTOCSolution(plan, status, applied, wall, solver_time, iters)
