"""The state estimator of the controller: a UKF on the Lunze model augmented with the sensitivity
disturbance as a random-walk state.

Filter state ``z = [x_1 .. x_12, d]``::

    x+ = A_d x + B_d u + B^kIS_d d + w_x,    d+ = d + w_d,    y = x_1 + G_b + v

Why the augmentation: with process noise spread over the 12 model states, the filter explains every
model error a little everywhere and the training data of eq. 4 stay within +-0.06 mg/dl/min, too
small for the GP to learn from (measured on the first prototype of the loop). With a disturbance
state that enters through row 4 (where the paper's k_IS acts) and carries most of the process
noise, unexplained glucose dynamics are attributed to the sensitivity channel, which is what eq. 4
then reads back out.

The paper's UKF runs on a reduced-order nonlinear Lunze model that is not published. With a linear
controller model the UKF's sigma-point machinery is exact (equal to the Kalman filter, which the
tests check); with the model kind ``identified-nonlinear`` the filter steps our reduced nonlinear
variant (:mod:`study.control.lunze_nonlinear`, whose Jacobian at basal is the CFTOC's model).

Measurement noise: the CGM noise of the UVA/Padova sensor model has SD 11.7 mg/dl but is strongly
autocorrelated (0.69 at 15 min); a white-noise filter cannot tell it from glucose. ``r_mg_dl`` sets
the white-noise SD the filter assumes.

The MPC is given its estimator (:class:`Estimator`, what it calls): this UKF by default, or
:class:`TrueStateEstimator`, which knows the plant's true glucose (its docstring says what "true
state" can and cannot mean for this model).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from study.common.errors import check_positive, check_range
from study.control.lunze import NX, Array, DiscreteLunze
from study.control.lunze_nonlinear import step as nonlinear_step
from study.control.ukf import GaussianState, SigmaWeights, UnscentedKalmanFilter

_add = np.add.reduce


@dataclass(frozen=True)
class FilterConfig:
    """Noise model of the filter.

    ``q_state`` variance per step on each of the 12 model states, ``q_disturbance`` on ``d``
    ((mg/dl/min)^2 per step), ``r_mg_dl`` measurement SD (mg/dl), ``p0_glucose`` initial SD of
    ``x_1`` (mg/dl), ``p0_disturbance`` initial SD of ``d``.

    ``meal_cv``: the relative error of an announced meal's size (SD over the announced grams,
    dimensionless). At an announcement the gut state ``x12`` jumps by ``meal_scale * grams`` and its
    variance grows by ``(meal_cv * meal_scale * grams)^2``, so the readings that follow can correct
    the meal the filter believes in. 0 (the default) is the paper's filter, in which an announced
    meal is a known input: a meal announced but not eaten then stays in the gut states, the filter
    explains the missing rise by the disturbance ``d`` alone, and its glucose estimate runs far
    above the readings (child#001, identified model, a 90 g meal not eaten: estimate 348 mg/dl
    against a reading of 147, and the MPC doses for it). 0.3 is the value the fault campaign
    uses: carbohydrate counts of adults with type 1 diabetes err by about 20-30 % of the meal in
    published studies.
    """

    q_state: float = 1e-6
    q_disturbance: float = 3e-2
    r_mg_dl: float = 8.0
    p0_glucose: float = 10.0
    p0_state: float = 1e-2
    p0_disturbance: float = 0.1
    meal_cv: float = 0.0

    def __post_init__(self) -> None:
        check_positive(
            self,
            "filter",
            ("q_state", "q_disturbance", "r_mg_dl", "p0_glucose", "p0_state", "p0_disturbance"),
        )
        check_range("filter.meal_cv", self.meal_cv, 0.0, 2.0)


class DisturbanceEstimator:
    """UKF over ``[x, d]``; inputs and measurements in the controller's units (the default
    :class:`Estimator` of the MPC).

    Parameters
    ----------
    model : DiscreteLunze
        The controller model (its nonlinear variant, if it has one, steps the sigma points).
    basal_glucose_mg_dl : float
        The patient's basal glucose ``Gb`` (mg/dl): the measurement is ``x_1 + Gb``.
    cfg : FilterConfig
        The noise model.
    """

    def __init__(
        self, model: DiscreteLunze, basal_glucose_mg_dl: float, cfg: FilterConfig = FilterConfig()
    ) -> None:
        self.model = model
        self.basal_glucose = basal_glucose_mg_dl
        n = NX + 1
        q = np.full(n, cfg.q_state)
        q[NX] = cfg.q_disturbance
        self.ukf = UnscentedKalmanFilter(n, np.diag(q), np.array([[cfg.r_mg_dl**2]]), SigmaWeights())
        p0 = np.full(n, cfg.p0_state**2)
        p0[0] = cfg.p0_glucose**2
        p0[NX] = cfg.p0_disturbance**2
        self.state = GaussianState(np.zeros(n), np.diag(p0))
        # transition of the augmented state, applied to all sigma points at once
        f = np.zeros((n, n))
        f[:NX, :NX] = model.a
        f[:NX, NX] = model.bk
        f[NX, NX] = 1.0
        self._f_t = f.T
        self._b = np.r_[model.b, 0.0]

    @property
    def x(self) -> Array:
        """Estimate of the 12 model states."""
        return self.state.x[:NX]

    @property
    def disturbance(self) -> float:
        """Estimate of ``d`` (mg/dl/min)."""
        return float(self.state.x[NX])

    @staticmethod
    def _valid(state: GaussianState) -> bool:
        # one reduction per array: a NaN or inf anywhere makes the sum non-finite (as does a sum past
        # 1e308, which no usable covariance reaches); four times cheaper than isfinite + all. The
        # ufunc's reduce itself, the sum ndarray.sum computes, without its Python-level wrapper
        return (
            math.isfinite(_add(state.x, axis=None))
            and math.isfinite(_add(state.P, axis=None))
            and bool((state.P.diagonal() > 0).all())
        )

    def _transition(self, u_mU_per_min: float) -> Callable[[Array], Array]:
        """The augmented transition over all sigma points: linear, or the nonlinear model's step
        with the disturbance entering row 4 through ``B^kIS_d`` (``d`` is a random walk)."""
        nl = self.model.nonlinear
        if nl is None:
            bu = self._b * u_mU_per_min
            return lambda pts: pts @ self._f_t + bu
        bk = self.model.bk

        def f(pts: Array) -> Array:
            out = pts.copy()
            out[:, :NX] = nonlinear_step(nl, pts[:, :NX], u_mU_per_min) + pts[:, NX:] * bk
            return out

        return f

    def predict(self, u_mU_per_min: float) -> None:
        """Time update over one step with insulin ``u`` (mU/min above basal) held; a step that
        would leave a non-finite or non-positive covariance is not taken.

        Parameters
        ----------
        u_mU_per_min : float
            The insulin delivered over the step, above basal (mU/min).
        """
        try:
            new = self.ukf.predict(self.state, self._transition(u_mU_per_min))
        except np.linalg.LinAlgError:
            new = self.state
        if self._valid(new):
            self.state = new

    def add_impulse(self, dx: Array, variance: Array | None = None) -> None:
        """Jump ``dx`` of the 12 model states at this tick (announced meal, bolus), with
        ``variance`` (per state, the squared units of the state; optional) added to the
        covariance's diagonal when the jump is uncertain.

        Parameters
        ----------
        dx, variance : numpy.ndarray
            As above.
        """
        x = self.state.x.copy()
        x[:NX] += dx
        p = self.state.P
        if variance is not None:
            p = p.copy()
            p[np.arange(NX), np.arange(NX)] += variance
        self.state = GaussianState(x, p)

    def update(self, cgm_mg_dl: float) -> float:
        """Measurement update with a CGM reading (mg/dl); returns the innovation (mg/dl), or NaN if
        the update was rejected because it would leave a non-finite or non-positive covariance (a
        numerical guard: with the sensor guard off an absurd reading can reach the filter).

        Parameters
        ----------
        cgm_mg_dl : float
            The accepted reading (mg/dl).

        Returns
        -------
        float
            The innovation (mg/dl), or NaN.
        """
        gb = self.basal_glucose
        try:
            res = self.ukf.update(self.state, cgm_mg_dl, lambda pts: pts[:, 0] + gb)
        except np.linalg.LinAlgError:
            return float("nan")
        if not self._valid(res.state):
            return float("nan")
        self.state = res.state
        return float(res.innovation[0])


class Estimator(Protocol):
    """What the MPC asks of its state estimator, once per tick in this order: :meth:`predict`
    over the last period, :meth:`add_impulse` for an announced meal or a bolus, :meth:`update`
    with the accepted CGM reading; then it reads :attr:`x` and :attr:`disturbance`. States are the
    controller model's (deviations from basal; ``x_1`` glucose in mg/dl), inputs mU/min above
    basal. :class:`DisturbanceEstimator` (the UKF, the default) and :class:`TrueStateEstimator`
    are the two the suite has."""

    @property
    def x(self) -> Array:
        """Estimate of the 12 model states."""
        ...

    @property
    def disturbance(self) -> float:
        """Estimate of the sensitivity disturbance ``d`` (mg/dl/min)."""
        ...

    def predict(self, u_mU_per_min: float) -> None:
        """Time update over one step with insulin ``u`` (mU/min above basal) held.

        Parameters
        ----------
        u_mU_per_min : float
            The insulin delivered over the step, above basal (mU/min).
        """
        ...

    def add_impulse(self, dx: Array, variance: Array | None = None) -> None:
        """Jump of the model states at this tick (announced meal, bolus).

        Parameters
        ----------
        dx : numpy.ndarray
            The jump of each of the 12 states.
        variance : numpy.ndarray, optional
            Its uncertainty per state (the squared units of the state), if any.
        """
        ...

    def update(self, cgm_mg_dl: float) -> float:
        """Measurement update with the accepted CGM reading; returns the innovation (mg/dl).

        Parameters
        ----------
        cgm_mg_dl : float
            The reading (mg/dl).

        Returns
        -------
        float
            Glucose as measured minus as predicted (mg/dl); NaN if the update was not applied.
        """
        ...


class TrueStateEstimator:
    """The "true-state" estimator: the controller model's state with its glucose set to the
    plant's true blood glucose at every accepted tick, the other states the model's own.

    What "true state" means here: the plant (the 13-state UVA/Padova model) and the controller
    model (the 12-state Lunze model) have different states, and no map from one to the other
    exists in general, so the Lunze state of a UVA/Padova patient is not defined. What is defined
    is its one measured state, glucose: this estimator sets ``x_1`` to the plant's plasma glucose
    (``Gp / Vg``, without the sensor's lag and noise) minus ``Gb`` at each tick whose reading the
    safety layer accepts (the CGM reading itself is not used), and steps the other 11 states (the
    insulin depot and action, the gut) open loop with the model, the insulin the pump delivered
    and the announced meals and boluses, with no noise and no correction. The disturbance ``d``
    is held at 0: the glucose the model failed to predict shows in the next training point
    (eq. 4) rather than in a filtered ``d``. So it is the MPC with perfect glucose knowledge, not
    with perfect knowledge of the patient: the comparison it allows is how much the UKF's
    glucose error (CGM noise and lag) costs the controller.

    Parameters
    ----------
    model : DiscreteLunze
        The controller model (its nonlinear variant steps the states if it has one).
    basal_glucose_mg_dl : float
        The patient's basal glucose ``Gb`` (mg/dl), the model's linearisation point.
    true_glucose_mg_dl : callable
        ``true_glucose_mg_dl()`` is the plant's blood glucose now (mg/dl); the closed loop passes
        its plant's.
    """

    def __init__(self, model: DiscreteLunze, basal_glucose_mg_dl: float,
                 true_glucose_mg_dl: Callable[[], float]) -> None:  # fmt: skip
        self.model = model
        self.basal_glucose = basal_glucose_mg_dl
        self._true = true_glucose_mg_dl
        self._x = np.zeros(NX)

    @property
    def x(self) -> Array:
        """The 12 model states (``x_1`` the true glucose minus ``Gb`` after an update)."""
        return self._x

    @property
    def disturbance(self) -> float:
        """Always 0 (see the class docstring)."""
        return 0.0

    def predict(self, u_mU_per_min: float) -> None:
        """Step the model states open loop over one step with ``u`` (mU/min above basal) held.

        Parameters
        ----------
        u_mU_per_min : float
            The insulin delivered over the step, above basal (mU/min).
        """
        nl = self.model.nonlinear
        if nl is None:
            self._x = self.model.a @ self._x + self.model.b * u_mU_per_min
        else:
            self._x = nonlinear_step(nl, self._x[None, :], u_mU_per_min)[0]

    def add_impulse(self, dx: Array, variance: Array | None = None) -> None:
        """Add ``dx`` (an announced meal's or a bolus's impulse, 12 values) to the states as it is;
        ``variance`` (optional) is not used, for this estimator carries no uncertainty.

        Parameters
        ----------
        dx, variance : numpy.ndarray
            See above.
        """
        self._x = self._x + dx

    def update(self, cgm_mg_dl: float) -> float:
        """Set ``x_1`` to the plant's true glucose minus ``Gb``; returns the change (mg/dl).

        Parameters
        ----------
        cgm_mg_dl : float
            The accepted reading; not used (the plant's glucose is).

        Returns
        -------
        float
            True glucose minus the model's prediction of it (mg/dl).
        """
        glucose = float(self._true()) - self.basal_glucose
        innovation = glucose - float(self._x[0])
        self._x = self._x.copy()
        self._x[0] = glucose
        return innovation
