"""A general unscented Kalman filter with scaled sigma points (Julier 2002; Wan & van der Merwe 2000).

For a state of dimension ``n``, ``lambda = alpha^2 (n + kappa) - n`` and the ``2n + 1`` sigma points
are ``x``, ``x +- columns of sqrt((n + lambda) P)`` (Cholesky factor). Mean weights
``Wm0 = lambda / (n + lambda)``, ``Wmi = 1 / (2 (n + lambda))``; covariance weights
``Wc0 = Wm0 + 1 - alpha^2 + beta``, ``Wci = Wmi``. Process and measurement noise are additive::

    predict:  X_i = f(chi_i),  x- = sum Wm_i X_i,  P- = sum Wc_i (X_i - x-)(X_i - x-)^T + Q
    update:   Z_i = h(chi_i),  S = sum Wc_i (Z_i - z)(Z_i - z)^T + R,  Pxz = sum Wc_i (X_i - x)(Z_i - z)^T
              K = Pxz S^-1,  x+ = x + K (y - z),  P+ = P - K S K^T

On a linear model these are exactly the Kalman filter's equations, which the tests check to 1e-9.
The model functions are vectorised: ``f`` and ``h`` take all sigma points at once, shape (2n+1, n).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import cast

import numpy as np
import numpy.typing as npt

Array = npt.NDArray[np.float64]
BatchFn = Callable[[Array], Array]

# numpy's own Cholesky kernel, the one np.linalg.cholesky runs: called directly it computes the same
# factor bit for bit without the wrapper's checks and conversions (about half the cost of a call on
# the filter's 13 x 13 covariance, twice a tick); np.linalg.cholesky where numpy does not have it
_CHOLESKY_LO = getattr(getattr(np.linalg, "_umath_linalg", None), "cholesky_lo", None)


def _not_positive_definite(err: object, flag: int) -> None:
    raise np.linalg.LinAlgError("Matrix is not positive definite")


def _cholesky(a: Array) -> Array:
    """Lower Cholesky factor of a float64 matrix ``a``: what ``np.linalg.cholesky(a)`` returns
    (the same kernel, the same floats), raising :class:`numpy.linalg.LinAlgError` as it does when
    ``a`` is not positive definite."""
    if _CHOLESKY_LO is None or a.dtype != np.float64 or a.ndim != 2 or a.shape[0] != a.shape[1]:
        return cast(Array, np.linalg.cholesky(a))
    with np.errstate(call=_not_positive_definite, invalid="call", over="ignore", divide="ignore",
                     under="ignore"):  # fmt: skip
        out: Array = _CHOLESKY_LO(a, signature="d->d")
    return out


@dataclass(frozen=True)
class GaussianState:
    """A state estimate: mean ``x`` (n,) and covariance ``P`` (n, n)."""

    x: Array
    P: Array


@dataclass(frozen=True)
class UKFUpdate:
    """Result of a measurement update: the posterior, the innovation and its covariance."""

    state: GaussianState
    innovation: Array
    S: Array


@dataclass(frozen=True)
class SigmaWeights:
    """Scaled sigma-point parameters; ``alpha`` in (0, 1], ``beta = 2`` is optimal for Gaussians."""

    alpha: float = 1.0
    beta: float = 2.0
    kappa: float = 0.0


class UnscentedKalmanFilter:
    """Unscented Kalman filter for ``x+ = f(x) + w``, ``y = h(x) + v``, ``w ~ N(0, Q)``, ``v ~ N(0, R)``.

    Parameters
    ----------
    n : int
        State dimension.
    Q, R : ndarray
        Process (n, n) and measurement (m, m) noise covariances.
    weights : SigmaWeights
        Sigma-point scaling.
    """

    def __init__(self, n: int, Q: Array, R: Array, weights: SigmaWeights = SigmaWeights()) -> None:
        self.n = n
        self.Q = np.asarray(Q, dtype=float)
        self.R = np.atleast_2d(np.asarray(R, dtype=float))
        if self.Q.shape != (n, n):
            raise ValueError(f"Q must be {n}x{n}")
        lam = weights.alpha**2 * (n + weights.kappa) - n
        self._scale = n + lam
        if self._scale <= 0:
            raise ValueError("alpha^2 (n + kappa) must be positive")
        wm = np.full(2 * n + 1, 1.0 / (2.0 * self._scale))
        wc = wm.copy()
        wm[0] = lam / self._scale
        wc[0] = wm[0] + 1.0 - weights.alpha**2 + weights.beta
        self.wm, self.wc = wm, wc

    def sigma_points(self, state: GaussianState) -> Array:
        """The 2n+1 sigma points, shape (2n+1, n). ``P`` is kept symmetric by every update here."""
        root = _cholesky(self._scale * state.P).T
        n = self.n
        pts = np.empty((2 * n + 1, n))
        pts[0] = state.x
        np.add(state.x, root, out=pts[1 : n + 1])
        np.subtract(state.x, root, out=pts[n + 1 :])
        return pts

    def predict(self, state: GaussianState, f: BatchFn) -> GaussianState:
        """Time update through ``f`` (vectorised over sigma points)."""
        pts = f(self.sigma_points(state))
        x = self.wm @ pts
        d = pts - x
        P = (d.T * self.wc) @ d + self.Q
        return GaussianState(x, 0.5 * (P + P.T))

    def update(self, state: GaussianState, y: Array | float, h: BatchFn) -> UKFUpdate:
        """Measurement update with measurement ``y`` through ``h`` (vectorised)."""
        pts = self.sigma_points(state)
        zs = h(pts)
        if zs.ndim == 1:
            zs = zs[:, None]
        z = self.wm @ zs
        dz = zs - z
        dx = pts - state.x
        S = (dz.T * self.wc) @ dz + self.R
        Pxz = (dx.T * self.wc) @ dz
        # K = Pxz S^-1; a scalar measurement (the CGM) needs no factorisation
        K = Pxz / S[0, 0] if S.shape == (1, 1) else np.linalg.solve(S.T, Pxz.T).T
        innov = np.atleast_1d(np.asarray(y, dtype=float)) - z
        x = state.x + K @ innov
        P = state.P - K @ S @ K.T
        return UKFUpdate(GaussianState(x, 0.5 * (P + P.T)), innov, S)
