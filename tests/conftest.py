"""Shared test helpers: the paper's closed-loop runs are computed once per test session."""

from __future__ import annotations

import warnings
from pathlib import Path

import pytest

from study.experiments.paper import RUNS, experiment_config
from study.sim.loop import ClosedLoopResult, run_closed_loop

DATA = Path(__file__).parent / "data"


@pytest.fixture(scope="session")
def data_dir() -> Path:
    return DATA


@pytest.fixture(scope="session")
def paper_results() -> dict[tuple[str, str], ClosedLoopResult]:
    """The four runs of the paper study (experiment, controller) -> result, as `make figures` runs them."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return {(e, c): run_closed_loop(experiment_config(e, c)) for e, c in RUNS}
