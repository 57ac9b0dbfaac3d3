"""Least squares whose forward-difference Jacobian is one batched evaluation.

The fits' residuals are simulations, and a batch of ``P`` models stepped together costs little more
than one (numpy's per-call overhead, not arithmetic, is a step's cost), so the residual function
here takes a stack of parameter vectors. Each evaluation at ``z`` also evaluates the forward
neighbours ``z + h_i e_i`` (``h_i = sqrt(eps) max(1, |z_i|)``, the size of scipy's ``2-point``
step, always forward), and the Jacobian ``least_squares`` asks for after an accepted step, at the
point just evaluated, is read back: one batch per accepted step instead of ``1 + len(z)``
evaluations (a rejected trial's neighbours are evaluated and not used).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import numpy.typing as npt

Array = npt.NDArray[np.float64]


class BatchedResiduals:
    """``fun`` and ``jac`` for ``scipy.optimize.least_squares`` from ``rows``, a function of a stack
    of parameter vectors (P, n) returning their residual vectors (P, m)."""

    def __init__(self, rows: Callable[[Array], Array]) -> None:
        self._rows = rows
        self._last: dict[bytes, tuple[Array, Array]] = {}

    @staticmethod
    def points(z: Array) -> tuple[Array, Array]:
        """``z`` and its forward-difference neighbours (rows), and the steps actually taken."""
        eps = np.sqrt(np.finfo(float).eps)
        pts = np.repeat(z[None, :], len(z) + 1, axis=0)
        diag = np.arange(len(z))
        pts[1:][diag, diag] += eps * np.maximum(1.0, np.abs(z))
        return pts, pts[1:][diag, diag] - z

    def fun(self, z: Array) -> Array:
        """Residuals at ``z`` (its neighbours' are kept for :meth:`jac`)."""
        pts, h = self.points(z)
        rows = self._rows(pts)
        self._last.clear()
        self._last[z.tobytes()] = (rows, h)
        out: Array = rows[0]
        return out

    def jac(self, z: Array) -> Array:
        """Forward-difference Jacobian at ``z`` (m, n)."""
        if z.tobytes() not in self._last:
            self.fun(z)
        rows, h = self._last[z.tobytes()]
        out: Array = ((rows[1:] - rows[0]) / h[:, None]).T
        return out
