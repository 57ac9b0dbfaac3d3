"""Shared test helpers: the paper's closed-loop runs are computed once per test session; the
``slow`` marker on every test that needs them; a fixed Hypothesis profile for CI."""

from __future__ import annotations

import os
import sys
import warnings
from pathlib import Path

# One BLAS thread per process unless the caller chose otherwise (the portable variants run two):
# the Makefile exports the same, so `pytest` by hand runs what `make test` runs. Set before numpy
# is imported; if a plugin imported it first, its thread pool is limited the same way.
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")
if "numpy" in sys.modules:
    from threadpoolctl import threadpool_limits

    threadpool_limits(limits=int(os.environ["OPENBLAS_NUM_THREADS"]), user_api="blas")

import pytest  # noqa: E402
from hypothesis import settings  # noqa: E402

from study.experiments.paper import RUNS, experiment_config  # noqa: E402
from study.sim.loop import ClosedLoopResult, run_closed_loop  # noqa: E402

DATA = Path(__file__).parent / "data"

#: Fixtures that run 7-day closed loops: a test using one is ``slow`` (``make test-fast`` skips it).
SLOW_FIXTURES = frozenset({"paper_results"})

# CI: derandomised (the examples follow from each test's source, the same on every run), no
# example database carried between runs, no deadline (a shared CI machine's timing is not a test).
settings.register_profile("ci", derandomize=True, database=None, deadline=None, print_blob=True)
settings.register_profile("dev", deadline=None)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci" if os.environ.get("CI") else "dev"))


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        if SLOW_FIXTURES & set(getattr(item, "fixturenames", ())):
            item.add_marker(pytest.mark.slow)


@pytest.fixture(scope="session")
def data_dir() -> Path:
    return DATA


@pytest.fixture(scope="session")
def paper_results() -> dict[tuple[str, str], ClosedLoopResult]:
    """The four runs of the paper study (experiment, controller) -> result, as `make figures` runs them."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return {(e, c): run_closed_loop(experiment_config(e, c)) for e, c in RUNS}
