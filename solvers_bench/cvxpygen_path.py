"""The code generator an MPC user would pick instead of a hand-written fast path: cvxpygen.

C code is generated from the CFTOC's own cvxpy problem (``CFTOC(...).problem``, the single
definition of the QP), compiled by the benchmark into ``build/cvxpygen/`` and called through the
compiled Python module, the fastest way cvxpygen offers from Python (its ``solve(method='CPG')``
adds cvxpy's solution bookkeeping on top). :class:`GeneratedCFTOC` is a
:class:`study.control.cftoc.CFTOCBackend`, so it runs in the closed loop (:func:`wrap_generated`)
and on recorded steps (:func:`replay`) with the same ``checked`` success test as every other path.

Generators tried: OSQP, QOCO, Clarabel and the explicit solution PDAQP. A build that fails is
reported with the first line of its error that names the cause (:attr:`Build.reason`), not hidden.

Settings profiles: ``default`` is the generated code as it comes (a user's first build; OSQP then
stops at its own eps 1e-3, not cvxpy's 1e-5), ``high`` asks for eps 1e-9 where the generated code
exposes tolerances (the explicit solution has none: it is exact up to its region lookup).
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib.machinery
import importlib.util
import io
import math
import os
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

from study.control.cftoc import CFTOC, CFTOCBackend, CFTOCConfig, CFTOCSolution, RawSolve, checked

Array = np.ndarray

#: our solver name -> cvxpygen's ``solver`` argument
GENERATORS = {"OSQP": "OSQP", "QOCO": "QOCO", "CLARABEL": "CLARABEL", "PDAQP": "explicit"}
EPS_HIGH = 1e-9
#: per generator and profile: the module's ``set_solver_<name>`` calls
SETTINGS: dict[str, dict[str, tuple[tuple[str, float], ...]]] = {
    "OSQP": {"high": (("eps_abs", EPS_HIGH), ("eps_rel", EPS_HIGH), ("max_iter", 200_000))},
    "QOCO": {"high": (("abstol", EPS_HIGH), ("reltol", EPS_HIGH))},
    "CLARABEL": {"high": (("tol_gap_abs", EPS_HIGH), ("tol_gap_rel", EPS_HIGH), ("tol_feas", EPS_HIGH))},
    "PDAQP": {},
}
PROFILES = ("default", "high")
BUILD_ROOT = Path("build/cvxpygen")


def _solved(solver: str, status: Any) -> bool:
    """The generated solver's own success flag: OSQP's status text, QOCO's ``QOCO_SOLVED`` (1),
    Clarabel's ``Solved`` as text or as its C enum code (1: ``ClarabelSolved`` follows
    ``ClarabelUnsolved`` = 0)."""
    if solver == "OSQP":
        return str(status) == "solved"
    if solver == "QOCO":
        return int(status) == 1
    if solver == "CLARABEL":
        return str(status) in ("Solved", "1")
    return True  # explicit solution: no status; the finiteness check in ``checked`` remains


@dataclass(frozen=True)
class Build:
    """A generated solver: the solver, its code directory, the compiled module (None if it did not
    build), the one-line reason if not, and the seconds generation and compilation took (0 if the
    build was found in place)."""

    solver: str
    code_dir: Path
    module: ModuleType | None
    reason: str
    build_s: float


def problem_key(problem: CFTOC) -> str:
    """A short hash of everything that is a constant of the generated code: the model matrices,
    basal rate, reference offset and the CFTOC settings (solver choice excluded: it does not
    change the problem). ``x0`` and ``w`` are the generated code's parameters."""
    h = hashlib.sha256()
    for arr in (problem.model.a, problem.model.b, problem.model.bk, problem.model.c):
        h.update(np.ascontiguousarray(arr, dtype=float).tobytes())
    c = problem.cfg
    h.update(
        repr(
            (
                problem.u_basal,
                problem.reference_offset,
                c.N,
                c.Q,
                c.R,
                c.u_max_mU_per_min,
                c.terminal,
                c.soft_weight,
                c.form,
            )
        ).encode()
    )
    try:
        from importlib.metadata import version

        h.update(version("cvxpygen").encode())
    except ImportError:  # pragma: no cover - metadata is stdlib
        pass
    return h.hexdigest()[:12]


def _load(code_dir: Path) -> ModuleType | None:
    """Import ``cpg_module`` from ``code_dir`` by file (not by package name: each build has its
    own directory, all with a module of that name)."""
    found = sorted(code_dir.glob("cpg_module*.so")) + sorted(code_dir.glob("cpg_module*.pyd"))
    if not found:
        return None
    loader = importlib.machinery.ExtensionFileLoader("cpg_module", str(found[0]))
    spec = importlib.util.spec_from_file_location("cpg_module", found[0], loader=loader)
    if spec is None:
        return None
    module = importlib.util.module_from_spec(spec)
    loader.exec_module(module)
    return module


#: what a build failure's log means, where the cause is known: (solver, text in the log, one line)
KNOWN_CAUSES = (
    (
        "CLARABEL",
        "Eigen3",
        "Clarabel's generated C++ needs Eigen3 (CMake `find_package(Eigen3)`: no PyPI"
        " package provides it) and builds the Clarabel Rust crate with `cargo build` and `cargo install"
        " cbindgen`, which fetch from crates.io, not one of the registries reachable here",
    ),
    (
        "PDAQP",
        "urlopen",
        "PDAQP computes the explicit solution through juliacall, which downloads Julia and"
        " its packages at first use (juliapkg); only the package registries are reachable here",
    ),
)


def explain(solver: str, log: str) -> str:
    """The known cause of a failed build, else the first log line that names one."""
    for name, marker, why in KNOWN_CAUSES:
        if name == solver and marker in log:
            return why
    return _reason(log)


def _reason(log: str) -> str:
    """The first line of a failed build's log that names the cause."""
    lines = [ln.strip() for ln in log.splitlines() if ln.strip()]
    for i, ln in enumerate(lines):
        if "Could not find" in ln or (
            "CMake Error" in ln and i + 1 < len(lines) and "Could not" in lines[i + 1]
        ):
            return " ".join(lines[i : i + 2])[:240]
    for ln in lines:
        if "error" in ln.lower() and "subprocess" not in ln.lower():
            return ln[:240]
    return (lines[-1] if lines else "no output")[:240]


def installer() -> list[str] | None:
    """The command that builds a package into a folder with this interpreter's packages: pip if
    the environment has it, else the project's uv (the ``.venv`` that uv makes has no pip); None
    if neither is there."""
    if importlib.util.find_spec("pip") is not None:
        return [sys.executable, "-m", "pip", "install", "--disable-pip-version-check"]
    root = Path(__file__).resolve().parents[1]
    for uv in (
        root / ".tools" / "uv" / "bin" / "uv",
        *(Path(d, "uv") for d in os.environ.get("PATH", "").split(os.pathsep)),
    ):
        if uv.is_file():
            return [str(uv), "pip", "install", "--python", sys.executable]
    return None


def _compile(code_dir: Path) -> tuple[bool, str]:
    """Build the generated extension in place, as cvxpygen's own wrapper step does (pip's or uv's
    install, no build isolation: the venv's scikit-build-core, pybind11 and cmake), capturing its
    log."""
    base = installer()
    if base is None:
        log = "neither pip nor uv is available to build the generated extension"
        (code_dir / "build.log").write_text(log)
        return False, log
    cmd = [*base, "--no-build-isolation", "--no-deps", "--no-compile", "--target", ".", "."]
    # the Makefile exports UV_COMPILE_BYTECODE=1 for the venv's own install; uv refuses that
    # setting together with --no-compile, so the build's installer does not inherit it
    env = {k: v for k, v in os.environ.items() if k != "UV_COMPILE_BYTECODE"}
    proc = subprocess.run(cmd, cwd=code_dir, capture_output=True, text=True, check=False, env=env)
    log = proc.stdout + proc.stderr
    (code_dir / "build.log").write_text(log)
    return proc.returncode == 0, log


def built_in_place(problem: CFTOC, solver: str, root: Path = BUILD_ROOT) -> Build | None:
    """The build of ``solver`` for ``problem`` if it is there, without importing its module (for
    :class:`CPGMethodCFTOC`, which imports it its own way); None if it is not built."""
    code_dir = root / f"{solver.lower()}_{problem_key(problem)}"
    return Build(solver, code_dir, None, "", 0.0) if list(code_dir.glob("cpg_module*.so")) else None


def build(problem: CFTOC, solver: str, root: Path = BUILD_ROOT) -> Build:
    """Generate and compile the ``solver`` code for ``problem`` into ``root/<solver>_<key>``,
    or reuse that build if it is there (same key: same problem constants and cvxpygen version)."""
    from cvxpygen import cpg

    code_dir = root / f"{solver.lower()}_{problem_key(problem)}"
    module = _load(code_dir) if code_dir.is_dir() else None
    if module is not None:
        return Build(solver, code_dir, module, "", 0.0)
    root.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    out = io.StringIO()
    # the parameters' values become the generated code's defaults: zeros, not whatever the problem
    # last held (cvxpygen draws unseeded random values for parameters that hold none)
    problem.x0.value, problem.w.value = np.zeros(problem.x0.size), np.zeros(problem.w.size)
    try:
        with contextlib.redirect_stdout(out):
            cpg.generate_code(
                problem.problem,
                code_dir=str(code_dir),
                solver=GENERATORS[solver],
                prefix=f"{solver.lower()}_{problem_key(problem)}",
                wrapper=False,
            )
    except Exception as exc:  # any generator failure is a finding, reported in one line
        why = explain(solver, f"{type(exc).__name__}: {exc}")
        return Build(solver, code_dir, None, f"code generation failed: {why}"[:400], 0.0)
    ok, log = _compile(code_dir)
    module = _load(code_dir) if ok else None
    reason = "" if module is not None else explain(solver, log)
    return Build(solver, code_dir, module, reason, time.perf_counter() - t0)


class GeneratedCFTOC:
    """A :class:`study.control.cftoc.CFTOCBackend` solving through generated code.

    ``solve_raw`` passes ``x0`` and ``w`` to the compiled module (both flagged as updated), solves,
    and returns the plan ``u``. The wall time is that of the whole call; the solver's own time is
    the module's ``cpg_info.time`` (parameter map, data update and solve, timed in C++). Warm
    starting is the generated solver's own (OSQP keeps its last iterate; QOCO, an interior-point
    method, starts cold; the explicit solution needs none).
    """

    def __init__(self, problem: CFTOC, built: Build, profile: str = "default") -> None:
        if built.module is None:
            raise RuntimeError(f"{built.solver} did not build: {built.reason}")
        self.problem = problem
        self.solver = built.solver
        self.profile = profile
        self._m = built.module
        prefix = f"{built.solver.lower()}_{built.code_dir.name.split('_', 1)[1]}_"
        self._params = getattr(self._m, f"{prefix}cpg_params")
        self._updated = getattr(self._m, f"{prefix}cpg_updated")
        self._explicit = built.solver == "PDAQP"
        if not self._explicit:
            self._m.set_solver_default_settings()
            for name, value in SETTINGS[built.solver].get(profile, ()):
                getattr(self._m, f"set_solver_{name}")(value)

    @property
    def cfg(self) -> CFTOCConfig:
        """The problem's settings."""
        return self.problem.cfg

    def solve_raw(self, x0: Array, w: Array) -> RawSolve:
        """One generated-code solve for state ``x0`` (12,) and disturbance prediction ``w`` (N,)."""
        t0 = time.perf_counter()
        upd = self._updated()
        upd.x0 = True
        upd.w = True
        par = self._params()
        par.x0 = list(np.asarray(x0, dtype=float))
        par.w = list(np.asarray(w, dtype=float))
        res = self._m.solve(upd, par)
        u = np.asarray(res.cpg_prim.u, dtype=float)
        wall = time.perf_counter() - t0
        info = res.cpg_info
        if self._explicit:
            return RawSolve(u, True, "optimal", wall, float(info.time), -1)
        ok = _solved(self.solver, info.status)
        status = "optimal" if ok else f"cvxpygen {self.solver}: {info.status}"
        return RawSolve(u, ok, status, wall, float(info.time), int(info.iter))

    def solve(self, x0: Array, w: Array) -> CFTOCSolution:
        """Solve for state ``x0`` (12,) and disturbance prediction ``w`` (N,)."""
        return checked(self.solve_raw(x0, w), self.problem.cfg.N)


class CPGMethodCFTOC:
    """The same generated solver through cvxpygen's documented Python use: the generated
    ``cpg_solve`` registered with the cvxpy problem and called as ``Problem.solve(method='CPG')``,
    which adds cvxpy's parameter reads and solution bookkeeping to the module call.

    Its ``cpg_solver.py`` imports the module by the code directory's dotted path, so the build must
    sit under the working directory (the default ``build/cvxpygen``), and it cannot share a process
    with :class:`GeneratedCFTOC` (pybind11 refuses to register the module's types twice).
    """

    def __init__(self, problem: CFTOC, built: Build, profile: str = "default") -> None:
        if not list(built.code_dir.glob("cpg_module*")):
            raise RuntimeError(f"{built.solver} is not built in {built.code_dir}")
        if built.code_dir.is_absolute():
            raise RuntimeError("solve(method='CPG') needs the build under the working directory")
        if str(Path.cwd()) not in sys.path:
            sys.path.insert(0, str(Path.cwd()))
        module = importlib.import_module(".".join(built.code_dir.parts) + ".cpg_solver")
        self.problem = problem
        self.solver = built.solver
        problem.problem.register_solve("CPG", module.cpg_solve)
        self._kwargs = dict(SETTINGS[built.solver].get(profile, ()))

    @property
    def cfg(self) -> CFTOCConfig:
        """The problem's settings."""
        return self.problem.cfg

    def solve_raw(self, x0: Array, w: Array) -> RawSolve:
        """One ``Problem.solve(method='CPG')`` for state ``x0`` (12,) and prediction ``w`` (N,)."""
        t0 = time.perf_counter()
        self.problem.x0.value = np.asarray(x0, dtype=float)
        self.problem.w.value = np.asarray(w, dtype=float)
        self.problem.problem.solve(method="CPG", **self._kwargs)
        u = self.problem.u.value
        wall = time.perf_counter() - t0
        status = str(self.problem.problem.status)
        # QOCO's status reaches cvxpy as "<code> (for description visit ...)"
        ok = _solved(self.solver, status.split(" ", 1)[0] if self.solver == "QOCO" else status)
        stats = self.problem.problem.solver_stats
        extra = stats.extra_stats or {}
        iters = -1 if stats.num_iters is None else int(stats.num_iters)
        plan = None if u is None else np.asarray(u, dtype=float)
        label = "optimal" if ok else f"cvxpygen {self.solver}: {status}"
        return RawSolve(plan, ok, label, wall, float(extra.get("time", math.nan)), iters)

    def solve(self, x0: Array, w: Array) -> CFTOCSolution:
        """Solve for state ``x0`` (12,) and disturbance prediction ``w`` (N,)."""
        return checked(self.solve_raw(x0, w), self.problem.cfg.N)


def wrap_generated(
    solver: str, profile: str = "default", root: Path = BUILD_ROOT
) -> Callable[[CFTOCBackend], CFTOCBackend]:
    """A ``wrap_cftoc`` for :func:`study.sim.loop.run_closed_loop`: replaces each cvxpy-path
    backend the controller builds (the :class:`CFTOC` itself) by generated code for its problem."""

    def wrap(backend: CFTOCBackend) -> CFTOCBackend:
        problem = getattr(backend, "cftoc", backend)
        if not isinstance(problem, CFTOC):
            raise TypeError(f"cannot generate code for a {type(backend).__name__}")
        return GeneratedCFTOC(problem, build(problem, solver, root), profile)

    return wrap


def replay(backend: CFTOCBackend, x0: Array, w: Array, u_ref: Array) -> list[dict[str, Any]]:
    """Solve every recorded step ``(x0[k], w[k])`` in order (warm starts carry over as in the loop)
    and return per step the wall and solver time, iterations, status, whether it was applied and
    ``du = max |u - u_ref|`` (mU/min)."""
    rows = []
    for k in range(len(x0)):
        sol = backend.solve(x0[k], w[k])
        ok = sol.applied and bool(np.all(np.isfinite(u_ref[k])))
        rows.append(
            {
                "step": k,
                "wall_s": sol.wall_time_s,
                "solver_s": sol.solver_time_s,
                "iterations": sol.iterations,
                "status": sol.status,
                "applied": sol.applied,
                "du": float(np.max(np.abs(sol.u - u_ref[k]))) if ok else math.nan,
            }
        )
    return rows


def toolchain() -> str:
    """Why the generated code cannot build at all here ('' if it can): cvxpygen missing or no C
    compiler on PATH."""
    if importlib.util.find_spec("cvxpygen") is None:
        return "cvxpygen is not installed (optional dependency)"
    if not any(
        Path(d, cc).exists() for d in os.environ.get("PATH", "").split(os.pathsep) for cc in ("cc", "gcc")
    ):
        return "no C compiler (cc/gcc) on PATH"
    return ""
