"""The CFTOC: both forms agree, every solver agrees with a high-accuracy solve, the soft terminal is
exact, infeasibility is reported, and the steady state of eq. 7 is the optimum it should be."""

from __future__ import annotations

import warnings
from dataclasses import replace

import numpy as np
import pytest

from study.common.errors import InputError
from study.control.cftoc import CFTOC, CFTOCConfig
from study.control.lunze import NX, discretise, steady_state_input_gain
from study.control.native import NativeCFTOC

MODEL = discretise()
BASAL = 21.12  # adult#001, mU/min
HIGH_ACCURACY = (("tol_gap_abs", 1e-11), ("tol_gap_rel", 1e-11), ("tol_feas", 1e-11))


def _states(
    n: int, seed: int, u_hi: float = 100 - BASAL, w_mean: float = 0.0
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Reachable states: the model driven by random admissible inputs (up to ``u_hi``) and
    disturbances, with a disturbance prediction around ``w_mean``."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        x = np.zeros(NX)
        for _ in range(rng.integers(10, 80)):
            x = MODEL.a @ x + MODEL.b * rng.uniform(-BASAL, u_hi) + MODEL.bk * rng.normal(w_mean, 1)
        out.append((x, np.full(30, rng.normal(w_mean, 0.8)) + rng.normal(0, 0.1, 30)))
    return out


@pytest.fixture(scope="module")
def reference() -> CFTOC:
    return CFTOC(MODEL, BASAL, CFTOCConfig(form="state-space", solver_options=HIGH_ACCURACY))


def test_condensed_equals_state_space(reference: CFTOC) -> None:
    fast = CFTOC(MODEL, BASAL, CFTOCConfig(solver_options=HIGH_ACCURACY))
    for x0, w in _states(15, 1):
        a, b = fast.solve(x0, w), reference.solve(x0, w)
        assert a.applied and b.applied
        np.testing.assert_allclose(a.u, b.u, atol=1e-6)


@pytest.mark.parametrize(
    ("solver", "atol"), [("CLARABEL", 1e-3), ("PIQP", 1e-3), ("PROXQP", 1e-3), ("OSQP", 5e-2)]
)
def test_every_solver_agrees_with_a_high_accuracy_solve(reference: CFTOC, solver: str, atol: float) -> None:
    """Default settings of each solver, in mU/min against inputs spanning 100 mU/min (1e-3 is 1e-5
    of the range; the soft-terminal weight 1e5 makes default interior-point tolerances show in the
    plan's tail); OSQP's default first-order accuracy (eps 1e-5 relative to the problem scale) is
    looser."""
    problem = CFTOC(MODEL, BASAL, CFTOCConfig(solver=solver))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        for x0, w in _states(10, 2):
            a, ref = problem.solve(x0, w), reference.solve(x0, w)
            assert a.applied, a.status
            np.testing.assert_allclose(a.u, ref.u, atol=atol)
            assert np.all(a.u >= -BASAL - atol) and np.all(a.u <= 100 - BASAL + atol)


def test_soft_terminal_is_exact_where_the_hard_one_is_feasible() -> None:
    hard = CFTOC(MODEL, BASAL, CFTOCConfig(terminal="hard", solver_options=HIGH_ACCURACY))
    soft = CFTOC(MODEL, BASAL, CFTOCConfig(terminal="soft", solver_options=HIGH_ACCURACY))
    feasible = 0
    for x0, w in _states(25, 3, u_hi=0.0, w_mean=0.3):  # glucose above the reference: reachable
        h = hard.solve(x0, w)
        if not h.applied:
            continue
        feasible += 1
        np.testing.assert_allclose(soft.solve(x0, w).u, h.u, atol=1e-5)
    assert feasible >= 5


def test_hard_terminal_infeasibility_is_reported_not_applied() -> None:
    hard = CFTOC(MODEL, BASAL, CFTOCConfig(terminal="hard"))
    x0 = np.zeros(NX)
    x0[0] = -60.0  # glucose 60 mg/dl below basal with a strong lowering disturbance ahead
    sol = hard.solve(x0, np.full(30, -3.0))
    assert not sol.applied
    assert "infeasible" in sol.status
    assert np.all(np.isnan(sol.u))
    soft = CFTOC(MODEL, BASAL, CFTOCConfig(terminal="soft")).solve(x0, np.full(30, -3.0))
    assert soft.applied and soft.u[0] == pytest.approx(-BASAL, abs=1e-4)  # suspend now


@pytest.mark.parametrize("offset", [0.0, -16.56])
def test_the_steady_state_of_eq7_is_optimal(offset: float) -> None:
    g, h = steady_state_input_gain(MODEL)
    w = 0.6
    u_ss = g * w + h * offset
    x_ss = np.linalg.solve(np.eye(NX) - MODEL.a, MODEL.b * u_ss + MODEL.bk * w)
    for form in ("condensed", "state-space"):
        cftoc = CFTOC(MODEL, BASAL, CFTOCConfig(form=form, solver_options=HIGH_ACCURACY), offset)
        sol = cftoc.solve(x_ss, np.full(30, w))
        np.testing.assert_allclose(sol.u, u_ss, atol=1e-5)


def test_solver_and_terminal_are_validated() -> None:
    with pytest.raises(InputError, match="solver"):
        CFTOC(MODEL, BASAL, CFTOCConfig(solver="NOPE"))
    with pytest.raises(InputError, match="terminal"):
        CFTOCConfig(terminal="firm")  # type: ignore[arg-type]


def test_the_shipped_solvers_are_what_cvxpy_says_without_asking_it() -> None:
    """The settings accept a shipped solver without importing cvxpy; that shortcut must agree with
    cvxpy: each shipped solver found is one cvxpy lists as installed and one that solves the probe
    QP, and the applied status is cvxpy's own OPTIMAL."""
    import cvxpy as cp

    from study.control.cftoc import APPLIED_STATUSES, SHIPPED_SOLVER_MODULES, solver_problem, solves_qps

    assert frozenset({cp.OPTIMAL}) == APPLIED_STATUSES
    found = [s for s in SHIPPED_SOLVER_MODULES if solver_problem(s) is None]
    assert found == list(SHIPPED_SOLVER_MODULES)  # all five are in the lock
    for solver in found:
        assert solver in cp.installed_solvers() and solves_qps(solver), solver
    assert "NOPE" in (solver_problem("NOPE") or "")


def test_settings_and_the_loop_import_no_cvxpy() -> None:
    """Importing the closed loop and the command line, and building a run's settings, loads none of
    cvxpy, scipy.stats or scipy.optimize (start-up time; make bench-speed measures it): a run
    imports what it uses when it uses it, so basal-bolus and oref0 never load cvxpy."""
    import subprocess
    import sys

    code = ("import sys, study.sim.loop, study.cli.main; study.sim.loop.ClosedLoopConfig();"
            " print(sorted(m for m in ('cvxpy', 'scipy.stats', 'scipy.optimize') if m in sys.modules))")  # fmt: skip
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def _predicted_glucose_dev(x0: np.ndarray, u: np.ndarray, w: np.ndarray) -> np.ndarray:
    """x1 (mg/dl from basal) at steps 1..N of the model under plan ``u`` and disturbance ``w``."""
    x, out = x0.copy(), []
    for uk, wk in zip(u, w, strict=True):
        x = MODEL.a @ x + MODEL.b * uk + MODEL.bk * wk
        out.append(x[0])
    return np.array(out)


def test_the_low_penalty_is_the_slack_form_of_max_low_minus_g_squared() -> None:
    """Both forms and the native path agree with it on, and its plans predict less glucose below
    the threshold (sum of max(low - G_k, 0)^2, re-evaluated on each plan by the model) than the
    paper's problem's plans on the same states."""
    gb = 140.0
    on = CFTOCConfig(Q_low=50.0, low_mg_dl=120.0, solver_options=HIGH_ACCURACY)
    cond = CFTOC(MODEL, BASAL, on, -25.0, basal_glucose_mg_dl=gb)
    space = CFTOC(MODEL, BASAL, replace(on, form="state-space"), -25.0, basal_glucose_mg_dl=gb)
    plain = CFTOC(MODEL, BASAL, CFTOCConfig(solver_options=HIGH_ACCURACY), -25.0, basal_glucose_mg_dl=gb)
    native = NativeCFTOC(
        CFTOC(
            MODEL,
            BASAL,
            replace(on, solver="PIQP", path="native", solver_options=()),
            -25.0,
            basal_glucose_mg_dl=gb,
        )
    )
    below_on = below_plain = 0.0
    for x0, w in _states(10, 3, w_mean=-0.5):
        a, b, p = cond.solve(x0, w), space.solve(x0, w), plain.solve(x0, w)
        assert a.applied and b.applied and p.applied
        np.testing.assert_allclose(a.u, b.u, atol=1e-5)
        np.testing.assert_allclose(native.solve(x0, w).u, a.u, atol=1e-3)  # PIQP's default accuracy
        below_on += float(np.sum(np.maximum(-20.0 - _predicted_glucose_dev(x0, a.u, w), 0.0) ** 2))
        below_plain += float(np.sum(np.maximum(-20.0 - _predicted_glucose_dev(x0, p.u, w), 0.0) ** 2))
    assert below_plain > 0.0 and below_on < below_plain


def test_the_low_penalty_needs_the_basal_glucose_and_a_valid_weight() -> None:
    with pytest.raises(InputError, match=r"^cftoc\.Q_low: "):
        CFTOC(MODEL, BASAL, CFTOCConfig(Q_low=1.0))
    with pytest.raises(InputError, match=r"^cftoc\.Q_low: -1.0: must be a number in \[0, 1e\+06\]"):
        CFTOCConfig(Q_low=-1.0)
    with pytest.raises(InputError, match=r"^cftoc\.low_mg_dl: "):
        CFTOCConfig(low_mg_dl=20.0)
