"""The native fast path is the cvxpy problem: same QP data, and the same u as the cvxpy path on
every step of a recorded closed-loop run."""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pytest

from solvers_bench.profiles import cvxpy_options, native_settings, same_as_default
from study.control.cftoc import CFTOC, CFTOCConfig
from study.control.lunze import discretise
from study.control.mpc import ControllerConfig
from study.control.native import ADAPTERS, NativeCFTOC, available, compile_qp, residuals
from study.safety.layer import SafetyConfig
from study.sim.loop import ClosedLoopConfig, run_closed_loop

# compared with another implementation or a high-accuracy solve: rerun under other machines'
# floating point by tests/variants.py
pytestmark = pytest.mark.portable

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
        # the paper's controller (no safety layer) on the printed model, the model the replayed
        # CFTOC solves: the recording moves neither with safety defaults nor with the stored models
        cfg = ClosedLoopConfig(
            scenario="random",
            days=1,
            seed=4,
            safety=SafetyConfig(enabled=False),
            controller_settings=ControllerConfig(model="paper"),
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
@pytest.mark.slow
def test_native_equals_cvxpy_on_every_step(
    solver: str, recorded: list[tuple[np.ndarray, np.ndarray]]
) -> None:
    """At the high-accuracy profile (eps 1e-9) on both paths, so that the comparison is of the
    problems and not of two stopping points: |u_native - u_cvxpy| <= 1e-6 mU/min on every step
    (2e-5 for OSQP and DAQP, see the tolerance's comment).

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
            prim, dual, _ = residuals(native.qp, q, bv, g, res=native.last)  # type: ignore[arg-type]
            assert prim <= 1e-6
            # the duals too: this checks each adapter's dual convention (two-sided rows for ProxQP
            # and OSQP, native bounds for PIQP and DAQP), relative to the cost vector's scale
            assert dual <= 1e-6 * (1.0 + float(np.max(np.abs(q)))), dual
    # OSQP, a first-order method, stops within eps of the optimum relative to the data's scale
    # (1e5 here, the exact-penalty weight), and DAQP's iterative refinement at eps 1e-9 likewise;
    # the two paths warm-start differently and land apart: measured on this recording up to 2.8e-6
    # (OSQP) and 7.4e-6 mU/min (DAQP), and on the former recording of the identified model 1.4e-6
    # and below 1e-6, so the gap moves with the recorded steps. Their tolerance, 2e-5 mU/min, is
    # 2.7 times the largest measured and 40 000 times below the pump's resolution (0.05 U/h = 0.83
    # mU/min); a different problem moves the command by orders more. Everyone else: 1e-6.
    assert worst <= (2e-5 if solver in ("OSQP", "DAQP") else 1e-6), worst
    assert limited <= 0.02 * len(recorded)


def test_every_adapter_is_registered() -> None:
    assert set(ADAPTERS) >= {"CLARABEL", "PIQP", "PROXQP", "OSQP"}
    with pytest.raises(ValueError, match="no native adapter"):
        NativeCFTOC(CFTOC(MODEL, 21.12), "SCS")


@pytest.fixture(scope="module")
def recording() -> Any:
    """One day of `paper` GP-MPC steps with the high-accuracy reference plans (native Clarabel,
    eps 1e-9): solvers_bench.recorded, as the benchmark and the overhead probe replay them."""
    from solvers_bench.recorded import record

    return record("paper", "gp-mpc", 1, 1)


@pytest.mark.parametrize("solver", [s for s in ("PIQP", "PROXQP", "DAQP", "OSQP") if s in available()])
def test_fast_path_matches_the_reference_on_recorded_steps(solver: str, recording: Any) -> None:
    """The fast path at the high profile against the recording's high-accuracy reference on every
    applied step: |u - u_ref| <= 1e-3 mU/min (inputs span 100; PIQP stops relative to the
    objective's scale, 1e5 here, measured 8e-4 off), and every step applied. OSQP, a first-order
    method, at eps 1e-9 is at the edge of what it reaches in 100 000 iterations: on this machine
    every step, with another machine's rounding (numpy without AVX-512, OpenBLAS's Haswell kernels)
    some steps end at the limit, which are counted (at most 2 %), not compared."""
    from dataclasses import replace

    pr = recording.problem
    cfg = replace(pr.cfg, solver=solver, path="native", solver_options=native_settings("high"))
    native = NativeCFTOC(CFTOC(pr.model, pr.u_basal, cfg, pr.reference_offset))
    worst, limited = 0.0, 0
    for x0, w, u_ref in zip(recording.x0, recording.w, recording.u_ref, strict=True):
        sol = native.solve(x0, w)
        if solver == "OSQP" and "maximum iterations" in sol.status:
            limited += 1
            continue
        assert sol.applied, sol.status
        if np.isfinite(u_ref).all():
            worst = max(worst, float(np.max(np.abs(sol.u - u_ref))))
    assert worst <= 1e-3, worst
    assert limited <= 0.02 * len(recording.x0), limited


@pytest.mark.parametrize(
    "solver", [s for s in ("PIQP", "PROXQP", "DAQP", "CLARABEL", "OSQP") if s in available()]
)
def test_lazy_last_equals_an_eager_solve(solver: str, recording: Any) -> None:
    """``NativeCFTOC.last`` (copied out of the solver on first access) is what the adapter's eager
    ``solve`` returns for the same step sequence, bitwise: primal, duals, status, iterations."""
    from dataclasses import replace

    pr = recording.problem
    cfg = replace(pr.cfg, solver=solver, path="native")
    native = NativeCFTOC(CFTOC(pr.model, pr.u_basal, cfg, pr.reference_offset))
    eager = NativeCFTOC(CFTOC(pr.model, pr.u_basal, cfg, pr.reference_offset))
    for k in range(40):
        x0, w = recording.x0[k], recording.w[k]
        sol = native.solve(x0, w)
        last = native.last
        assert last is not None and native.last is last  # materialised once per solve
        q, b, g = eager._map(np.r_[x0, w])  # the stacked map, as the fast path evaluates it
        res = eager.adapter.solve(q, b, g, eager._warm)
        eager._warm = res.x[eager._shift] if res.ok else None
        np.testing.assert_array_equal(last.x, res.x)
        np.testing.assert_array_equal(last.z, res.z)
        # a step the solver did not finish (OSQP at its iteration limit on some machines) gives
        # the loop no plan: NaN, whatever the solver's last iterate was
        want = res.x[eager._u_slice] if res.ok else np.full(len(sol.u), np.nan)
        np.testing.assert_array_equal(sol.u, want)
        assert (last.status, last.iterations, last.ok) == (res.status, res.iterations, res.ok)


def test_stacked_map_equals_the_compiled_vectors(recording: Any) -> None:
    """The hot path's map (one stacked product into a reused buffer) gives exactly ``q0 + Mq p``
    etc.: the same BLAS products and adds, so bitwise the same QP data."""
    from study.control.native import StackedMap

    qp = compile_qp(recording.problem)
    m = StackedMap(qp)
    for x0, w in zip(recording.x0[:50], recording.w[:50], strict=True):
        p = np.r_[x0, w]
        got = [v.copy() for v in m(p)]
        for a, b in zip(got, qp.vectors(p), strict=True):
            np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)


def test_overhead_probe_replays_the_fast_path(recording: Any) -> None:
    """The probe's staged step is the fast path: same plan bitwise on every step, every stage
    measured (finite), for every solver (no wall-time asserts: those are the probe's output)."""
    from dataclasses import replace

    from solvers_bench.overhead import STAGES, probe, table

    short = replace(recording, x0=recording.x0[:60], w=recording.w[:60], u_ref=recording.u_ref[:60])
    frames = {s: probe(short, s) for s in ("PIQP", "PROXQP", "DAQP") if s in available()}
    tab = table(frames)
    assert tab.same_u.all()
    assert np.isfinite(tab[list(STAGES)].to_numpy(dtype=float)).all()
    assert (tab.solver_time > 0).all() and (tab.overhead > 0).all()


def test_check_still_rejects_nonfinite_plans() -> None:
    """checked(): a NaN, an inf or a wrong length is never applied (the fast path's one reduction)."""
    from study.control.cftoc import RawSolve, checked

    good = np.linspace(-20.0, 80.0, 30)
    assert checked(RawSolve(good.copy(), True, "optimal", 0.0, 0.0, 1), 30).applied
    for bad in (np.r_[good[:-1], np.nan], np.r_[good[:-1], np.inf], np.r_[-np.inf, good[1:]], good[:29]):
        sol = checked(RawSolve(bad, True, "optimal", 0.0, 0.0, 1), 30)
        assert not sol.applied and np.isnan(sol.u).all()
    assert (
        checked(RawSolve(np.r_[good[:-1], np.nan], True, "optimal", 0.0, 0.0, 1), 30).status
        == "optimal:nonfinite"
    )


@pytest.mark.parametrize("solver", [s for s in ADAPTERS if same_as_default(s, "tuned") and s in available()])
def test_a_profile_the_benchmark_shares_with_default_solves_as_default(
    solver: str, recorded: list[tuple[np.ndarray, np.ndarray]]
) -> None:
    """``tuned`` is run once with ``default`` by the solver benchmark where
    :func:`~solvers_bench.profiles.same_as_default` says so: natively the adapter is handed ProxQP's
    proximal settings, which it must ignore, so each recorded step's plan is the default's to the
    last digit (through cvxpy both profiles pass the same options)."""
    assert not same_as_default("PROXQP", "tuned")
    assert cvxpy_options(solver, "tuned") == cvxpy_options(solver, "default")
    plain, tuned = (
        NativeCFTOC(CFTOC(MODEL, 21.12, CFTOCConfig(solver=solver), -16.56), solver, dict(native_settings(p)))
        for p in ("default", "tuned")
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for x0, w in recorded[:96]:
            a, b = plain.solve(x0, w), tuned.solve(x0, w)
            assert a.status == b.status and np.array_equal(a.u, b.u)
