from __future__ import annotations

import math

import numpy as np
import pytest

from study.common.errors import InputError
from study.devices.pump import Pump, load_pump
from study.sim.scenario import Bolus, Meal, intake_per_minute, validate_events


def test_pump_clips_and_never_passes_nan() -> None:
    pump = Pump(load_pump("Insulet"))
    assert pump.deliver(0.02) == 0.02
    assert pump.deliver(-1.0) == 0.0
    assert pump.deliver(10.0) == 0.5
    assert pump.deliver(0.02, 100.0) == pytest.approx(30.02)
    assert pump.deliver(math.nan, math.inf) == 0.0


def test_unknown_pump() -> None:
    with pytest.raises(InputError, match="pump"):
        load_pump("Nope")


def test_meal_eaten_at_5g_per_minute_and_queued() -> None:
    cho = intake_per_minute([Meal(10, 12.0), Meal(11, 6.0)], 30)
    assert cho.sum() == pytest.approx(18.0)
    np.testing.assert_allclose(cho[10:15], [5, 5, 5, 3, 0])


def test_event_validation() -> None:
    with pytest.raises(InputError, match="meal"):
        validate_events([Meal(100, 10.0)], [], 100)
    with pytest.raises(InputError, match="bolus"):
        validate_events([], [Bolus(5, -1.0)], 100)
