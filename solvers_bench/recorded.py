"""Recorded closed-loop CFTOC steps: the ``(x0, w)`` of every solve of one closed-loop run, with the
problem they were solved on, so that other solvers (generated code, qpbenchmark's harness) can be
timed and checked on exactly the QPs the loop posed.

The run uses the high-accuracy reference (native Clarabel, eps 1e-9), so its trajectory is the one
every other solver is compared against (|u - u_ref| and the clinical divergence columns).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np

from solvers_bench.profiles import native_settings
from study.common.errors import InputError
from study.control.cftoc import CFTOC, CFTOCBackend, CFTOCSolution, RawSolve
from study.control.mpc import ControllerConfig
from study.control.native import NativeCFTOC
from study.safety.layer import SafetyConfig
from study.sim.loop import ClosedLoopConfig, ClosedLoopResult, run_closed_loop

Array = np.ndarray


@dataclass
class Recorder:
    """Passes every solve through to ``inner`` and keeps its ``(x0, w)`` and the applied ``u``."""

    inner: CFTOCBackend
    problem: CFTOC
    x0: list[Array] = field(default_factory=list)
    w: list[Array] = field(default_factory=list)
    u: list[Array] = field(default_factory=list)
    solutions: list[CFTOCSolution] = field(default_factory=list)

    @property
    def cfg(self):  # type: ignore[no-untyped-def]
        """The wrapped problem's settings."""
        return self.inner.cfg

    def solve_raw(self, x0: Array, w: Array) -> RawSolve:
        """The wrapped backend's answer."""
        return self.inner.solve_raw(x0, w)

    def solve(self, x0: Array, w: Array) -> CFTOCSolution:
        """Solve, recording the step."""
        sol = self.inner.solve(x0, w)
        self.x0.append(np.array(x0, dtype=float))
        self.w.append(np.array(w, dtype=float))
        self.u.append(np.array(sol.u, dtype=float))
        self.solutions.append(sol)
        return sol


@dataclass(frozen=True)
class Recording:
    """The steps of one run: its label, the CFTOC problem (cvxpy, the single definition), the
    parameters ``x0`` (steps, 12) and ``w`` (steps, N), the reference plans ``u_ref`` (steps, N;
    NaN where the reference did not apply one) and the run's result."""

    label: str
    problem: CFTOC
    x0: Array
    w: Array
    u_ref: Array
    result: ClosedLoopResult

    def __len__(self) -> int:
        return len(self.x0)


def loop_config(scenario: str, controller: str, seed: int, days: int) -> ClosedLoopConfig:
    """The benchmark's closed loop (the paper's controller: soft terminal, no safety layer) with the
    high-accuracy reference solver."""
    return ClosedLoopConfig(
        controller=controller,  # type: ignore[arg-type]
        scenario=scenario,
        seed=seed,
        days=days,
        # the paper study's printed configuration, the benchmark's (its model and set point)
        controller_settings=ControllerConfig(model="paper", reference_mg_dl=122.0),
        safety=SafetyConfig(enabled=False),
    ).with_cftoc(solver="CLARABEL", path="native", solver_options=native_settings("high"))


def record(scenario: str = "paper", controller: str = "gp-mpc", seed: int = 1, days: int = 1) -> Recording:
    """Run the closed loop once and return every CFTOC step it solved (primary problem only)."""
    cfg = loop_config(scenario, controller, seed, days)
    holder: list[Recorder] = []

    def wrap(backend: CFTOCBackend) -> CFTOCBackend:
        problem = backend.cftoc if isinstance(backend, NativeCFTOC) else backend
        if not isinstance(problem, CFTOC):
            raise InputError("recording", f"cannot record a {type(backend).__name__} backend")
        holder.append(Recorder(backend, problem))
        return holder[-1]

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = run_closed_loop(cfg, wrap_cftoc=wrap)
    rec = holder[0]
    return Recording(
        f"{scenario}/{controller}/s{seed}",
        rec.problem,
        np.array(rec.x0),
        np.array(rec.w),
        np.array(rec.u),
        res,
    )
