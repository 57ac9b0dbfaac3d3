"""Gaussian-process predictor of the sensitivity disturbance u_kIS (paper section IV-B).

Kernel (paper eq. 10-12), times in minutes::

    k_C(t, t') = theta^2 exp(-|t - t'| / l_E) exp(-2 sin^2(pi (t - t') / lambda) / l_P^2) + sigma_n^2 [t = t']

with Table I's values as defaults (theta 0.071, lambda 1440 min, l_P 0.549, l_E 4.1e4 min,
sigma_n 0.2). The ``sigma_n^2`` term is noise on the training targets only (a white-noise kernel),
as in the paper's use of it for noisy training data: predictions are of the latent disturbance.

Inference is exact with fixed hyperparameters and a zero prior mean. The Cholesky factor ``L`` of
``K + sigma_n^2 I`` is extended by one row per new point (``l = L^-1 k``, ``d = sqrt(k_nn - l.l)``),
and so is ``z = L^-1 y``: O(n^2) per point, never a refactorisation. A prediction at m points needs
``alpha = L^-T z`` (one O(n^2) triangular solve) for the mean and ``V = L^-1 K_*`` for the
variance, which is computed only for the points asked for (the controller asks for the first).

Storage: ``L`` lives in a C-ordered (size x size) array, zero beyond ``n`` rows and with a
unit diagonal there, so that triangular solves run on the whole block through BLAS ``dtrsv`` on the
Fortran view ``L.T`` without copying a sub-block (a copy of the n x n slice costs more than the
solve). The padded unknowns solve to zero and do not couple to the first ``n``.

The size: the floats of a solve depend on the size it runs on, not only on the first ``n`` rows,
for OpenBLAS solves in blocks of ``DTB_ENTRIES`` (64 on x86-64) rows, the backward solve's blocks
counted from the last row; a solve on any size that is a whole number of blocks gives the first
``n`` unknowns the same floats (the padded blocks add exact zeros; checked for every ``n`` up to
512 against the 512 x 512 solve with the locked OpenBLAS, and by identical closed-loop traces).
So with a ``capacity`` that is a multiple of :data:`SOLVE_BLOCK` (the default, 512) the array
holds ``n`` rounded up to :data:`SOLVE_BLOCK` and grows by one block when full: the results of
the ``capacity`` x ``capacity`` array doubled when full, at about a quarter of the work and
memory over a week (412 points). Any other ``capacity`` is kept as given and doubled, as before.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt

from study.common.errors import check_positive

Array = npt.NDArray[np.float64]

#: rows the triangular solves' size is rounded up to (module docstring): a multiple of OpenBLAS's
#: trsv blocking (64 on x86-64), with a margin for builds that block by 128
SOLVE_BLOCK = 128


@dataclass(frozen=True)
class GPHyperparameters:
    """Table I: ``theta`` (1), ``period_min`` lambda (min), ``l_p`` (1), ``l_e_min`` (min),
    ``sigma_n`` (1)."""

    theta: float = 0.071
    period_min: float = 1440.0
    l_p: float = 0.549
    l_e_min: float = 4.1e4
    sigma_n: float = 0.2

    def __post_init__(self) -> None:
        check_positive(self, "gp", ("theta", "period_min", "l_p", "l_e_min", "sigma_n"))


def kernel(t1: Array, t2: Array, hp: GPHyperparameters) -> Array:
    """Signal part ``theta^2 k_E k_P`` of the kernel between time vectors (no noise term)."""
    d: Array = np.subtract.outer(np.asarray(t1, dtype=float), np.asarray(t2, dtype=float))
    s = np.sin(np.pi * d / hp.period_min)
    out: Array = hp.theta**2 * np.exp(-np.abs(d) / hp.l_e_min - 2.0 * s * s / hp.l_p**2)
    return out


@dataclass(frozen=True)
class GPPrediction:
    """Posterior mean and standard deviation (latent, without sigma_n) at ``times``."""

    times: Array
    mean: Array
    std: Array


class IncrementalGP:
    """Exact GP regression with one-row Cholesky extension per added point.

    Parameters
    ----------
    hp : GPHyperparameters
        Kernel hyperparameters.
    capacity : int
        The storage the results are those of, doubled when exceeded: a multiple of
        :data:`SOLVE_BLOCK` is held as the points rounded up to it (the same floats, module
        docstring), any other as given.
    """

    def __init__(self, hp: GPHyperparameters = GPHyperparameters(), capacity: int = 512) -> None:
        # scipy.linalg imported where a GP is made, not with the module: a basal-bolus or oref run
        # imports the controller package and never loads scipy
        from scipy.linalg.blas import dtrsv

        self._dtrsv = dtrsv
        self.hp = hp
        self._blocked = capacity % SOLVE_BLOCK == 0
        size = SOLVE_BLOCK if self._blocked else capacity
        self._L = np.eye(size)
        self._t = np.zeros(size)
        self._y = np.zeros(size)
        self._z = np.zeros(size)
        self.n = 0
        self._alpha = np.zeros(0)
        self._alpha_n = -1
        self._ks_cache: tuple[Array, int, Array] | None = None

    @property
    def times(self) -> Array:
        """Times of the training points (min)."""
        return self._t[: self.n].copy()

    @property
    def values(self) -> Array:
        """Values of the training points (mg/dl/min)."""
        return self._y[: self.n].copy()

    def _grow(self) -> None:
        cap = len(self._t) + SOLVE_BLOCK if self._blocked else 2 * len(self._t)
        L = np.eye(cap)
        L[: self.n, : self.n] = self._L[: self.n, : self.n]
        self._L = L
        for name in ("_t", "_y", "_z"):
            arr = np.zeros(cap)
            arr[: self.n] = getattr(self, name)[: self.n]
            setattr(self, name, arr)

    def add(self, t: float, y: float) -> None:
        """Add one training point (time in minutes, value) in O(n^2)."""
        if self.n == len(self._t):
            self._grow()
        n = self.n
        k_nn = self.hp.theta**2 + self.hp.sigma_n**2
        if n:
            k = np.zeros(len(self._t))
            k[:n] = kernel(self._t[:n], np.array([t]), self.hp)[:, 0]
            row = self._forward(k)[:n]
            d2 = float(k_nn - row @ row)
            self._L[n, :n] = row
            z_new = float((y - row @ self._z[:n]) / math.sqrt(d2))
        else:
            d2 = k_nn
            z_new = y / math.sqrt(d2)
        self._L[n, n] = math.sqrt(d2)
        self._t[n], self._y[n], self._z[n] = t, y, z_new
        self.n = n + 1

    def _forward(self, b: Array) -> Array:
        """``L^-1 b`` for a right-hand side padded to the capacity."""
        return np.asarray(self._dtrsv(self._L.T, b, lower=0, trans=1))

    def _backward(self, b: Array) -> Array:
        """``L^-T b`` for a right-hand side padded to the capacity."""
        return np.asarray(self._dtrsv(self._L.T, b, lower=0, trans=0))

    def _cross_kernel(self, times: Array) -> Array:
        """``k(t_train, times)``, reusing the previous call's matrix when the horizon has moved
        on by one point (the controller's case: the same grid one step later) or not at all, so
        that only the new column and the rows of newly added points are evaluated. Every entry is
        computed by the same formula as a fresh evaluation, so the result is identical, and the
        times are compared by their bytes (a tenth of ``np.array_equal``'s cost): equal bytes are
        equal times (NaN aside, whose entries are NaN either way), and a miss only recomputes."""
        n = self.n
        cache = self._ks_cache
        if cache is not None:
            old_times, old_n, old = cache
            m = len(times)
            if len(old_times) == m and old_n <= n:
                if old_times.tobytes() == times.tobytes():
                    ks = np.empty((n, m))
                    ks[:old_n] = old
                elif m > 1 and old_times[1:].tobytes() == times[:-1].tobytes():
                    ks = np.empty((n, m))
                    ks[:old_n, :-1] = old[:, 1:]
                    ks[:old_n, -1:] = kernel(self._t[:old_n], times[-1:], self.hp)
                else:
                    ks = None
                if ks is not None:
                    if n > old_n:
                        ks[old_n:] = kernel(self._t[old_n:n], times, self.hp)
                    self._ks_cache = (times.copy(), n, ks)
                    return ks
        ks = kernel(self._t[:n], times, self.hp)
        self._ks_cache = (times.copy(), n, ks)
        return ks

    def predict(self, times: Array, std_points: int | None = None) -> GPPrediction:
        """Posterior mean at ``times``; std for the first ``std_points`` of them (all if None).

        Mean ``K_*^T (K + sigma_n^2 I)^-1 y``, variance ``theta^2 - ||L^-1 k_*||^2``; with no data,
        the prior (mean 0, std theta).
        """
        times = np.asarray(times, dtype=float)
        m = len(times)
        k_std = m if std_points is None else min(std_points, m)
        std = np.full(m, np.nan)
        if self.n == 0:
            std[:k_std] = self.hp.theta
            return GPPrediction(times, np.zeros(m), std)
        n = self.n
        Ks = self._cross_kernel(times)
        if self._alpha_n != n:  # alpha changes only when a point is added (not on discarded steps)
            z = np.zeros(len(self._t))
            z[:n] = self._z[:n]
            self._alpha = self._backward(z)[:n]
            self._alpha_n = n
        mean = Ks.T @ self._alpha
        for j in range(k_std):
            col = np.zeros(len(self._t))
            col[:n] = Ks[:, j]
            v = self._forward(col)[:n]
            std[j] = math.sqrt(max(self.hp.theta**2 - float(v @ v), 0.0))
        return GPPrediction(times, mean, std)


def log_marginal_likelihood(t: Array, y: Array, hp: GPHyperparameters) -> float:
    """``log p(y | t, hp) = -y^T K^-1 y / 2 - log|K| / 2 - n log(2 pi) / 2`` with ``K = k_C(t, t)``."""
    from scipy.linalg import cho_solve

    K = kernel(t, t, hp) + hp.sigma_n**2 * np.eye(len(t))
    L = np.linalg.cholesky(K)
    a = cho_solve((L, True), y)
    return float(-0.5 * y @ a - np.log(np.diag(L)).sum() - 0.5 * len(t) * math.log(2 * math.pi))


def fit_theta_lp(t: Array, y: Array, hp: GPHyperparameters = GPHyperparameters()) -> GPHyperparameters:
    """Maximise the marginal likelihood over ``theta`` and ``l_P`` (the two the paper fitted).

    The other hyperparameters stay fixed. Optimised in log space with L-BFGS-B from ``hp``, bounds
    theta in [1e-3, 10], l_P in [0.05, 10]. Used only when asked (it refactorises: O(n^3)).
    """
    from scipy.optimize import minimize  # here: scipy.optimize is start-up time for every other run

    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)

    def neg(p: Array) -> float:
        return -log_marginal_likelihood(t, y, replace(hp, theta=math.exp(p[0]), l_p=math.exp(p[1])))

    res = minimize(
        neg,
        np.log([hp.theta, hp.l_p]),
        method="L-BFGS-B",
        bounds=[(math.log(1e-3), math.log(10.0)), (math.log(0.05), math.log(10.0))],
    )
    return replace(hp, theta=float(math.exp(res.x[0])), l_p=float(math.exp(res.x[1])))
