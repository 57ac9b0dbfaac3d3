"""Metrics on hand-computed series."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from study.sim.metrics import glucose_metrics, median, metrics_table, overnight_mask, risk


def test_hand_computed_percentages_and_moments() -> None:
    g = np.array([50.0, 58.0, 65.0, 100.0, 140.0, 160.0, 200.0, 260.0, 310.0, 100.0])
    m = glucose_metrics(g)
    assert m["pct_lt_54"] == 10.0
    assert m["pct_lt_60"] == 20.0
    assert m["pct_lt_70"] == 30.0
    assert m["pct_70_140"] == 30.0  # 100, 140, 100 (140 inclusive)
    assert m["pct_70_180"] == 40.0
    assert m["pct_gt_180"] == 30.0
    assert m["pct_gt_250"] == 20.0
    assert m["pct_gt_300"] == 10.0
    assert m["mean"] == pytest.approx(144.3)
    assert m["median"] == pytest.approx(120.0)
    sd = math.sqrt(sum((v - 144.3) ** 2 for v in g) / 10)
    assert m["sd"] == pytest.approx(sd)
    assert m["cv"] == pytest.approx(sd / 144.3)
    assert m["gmi"] == pytest.approx(3.31 + 0.02392 * 144.3)


def test_risk_indices_by_hand() -> None:
    # f(112.5) = 0 is the Kovatchev symmetric point: no risk either way
    lbgi, hbgi = risk(np.array([112.5]))
    assert lbgi < 1e-3 and hbgi < 1e-3
    f = 1.509 * (math.log(50.0) ** 1.084 - 5.381)
    lbgi, hbgi = risk(np.array([50.0, 112.5]))
    assert lbgi == pytest.approx(10 * f * f / 2, rel=1e-6) and hbgi < 1e-3


def test_windows_and_seven_am() -> None:
    t = np.arange(0, 2 * 1440, 60)  # hourly for two days
    g = np.where((t % 1440) < 360, 60.0, 150.0)
    g[t % 1440 == 420] = [110.0, 130.0]
    assert overnight_mask(t).sum() == 12
    table = metrics_table(t, g).set_index(["window", "metric"]).value
    assert table["overnight", "pct_lt_70"] == 100.0
    assert table["day_and_night", "pct_lt_70"] == 25.0
    assert table["day_and_night", "mean_at_0700"] == 120.0
    assert math.isnan(table["overnight", "mean_at_0700"])


@settings(max_examples=300, deadline=None)
@given(
    st.lists(st.floats() | st.sampled_from([0.0, -0.0, math.inf, -math.inf, 1e308]), min_size=1, max_size=40)
)
def test_median_is_numpys_to_the_bit(values: list[float]) -> None:
    g = np.array(values)
    with np.errstate(over="ignore", invalid="ignore"):
        expected = float(np.median(g))
        got = median(g)
    # the same bits (a NaN is any NaN): the sign of a zero counts
    assert struct.pack("<d", got) == struct.pack("<d", expected) or (math.isnan(got) and math.isnan(expected))
