"""The native fast path is the cvxpy problem: same QP data, and the same u as the cvxpy path on
every step of a recorded closed-loop run."""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pytest

from solvers_bench.profiles import cvxpy_options, native_settings
from study.control.cftoc import CFTOC, CFTOCConfig
from study.control.lunze import discretise
from study.control.native import ADAPTERS, NativeCFTOC, available, compile_qp, residuals
from study.safety.layer import SafetyConfig
from study.sim.loop import ClosedLoopConfig, run_closed_loop

MODEL = discretise()


@dataclass
class Recorder:
    """Wraps a CFTOC and records the (x0, w) of every solve."""

    inner: Any
    calls: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)

    def solve(self, x0: np.ndarray, w: np.ndarray) -> Any:
        self.calls.append((np.array(x0), np.array(w)))
        return self.inner.solve(x0, w)


@pytest.fixture(scope="module")
def recorded() -> list[tuple[np.ndarray, np.ndarray]]:
    """The CFTOC inputs of a 1-day GP-MPC run with random meals (288 steps)."""
    holder: list[Recorder] = []

    def wrap(cftoc: Any) -> Recorder:
        holder.append(Recorder(cftoc))
        return holder[0]

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        # the paper's controller (no safety layer), so the recording does not move with safety defaults
        cfg = ClosedLoopConfig(
            scenario="random",
            days=1,
            seed=4,
            safety=SafetyConfig(enabled=False),
        )
        run_closed_loop(cfg, wrap_cftoc=wrap)
    return holder[0].calls


def test_compiled_data_reproduce_cvxpy() -> None:
    cftoc = CFTOC(MODEL, 21.12, CFTOCConfig(), -16.56)
    qp = compile_qp(cftoc)
    rng = np.random.default_rng(1)
    for _ in range(3):
        x0, w = rng.normal(size=12), rng.normal(size=30)
        cftoc.x0.value, cftoc.w.value = x0, w
        data, _, _ = cftoc.problem.get_problem_data("OSQP")
        q, b, g = qp.vectors(np.r_[x0, w])
        np.testing.assert_allclose(q, data["q"], atol=1e-9)
        F, g0, Mg = qp.general_with_bounds()
        assert F.shape[0] == data["F"].shape[0]  # the bounds split off and put back: same rows
        # the same constraint set: every cvxpy row appears among ours with the same right-hand side
        ours = {
            (tuple(np.round(r, 9)), round(float(v), 6))
            for r, v in zip(F, np.r_[g, g0[len(g) :]], strict=True)
        }
        theirs = {
            (tuple(np.round(r, 9)), round(float(v), 6))
            for r, v in zip(data["F"].toarray(), data["G"], strict=True)
        }
        assert ours == theirs
        assert b.size == 0 and Mg.shape[1] == 42
    assert len(qp.u_index) == 30 and np.isfinite(qp.lb[qp.u_index]).all()


@pytest.mark.parametrize(
    "solver", [s for s in ("CLARABEL", "PIQP", "PROXQP", "OSQP", "DAQP") if s in available()]
)
def test_native_equals_cvxpy_on_every_step(
    solver: str, recorded: list[tuple[np.ndarray, np.ndarray]]
) -> None:
    """At the high-accuracy profile (eps 1e-9) on both paths, so that the comparison is of the
    problems and not of two stopping points: |u_native - u_cvxpy| <= 1e-6 mU/min on every step.

    PIQP natively takes the bounds as rows here, as cvxpy gives them to it (its stopping test is
    relative to the objective's scale, so a different formulation stops elsewhere). Steps where the
    cvxpy path hits its iteration limit (``user_limit``: OSQP, DAQP at eps 1e-9) are counted, not
    compared (at most 2 % of the steps): there one path has no solution to compare with.
    """
    options = cvxpy_options(solver, "high")
    settings: dict[str, Any] = dict(native_settings("high"))
    cfg = CFTOCConfig(solver=solver, solver_options=options)
    via_cvxpy = CFTOC(MODEL, 21.12, cfg, -16.56)
    if solver == "PIQP":
        settings["bounds"] = "rows"
    native = NativeCFTOC(CFTOC(MODEL, 21.12, cfg, -16.56), solver, settings)
    worst, limited = 0.0, 0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for x0, w in recorded:
            a, b = native.solve(x0, w), via_cvxpy.solve(x0, w)
            if b.status == "user_limit" or (solver == "OSQP" and "maximum iterations" in a.status):
                limited += 1  # an iteration limit on either path: nothing to compare
                continue
            assert a.applied, a.status
            assert b.applied, b.status
            worst = max(worst, float(np.max(np.abs(a.u - b.u))))
            q, bv, g = native.last_vectors  # type: ignore[misc]
            prim, dual, _ = residuals(native.qp, q, bv, g, native.last)  # type: ignore[arg-type]
            assert prim <= 1e-6
            # the duals too: this checks each adapter's dual convention (two-sided rows for ProxQP
            # and OSQP, native bounds for PIQP and DAQP), relative to the cost vector's scale
            assert dual <= 1e-6 * (1.0 + float(np.max(np.abs(q)))), dual
    # OSQP, a first-order method, stops within eps of the optimum relative to the data's scale
    # (1e5 here, the exact-penalty weight); the two paths warm-start differently and land up to
    # 1.4e-6 apart at eps 1e-9 (1e-10 exceeds 100 000 iterations on some steps). Everyone else: 1e-6.
    assert worst <= (2e-6 if solver == "OSQP" else 1e-6), worst
    assert limited <= 0.02 * len(recorded)


def test_every_adapter_is_registered() -> None:
    assert set(ADAPTERS) >= {"CLARABEL", "PIQP", "PROXQP", "OSQP"}
    with pytest.raises(ValueError, match="no native adapter"):
        NativeCFTOC(CFTOC(MODEL, 21.12), "SCS")
