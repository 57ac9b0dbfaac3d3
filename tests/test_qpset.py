"""The qpbenchmark test set: the exported problems are the loop's QPs, in qpbenchmark's format."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest

from solvers_bench.recorded import Recording, record
from study.control.native import compile_qp

qpbenchmark = pytest.importorskip("qpbenchmark")
qpsolvers = pytest.importorskip("qpsolvers")

from solvers_bench.qpset import NAME, export, problems, side_by_side  # noqa: E402


@pytest.fixture(scope="module")
def rec() -> Recording:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return record("paper", "gp-mpc", 1, 1)


def test_exported_problems_give_the_loops_plans(rec: Recording) -> None:
    """Solving an exported problem with a third-party solver through qpsolvers gives the plan the
    reference applied in the loop at that step."""
    pbs = problems(rec)
    assert len(pbs) == len(rec)
    ui = compile_qp(rec.problem).u_index
    for k in (0, 50, 150, 287):
        d = {key: v for key, v in pbs[k].items() if key != "name"}
        sol = qpsolvers.solve_problem(
            qpsolvers.Problem(**d), solver="clarabel", tol_gap_abs=1e-10, tol_gap_rel=1e-10
        )
        assert sol.found
        assert np.max(np.abs(sol.x[ui] - rec.u_ref[k])) < 1e-4


def test_test_set_loads_through_qpbenchmarks_loader(rec: Recording, tmp_path: Path) -> None:
    count = export([rec], tmp_path)
    assert count == len(rec)
    from qpbenchmark.benchmark import load_test_set

    ts = load_test_set(str(tmp_path / f"{NAME}.py"))
    names = [p.name for p in ts]
    assert len(names) == count
    assert names[0].endswith("_0000") and names == sorted(names)
    first = next(iter(ts))
    assert first.P.shape == (31, 31) and first.q.shape == (31,)
    assert set(ts.solver_settings) == {"default", "low_accuracy", "mid_accuracy", "high_accuracy"}


def test_side_by_side_uses_the_matching_profile() -> None:
    import pandas as pd

    mine = pd.DataFrame(
        [
            {
                "solver": "OSQP",
                "profile": p,
                "mode": m,
                "wall_s": 1e-4,
                "ok": True,
                "prim": 1e-7,
                "dual": 1e-7,
                "gap": 1e-7,
                "prim_s": 1e-9,
                "dual_s": 1e-9,
                "gap_s": 1e-9,
            }
            for p in ("default", "high")
            for m in ("warm", "cold")
        ]
    )
    harness = pd.DataFrame(
        [
            {
                "solver": "osqp",
                "settings": s,
                "runtime": r,
                "found": True,
                "primal_residual": 1e-7,
                "dual_residual": 1e-7,
                "duality_gap": 1e-7,
            }
            for s, r in (("default", 2e-3), ("high_accuracy", 5e-3))
        ]
    )
    t = side_by_side(mine, harness).set_index("profile")
    # absolute 1e-7 passes qpbenchmark's default tolerance (1) but not its high-accuracy one (1e-9)
    assert t.loc["default / default", "harness_ok_pct"] == 100.0
    assert t.loc["high / high_accuracy", "harness_ok_pct"] == 0.0
    assert t.loc["high / high_accuracy", "ours_warm_ok_abs_pct"] == 0.0
    assert t.loc["high / high_accuracy", "ours_warm_ok_scaled_pct"] == 100.0
    assert t.loc["high / high_accuracy", "harness_median_us"] == pytest.approx(5000.0)
