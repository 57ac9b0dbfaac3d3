"""The not-a-knot cubic spline of the CGM's noise model, without scipy.interpolate.

simglucose draws the sensor's noise on a 15-min grid and interpolates it with a cubic spline; the
suite's sensor does the same with :func:`not_a_knot_spline`. It is written here, not taken from
``scipy.interpolate.CubicSpline``, because importing ``scipy.interpolate`` (which loads
``scipy.optimize``) cost a third of a second of every run's start-up, more than the rest of the
sensor, and the spline is one tridiagonal solve. It follows ``CubicSpline``'s own arithmetic
step by step (its not-a-knot system, LAPACK ``dgtsv``'s elimination with partial pivoting, its
Hermite coefficients and ``PPoly``'s Horner order), so that it gives scipy's numbers; a test
compares the two (equal to the last digit on the machines tried, within a few units in the last
place allowed, since another LAPACK build may fuse a multiply and an add).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

Array = npt.NDArray[np.float64]


def not_a_knot_spline(knots: npt.ArrayLike, values: npt.ArrayLike, at: npt.ArrayLike) -> Array:
    """The cubic spline through ``(knots, values)`` with not-a-knot ends, evaluated at ``at``.

    Parameters
    ----------
    knots : array_like
        ``x``, strictly increasing, at least 4.
    values : array_like
        ``y`` at the knots (as many).
    at : array_like
        Where to evaluate; outside ``[x[0], x[-1]]`` the end pieces are extrapolated.

    Returns
    -------
    ndarray
        The spline's values at ``at``.

    The slopes ``s`` solve, for the interior knots,
    ``dx_i s_{i-1} + 2 (dx_{i-1} + dx_i) s_i + dx_{i-1} s_{i+1} = 3 (dx_i m_{i-1} + dx_{i-1} m_i)``
    (``m`` the secant slopes), with a continuous third derivative at the second and the
    second-to-last knot. Each piece is ``c0 h^3 + c1 h^2 + c2 h + c3`` in ``h = at - x_i``.
    """
    x, y = np.asarray(knots, dtype=np.float64), np.asarray(values, dtype=np.float64)
    where = np.asarray(at, dtype=np.float64)
    n = len(x)
    if n < 4 or len(y) != n or not np.all(np.diff(x) > 0):
        raise ValueError("not_a_knot_spline: needs at least 4 strictly increasing knots, one value each")
    dx = np.diff(x)
    slope = np.diff(y) / dx
    upper, diag, lower = np.zeros(n), np.zeros(n), np.zeros(n)  # rows 0, 1, 2 of the banded form
    diag[1:-1] = 2 * (dx[:-1] + dx[1:])
    upper[2:] = dx[:-1]
    lower[:-2] = dx[1:]
    b = np.empty(n)
    b[1:-1] = 3 * (dx[1:] * slope[:-1] + dx[:-1] * slope[1:])
    d = x[2] - x[0]
    diag[0], upper[1] = dx[1], d
    b[0] = ((dx[0] + 2 * d) * dx[1] * slope[0] + dx[0] ** 2 * slope[1]) / d
    d = x[-1] - x[-3]
    diag[-1], lower[-2] = dx[-2], d
    b[-1] = (dx[-1] ** 2 * slope[-2] + (2 * d + dx[-1]) * dx[-2] * slope[-1]) / d
    s = np.array(_tridiagonal_solve(lower[:-1].tolist(), diag.tolist(), upper[1:].tolist(), b.tolist()))
    t = (s[:-1] + s[1:] - 2 * slope) / dx
    c0, c1, c2, c3 = t / dx, (slope - s[:-1]) / dx - t, s[:-1], y[:-1]
    i = np.clip(np.searchsorted(x, where, side="right") - 1, 0, n - 2)
    h = where - x[i]
    out: Array = c3[i] + c2[i] * h
    out = out + c1[i] * (h * h)
    out = out + c0[i] * (h * h * h)
    return out


def _tridiagonal_solve(dl: list[float], d: list[float], du: list[float], b: list[float]) -> list[float]:
    """LAPACK ``dgtsv`` for one right-hand side: Gaussian elimination with partial pivoting of the
    matrix with sub-, main and superdiagonal ``dl``, ``d``, ``du``, in its order of operations.
    Plain floats: a loop of a few hundred steps, faster than numpy scalars."""
    n = len(d)
    du2 = [0.0] * n  # the second superdiagonal an interchange fills in
    for i in range(n - 1):
        if abs(d[i]) >= abs(dl[i]):
            if d[i] == 0.0:
                raise ValueError("not_a_knot_spline: singular system")
            fact = dl[i] / d[i]
            d[i + 1] = d[i + 1] - fact * du[i]
            b[i + 1] = b[i + 1] - fact * b[i]
        else:
            fact = d[i] / dl[i]
            d[i] = dl[i]
            temp = d[i + 1]
            d[i + 1] = du[i] - fact * temp
            if i < n - 2:
                du2[i] = du[i + 1]
                du[i + 1] = -fact * du2[i]
            du[i] = temp
            temp = b[i]
            b[i] = b[i + 1]
            b[i + 1] = temp - fact * b[i + 1]
    if d[n - 1] == 0.0:
        raise ValueError("not_a_knot_spline: singular system")
    b[n - 1] = b[n - 1] / d[n - 1]
    b[n - 2] = (b[n - 2] - du[n - 2] * b[n - 1]) / d[n - 2]
    for i in range(n - 3, -1, -1):
        b[i] = (b[i] - du[i] * b[i + 1] - du2[i] * b[i + 2]) / d[i]
    return b
