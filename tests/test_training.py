from __future__ import annotations

import numpy as np
import pytest

from study.control.lunze import NX, discretise
from study.control.training import (
    KEPT,
    MEAL,
    RANGE,
    AnnouncedMealAppearance,
    TrainingConfig,
    classify,
    extract,
)


def test_eq4_recovers_the_disturbance_of_a_model_trajectory() -> None:
    model = discretise()
    rng = np.random.default_rng(0)
    x = rng.normal(size=NX)
    for _ in range(20):
        u, d = rng.normal(0, 5), rng.normal(0, 1)
        x_new = model.a @ x + model.b * u + model.bk * d
        assert extract(model, x, x_new, u) == pytest.approx(d, abs=1e-9)
        x = x_new


def test_classification_rules() -> None:
    cfg = TrainingConfig(post_meal_holdoff_min=0.0)
    assert classify(0.5, 10.0, 20.0, cfg) == KEPT
    assert classify(0.5, 151.0, 20.0, cfg) == MEAL
    assert classify(0.5, 100.0, 150.5, cfg) == MEAL
    assert classify(2.01, 0.0, 0.0, cfg) == RANGE
    assert classify(-2.5, 0.0, 0.0, cfg) == RANGE
    assert classify(float("nan"), 0.0, 0.0, cfg) == RANGE
    assert classify(5.0, 200.0, 0.0, cfg) == MEAL  # meal takes precedence
    held = TrainingConfig(post_meal_holdoff_min=360.0)
    assert classify(0.5, 0.0, 0.0, held, since_meal_min=359.0) == MEAL
    assert classify(0.5, 0.0, 0.0, held, since_meal_min=360.0) == KEPT


def test_announced_meal_appearance_integrates_to_90_percent() -> None:
    model = discretise(5.0, 1.9152, 102.32)
    ra = AnnouncedMealAppearance(model)
    ra.announce(75.0)
    total, peak = 0.0, 0.0
    for _ in range(3000):
        ra.advance()
        total += ra.ra_mg_per_min * 5.0
        peak = max(peak, ra.ra_mg_per_min)
    assert total == pytest.approx(0.9 * 75_000, rel=0.03)
    assert peak > 150.0  # a 75 g meal trips the paper's 150 mg/min rule
