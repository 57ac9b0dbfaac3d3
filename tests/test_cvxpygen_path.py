"""The cvxpygen path: code generated from the CFTOC's cvxpy problem solves the same QP.

Skipped where cvxpygen (optional dependency) or a C compiler is missing. The build (about half a
minute) goes into a temporary directory once per module.
"""

from __future__ import annotations

import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from solvers_bench.cvxpygen_path import _reason, build, problem_key, replay, toolchain, wrap_generated
from solvers_bench.recorded import Recording, loop_config, record
from study.control.cftoc import CFTOC
from study.sim.loop import run_closed_loop

# slow: it records a day of GP-MPC and compiles C (skipped where `make bench`'s extra is absent)
pytestmark = [
    pytest.mark.skipif(bool(toolchain()), reason=toolchain() or "toolchain present"),
    pytest.mark.slow,
]

#: the generated OSQP at eps 1e-9 against the high-accuracy reference (mU/min; inputs span 100)
U_TOL_HIGH = 1e-3


@pytest.fixture(scope="module")
def rec() -> Recording:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return record("paper", "gp-mpc", 1, 1)


@pytest.fixture(scope="module")
def root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("cvxpygen")


def test_key_follows_the_problem_constants(rec: Recording) -> None:
    p = rec.problem
    same = CFTOC(p.model, p.u_basal, p.cfg, p.reference_offset)
    other = CFTOC(p.model, p.u_basal, replace(p.cfg, soft_weight=1e4), p.reference_offset)
    assert problem_key(same) == problem_key(p)
    assert problem_key(other) != problem_key(p)
    # the solver is not a constant of the generated code
    assert problem_key(
        CFTOC(p.model, p.u_basal, replace(p.cfg, solver="OSQP"), p.reference_offset)
    ) == problem_key(p)


def test_generated_osqp_matches_the_reference(
    rec: Recording, root: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # built as `make bench` builds it: the Makefile exports UV_COMPILE_BYTECODE=1, which uv (the
    # installer where the venv has no pip, as uv makes it) refused beside --no-compile
    monkeypatch.setenv("UV_COMPILE_BYTECODE", "1")
    built = build(rec.problem, "OSQP", root)
    assert built.module is not None, built.reason
    from solvers_bench.cvxpygen_path import GeneratedCFTOC

    backend = GeneratedCFTOC(rec.problem, built, "high")
    rows = replay(backend, rec.x0[:20], rec.w[:20], rec.u_ref[:20])
    assert all(r["applied"] for r in rows)
    assert max(r["du"] for r in rows) <= U_TOL_HIGH
    assert all(r["solver_s"] > 0 and r["iterations"] > 0 for r in rows)
    # a second build of the same problem is found in place
    assert build(rec.problem, "OSQP", root).build_s == 0.0


def test_generated_osqp_runs_the_closed_loop(rec: Recording, root: Path) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = run_closed_loop(
            loop_config("paper", "gp-mpc", 1, 1), wrap_cftoc=wrap_generated("OSQP", "high", root)
        )
    ticks = res.trace[res.trace.solver_status.notna() & (res.trace.solver_status != "")]
    assert (ticks.command_source == "cftoc").mean() > 0.99
    # same insulin as the reference run to within the solvers' accuracy
    assert (
        np.max(np.abs(res.trace.insulin_u_per_min.to_numpy() - rec.result.trace.insulin_u_per_min.to_numpy()))
        < 0.05
    )


def test_build_failure_reason_names_the_cause() -> None:
    log = "\n".join(
        [
            "  Building wheel for cpg_module (pyproject.toml): finished with status 'error'",
            "  error: subprocess-exited-with-error",
            "      CMake Error at c/solver_code/CMakeLists.txt:33 (find_package):",
            '        Could not find a package configuration file provided by "Eigen3" with any',
        ]
    )
    assert "Eigen3" in _reason(log)
