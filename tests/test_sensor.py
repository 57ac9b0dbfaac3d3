"""CGM noise: statistics against the model's analytic values, determinism, noise-free mode."""

from __future__ import annotations

import numpy as np
import pytest

from study.devices.sensor import CGM, SensorParams, load_sensor, noise_sequence


def test_sensor_table_matches_the_issue() -> None:
    p = load_sensor("GuardianRT")
    assert (p.xi, p.lam, p.gamma, p.delta, p.pacf) == (-5.47, 15.9574, -0.5444, 1.6898, 0.7)
    assert p.sample_time_min == 5 and (p.lo, p.hi) == (39.0, 600.0)


def test_noise_statistics_match_the_model() -> None:
    """Over 100 000 15-min grid points (3e5 samples): mean within 0.4 mg/dl (about 4 standard errors
    of an AR(1) mean with rho 0.69), SD within 3 % and lag-15-min autocorrelation within 0.02 of the
    stationary values computed in closed form; the interpolated 5-min series is smoother still."""
    p = SensorParams()
    mean, sd, rho15 = p.stationary_stats()
    assert sd == pytest.approx(11.73, abs=0.01)  # the UVA/Padova sensor model's stationary SD, 11.7 mg/dl
    n = noise_sequence(p, 300_000, seed=11)
    grid = n[::3]  # every 15 min: the spline passes through the AR values there
    assert grid.mean() == pytest.approx(mean, abs=0.4)
    assert grid.std() == pytest.approx(sd, rel=0.03)
    assert np.corrcoef(grid[:-1], grid[1:])[0, 1] == pytest.approx(rho15, abs=0.02)
    assert np.corrcoef(n[:-1], n[1:])[0, 1] > rho15 + 0.2


def test_same_seed_same_noise_other_seed_other_noise() -> None:
    p = SensorParams()
    a, b, c = (noise_sequence(p, 500, s) for s in (4, 4, 5))
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)


def test_noise_free_sampling_hold_and_clipping() -> None:
    cgm = CGM(SensorParams(), minutes=30, seed=None)
    assert cgm.read(0, 120.0) == 120.0
    assert cgm.read(3, 999.0) == 120.0  # held between samples
    assert cgm.read(5, 20.0) == 39.0
    assert cgm.read(10, 900.0) == 600.0


@pytest.mark.parametrize("even", [True, False], ids=["sensor-grid", "uneven-knots"])
def test_spline_is_scipys_cubic_spline(even: bool) -> None:
    """The noise's spline (written out so that a run need not import scipy.interpolate) against
    scipy's own not-a-knot ``CubicSpline``: on the sensor's 15-min grid read every 5 min, and on
    uneven knots read anywhere, ends extrapolated (uneven knots make the tridiagonal elimination
    interchange rows, the other branch of LAPACK's dgtsv). Equal to the last digit on the machines
    tried; allowed 1e-12 relative, a few units in the last place of noise values of about 10 mg/dl,
    because another LAPACK build may fuse a multiply and an add where this one does not."""
    from scipy.interpolate import CubicSpline

    from study.devices.cubic_spline import not_a_knot_spline

    for seed in range(40):
        rng = np.random.default_rng(seed)
        n = int(rng.integers(4, 700))
        x = np.arange(n) * 15.0 if even else np.cumsum(rng.uniform(0.05, 5.0, n))
        y = 10.0 * rng.standard_normal(n)
        at = np.arange(0.0, x[-1], 5.0) if even else np.sort(rng.uniform(x[0] - 2.0, x[-1] + 2.0, 300))
        np.testing.assert_allclose(not_a_knot_spline(x, y, at), CubicSpline(x, y)(at), rtol=1e-12, atol=1e-12)


def test_spline_refuses_too_few_or_unordered_knots() -> None:
    from study.devices.cubic_spline import not_a_knot_spline

    for x in (np.arange(3.0), np.array([0.0, 2.0, 1.0, 3.0])):
        with pytest.raises(ValueError, match="strictly increasing"):
            not_a_knot_spline(x, np.zeros(len(x)), np.zeros(1))
