"""Native fast path for the CFTOC, compiled from the cvxpy problem (the single source of truth).

Compilation: cvxpy canonicalises the DPP problem once into the QP

    min 1/2 x^T P x + q(p)^T x   s.t.  A x = b(p),  F x <= g(p)

whose vectors are affine in the parameter values ``p = [x0; w]`` (cvxpy's parameter-to-problem-data
map) and whose matrices do not depend on ``p``. :func:`compile_qp` reads that map out of cvxpy
itself: it asks cvxpy for the problem data at ``p = 0``, at every unit vector and at a random
point (``2 + dim p`` calls to ``Problem.get_problem_data``, once), checks that the matrices stay
fixed and that the map is affine at the random point, and keeps ``q0 + M_q p`` etc. as dense
arrays, plus where the variable ``u`` sits in ``x`` (and stores them: :mod:`study.control.qp_cache`).
Every step then costs one stacked mat-vec and the solver's own update and solve through its Python
API, with no cvxpy in the loop.

Adapters (one per solver, behind a registry, guarded imports):

* PROXQP: dense ProxQP, set up once; each step ``update(g, u)`` (matrices reused) and a warm start
  from the previous primal solution shifted by one step and the previous duals.
* PIQP: dense PIQP, set up once, ``update(c, h_u)``; interior point, so no warm start.
* CLARABEL: set up once in conic form (``[A; F] x + s = [b; g]``, ``s`` in zero x nonnegative
  cones), ``update(q, b)``; interior point, no warm start.
* OSQP: set up once, ``update(q, l, u)`` and ``warm_start`` from the shifted primal and previous dual.
* DAQP: dense dual active-set, a stateless call per step (its set-up is the factorisation).

Sign convention of the returned duals (for the residuals): ``L = 1/2 x'Px + q'x + y'(Ax - b) +
z'(Fx - g)`` with ``z >= 0``.
"""

from __future__ import annotations

import hashlib
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
import numpy.typing as npt

from study.common.errors import InputError
from study.control import qp_cache
from study.control.cftoc import CFTOC, NATIVE_SOLVERS, CFTOCConfig, CFTOCSolution, RawSolve, checked
from study.control.lunze import NX

if TYPE_CHECKING:
    import cvxpy as cp

Array = npt.NDArray[np.float64]
INF = 1e20
#: the digest of this module's source as imported: part of a compiled QP's key (see compile_qp)
SOURCE_DIGEST = hashlib.sha256(Path(__file__).read_bytes()).hexdigest()


@dataclass(frozen=True, kw_only=True)
class CompiledQP:
    """The CFTOC's QP with its parameter map (see module docstring). Dense arrays."""

    P: Array
    A: Array
    F: Array
    q0: Array
    Mq: Array
    b0: Array
    Mb: Array
    g0: Array
    Mg: Array
    u_index: npt.NDArray[np.int64]
    n_params: int
    lb: Array
    ub: Array

    @property
    def n(self) -> int:
        """Number of variables."""
        return int(self.P.shape[0])

    def general_with_bounds(self) -> tuple[Array, Array, Array]:
        """``F`` and ``g0``, ``Mg`` with the finite variable bounds appended as rows (for solvers
        without native bounds)."""
        eye = np.eye(self.n)
        up, lo = np.isfinite(self.ub), np.isfinite(self.lb)
        F = np.vstack([self.F, eye[up], -eye[lo]])
        g0 = np.r_[self.g0, self.ub[up], -self.lb[lo]]
        Mg = np.vstack([self.Mg, np.zeros((up.sum() + lo.sum(), self.n_params))])
        return F, g0, Mg

    def two_sided(self) -> tuple[Array, Array, Array, npt.NDArray[np.bool_], npt.NDArray[np.bool_]]:
        """``F`` with one row per bounded variable appended, for solvers with two-sided rows
        ``l <= C x <= u``: ``C``, the fixed lower and upper row bounds ``l``, ``u`` (the first
        ``len(g0)`` entries of ``u`` are ``g(p)``, to be filled per step), and which appended rows
        have a finite upper and a finite lower bound (for :func:`two_sided_duals`). 30 + 2
        rows here instead of 60 + 2 one-sided ones."""
        bounded = np.isfinite(self.lb) | np.isfinite(self.ub)
        C = np.vstack([self.F, np.eye(self.n)[bounded]])
        lb, ub = self.lb[bounded], self.ub[bounded]
        low = np.r_[np.full(len(self.g0), -INF), np.where(np.isfinite(lb), lb, -INF)]
        up = np.r_[self.g0, np.where(np.isfinite(ub), ub, INF)]
        return C, low, up, np.isfinite(ub), np.isfinite(lb)

    def vectors(self, p: Array) -> tuple[Array, Array, Array]:
        """``q(p)``, ``b(p)``, ``g(p)``."""
        return self.q0 + self.Mq @ p, self.b0 + self.Mb @ p, self.g0 + self.Mg @ p


class StackedMap:
    """``[q; b; g] = c + M p`` as one stacked mat-vec into a reused buffer: the hot path's form of
    :meth:`CompiledQP.vectors` (one BLAS call, one in-place add and no allocation instead of three
    mat-vecs, three adds and six allocations). The caller writes the parameter values into the
    buffer :attr:`p` and calls :meth:`evaluate` (``__call__(p)`` copies ``p`` in first). The
    returned ``q``, ``b``, ``g`` are views into the buffer, valid until the next call.

    Not folded into one product ``[M c] [p; 1]``: that saves one in-place add (0.3 us) but sums
    the constant in a different order, and the solvers' answers then move by up to 1e-11 (PIQP),
    and OSQP at its default eps 1e-3 by up to 2 mU/min (another stopping point), measured.
    """

    def __init__(self, qp: CompiledQP) -> None:
        self.M = np.ascontiguousarray(np.vstack([qp.Mq, qp.Mb, qp.Mg]))
        self.c = np.r_[qp.q0, qp.b0, qp.g0]
        self.p = np.zeros(self.M.shape[1])
        self.buf = np.empty_like(self.c)
        nq, nb = len(qp.q0), len(qp.b0)
        self.q, self.b, self.g = self.buf[:nq], self.buf[nq : nq + nb], self.buf[nq + nb :]
        self.views = (self.q, self.b, self.g)

    def evaluate(self) -> tuple[Array, Array, Array]:
        """``q``, ``b``, ``g`` at the parameter values in :attr:`p`."""
        buf = self.buf
        self.M.dot(self.p, out=buf)  # the method: the same BLAS call as np.dot, 0.1 us less dispatch
        buf += self.c
        return self.views

    def __call__(self, p: Array) -> tuple[Array, Array, Array]:
        """``q``, ``b``, ``g`` at the parameter values ``p``."""
        self.p[:] = p
        return self.evaluate()


def _data(problem: cp.Problem) -> dict[str, Any]:
    # cvxpy imported here, where the problem is compiled, not with the module (see study.control.cftoc)
    import cvxpy as cp

    data, _, _ = problem.get_problem_data(cp.OSQP)  # the QP form, shared by all QP solvers
    return dict(data)


def _dense(m: Any) -> Array:
    import scipy.sparse as sp

    out: Array = np.asarray(m.toarray() if sp.issparse(m) else m, dtype=np.float64)  # type: ignore[attr-defined]
    return out


#: compiled QPs by the digest of the problem's definition (see :func:`compile_qp`); a few, for a
#: process that runs patients or settings one after another
_COMPILED: dict[str, CompiledQP] = {}
_COMPILED_MAX = 64


def compile_qp(cftoc: CFTOC, seed: int = 0) -> CompiledQP:
    """Read the QP and its affine parameter map out of ``cftoc.problem`` (see module docstring).

    Once per distinct problem: the 2 + dim p calls to cvxpy cost about 0.15 s, a tenth of a 7-day
    GP-MPC run, and every run builds its CFTOC anew; importing cvxpy to make them costs a new
    process about 1.1 s more. The answer is a deterministic function of the problem's definition
    (:meth:`study.control.cftoc.CFTOC.definition_digest`, with ``seed``, the affine check's
    point), of this module's source and of the process's floating point
    (:func:`study.control.qp_cache.key`), so it is kept under that key in this process and on
    disk (:mod:`study.control.qp_cache`), and a problem with the same key gets the same arrays (a
    copy), bit for bit, without cvxpy. A problem compiled afresh leaves its parameters at the
    affine check's random point.
    """
    key = qp_cache.key(cftoc.definition_digest(), seed, compiler=SOURCE_DIGEST)
    cached = _COMPILED.get(key)
    if cached is None:
        stored = qp_cache.load(key)
        cached = _from_arrays(stored) if stored is not None else None
        if cached is None:
            cached = _read_map(cftoc, seed)
            qp_cache.store(key, _to_arrays(cached))
        if len(_COMPILED) >= _COMPILED_MAX:
            _COMPILED.pop(next(iter(_COMPILED)))
        _COMPILED[key] = cached
    arrays = {f: getattr(cached, f).copy() for f in _ARRAY_FIELDS}
    return CompiledQP(n_params=cached.n_params, **arrays)


_ARRAY_FIELDS = ("P", "A", "F", "q0", "Mq", "b0", "Mb", "g0", "Mg", "u_index", "lb", "ub")


def _to_arrays(qp: CompiledQP) -> dict[str, npt.NDArray[np.generic]]:
    return {**{f: getattr(qp, f) for f in _ARRAY_FIELDS}, "n_params": np.asarray(qp.n_params)}


def _from_arrays(stored: dict[str, npt.NDArray[np.generic]]) -> CompiledQP | None:
    """The compiled QP of a cache file, or None if the file does not hold one (a miss)."""
    if set(stored) != {*_ARRAY_FIELDS, "n_params"}:
        return None
    a: dict[str, Any] = {f: stored[f] for f in _ARRAY_FIELDS}
    floats = [f for f in _ARRAY_FIELDS if f != "u_index"]
    if a["u_index"].dtype != np.int64 or any(a[f].dtype != np.float64 for f in floats):
        return None
    n, k = a["P"].shape[0], int(stored["n_params"])
    shapes = [a["P"].shape == (n, n), a["lb"].shape == a["ub"].shape == (n,)]
    shapes += [a[m].shape == (len(a[v]), k) for m, v in (("Mq", "q0"), ("Mb", "b0"), ("Mg", "g0"))]
    shapes += [a["A"].shape[1:] == a["F"].shape[1:] == (n,), len(a["q0"]) == n]
    return CompiledQP(n_params=k, **a) if all(shapes) else None


def _read_map(cftoc: CFTOC, seed: int) -> CompiledQP:
    """:func:`compile_qp`'s work, through cvxpy: the matrices at ``p = 0`` and the map column by
    column (cvxpy's problem data with the parameters set to each unit vector)."""
    params = [cftoc.x0, cftoc.w]
    sizes = [p.size for p in params]
    k = sum(sizes)

    def at(p: Array) -> dict[str, Any]:
        off = 0
        for par, size in zip(params, sizes, strict=True):
            par.value = p[off : off + size].reshape(par.shape)
            off += size
        return _data(cftoc.problem)

    base = at(np.zeros(k))
    P, A, F = _dense(base["P"]), _dense(base["A"]), _dense(base["F"])
    q0, b0, g0 = (np.asarray(base[key], dtype=float) for key in ("q", "b", "G"))
    Mq, Mb, Mg = np.zeros((len(q0), k)), np.zeros((len(b0), k)), np.zeros((len(g0), k))
    for i in range(k):
        e = np.zeros(k)
        e[i] = 1.0
        d = at(e)
        if not (np.array_equal(_dense(d["P"]), P) and np.array_equal(_dense(d["F"]), F)):
            raise RuntimeError("the CFTOC's matrices depend on a parameter: no fixed-matrix fast path")
        Mq[:, i] = d["q"] - q0
        Mb[:, i] = d["b"] - b0
        Mg[:, i] = d["G"] - g0
    # check the map is affine where it matters: at a random point
    p = np.random.default_rng(seed).normal(size=k)
    d = at(p)
    for got, want in ((d["q"], q0 + Mq @ p), (d["b"], b0 + Mb @ p), (d["G"], g0 + Mg @ p)):
        if not np.allclose(got, want, rtol=1e-10, atol=1e-9):
            raise RuntimeError("cvxpy's parameter map is not affine")
    param_prob = base["param_prob"]
    col = param_prob.var_id_to_col[cftoc.u.id]
    u_index = np.arange(col, col + cftoc.u.size)
    # Rows of F that bound a single variable with a parameter-free right-hand side become variable
    # bounds, so that solvers with native box handling (ProxQP l_box/u_box, PIQP x_l/x_u, DAQP's
    # simple bounds) get the structure instead of 2 x 30 general rows.
    n = P.shape[0]
    lb, ub = np.full(n, -np.inf), np.full(n, np.inf)
    keep = np.ones(len(g0), dtype=bool)
    for i, row in enumerate(F):
        nz = np.flatnonzero(row)
        if len(nz) == 1 and not Mg[i].any():
            j, a = nz[0], row[nz[0]]
            if a > 0:
                ub[j] = min(ub[j], g0[i] / a)
            else:
                lb[j] = max(lb[j], g0[i] / a)
            keep[i] = False
    return CompiledQP(
        P=P, A=A, F=F[keep], q0=q0, Mq=Mq, b0=b0, Mb=Mb, g0=g0[keep], Mg=Mg[keep], u_index=u_index,
        n_params=k, lb=lb, ub=ub,
    )  # fmt: skip


@dataclass(kw_only=True)
class NativeResult:
    """A native solve: primal ``x``, duals ``y`` (equalities) and the inequality duals as parts
    (``z_parts``, joined on demand by :attr:`z`, so that the hot path does not pay for them), whether
    the solver reported success, its status text, its own solve time (s) and iterations."""

    x: Array
    y: Array
    z_parts: tuple[Array, ...]
    ok: bool
    status: str
    solver_time_s: float
    iterations: int
    #: turns ``z_parts`` into the one-sided convention, if the solver's differs (two-sided rows)
    dual_map: Callable[[tuple[Array, ...]], tuple[Array, ...]] | None = None

    @property
    def z(self) -> Array:
        """Inequality duals in the order of :meth:`CompiledQP.general_with_bounds`'s rows."""
        parts = self.dual_map(self.z_parts) if self.dual_map is not None else self.z_parts
        return np.concatenate(parts)


def two_sided_duals(
    n_general: int, up_rows: npt.NDArray[np.bool_], lo_rows: npt.NDArray[np.bool_]
) -> Callable[[tuple[Array, ...]], tuple[Array, ...]]:
    """The :attr:`NativeResult.dual_map` of the two-sided rows of :meth:`CompiledQP.two_sided`:
    ProxQP's and OSQP's multiplier of such a row is positive at its upper and negative at its lower
    bound; the residuals want one nonnegative multiplier per one-sided row."""

    def one_sided(parts: tuple[Array, ...]) -> tuple[Array, ...]:
        z = parts[0]
        box = z[n_general:]
        return z[:n_general], np.maximum(box[up_rows], 0.0), np.maximum(-box[lo_rows], 0.0)

    return one_sided


#: what :meth:`NativeAdapter.run` returns: whether the solver reported success, its primal solution
#: (the solver's own buffer or its fresh return value: valid until the next run), its own solve
#: time (s) and its iteration count
Run = tuple[bool, Array, float, int]


class NativeAdapter(Protocol):
    """One solver behind the fast path: ``setup(qp, settings)`` once; per step ``load(q, b, g)``
    (the data that change), ``run(warm)`` (the solve call) and, only when asked for, ``result()``
    (the full answer, duals included, copied out of the solver). ``solve`` is the three in a row."""

    name: str

    def setup(self, qp: CompiledQP, settings: dict[str, Any]) -> None:
        """Set the solver up once for ``qp`` with the generic ``settings``."""
        ...

    def load(self, q: Array, b: Array, g: Array) -> None:
        """Hand this step's vectors to the solver: only the ones that change between steps (the
        matrices and the variable bounds are the set-up's)."""
        ...

    def run(self, warm: Array | None) -> Run:
        """Solve the loaded problem (from ``warm`` where the solver takes it)."""
        ...

    def result(self) -> NativeResult:
        """The last run's answer, copied (valid after the next run)."""
        ...

    def solve(self, q: Array, b: Array, g: Array, warm: Array | None) -> NativeResult:
        """Update the vectors ``q``, ``b``, ``g``, solve (from ``warm`` where the solver takes it)."""
        self.load(q, b, g)
        self.run(warm)
        return self.result()


class ProxQPAdapter(NativeAdapter):
    """Dense ProxQP with the bounds as two-sided rows ``l <= C x <= u`` (one row per input, not two:
    measured 44 instead of 58 us of solver time per warm solve). Not ProxQP's box mode: proxsuite
    0.8's warm start with box constraints checks the inequality duals against ``n_in`` but stores
    ``n_in + n`` of them, and a shifted warm start then corrupts the heap (seen here: "free():
    invalid pointer"); box mode with a primal-only warm start takes 7 instead of 4 iterations."""

    name = "PROXQP"

    def setup(self, qp: CompiledQP, settings: dict[str, Any]) -> None:
        """Set the solver up once for ``qp`` with the generic ``settings``."""
        import proxsuite

        C, low, self._u_buf, up_rows, lo_rows = qp.two_sided()
        n, p, m = qp.n, qp.A.shape[0], C.shape[0]
        mg = len(qp.g0)
        self.s = proxsuite.proxqp.dense.QP(n, p, m)
        q, b, g = qp.vectors(np.zeros(qp.n_params))
        self._u_buf[:mg] = g
        mu = {k: settings[k] for k in ("mu_in", "mu_eq") if k in settings}
        self.s.init(H=qp.P, g=q, A=qp.A if p else None, b=b if p else None, C=C, l=low, u=self._u_buf, **mu)
        if "mu_in" in mu:
            self.s.settings.default_mu_in = mu["mu_in"]
        if "mu_eq" in mu:
            self.s.settings.default_mu_eq = mu["mu_eq"]
        self.s.settings.compute_timings = True
        self.s.settings.eps_abs = settings.get("eps_abs", 1e-8)
        self.s.settings.eps_rel = 0.0
        if "eps_abs" in settings:
            self.s.settings.check_duality_gap = True
            self.s.settings.eps_duality_gap_abs = settings["eps_abs"]
            self.s.settings.eps_duality_gap_rel = settings["eps_abs"]
        self.s.settings.initial_guess = proxsuite.proxqp.InitialGuess.WARM_START
        self._solved = proxsuite.proxqp.QPSolverOutput.PROXQP_SOLVED
        # proxsuite's results are live views of its own buffers (allocated once, in the
        # constructor), taken here once: in the closed loop each attribute access across the binding
        # costs 2-3 us, measured.
        r = self.s.results
        self._x_view, self._y_view, self._z_view, self._info = r.x, r.y, r.z, r.info
        # the duals of the previous solve, the next warm start (copies: the solve overwrites the
        # views while it reads its warm start)
        self._y = np.zeros(p)
        self._z = np.zeros(m)
        self._p, self._mg = p, mg
        self._ok = False
        self._one_sided = two_sided_duals(self._mg, up_rows, lo_rows)

    def load(self, q: Array, b: Array, g: Array) -> None:
        """``q`` and the upper row bounds (``g``, then the fixed input bounds); ``b`` if any."""
        u = self._u_buf
        u[: self._mg] = g
        if self._p:
            self.s.update(g=q, b=b, u=u)
        else:
            self.s.update(g=q, u=u)

    def run(self, warm: Array | None) -> Run:
        """Solve, warm-started from ``warm`` and the previous duals."""
        if warm is not None:
            self.s.solve(warm, self._y, self._z)
        else:
            self.s.solve()
        info = self._info
        ok = self._ok = info.status == self._solved
        # the duals are the next step's warm start
        self._y, self._z = self._y_view.copy(), self._z_view.copy()
        return ok, self._x_view, info.solve_time * 1e-6, info.iter

    def result(self) -> NativeResult:
        """The last run's answer, copied."""
        info = self._info
        status = "PROXQP_SOLVED" if self._ok else str(info.status).split(".")[-1]
        return NativeResult(x=self._x_view.copy(), y=self._y, z_parts=(self._z,), ok=self._ok, status=status,
                            solver_time_s=info.solve_time * 1e-6, iterations=info.iter,
                            dual_map=self._one_sided)  # fmt: skip


class PIQPAdapter(NativeAdapter):
    """Dense PIQP with native variable bounds (``x_l``, ``x_u``); ``settings["bounds"] = "rows"``
    passes them as inequality rows instead, which is how cvxpy hands them to PIQP."""

    name = "PIQP"

    def setup(self, qp: CompiledQP, settings: dict[str, Any]) -> None:
        """Set the solver up once for ``qp`` with the generic ``settings``."""
        import piqp

        self._piqp = piqp
        self.s = piqp.DenseSolver()
        self.s.settings.compute_timings = True
        for key in ("eps_abs", "eps_rel"):
            if key in settings:
                setattr(self.s.settings, key, settings[key])
                setattr(self.s.settings, key.replace("eps_", "eps_duality_gap_"), settings[key])
                self.s.settings.check_duality_gap = True
        q, b, g = qp.vectors(np.zeros(qp.n_params))
        p = qp.A.shape[0]
        self._p = p
        self._rows = settings.get("bounds") == "rows"
        if self._rows:
            F, g0, _ = qp.general_with_bounds()
            self._bounds = g0[len(qp.g0) :]
            self._h = np.r_[g, self._bounds]
            lb = ub = None
            self._up = self._lo = np.zeros(qp.n, dtype=bool)
        else:
            F, self._h, lb, ub = qp.F, g, qp.lb, qp.ub
            self._up, self._lo = np.isfinite(qp.ub), np.isfinite(qp.lb)
        self.s.setup(P=np.asfortranarray(qp.P), c=q, A=np.asfortranarray(qp.A) if p else None,
                     b=b if p else None, G=np.asfortranarray(F), h_l=None, h_u=self._h.copy(), x_l=lb,
                     x_u=ub)  # fmt: skip
        # live views of PIQP's result buffers, read once (as for ProxQP: binding accesses are the
        # fast path's overhead in the closed loop)
        r = self.s.result
        self._views = (r.x, r.y, r.z_u, r.z_l, r.z_bu, r.z_bl)
        self._x_view = r.x
        self._info = r.info
        self._solved = piqp.PIQP_SOLVED
        self._status = None

    def load(self, q: Array, b: Array, g: Array) -> None:
        """``c = q`` and ``h_u``: ``g`` itself with native bounds (the bounds are fixed), or ``g``
        followed by the bounds as rows; ``b`` if any."""
        if self._rows:
            h = self._h
            h[: len(g)] = g
        else:
            h = g
        if self._p:
            self.s.update(c=q, b=b, h_u=h)
        else:
            self.s.update(c=q, h_u=h)

    def run(self, warm: Array | None) -> Run:
        """Solve (interior point: no warm start)."""
        status = self._status = self.s.solve()
        info = self._info
        return status == self._solved, self._x_view, info.solve_time, info.iter

    def result(self) -> NativeResult:
        """The last run's answer, copied; the bound duals joined only when asked for."""
        x, y, z_u, z_l, z_bu, z_bl = self._views
        ok = self._status == self._solved
        z = (z_u - z_l, z_bu[self._up], z_bl[self._lo])
        info = self._info
        status = "PIQP_SOLVED" if ok else str(self._status).split(".")[-1]
        return NativeResult(x=x.copy(), y=y.copy(), z_parts=z, ok=ok, status=status,
                            solver_time_s=info.solve_time, iterations=info.iter)  # fmt: skip


class ClarabelAdapter(NativeAdapter):
    """Clarabel in conic form: ``[A; F] x + s = [b; g]`` with ``s`` in zero x nonnegative cones.

    Its own time is the ``solve()`` call timed here: Clarabel's ``solve_time`` is the total of its
    internal timers (set-up once, this solve, and a post-processing timer that grows over re-solves
    of a persistent solver), so it exceeds the wall time of the call.
    """

    name = "CLARABEL"

    def setup(self, qp: CompiledQP, settings: dict[str, Any]) -> None:
        """Set the solver up once for ``qp`` with the generic ``settings``."""
        self.reported_solve_time_s = math.nan
        import clarabel
        import scipy.sparse as sp

        self._clarabel = clarabel
        st = clarabel.DefaultSettings()
        st.verbose = False
        for src, dst in (("eps_abs", "tol_gap_abs"), ("eps_rel", "tol_gap_rel"), ("eps_abs", "tol_feas")):
            if src in settings:
                setattr(st, dst, settings[src])
        F, g0, _ = qp.general_with_bounds()
        self._bounds = g0[len(qp.g0) :]
        self._p, self._m = qp.A.shape[0], F.shape[0]
        q, b, g = qp.vectors(np.zeros(qp.n_params))
        cones = ([clarabel.ZeroConeT(self._p)] if self._p else []) + [clarabel.NonnegativeConeT(self._m)]
        self._b_buf = np.r_[b, g, self._bounds]
        self.s = clarabel.DefaultSolver(sp.csc_matrix(np.triu(qp.P)), q, sp.csc_matrix(np.vstack([qp.A, F])),
                                        self._b_buf.copy(), cones, st)  # fmt: skip
        self._r: Any = None
        self._solve_s = math.nan

    def load(self, q: Array, b: Array, g: Array) -> None:
        """``q`` and ``[b; g; bounds]``."""
        buf = self._b_buf
        buf[: self._p] = b
        buf[self._p : self._p + len(g)] = g
        self.s.update(q=q, b=buf)

    def run(self, warm: Array | None) -> Run:
        """Solve (interior point: no warm start), timing the call."""
        t0 = time.perf_counter()
        r = self._r = self.s.solve()
        solve_s = self._solve_s = time.perf_counter() - t0
        self.reported_solve_time_s = r.solve_time  # Clarabel's own figure, for the report
        return str(r.status) == "Solved", np.asarray(r.x), solve_s, r.iterations

    def result(self) -> NativeResult:
        """The last run's answer (Clarabel returns fresh arrays)."""
        r = self._r
        z = np.asarray(r.z)
        return NativeResult(x=np.asarray(r.x), y=z[: self._p], z_parts=(z[self._p :],),
                            ok=str(r.status) == "Solved", status=str(r.status), solver_time_s=self._solve_s,
                            iterations=int(r.iterations))  # fmt: skip


class OSQPAdapter(NativeAdapter):
    """OSQP with the bounds as two-sided rows (:meth:`CompiledQP.two_sided`), as for ProxQP."""

    name = "OSQP"

    def setup(self, qp: CompiledQP, settings: dict[str, Any]) -> None:
        """Set the solver up once for ``qp`` with the generic ``settings``."""
        import osqp
        import scipy.sparse as sp

        C, low, up, up_rows, lo_rows = qp.two_sided()
        self._p, self._mg = qp.A.shape[0], len(qp.g0)
        q, b, g = qp.vectors(np.zeros(qp.n_params))
        self.s = osqp.OSQP()
        opts: dict[str, Any] = {"verbose": False, "warm_starting": True, "polishing": True}
        if "eps_abs" in settings:
            opts |= {"eps_abs": settings["eps_abs"], "eps_rel": settings.get("eps_rel", settings["eps_abs"]),
                     "max_iter": 100_000}  # fmt: skip
        self._l_buf = np.r_[b, low]
        self._u_buf = np.r_[b, up]
        self._u_buf[self._p : self._p + self._mg] = g
        rows = sp.csc_matrix(np.vstack([qp.A, C]))
        self.s.setup(sp.csc_matrix(qp.P), q, rows, self._l_buf.copy(), self._u_buf.copy(), **opts)
        self._yw: Array | None = None
        self._one_sided = two_sided_duals(self._mg, up_rows, lo_rows)
        self._r: Any = None

    def load(self, q: Array, b: Array, g: Array) -> None:
        """``q`` and the upper bounds; the lower bounds only if there are equalities (the rest of
        them are the fixed input bounds)."""
        lo, up = self._l_buf, self._u_buf
        p = self._p
        up[p : p + self._mg] = g
        if p:
            lo[:p] = b
            up[:p] = b
            self.s.update(q=q, l=lo, u=up)
        else:
            self.s.update(q=q, u=up)

    def run(self, warm: Array | None) -> Run:
        """Solve, warm-started from ``warm`` and the previous duals."""
        if warm is not None and self._yw is not None:
            self.s.warm_start(x=warm, y=self._yw)
        r = self._r = self.s.solve()
        info = r.info
        ok = info.status == "solved"
        self._yw = np.array(r.y) if ok else None
        return ok, np.asarray(r.x), info.solve_time, info.iter

    def result(self) -> NativeResult:
        """The last run's answer (OSQP returns fresh arrays)."""
        r = self._r
        y = np.asarray(r.y)
        p = self._p
        return NativeResult(x=np.asarray(r.x), y=y[:p], z_parts=(y[p:],), ok=r.info.status == "solved",
                            status=str(r.info.status), solver_time_s=float(r.info.solve_time),
                            iterations=int(r.info.iter), dual_map=self._one_sided)  # fmt: skip


class DAQPAdapter(NativeAdapter):
    """DAQP's reusable workspace (``daqp.Model``): set up once, ``update(f, bupper)`` per step
    (the lower bounds are fixed here, with no equalities). Simple bounds are the first ``n`` entries
    of the bound vectors (DAQP's convention when the constraint matrix has fewer rows than bounds),
    then equalities, then ``F``. As a dual active-set method it warm-starts from its previous
    working set by itself."""

    name = "DAQP"

    def setup(self, qp: CompiledQP, settings: dict[str, Any]) -> None:
        """Set the solver up once for ``qp`` with the generic ``settings``."""
        import daqp

        self._p, self._m, self._n = qp.A.shape[0], qp.F.shape[0], qp.n
        sense = np.zeros(self._n + self._p + self._m, dtype=np.intc)
        sense[self._n : self._n + self._p] = 5  # equality constraints in DAQP's sense flags
        self._up_buf = np.r_[np.minimum(qp.ub, 1e30), np.zeros(self._p + self._m)]
        self._lo_buf = np.r_[np.maximum(qp.lb, -1e30), np.zeros(self._p), np.full(self._m, -1e30)]
        q, b, g = qp.vectors(np.zeros(qp.n_params))
        self._fill(b, g)
        self.s = daqp.Model()
        self.s.setup(np.ascontiguousarray(qp.P), q, np.ascontiguousarray(np.vstack([qp.A, qp.F])),
                     self._up_buf, self._lo_buf, sense)  # fmt: skip
        if "eps_abs" in settings:
            self.s.settings = {
                **self.s.settings,
                # primal only: DAQP's dual tolerance (1e-12 by default) is tighter than any eps asked
                "primal_tol": settings["eps_abs"],
            }
        self._up, self._lo = np.isfinite(qp.ub), np.isfinite(qp.lb)
        self._ret: Any = None

    def _fill(self, b: Array, g: Array) -> None:
        n, p = self._n, self._p
        self._up_buf[n : n + p] = b
        self._lo_buf[n : n + p] = b
        self._up_buf[n + p :] = g

    def load(self, q: Array, b: Array, g: Array) -> None:
        """``f = q`` and the upper bounds; the lower bounds only if there are equalities."""
        if self._p:
            self._fill(b, g)
            self.s.update(f=q, bupper=self._up_buf, blower=self._lo_buf)
        else:
            self._up_buf[self._n :] = g
            self.s.update(f=q, bupper=self._up_buf)

    def run(self, warm: Array | None) -> Run:
        """Solve (DAQP keeps its working set from the previous solve)."""
        ret = self._ret = self.s.solve()
        x, _, flag, info = ret
        return flag == 1, x, info["solve_time"], info["iterations"]

    def result(self) -> NativeResult:
        """The last run's answer (DAQP returns fresh arrays)."""
        x, _, flag, info = self._ret
        lam = np.asarray(info["lam"])
        n, p = self._n, self._p
        box = lam[:n]
        z = (lam[n + p :], np.maximum(box[self._up], 0.0), np.maximum(-box[self._lo], 0.0))
        return NativeResult(x=np.asarray(x), y=lam[n : n + p], z_parts=z, ok=flag == 1,
                            status=f"exitflag {flag}", solver_time_s=float(info["solve_time"]),
                            iterations=int(info["iterations"]))  # fmt: skip


ADAPTERS: dict[str, Callable[[], NativeAdapter]] = {
    "PROXQP": ProxQPAdapter,
    "PIQP": PIQPAdapter,
    "CLARABEL": ClarabelAdapter,
    "OSQP": OSQPAdapter,
    "DAQP": DAQPAdapter,
}


if tuple(ADAPTERS) != NATIVE_SOLVERS:
    raise RuntimeError("the native adapters and cftoc.NATIVE_SOLVERS must list the same solvers")


def available() -> list[str]:
    """Adapters whose solver package imports."""
    import importlib

    mods = {"PROXQP": "proxsuite", "PIQP": "piqp", "CLARABEL": "clarabel", "OSQP": "osqp", "DAQP": "daqp"}
    out = []
    for name, mod in mods.items():
        try:
            importlib.import_module(mod)
        except ImportError:
            continue
        out.append(name)
    return out


def residuals(
    qp: CompiledQP, q: Array, b: Array, g: Array, *, res: NativeResult
) -> tuple[float, float, float]:
    """Primal residual, dual residual and duality gap of a returned point, computed from the QP data
    (as qpbenchmark does), with the bounds as rows (:meth:`CompiledQP.general_with_bounds`):
    ``max(|Ax - b|, (Fx - g)+)``, ``|Px + q + A'y + F'z|_inf`` and ``|x'Px + q'x + b'y + g'z|``."""
    F, g0, _ = qp.general_with_bounds()
    g_all = np.r_[g, g0[len(qp.g0) :]]
    x, y, z = res.x, res.y, res.z
    prim = max(float(np.max(np.abs(qp.A @ x - b), initial=0.0)), float(np.max(F @ x - g_all, initial=0.0)))
    dual = float(np.max(np.abs(qp.P @ x + q + qp.A.T @ y + F.T @ z)))
    gap = abs(float(x @ qp.P @ x + q @ x + b @ y + g_all @ z))
    return max(prim, 0.0), dual, gap


class NativeCFTOC:
    """The native fast path: a :class:`study.control.cftoc.CFTOCBackend` compiled from the cvxpy
    problem, solving through a native adapter.

    ``solve_raw(x0, w)`` evaluates the compiled parameter map, updates the solver, warm-starts it
    from the previous solution shifted by one step and solves; ``solve`` checks the answer with
    :func:`study.control.cftoc.checked`, as the cvxpy path does.

    Parameters
    ----------
    cftoc : CFTOC
        The problem (its definition and its configuration).
    solver : str, optional
        Adapter to use; default the problem's ``cfg.solver``.
    settings : dict, optional
        Generic adapter settings (:data:`study.control.cftoc.NATIVE_OPTIONS`); default the
        problem's ``cfg.solver_options``.
    """

    def __init__(
        self, cftoc: CFTOC, solver: str | None = None, settings: dict[str, Any] | None = None
    ) -> None:
        self.cftoc = cftoc
        self.solver = cftoc.cfg.solver if solver is None else solver
        self.settings = dict(cftoc.cfg.solver_options) if settings is None else dict(settings)
        if self.solver not in ADAPTERS:
            raise InputError(
                "cftoc.solver",
                f"no native adapter for {self.solver!r}; native solvers: {', '.join(ADAPTERS)}",
            )
        self.last_vectors: tuple[Array, Array, Array] | None = None
        self.qp = compile_qp(cftoc)
        self._map = StackedMap(self.qp)
        self.adapter = ADAPTERS[self.solver]()
        self.adapter.setup(self.qp, self.settings)
        self._warm: Array | None = None
        self._nx = NX
        self._k = self.qp.n_params
        n_u = len(self.qp.u_index)
        self._shift = np.arange(self.qp.n)
        ui = self.qp.u_index
        self._shift[ui[: n_u - 1]] = ui[1:]
        # u is one contiguous block of cvxpy's variable vector, so a slice (no fancy indexing)
        if not np.array_equal(ui, np.arange(ui[0], ui[0] + n_u)):
            raise RuntimeError("cvxpy placed u non-contiguously")
        self._u_slice = slice(int(ui[0]), int(ui[0]) + n_u)
        # the last solve's full answer, copied out of the solver on first access (see `last`)
        self._last: NativeResult | None = None
        self._has_last = False

    @property
    def cfg(self) -> CFTOCConfig:
        """The problem's settings."""
        return self.cftoc.cfg

    @property
    def last(self) -> NativeResult | None:
        """The last solve's full answer (primal, duals, status; None before the first solve and
        after a solver error), copied out of the solver when first asked for after that solve:
        the controller never asks, so the hot path does not pay for the duals' copies."""
        if self._last is None and self._has_last:
            self._last = self.adapter.result()
        return self._last

    def solve_raw(self, x0: Array, w: Array) -> RawSolve:
        """One native solve for state ``x0`` (12,) and disturbance prediction ``w`` (N,)."""
        t0 = time.perf_counter()
        m = self._map
        p = m.p
        p[: self._nx] = x0
        p[self._nx : self._k] = w
        q, b, g = m.evaluate()
        self._last, self._has_last = None, False
        try:
            ad = self.adapter
            ad.load(q, b, g)
            ok, x, solver_s, iters = ad.run(self._warm)
        except (ValueError, RuntimeError, ArithmeticError) as exc:
            self._warm = None
            return RawSolve(None, False, f"solver_error: {exc}", time.perf_counter() - t0, math.nan, -1)
        self._has_last = True
        self.last_vectors = m.views
        u = x[self._u_slice].copy()
        # a NaN or inf anywhere in u makes u'u non-finite (so does |u| > 1e154, far beyond u_max):
        # no warm start from such a point
        self._warm = x[self._shift] if ok and math.isfinite(u.dot(u)) else None
        wall = time.perf_counter() - t0
        if ok:
            return RawSolve(u, True, "optimal", wall, solver_s, iters)
        return RawSolve(u, False, f"native: {self.last.status}", wall, solver_s, iters)  # type: ignore[union-attr]

    def solve(self, x0: Array, w: Array) -> CFTOCSolution:
        """Solve for state ``x0`` (12,) and disturbance prediction ``w`` (N,)."""
        return checked(self.solve_raw(x0, w), self.cftoc.cfg.N)


def native_backend(problem: CFTOC) -> NativeCFTOC:
    """The native fast path for ``problem`` (its solver and options), as a backend factory."""
    return NativeCFTOC(problem)
