"""The two findings' measurements: Clarabel's reported solve time is its timer tree's total."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from solvers_bench.findings import clarabel_timing
from solvers_bench.recorded import Recording, record


@pytest.fixture(scope="module")
def rec() -> Recording:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return record("paper", "gp-mpc", 1, 1)


def test_clarabel_reported_time_is_setup_plus_solve_plus_postprocess(rec: Recording) -> None:
    t = clarabel_timing(rec)
    assert len(t) == len(rec)
    total = t.setup_s + t.solve_s + t.post_s
    assert np.allclose(t.reported_s, total, rtol=0, atol=1e-6)
    assert t.setup_s.nunique() == 1  # the one-off construction, never reset
    assert (t.post_s.diff().dropna() >= 0).all()  # accumulates over re-solves
    assert (t.solve_s < t.reported_s).all()
