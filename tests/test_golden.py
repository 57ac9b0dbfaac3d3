"""The paper experiments, rerun, stay within the committed golden metrics (tests/golden/paper_metrics.csv,
written only by `make golden`; its `why` column justifies each tolerance), and so do the paired
differences GP-MPC - MPC behind each of the paper's claims, whose tolerances are smaller than the
differences: no rerun that passes can flip a claim."""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

import pandas as pd
import pytest

from paper_figures.make_golden import DIFFERENCE
from paper_figures.paths import GOLDEN
from study.experiments.claims import CLAIMS, Claim
from study.experiments.paper import RUNS, experiment_config, result_key
from study.sim.loop import ClosedLoopResult

if TYPE_CHECKING:
    from conftest import DriftLog

GOLD = pd.read_csv(GOLDEN)
PER_RUN = GOLD[GOLD.controller != DIFFERENCE]
PAIRED = GOLD[GOLD.controller == DIFFERENCE]


def _metric(res: ClosedLoopResult, window: str, metric: str) -> float:
    return float(res.metrics.set_index(["window", "metric"]).value[window, metric])


def test_golden_covers_every_run_and_metric() -> None:
    assert {(e, c) for e, c in zip(PER_RUN.experiment, PER_RUN.controller, strict=True)} == set(RUNS)
    assert GOLD.why.str.len().min() > 10 and (GOLD.atol > 0).all()


def test_every_claim_has_a_paired_row_whose_tolerance_pins_its_sign() -> None:
    rows = {(r.experiment, r.window, r.metric): r for r in PAIRED.itertuples(index=False)}
    assert len(rows) == len(PAIRED) == len(CLAIMS)
    for claim in CLAIMS:
        row = rows[claim.experiment, claim.window, claim.metric]
        assert row.atol < abs(row.value), claim.name
        assert claim.sign * row.value > 0, f"{claim.name}: the golden difference contradicts the claim"


@pytest.mark.slow  # the paper_results fixture: four 7-day closed loops
@pytest.mark.portable
@pytest.mark.parametrize(("experiment", "controller"), RUNS)
def test_metrics_within_tolerance(
    paper_results: dict[tuple[str, str], ClosedLoopResult], experiment: str, controller: str, drift: DriftLog
) -> None:
    res = paper_results[experiment, controller]
    gold = PER_RUN[(PER_RUN.experiment == experiment) & (PER_RUN.controller == controller)]
    off = []
    for r in gold.itertuples(index=False):
        v = _metric(res, str(r.window), str(r.metric))
        drift("golden metric", f"{experiment}/{controller}/{r.window}/{r.metric}", v, r.value, r.atol)
        if abs(v - r.value) > r.atol:
            off.append(f"{r.window}/{r.metric}: {v:.3f} vs golden {r.value:.3f} +- {r.atol}")
    assert not off, "; ".join(off)


@pytest.mark.slow
@pytest.mark.portable
@pytest.mark.parametrize("c", CLAIMS, ids=[c.name for c in CLAIMS])
def test_paired_difference_within_tolerance(
    paper_results: dict[tuple[str, str], ClosedLoopResult], c: Claim, drift: DriftLog
) -> None:
    mpc = _metric(paper_results[c.experiment, "mpc"], c.window, c.metric)
    gp = _metric(paper_results[c.experiment, "gp-mpc"], c.window, c.metric)
    (row,) = PAIRED[(PAIRED.window == c.window) & (PAIRED.metric == c.metric)].itertuples(index=False)
    diff = c.difference(mpc, gp)
    drift("paired difference", c.name, diff, row.value, row.atol)
    assert abs(diff - row.value) <= row.atol, f"{c.name}: {diff:.3f} vs golden {row.value:.3f} +- {row.atol}"
    assert c.holds(mpc, gp)


def test_result_key_follows_the_configuration() -> None:
    cfg = experiment_config("paper", "gp-mpc")
    assert result_key(cfg) == result_key(experiment_config("paper", "gp-mpc"))
    assert result_key(cfg) != result_key(dataclasses.replace(cfg, seed=2))
    assert result_key(cfg) != result_key(experiment_config("paper", "mpc"))
