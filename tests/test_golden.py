"""The paper experiments, rerun, stay within the committed golden metrics (tests/golden/paper_metrics.csv,
written only by `make golden`; its `why` column justifies each tolerance)."""

from __future__ import annotations

import dataclasses

import pandas as pd
import pytest

from paper_figures.paths import GOLDEN
from study.experiments.paper import RUNS, experiment_config, result_key
from study.sim.loop import ClosedLoopResult

GOLD = pd.read_csv(GOLDEN)


def test_golden_covers_every_run_and_metric() -> None:
    assert {(e, c) for e, c in zip(GOLD.experiment, GOLD.controller, strict=True)} == set(RUNS)
    assert GOLD.why.str.len().min() > 10 and (GOLD.atol > 0).all()


@pytest.mark.parametrize(("experiment", "controller"), RUNS)
def test_metrics_within_tolerance(
    paper_results: dict[tuple[str, str], ClosedLoopResult], experiment: str, controller: str
) -> None:
    ours = paper_results[experiment, controller].metrics.set_index(["window", "metric"]).value
    gold = GOLD[(GOLD.experiment == experiment) & (GOLD.controller == controller)]
    off = []
    for r in gold.itertuples(index=False):
        v = float(ours[r.window, r.metric])
        if abs(v - r.value) > r.atol:
            off.append(f"{r.window}/{r.metric}: {v:.3f} vs golden {r.value:.3f} +- {r.atol}")
    assert not off, "; ".join(off)


def test_result_key_follows_the_configuration() -> None:
    cfg = experiment_config("paper", "gp-mpc")
    assert result_key(cfg) == result_key(experiment_config("paper", "gp-mpc"))
    assert result_key(cfg) != result_key(dataclasses.replace(cfg, seed=2))
    assert result_key(cfg) != result_key(experiment_config("paper", "mpc"))
