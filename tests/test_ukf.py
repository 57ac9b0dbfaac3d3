"""The UKF against the exact Kalman filter, and its consistency (NEES)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import chi2

from study.control.estimator import DisturbanceEstimator
from study.control.lunze import NX, discretise
from study.control.ukf import GaussianState, SigmaWeights, UnscentedKalmanFilter

# compared with another implementation or a high-accuracy solve: rerun under other machines'
# floating point by tests/variants.py
pytestmark = pytest.mark.portable


def kalman_step(x, P, *, F, Q, H, R, y):  # type: ignore[no-untyped-def]
    """Textbook linear Kalman filter (predict + update), written independently of study.control.ukf."""
    x = F @ x
    P = F @ P @ F.T + Q
    S = H @ P @ H.T + R
    K = P @ H.T @ np.linalg.inv(S)
    x = x + K @ (y - H @ x)
    P = (np.eye(len(x)) - K @ H) @ P @ (np.eye(len(x)) - K @ H).T + K @ R @ K.T
    return x, P


def _random_linear_system(rng: np.random.Generator, n: int = 4, m: int = 2):  # type: ignore[no-untyped-def]
    F = rng.normal(size=(n, n))
    F *= 0.95 / max(abs(np.linalg.eigvals(F)))
    H = rng.normal(size=(m, n))
    A = rng.normal(size=(n, n))
    Q = A @ A.T * 0.01 + 0.01 * np.eye(n)
    R = np.diag(rng.uniform(0.1, 1.0, m))
    return F, H, Q, R


def test_ukf_equals_kalman_filter_on_a_linear_model() -> None:
    rng = np.random.default_rng(3)
    F, H, Q, R = _random_linear_system(rng)
    for weights in (SigmaWeights(), SigmaWeights(alpha=0.5, beta=2.0, kappa=1.0)):
        ukf = UnscentedKalmanFilter(4, Q, R, weights)
        state = GaussianState(np.zeros(4), np.eye(4))
        x, P = np.zeros(4), np.eye(4)
        for _ in range(50):
            y = rng.normal(size=2)
            state = ukf.predict(state, lambda pts: pts @ F.T)
            state = ukf.update(state, y, lambda pts: pts @ H.T).state
            x, P = kalman_step(x, P, F=F, Q=Q, H=H, R=R, y=y)
            np.testing.assert_allclose(state.x, x, atol=1e-9, rtol=0)
            np.testing.assert_allclose(state.P, P, atol=1e-9, rtol=0)


def test_nees_is_consistent_on_a_noisy_run() -> None:
    """Bar-Shalom's test: at each step the NEES averaged over 40 Monte-Carlo runs is chi2(4*40)/40;
    at least 90 % of the 100 steps must fall in its two-sided 95 % band (95 % expected), and the
    overall mean must be within 5 % of the state dimension (an over- or under-confident filter
    misses both by far)."""
    rng = np.random.default_rng(7)
    F, H, Q, R = _random_linear_system(rng)
    ukf = UnscentedKalmanFilter(4, Q, R)
    runs, steps = 40, 100
    nees = np.zeros(steps)
    cq, cr = np.linalg.cholesky(Q), np.linalg.cholesky(R)
    for _ in range(runs):
        truth = rng.normal(size=4)
        state = GaussianState(np.zeros(4), np.eye(4))
        state = GaussianState(truth + rng.normal(size=4), np.eye(4))
        for k in range(steps):
            truth = F @ truth + cq @ rng.normal(size=4)
            y = H @ truth + cr @ rng.normal(size=2)
            state = ukf.predict(state, lambda pts: pts @ F.T)
            state = ukf.update(state, y, lambda pts: pts @ H.T).state
            e = truth - state.x
            nees[k] += e @ np.linalg.solve(state.P, e)
    per_step = nees / runs
    lo, hi = chi2.ppf([0.025, 0.975], 4 * runs) / runs
    assert np.mean((per_step >= lo) & (per_step <= hi)) >= 0.9
    assert abs(per_step.mean() - 4.0) < 0.2


def test_disturbance_estimator_recovers_a_constant_disturbance() -> None:
    """On the controller model itself with a constant u_kIS, the augmented filter finds it."""
    model = discretise()
    est = DisturbanceEstimator(model, 120.0)
    x = np.zeros(NX)
    d_true = 0.8
    for _ in range(400):
        x = model.a @ x + model.bk * d_true
        est.predict(0.0)
        est.update(120.0 + x[0])
    assert abs(est.disturbance - d_true) < 0.05
