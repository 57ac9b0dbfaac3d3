"""The constrained finite-time optimal control problem of the (GP-)MPC (paper eq. 5-7), in cvxpy::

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
reference at night, insulin cannot go below 0). The default softens it by an exact L1 penalty
``rho |y_N|``: for rho larger than the terminal constraint's multiplier the soft solution equals
the hard one whenever the hard one is feasible (tested). rho = 1e5, because the multipliers
measured on reachable states reach 1.15e4 (median 3.3e3), so a weight of 1e3 is not exact.

Backends: :class:`CFTOC` is the cvxpy path and the single definition of the problem;
:class:`study.control.native.NativeCFTOC` is compiled from it. Both implement
:class:`CFTOCBackend`: ``solve_raw`` returns what the solver returned, and ``solve`` passes it
through :func:`checked`, the one place that decides whether a plan may be applied (solver status
and finiteness), so that a fault injector can hand a real non-finite solution to that check.
"""

from __future__ import annotations

import functools
import hashlib
import importlib.util
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Literal, Protocol

import numpy as np

from study.common.errors import InputError, check_choice, check_positive, check_range
from study.control.lunze import NX, Array, DiscreteLunze, steady_state_input_gain

if TYPE_CHECKING:
    import cvxpy as cp

# cvxpy is imported where a problem is built or solved, not with this module: its import is most
# of a process's start-up (make bench-speed measures it), and a run of basal-bolus or oref0 (or
# `study scenarios`) builds this module's settings but never a cvxpy problem.

#: the digest of this module's source as imported (not as the file reads later: a process that
#: imported it and then saw the file edited must not store its QPs under the new code's key)
SOURCE_DIGEST = hashlib.sha256(Path(__file__).read_bytes()).hexdigest()

#: cvxpy statuses after which the solution is applied (``cvxpy.OPTIMAL``'s value; a test checks it).
#: Anything else (including ``optimal_inaccurate`` and ``user_limit``, which cvxpy reports with a
#: solution present) is not.
APPLIED_STATUSES = frozenset({"optimal"})

#: Solvers for which cvxpy's warm-start path is not used. cvxpy 1.9.3's PROXQP interface re-solves a
#: cached problem with ``QP.update(ub=...)``, a keyword proxsuite 0.8 rejects (TypeError); without
#: warm start cvxpy builds a new ProxQP object each solve, which works.
NO_CVXPY_WARM_START = frozenset({"PROXQP"})

#: Options each solver accepts through cvxpy (its own setting names, passed to ``Problem.solve``).
#: A key outside this table is refused, because cvxpy passes unknown keys on and most solvers
#: ignore them silently.
CVXPY_OPTIONS: dict[str, frozenset[str]] = {
    "CLARABEL": frozenset({
        "max_iter", "time_limit", "verbose", "tol_gap_abs", "tol_gap_rel", "tol_feas", "tol_infeas_abs",
        "tol_infeas_rel", "tol_ktratio", "reduced_tol_gap_abs", "reduced_tol_gap_rel", "reduced_tol_feas",
        "equilibrate_enable", "equilibrate_max_iter", "static_regularization_enable",
        "dynamic_regularization_enable", "iterative_refinement_enable", "presolve_enable",
        "direct_solve_method", "max_threads", "chordal_decomposition_enable",
    }),
    "PIQP": frozenset({
        "backend", "verbose", "max_iter", "eps_abs", "eps_rel", "check_duality_gap", "eps_duality_gap_abs",
        "eps_duality_gap_rel", "reg_lower_limit", "reg_finetune_lower_limit", "max_factor_retires",
        "preconditioner_scale_cost", "preconditioner_iter", "tau", "iterative_refinement_always_enabled",
        "compute_timings", "rho_init", "delta_init",
    }),
    "PROXQP": frozenset({
        "backend", "verbose", "max_iter", "eps_abs", "eps_rel", "rho", "mu_eq", "mu_in", "check_duality_gap",
        "eps_duality_gap_abs", "eps_duality_gap_rel", "compute_timings",
    }),
    "OSQP": frozenset({
        "verbose", "max_iter", "eps_abs", "eps_rel", "eps_prim_inf", "eps_dual_inf", "rho", "sigma", "alpha",
        "scaling", "adaptive_rho", "adaptive_rho_interval", "adaptive_rho_tolerance", "polish",
        "polish_refine_iter", "time_limit", "check_termination", "scaled_termination", "linsys_solver",
    }),
    "DAQP": frozenset({
        "primal_tol", "dual_tol", "zero_tol", "pivot_tol", "progress_tol", "cycle_tol", "iter_limit",
        "fval_bound", "eps_prox", "eta_prox", "rho_soft", "rel_subopt", "abs_subopt",
    }),
}  # fmt: skip
#: Solvers with a native fast path (:mod:`study.control.native` has one adapter for each).
NATIVE_SOLVERS = ("PROXQP", "PIQP", "CLARABEL", "OSQP", "DAQP")
#: First-order solvers (ADMM), which stop at their iteration limit where the CFTOC is badly
#: conditioned: with an identified model (slow modes up to 5000 min, an exact-penalty weight of
#: 1e5) OSQP returned the CFTOC's own command on 59 % (cvxpy) and 69 % (native) of two days'
#: ticks of adult#001, against 100 % for the interior-point and active-set solvers, and raising its
#: iteration limit to 1e5 reached 73 % at ten times the time (``make bench-solvers`` measures it).
#: A run with one of them says so at its start and, if its CFTOC fell back, in its summary.
FIRST_ORDER_SOLVERS = frozenset({"OSQP", "SCS"})
#: Options of the native fast path: generic names each adapter maps to its solver's own.
NATIVE_OPTIONS = frozenset({"eps_abs", "eps_rel", "mu_in", "mu_eq", "bounds"})


#: The QP solvers the suite ships (each in the lock, each with a native path) and the module each is
#: imported as. One of these, asked for by name, is taken as installed when its module is found,
#: without importing cvxpy or solving :func:`solves_qps`'s probe (they are QP solvers, measured
#: on the CFTOC by the solver-agreement tests); a test checks, in the locked environment, that
#: cvxpy lists each found one as installed and that each solves the probe. In an environment of
#: one's own, a module that is found but that cvxpy cannot use fails at the first solve instead.
SHIPPED_SOLVER_MODULES = {"CLARABEL": "clarabel", "PIQP": "piqp", "PROXQP": "proxsuite", "OSQP": "osqp",
                          "DAQP": "daqp"}  # fmt: skip


@functools.cache
def installed_solvers() -> tuple[str, ...]:
    """cvxpy's installed solvers (asked once per process)."""
    import cvxpy as cp

    return tuple(cp.installed_solvers())


def solver_problem(solver: str) -> str | None:
    """Why a solver cannot solve the CFTOC here, or None if it can.

    Parameters
    ----------
    solver : str
        A cvxpy solver name, upper case (``"PIQP"``).

    Returns
    -------
    str or None
        One line naming the solver and what is allowed; None for a shipped solver whose module is
        found (:data:`SHIPPED_SOLVER_MODULES`) or one cvxpy lists as installed that solves
        :func:`solves_qps`'s probe.
    """
    module = SHIPPED_SOLVER_MODULES.get(solver)
    if module is not None and importlib.util.find_spec(module) is not None:
        return None
    installed = installed_solvers()
    if solver not in installed:
        return f"{solver!r}: installed cvxpy solvers are {', '.join(installed)}"
    if not solves_qps(solver):
        capable = [s for s in installed if solves_qps(s)]
        return f"{solver} cannot solve this QP; solvers that can: {', '.join(capable)}"
    return None


@functools.cache
def solves_qps(solver: str) -> bool:
    """Whether ``solver`` solves a QP of the CFTOC's class (quadratic cost, an absolute-value
    term, bounds and an equality) through cvxpy: a tiny stand-in problem, solved once per process,
    so that the CFTOC's own problem keeps no state from the probe (a warm start, say)."""
    import cvxpy as cp

    x = cp.Variable(3)
    prob = cp.Problem(
        cp.Minimize(cp.sum_squares(x) + cp.abs(x[0] - 1.0)), [x >= -1.0, x <= 1.0, cp.sum(x) == 0.5]
    )
    try:
        prob.solve(solver=solver, warm_start=False)
    except (cp.error.SolverError, ValueError, TypeError, ArithmeticError):
        return False
    return prob.status == cp.OPTIMAL


@dataclass(frozen=True)
class CFTOCConfig:
    """CFTOC settings (paper section II-B): horizon ``N``, weights ``Q`` and ``R``, input bound.

    ``N`` is in control periods (steps of ``Ts``), ``Q`` weighs the squared glucose error ``y``
    (mg/dl) and ``R`` the squared input deviation ``u - u_ss`` (mU/min), ``u_max_mU_per_min`` is the
    largest insulin rate the CFTOC may plan (mU/min, absolute, not above basal). ``form`` is
    ``"condensed"`` (states eliminated, ``N`` decision variables) or ``"state-space"`` (states as
    variables, the paper's form as written; see :mod:`study.control.cftoc`). ``terminal`` is
    ``"soft"`` (exact L1 penalty with weight ``soft_weight``) or ``"hard"`` (the paper's ``y_N =
    0``). ``solver`` is a cvxpy QP solver name; ``path`` is ``"cvxpy"`` (through ``Problem.solve``)
    or ``"native"`` (the fast path compiled from the same problem); ``solver_options`` are the
    solver's own option names on the cvxpy path (:data:`CVXPY_OPTIONS`) and the generic
    :data:`NATIVE_OPTIONS` on the native one.

    ``Q_low`` weighs the squared amount (mg/dl) by which predicted glucose falls below
    ``low_mg_dl`` (absolute mg/dl) over steps ``1..N``: ``Q_low sum_k max(low - G_k, 0)^2``, written
    with slacks ``s_k >= 0, s_k >= low - G_k`` (one more variable per step, still a QP). It makes
    the cost asymmetric about the reference, as zone MPC does, so that a set point near the low
    end of the range is not approached from below by the same plan that approaches it from above.
    0 (the default) leaves the paper's problem exactly as it is, without the slacks.
    """

    N: int = 30
    Q: float = 1.0
    R: float = 10.0
    u_max_mU_per_min: float = 100.0
    terminal: Literal["soft", "hard"] = "soft"
    soft_weight: float = 1e5
    form: Literal["condensed", "state-space"] = "condensed"
    solver: str = "CLARABEL"
    path: Literal["cvxpy", "native"] = "cvxpy"
    solver_options: tuple[tuple[str, object], ...] = field(default_factory=tuple)
    Q_low: float = 0.0
    low_mg_dl: float = 100.0

    def __post_init__(self) -> None:
        if not (isinstance(self.N, int) and 1 <= self.N <= 500):
            raise InputError("cftoc.N", f"{self.N!r}: must be a whole number in [1, 500]")
        check_positive(self, "cftoc", ("Q", "R", "u_max_mU_per_min", "soft_weight"))
        check_range("cftoc.Q_low", self.Q_low, 0.0, 1e6)
        check_range("cftoc.low_mg_dl", self.low_mg_dl, 40.0, 400.0)
        check_choice("cftoc.terminal", self.terminal, ("soft", "hard"))
        check_choice("cftoc.form", self.form, ("condensed", "state-space"))
        check_choice("cftoc.path", self.path, ("cvxpy", "native"))
        if isinstance(self.solver, str):  # names are case-insensitive for users; stored as cvxpy's
            object.__setattr__(self, "solver", self.solver.upper())
        problem = (
            solver_problem(self.solver) if isinstance(self.solver, str) else f"{self.solver!r}: not a name"
        )
        if problem is not None:
            raise InputError("cftoc.solver", problem)
        if self.path == "native" and self.solver not in NATIVE_SOLVERS:
            raise InputError(
                "cftoc.path", f"no native path for {self.solver}; native solvers: {', '.join(NATIVE_SOLVERS)}"
            )
        allowed = NATIVE_OPTIONS if self.path == "native" else CVXPY_OPTIONS.get(self.solver, frozenset())
        for key, _ in self.solver_options:
            if key not in allowed:
                raise InputError(
                    "cftoc.solver_options",
                    f"{key!r} is not an option of {self.solver} on the {self.path} path; allowed: "
                    + (", ".join(sorted(allowed)) or "none"),
                )


@dataclass(frozen=True)
class CFTOCSolution:
    """Result of one solve: the input plan ``u`` (mU/min above basal, N values, NaN if none), the
    ``status``, whether it may be ``applied``, the wall time of the solve call and the solver's own
    reported time (s; NaN if it reports none) and iteration count (-1 if unknown)."""

    u: Array
    status: str
    applied: bool
    wall_time_s: float
    solver_time_s: float
    iterations: int


@dataclass(frozen=True)
class RawSolve:
    """What a solver returned, before :func:`checked` decides whether it may be applied: its plan
    (None if it returned none; may hold non-finite numbers), whether it reported success, its
    status text, and the timings and iterations as in :class:`CFTOCSolution`."""

    u: Array | None
    solver_ok: bool
    status: str
    wall_time_s: float
    solver_time_s: float
    iterations: int


def checked(raw: RawSolve, horizon: int) -> CFTOCSolution:
    """The solution of a solve: applied only if the solver reported success and returned ``N``
    finite inputs; a success with non-finite numbers gets the status ``<status>:nonfinite``."""
    u = raw.u
    # one reduction (a BLAS dot, cheaper than ndarray.sum's dispatch): a NaN or inf anywhere makes
    # u'u non-finite; so does |u| > 1e154, which no plan bounded by u_max comes near
    finite = u is not None and len(u) == horizon and math.isfinite(u.dot(u))
    applied = raw.solver_ok and finite
    status = raw.status if applied or not raw.solver_ok else f"{raw.status}:nonfinite"
    # the backends hand over an array of their own (never a view into a solver's buffer)
    plan = u if applied and u is not None else np.full(horizon, np.nan)
    return CFTOCSolution(plan, status, applied, raw.wall_time_s, raw.solver_time_s, raw.iterations)


class CFTOCBackend(Protocol):
    """A way of solving the CFTOC: the cvxpy path, the native fast path, or a wrapper of either
    (fault injection, recording). ``cfg`` is the problem's configuration."""

    @property
    def cfg(self) -> CFTOCConfig:
        """The problem's settings."""
        ...

    def solve_raw(self, x0: Array, w: Array) -> RawSolve:
        """Solve for state ``x0`` (12,) and disturbance prediction ``w`` (N,); the solver's answer."""
        ...

    def solve(self, x0: Array, w: Array) -> CFTOCSolution:
        """``checked(solve_raw(x0, w))``."""
        ...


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


@dataclass(kw_only=True)
class _CvxProblem:
    """The cvxpy objects of a :class:`CFTOC`: its parameters, its variable and the problem."""

    x0: cp.Parameter
    w: cp.Parameter
    u: cp.Variable
    problem: cp.Problem = field(init=False)


class CFTOC:
    """The parametric CFTOC problem, built once; also the cvxpy path (a :class:`CFTOCBackend`).

    Parameters
    ----------
    model : DiscreteLunze
        Controller model.
    u_basal_mU_per_min : float
        The patient's basal rate (mU/min): the input bounds are relative to it.
    cfg : CFTOCConfig, optional
        Problem settings (default: the paper's).
    reference_offset_mg_dl : float
        ``r = reference - Gb`` (mg/dl).
    basal_glucose_mg_dl : float
        ``Gb`` (mg/dl), which places ``cfg.low_mg_dl`` in the model's deviations; needed only when
        ``cfg.Q_low > 0``.

    The solver is checked by the configuration (:class:`CFTOCConfig`): installed, able to solve
    this class of QP, and with a native adapter where the native path is asked for.
    """

    def __init__(
        self,
        model: DiscreteLunze,
        u_basal_mU_per_min: float,
        cfg: CFTOCConfig | None = None,
        reference_offset_mg_dl: float = 0.0,
        *,
        basal_glucose_mg_dl: float = math.nan,
    ) -> None:
        cfg = CFTOCConfig() if cfg is None else cfg
        self._cfg = cfg
        self.model = model
        self.u_basal = u_basal_mU_per_min
        self.g_ss, self._h_ss = steady_state_input_gain(model)
        self.reference_offset = reference_offset_mg_dl
        self.low_offset = cfg.low_mg_dl - basal_glucose_mg_dl
        if cfg.Q_low > 0.0 and not math.isfinite(self.low_offset):
            raise InputError("cftoc.Q_low", "needs the patient's basal glucose (basal_glucose_mg_dl)")
        self._options = dict(cfg.solver_options)
        self._warm = cfg.solver not in NO_CVXPY_WARM_START

    @functools.cached_property
    def _cvx(self) -> _CvxProblem:
        """The cvxpy problem, built on first use: the native path reads a compiled problem from
        :mod:`study.control.qp_cache` when it has one and then never imports cvxpy."""
        import cvxpy as cp

        parts = _CvxProblem(
            x0=cp.Parameter(NX, name="x0"), w=cp.Parameter(self._cfg.N, name="w"),
            u=cp.Variable(self._cfg.N, name="u"),
        )  # fmt: skip
        cost, cons = self._objective(parts, self._h_ss * self.reference_offset)
        parts.problem = cp.Problem(cp.Minimize(cost), cons)
        return parts

    @property
    def problem(self) -> cp.Problem:
        """The parametric cvxpy problem (eq. 5-6) in the parameters :attr:`x0` and :attr:`w`."""
        return self._cvx.problem

    @property
    def x0(self) -> cp.Parameter:
        """The parameter of the initial state (12,)."""
        return self._cvx.x0

    @property
    def w(self) -> cp.Parameter:
        """The parameter of the GP's disturbance prediction (N,), mg/dl/min."""
        return self._cvx.w

    @property
    def u(self) -> cp.Variable:
        """The decision variable: the input plan (N,), mU/min above basal."""
        return self._cvx.u

    def definition_digest(self) -> str:
        """A hex digest of everything the QP cvxpy canonicalises is a function of: the model's
        matrices, the basal rate, the offsets, the steady-state gains of eq. 7, the problem's
        settings (not the solver's, which leave the QP as it is), this module's source as it was
        imported, and the versions of cvxpy, numpy and scipy. With the compiler's source and the
        floating point, the key of the compiled-QP cache (:mod:`study.control.qp_cache`)."""
        from study.common.provenance import package_versions

        cfg, m = self._cfg, self.model
        low = self.low_offset if cfg.Q_low > 0.0 else None
        settings = (cfg.N, cfg.Q, cfg.R, cfg.u_max_mU_per_min, cfg.terminal, cfg.soft_weight, cfg.form,
                    cfg.Q_low, low, self.u_basal, self.reference_offset, self.g_ss, self._h_ss)  # fmt: skip
        versions = package_versions()
        libraries = [(name, versions.get(name)) for name in ("cvxpy", "numpy", "scipy")]
        digest = hashlib.sha256(repr((settings, libraries, SOURCE_DIGEST)).encode())
        for array in (m.a, m.b, m.bk, m.c):
            digest.update(repr((array.dtype.str, array.shape)).encode())
            digest.update(np.ascontiguousarray(array).tobytes())
        return digest.hexdigest()

    @property
    def cfg(self) -> CFTOCConfig:
        """The problem's settings."""
        return self._cfg

    def _objective(self, v: _CvxProblem, u_off: float) -> tuple[cp.Expression, list[cp.Constraint]]:
        """Cost and constraints of eq. 5-6 in the configured form (module docstring), in the
        parameters and the variable of ``v``."""
        import cvxpy as cp

        cfg, model, r, N = self._cfg, self.model, self.reference_offset, self._cfg.N
        x0, w, u = v.x0, v.w, v.u
        cons = [u >= -self.u_basal, u <= cfg.u_max_mU_per_min - self.u_basal]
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
            running = cp.quad_form(u, hess_sym) + (m_x @ x0 + m_w @ w + m_0) @ u
            y_term = phi[N] @ x0 + gu[N] @ u + gw[N] @ w - r
            x1_future = phi[1:] @ x0 + gu[1:] @ u + gw[1:] @ w
        else:
            x = cp.Variable((NX, N + 1), name="x")
            cons += [x[:, 0] == x0]
            cons += [x[:, k + 1] == model.a @ x[:, k] + model.b * u[k] + model.bk * w[k] for k in range(N)]
            u_ss = self.g_ss * w + u_off
            y_run, y_term = model.c @ x[:, :N] - r, model.c @ x[:, N] - r
            running = cfg.Q * cp.sum_squares(y_run) + cfg.R * cp.sum_squares(u - u_ss)
            x1_future = model.c @ x[:, 1:]
        if cfg.Q_low > 0.0:
            s = cp.Variable(N, name="s_low")
            cons += [s >= 0, s >= self.low_offset - x1_future]
            running = running + cfg.Q_low * cp.sum_squares(s)
        if cfg.terminal == "hard":
            return running, [*cons, y_term == 0]
        return running + cfg.soft_weight * cp.abs(y_term), cons

    def solve_raw(self, x0: Array, w: Array) -> RawSolve:
        """One cvxpy re-solve for state ``x0`` (12,) and disturbance prediction ``w`` (N,)."""
        import cvxpy as cp

        self.x0.value = np.asarray(x0, dtype=float)
        self.w.value = np.asarray(w, dtype=float)
        t0 = time.perf_counter()
        try:
            self.problem.solve(solver=self._cfg.solver, warm_start=self._warm, **self._options)
            status = str(self.problem.status)
        except cp.error.SolverError as exc:
            status = f"solver_error: {str(exc).splitlines()[0][:80]}"
        wall = time.perf_counter() - t0
        u = self.u.value
        ok = status in APPLIED_STATUSES
        stats = self.problem.solver_stats if ok or u is not None else None
        solver_time, iters = math.nan, -1
        if stats is not None:
            if stats.solve_time:
                solver_time = float(stats.solve_time)
            if stats.num_iters is not None:
                iters = int(stats.num_iters)
        plan = None if u is None else np.array(u, dtype=float)  # a copy: never cvxpy's own array
        return RawSolve(plan, ok, status, wall, solver_time, iters)

    def solve(self, x0: Array, w: Array) -> CFTOCSolution:
        """Solve for state ``x0`` (12,) and disturbance prediction ``w`` (N,)."""
        return checked(self.solve_raw(x0, w), self._cfg.N)
