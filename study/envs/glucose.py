"""A gymnasium environment on the suite's own open-loop run: virtual patient, CGM and pump.

Each environment step is one control period of 5 min: the agent's insulin rate (U/h) is held,
through the pump, over the five one-minute plant steps of :class:`study.sim.open_loop.OpenLoopRun`
(the same object ``study simulate`` steps), with the scenario's meals eaten and k_IS(t) applied.

Observation (``Box``, float64, shape (2,)): the CGM reading now (mg/dl, in the sensor's range
[39, 600]) and the carbohydrate announced now (g, in [0, 1000]: the suite accepts meals up to
500 g, and two may be announced in the same period). A meal is announced, as in the closed loop, at
the first period at or after its announcement; unannounced meals are eaten but never shown.

Action (``Box``, float64, shape (1,)): the insulin rate in U/h, in [0, the pump's maximum basal]
(30 U/h for the Insulet pump). The pump clips anything else as it clips any request: below 0 to
0, above the maximum to the maximum, a non-finite rate to 0.

Reward: simglucose's ``risk_diff``, the negative change of the risk index of Kovatchev et al.
("Symmetrization of the blood glucose measurement scale and its applications", Diabetes Care
20(11):1655-1658, 1997) over the step, ``r(CGM before) - r(CGM after)`` with ``r = 10 f^2``,
``f = 1.509 (ln(G)^1.084 - 5.381)`` and ``r = 100`` at or beyond the formula's fit range (20 and
600 mg/dl), as simglucose caps it. It is computed on the CGM reading, as simglucose does (which
averages the five per-minute readings of the period; here the sensor samples once per period, so
its reading is the sample).

Termination: true blood glucose below 40 or above 600 mg/dl at the end of a step. There the CGM
is pinned at its limits (39, 600), so the observation no longer says where glucose is, and the
model leaves the range it was built for; simglucose's 70/350 would end a basal-only week at its
first ordinary meal peak. Truncation: at the end of the episode (``days`` whole days).

Seeding: ``reset(seed=...)`` seeds gymnasium's generator (``np_random``); each reset draws from
it the seed of the scenario's meals and the seed of the CGM noise (both in ``info``), so a seeded
reset replays the same episode, and an unseeded one continues the stream. The constructor's
``seed`` seeds the first reset that is given none.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any, SupportsFloat

import gymnasium
import numpy as np
import numpy.typing as npt
import pandas as pd

from study.common.errors import InputError
from study.devices.pump import load_pump
from study.devices.sensor import load_sensor
from study.patient.patients import Patient, resolve_patient
from study.patient.sensitivity import load_profile
from study.sim.open_loop import OpenLoopConfig, OpenLoopRun
from study.sim.scenario import Meal
from study.sim.scenarios import TICK_MIN, get_scenario

Array = npt.NDArray[np.float64]

#: upper bound of the announced-carbohydrate observation, g (two of the largest meals accepted)
MAX_ANNOUNCED_G = 1000.0
#: true blood glucose that ends an episode, mg/dl (see the module docstring)
BG_LOW_MG_DL, BG_HIGH_MG_DL = 40.0, 600.0
#: the risk index's fit range (Kovatchev et al. 1997, in mg/dl), beyond which simglucose caps it
RISK_FIT_LOW_MG_DL, RISK_FIT_HIGH_MG_DL, RISK_CAP = 20.0, 600.0, 100.0
_SENSOR, _PUMP = "GuardianRT", "Insulet"


def risk_index(glucose_mg_dl: float) -> float:
    """Kovatchev's risk of one glucose value, ``10 f^2`` with ``f = 1.509 (ln(G)^1.084 - 5.381)``.

    Parameters
    ----------
    glucose_mg_dl : float
        Glucose, mg/dl.

    Returns
    -------
    float
        Risk (dimensionless, 0 at 112.5 mg/dl), 100 at or beyond 20 and 600 mg/dl.
    """
    if not RISK_FIT_LOW_MG_DL < glucose_mg_dl < RISK_FIT_HIGH_MG_DL:
        return RISK_CAP
    # float ** float is typed Any (it may be complex); ln(G) > 0 here, so the power is real
    f = 1.509 * (float(math.log(glucose_mg_dl) ** 1.084) - 5.381)
    return 10.0 * f * f


def announced_per_period(meals: Iterable[Meal], minutes: int) -> dict[int, float]:
    """Carbohydrate told (g) at each period start (minute), at the first one at or after each
    announcement, as the closed loop tells its controller; unannounced meals are left out."""
    out: dict[int, float] = {}
    for m in meals:
        tick = -(-m.announced_minute // TICK_MIN) * TICK_MIN
        if m.told_grams > 0 and tick < minutes:
            out[tick] = out.get(tick, 0.0) + m.told_grams
    return out


def _check_seed(seed: object) -> int | None:
    if seed is not None and (isinstance(seed, bool) or not (isinstance(seed, int) and 0 <= seed < 2**63)):
        raise InputError("seed", f"{seed!r}: a whole number >= 0, or None")
    return seed


class GlucoseEnv(gymnasium.Env[Array, Array]):
    """One virtual patient under the agent's insulin rate, one 5-min control period per step.

    Observation, action, reward, termination and seeding are described in the module docstring.

    Parameters
    ----------
    patient : str or Patient
        Virtual patient, e.g. ``"adult#001"`` (``study patients``), or a
        :class:`~study.patient.patients.Patient` of one's own; looked up once, here (the
        environment's ``patient`` is its name, ``params`` the object every episode runs).
    scenario : str
        Scenario of the meals (``study scenarios``), sizes as the scenario gives them.
    seed : int or None
        Seed of the first reset that is given none (None: gymnasium's own random seed).
    days : int
        Episode length in whole days (as the scenario allows); ``days * 288`` steps.
    sensitivity : str
        k_IS profile (``study profiles``) or a CSV file ``hour,k_is``.

    Raises
    ------
    InputError
        An unknown patient, scenario or profile, days the scenario does not allow, or a bad seed;
        the error names the field.
    """

    metadata: dict[str, Any] = {"render_modes": []}  # noqa: RUF012 (gymnasium's own attribute)

    def __init__(
        self, *, patient: str | Patient = "adult#001", scenario: str = "random", seed: int | None = None,
        days: int = 7, sensitivity: str = "constant",
    ) -> None:  # fmt: skip
        self.params = resolve_patient(patient)
        self.patient = self.params.name
        self._scenario = get_scenario(scenario)
        self.days = self._scenario.check_days(days)
        load_profile(sensitivity)  # checked now, not at the first reset
        self.sensitivity = sensitivity
        self._first_seed = _check_seed(seed)
        self.minutes = self.days * 1440
        sensor, pump = load_sensor(_SENSOR), load_pump(_PUMP)
        self.max_rate_u_per_h = pump.max_basal_u_per_min * 60.0
        self.observation_space = gymnasium.spaces.Box(
            low=np.array([sensor.lo, 0.0]), high=np.array([sensor.hi, MAX_ANNOUNCED_G]), dtype=np.float64
        )
        self.action_space = gymnasium.spaces.Box(0.0, self.max_rate_u_per_h, shape=(1,), dtype=np.float64)
        self._run: OpenLoopRun | None = None
        self._meals: tuple[Meal, ...] = ()
        self._announced: dict[int, float] = {}
        self._cgm_mg_dl = math.nan

    @property
    def meals(self) -> tuple[Meal, ...]:
        """The meals of the current episode (minutes since its start, grams)."""
        return self._meals

    def trace(self) -> pd.DataFrame:
        """The episode so far, one row per minute, with the columns of ``study simulate``."""
        if self._run is None:
            raise RuntimeError("reset() the environment first")
        return self._run.frame()

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Array, dict[str, Any]]:
        """Start an episode: new meals and CGM noise drawn from the environment's generator.

        Parameters
        ----------
        seed : int or None
            Reseeds gymnasium's generator (``np_random``); None continues it.
        options : dict or None
            Unused.

        Returns
        -------
        observation : numpy.ndarray
            CGM reading (mg/dl) and carbohydrate announced (g) at minute 0.
        info : dict
            ``time_min``, ``bg_mg_dl`` (true blood glucose), ``meal_seed``, ``cgm_seed``.
        """
        if seed is None and self._first_seed is not None:
            seed, self._first_seed = self._first_seed, None
        super().reset(seed=seed)
        meal_seed, cgm_seed = (int(self.np_random.integers(2**63)) for _ in range(2))
        events = self._scenario.events(self.days, np.random.default_rng(meal_seed))
        self._meals = events.meals
        self._announced = announced_per_period(events.meals, self.minutes)
        if any(g > MAX_ANNOUNCED_G for g in self._announced.values()):  # outside the observation space
            raise RuntimeError(f"more than {MAX_ANNOUNCED_G:g} g announced in one period")
        self._run = OpenLoopRun(OpenLoopConfig(
            patient=self.params, days=float(self.days), meals=events.meals, boluses=events.boluses,
            sensitivity=self.sensitivity, cgm_seed=cgm_seed, sensor=_SENSOR, pump=_PUMP,
        ))  # fmt: skip
        obs, bg = self._observe()
        return obs, {"time_min": 0, "bg_mg_dl": bg, "meal_seed": meal_seed, "cgm_seed": cgm_seed}

    def step(self, action: Array) -> tuple[Array, SupportsFloat, bool, bool, dict[str, Any]]:
        """Hold the insulin rate ``action`` (U/h, clipped by the pump) over one 5-min period.

        Parameters
        ----------
        action : numpy.ndarray
            One value: the insulin rate, U/h.

        Returns
        -------
        observation : numpy.ndarray
            CGM reading (mg/dl) and carbohydrate announced (g) at the end of the period.
        reward : float
            Risk index of the CGM before minus after the period (simglucose's ``risk_diff``).
        terminated : bool
            True blood glucose below 40 or above 600 mg/dl.
        truncated : bool
            The episode's last period is done.
        info : dict
            ``time_min``, ``bg_mg_dl`` (true blood glucose), ``insulin_u_per_h`` (delivered, mean
            over the period, with any scenario bolus).
        """
        run = self._run
        if run is None:
            raise RuntimeError("reset() the environment first")
        rate_u_per_min = float(np.asarray(action, dtype=np.float64).item()) / 60.0
        risk_before = risk_index(self._cgm_mg_dl)
        delivered_u = sum(run.step(rate_u_per_min) for _ in range(TICK_MIN))
        obs, bg = self._observe()
        reward = risk_before - risk_index(self._cgm_mg_dl)
        terminated = not BG_LOW_MG_DL <= bg <= BG_HIGH_MG_DL
        info = {"time_min": run.minute, "bg_mg_dl": bg, "insulin_u_per_h": delivered_u / TICK_MIN * 60.0}
        return obs, reward, terminated, run.minute >= run.minutes, info

    def _observe(self) -> tuple[Array, float]:
        """The observation now and the true blood glucose (mg/dl)."""
        assert self._run is not None
        bg, self._cgm_mg_dl = self._run.observe()
        grams = self._announced.get(self._run.minute, 0.0)
        return np.array([self._cgm_mg_dl, grams], dtype=np.float64), bg
