"""The GP against scikit-learn (an implementation no one here wrote), and its properties."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import ConstantKernel, ExpSineSquared, Matern, WhiteKernel

from study.control.gp import GPHyperparameters, IncrementalGP, fit_theta_lp, kernel, log_marginal_likelihood

# compared with another implementation or a high-accuracy solve: rerun under other machines'
# floating point by tests/variants.py
pytestmark = pytest.mark.portable


def _sklearn(hp: GPHyperparameters) -> GaussianProcessRegressor:
    k = ConstantKernel(hp.theta**2, "fixed") * Matern(hp.l_e_min, "fixed", nu=0.5) * ExpSineSquared(
        hp.l_p, hp.period_min, "fixed", "fixed"
    ) + WhiteKernel(hp.sigma_n**2, "fixed")
    return GaussianProcessRegressor(k, optimizer=None)


def _data(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    t = np.sort(rng.uniform(0, 6 * 1440, n))
    y = np.sin(2 * np.pi * t / 1440) + 0.3 * rng.standard_normal(n)
    return t, y


def test_posterior_equals_sklearn() -> None:
    """Mean and variance to 1e-8 (absolute, values of order 1): both are exact inference on the same
    kernel; the differences are rounding in two Cholesky orderings."""
    hp = GPHyperparameters()
    t, y = _data(400)
    gp = IncrementalGP(hp, capacity=8)  # forces several capacity doublings
    for a, b in zip(t, y, strict=True):
        gp.add(a, b)
    ts = np.arange(6 * 1440, 6 * 1440 + 150, 5.0)
    ours = gp.predict(ts)
    ref = _sklearn(hp).fit(t[:, None], y)
    mean, std = ref.predict(ts[:, None], return_std=True)
    np.testing.assert_allclose(ours.mean, mean, atol=1e-8, rtol=0)
    # scikit-learn's std includes the white-noise term; ours is the latent function's
    np.testing.assert_allclose(ours.std**2 + hp.sigma_n**2, std**2, atol=1e-8, rtol=0)
    # log-likelihood of order 400: equal to 1e-8 relative
    assert log_marginal_likelihood(t, y, hp) == pytest.approx(ref.log_marginal_likelihood_value_, rel=1e-8)


def test_kernel_is_the_paper_product() -> None:
    hp = GPHyperparameters()
    d = 1440.0 * 3  # three days apart: the exponential fades to exp(-4320/41000) ~ 0.90
    k = kernel(np.array([0.0]), np.array([d]), hp)[0, 0]
    assert k / hp.theta**2 == pytest.approx(np.exp(-d / hp.l_e_min))
    assert np.exp(-d / hp.l_e_min) == pytest.approx(0.90, abs=0.005)  # Table I's stated intent


def test_no_data_gives_the_prior() -> None:
    gp = IncrementalGP()
    p = gp.predict(np.array([0.0, 5.0]))
    np.testing.assert_array_equal(p.mean, 0.0)
    np.testing.assert_allclose(p.std, GPHyperparameters().theta)


@settings(max_examples=25, deadline=None)
@given(n=st.integers(1, 40), seed=st.integers(0, 10_000))
def test_interpolates_without_noise_and_variances_are_valid(n: int, seed: int) -> None:
    hp = GPHyperparameters(theta=1.0, sigma_n=1e-4, l_p=0.5, l_e_min=1e5)
    rng = np.random.default_rng(seed)
    t = np.unique(np.round(rng.uniform(0, 1440, n)))  # within one period: distinct, well separated
    t = t[np.r_[True, np.diff(t) > 30]]
    y = rng.normal(size=len(t))
    gp = IncrementalGP(hp)
    for a, b in zip(t, y, strict=True):
        gp.add(a, b)
    p = gp.predict(t)
    np.testing.assert_allclose(p.mean, y, atol=1e-3)
    assert np.all(p.std >= 0) and np.all(p.std <= hp.theta + 1e-12)
    far = gp.predict(np.linspace(0, 3000, 50))
    assert np.all(np.isfinite(far.mean)) and np.all(far.std >= 0)


def test_std_only_for_the_points_asked() -> None:
    gp = IncrementalGP()
    for t in range(0, 500, 5):
        gp.add(float(t), 0.5)
    p = gp.predict(np.arange(500, 650, 5.0), std_points=1)
    assert np.isfinite(p.std[0]) and np.all(np.isnan(p.std[1:]))


def test_fit_improves_the_marginal_likelihood() -> None:
    t, y = _data(150, seed=2)
    hp0 = GPHyperparameters()
    hp1 = fit_theta_lp(t, y, hp0)
    assert log_marginal_likelihood(t, y, hp1) > log_marginal_likelihood(t, y, hp0)
    assert (hp1.period_min, hp1.l_e_min, hp1.sigma_n) == (hp0.period_min, hp0.l_e_min, hp0.sigma_n)


def test_bad_hyperparameters() -> None:
    with pytest.raises(ValueError, match="sigma_n"):
        GPHyperparameters(sigma_n=0.0)


def test_moving_horizon_cache_gives_identical_predictions() -> None:
    """The controller's pattern (horizon moves on by 5 min, points added on some steps) must give
    exactly what a fresh GP computes."""
    hp = GPHyperparameters()
    cached = IncrementalGP(hp)
    rng = np.random.default_rng(5)
    t_all, y_all = [], []
    for k in range(300):
        t = 5.0 * k
        if rng.random() < 0.4:
            cached.add(t, float(rng.normal()))
            t_all.append(t)
            y_all.append(cached.values[-1])
        horizon = t + 5.0 * np.arange(30)
        if k % 7 == 3:
            horizon = horizon + 1.0  # an off-grid request must not reuse the cache wrongly
        got = cached.predict(horizon, std_points=1)
        if k % 50 == 0 and t_all:
            fresh = IncrementalGP(hp)
            for a, b in zip(t_all, y_all, strict=True):
                fresh.add(a, b)
            want = fresh.predict(horizon, std_points=1)
            np.testing.assert_array_equal(got.mean, want.mean)
            np.testing.assert_array_equal(got.std[:1], want.std[:1])


@pytest.mark.parametrize("capacity", [512, 100])
def test_storage_grown_by_blocks_or_doubled_predicts_what_sklearn_does(capacity: int) -> None:
    """Past several growths of the storage (300 points: two 128-row blocks added, or 100 doubled
    twice) the posterior is scikit-learn's. Bitwise equality across storage sizes depends on the
    BLAS's blocking (the module docstring), which differs between machines, so it is not asserted:
    the tolerance is that of the other sklearn comparison here."""
    hp = GPHyperparameters()
    gp = IncrementalGP(hp, capacity=capacity)
    rng = np.random.default_rng(9)
    t = np.sort(rng.uniform(0.0, 7 * 1440.0, 300))
    y = rng.normal(0.0, 0.1, 300)
    for a, b in zip(t, y, strict=True):
        gp.add(float(a), float(b))
    query = np.linspace(0.0, 7 * 1440.0, 40)
    ours = gp.predict(query)
    ref = _sklearn(hp).fit(t[:, None], y)
    mean, std = ref.predict(query[:, None], return_std=True)
    np.testing.assert_allclose(ours.mean, mean, atol=1e-8, rtol=0)
    np.testing.assert_allclose(ours.std**2 + hp.sigma_n**2, std**2, atol=1e-8, rtol=0)
