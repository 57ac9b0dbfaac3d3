"""Insulin-on-board limit on the controller's insulin above basal (see :mod:`study.safety.layer`).

The constraint of Ellingsen et al.'s MPC with insulin on board, as clinical AID systems keep it
(OpenAPS oref0's ``max_iob`` and eventual-glucose rule, Loop's dosing from the eventual glucose):
the controller may add insulin above basal over the next tick only while the insulin still acting
stays within what the glucose above target and the carbohydrate still to come call for,

.. math::

    IOB(t) + (r - r_b) T_s \\le \\frac{\\max(G - G_t, 0)}{D} + \\frac{COB(t)}{CR},

``IOB`` the net insulin on board (U: every bolus and every deviation of the delivered rate from
basal, negative while suspended), ``r`` the requested rate and ``r_b`` the basal rate (U/min),
``G`` the accepted CGM and ``G_t`` the target (mg/dl, the patient's fasting glucose), ``D`` the
patient's drop per unit (mg/dl/U), ``COB`` the announced carbohydrate not yet absorbed (g) and
``CR`` the carbohydrate ratio (g/U). Requests below basal always pass. The limit is on the
controller's basal channel: meal boluses (the therapy's CR dose) and a controller's correction
boluses are counted into the insulin on board but not held. Why: a model-based
controller doses on its model's glucose forecast, and a forecast that is wrong high (a disturbance
estimate left over from a forgotten meal, a meal announced but not eaten, the plant's stronger
response at high glucose) stacks insulin the glucose seen cannot absorb; the bound uses only the
CGM, the insulin given and the patient's therapy parameters, none of the controller's model.

Insulin on board follows the exponential activity curve of OpenAPS and Loop (rapid-acting
analogue, peak ``tp`` 75 min, duration ``td`` 300 min, their defaults), the fraction of a dose
still to act after ``t`` min:

.. math::

    \\tau = t_p \\frac{1 - t_p / t_d}{1 - 2 t_p / t_d}, \\quad a = \\frac{2\\tau}{t_d}, \\quad
    S = \\frac{1}{1 - a + (1 + a) e^{-t_d / \\tau}},

    IOB_1(t) = 1 - S (1 - a) \\left[\\left(\\frac{t^2}{\\tau t_d (1 - a)} - \\frac{t}{\\tau} - 1\\right)
    e^{-t/\\tau} + 1\\right], \\quad 0 \\le t \\le t_d,

and carbohydrate on board is absorbed linearly over ``carb_absorption_min`` (Loop's 3-h default).
"""

from __future__ import annotations

import math
from operator import mul

from study.safety.config import SafetyConfig

#: most ages :class:`IOBGuard` remembers (doses on the 5-min grid within the insulin duration need
#: one per tick of it)
MEMO_SIZE = 4096


def iob_fraction(t_min: float, peak_min: float, duration_min: float) -> float:
    """Fraction of a dose given ``t_min`` ago still to act (module docstring; 1 at 0, 0 from
    ``duration_min`` on)."""
    if t_min <= 0.0:
        return 1.0
    if t_min >= duration_min:
        return 0.0
    tp, td = peak_min, duration_min
    tau = tp * (1.0 - tp / td) / (1.0 - 2.0 * tp / td)
    a = 2.0 * tau / td
    s = 1.0 / (1.0 - a + (1.0 + a) * math.exp(-td / tau))
    inner = (t_min**2 / (tau * td * (1.0 - a)) - t_min / tau - 1.0) * math.exp(-t_min / tau) + 1.0
    return 1.0 - s * (1.0 - a) * inner


class _FractionMemo(dict[float, float]):
    """:func:`iob_fraction` by age (min) for one curve, computed on first look-up and remembered
    (at most :data:`MEMO_SIZE` ages). A dict with ``__missing__`` so that :meth:`IOBGuard.on_board`
    looks ages up through ``dict.__getitem__``, a C call per dose instead of a Python one."""

    def __init__(self, peak_min: float, duration_min: float) -> None:
        super().__init__()
        self.peak = peak_min
        self.duration = duration_min

    def __missing__(self, age_min: float) -> float:
        fraction = iob_fraction(age_min, self.peak, self.duration)
        if len(self) < MEMO_SIZE:
            self[age_min] = fraction
        return fraction


class IOBGuard:
    """Net insulin and carbohydrate on board, and the room they leave (module docstring).

    ``drop_per_unit_mg_dl`` (mg/dl/U), ``carb_ratio_g_per_u`` (g/U), ``target_mg_dl`` (mg/dl),
    ``basal_u_per_min`` (U/min), ``ts_min`` the control period (min).
    """

    def __init__(
        self,
        cfg: SafetyConfig,
        ts_min: float,
        basal_u_per_min: float,
        drop_per_unit_mg_dl: float,
        *,
        carb_ratio_g_per_u: float,
        target_mg_dl: float,
    ) -> None:
        self.cfg = cfg
        self.ts = ts_min
        self.basal = basal_u_per_min
        self.drop = drop_per_unit_mg_dl
        self.cr = carb_ratio_g_per_u
        self.target = target_mg_dl
        # the doses as two parallel lists (times, units), in the order given, so that on_board sums
        # them with C-level iterators in that order (the same floats as a sum over (t, u) pairs)
        self._dose_t: list[float] = []
        self._dose_u: list[float] = []
        # whether the dose times never decreased: then the doses that have finished acting are a
        # prefix of the lists and forget drops them without rebuilding the lists every tick
        self._in_order = True
        self._meals: list[tuple[float, float]] = []
        # iob_fraction by age (min): doses are given on the tick grid, so a week's ticks ask for a
        # few dozen distinct ages, each computed once (bounded for doses off the grid)
        self._fractions = _FractionMemo(cfg.insulin_peak_min, cfg.insulin_duration_min)

    def dose(self, time_min: float, units: float) -> None:
        """Insulin given at ``time_min`` beyond basal (U; negative for less than basal)."""
        if units != 0.0 and math.isfinite(units):
            times = self._dose_t
            if times and not time_min >= times[-1]:  # also a NaN time: filtered in full from now on
                self._in_order = False
            times.append(time_min)
            self._dose_u.append(units)

    def meal(self, time_min: float, grams: float) -> None:
        """An announced meal."""
        if grams > 0:
            self._meals.append((time_min, grams))

    def not_eaten(self, announced_min: float, grams: float) -> None:
        """Remove an announced meal taken as not eaten."""
        self._meals = [m for m in self._meals if m != (announced_min, grams)]

    def forget(self, time_min: float) -> None:
        """Drop the doses that have finished acting and the meals absorbed by ``time_min``."""
        duration = self.cfg.insulin_duration_min
        times, units = self._dose_t, self._dose_u
        if self._in_order:
            # times ascending: ``time_min - t < duration`` fails on a prefix only (float
            # subtraction is monotone), which is exactly what the filter below would drop
            gone = 0
            for t in times:
                if time_min - t < duration:
                    break
                gone += 1
            if gone:
                del times[:gone], units[:gone]
        else:
            keep = [i for i, t in enumerate(times) if time_min - t < duration]
            self._dose_t = [times[i] for i in keep]
            self._dose_u = [units[i] for i in keep]
        if self._meals:
            self._meals = [(t, g) for t, g in self._meals if time_min - t < self.cfg.carb_absorption_min]

    def on_board(self, time_min: float) -> tuple[float, float]:
        """Net insulin on board (U; negative after less than basal, which credits the insulin
        withheld, as OpenAPS does) and carbohydrate on board (g) at ``time_min``."""
        ages = [time_min - t for t in self._dose_t]
        iob = sum(map(mul, self._dose_u, map(self._fractions.__getitem__, ages)))
        span = self.cfg.carb_absorption_min
        cob = sum(g * (1.0 - min(max(time_min - t, 0.0) / span, 1.0)) for t, g in self._meals)
        return iob, cob

    def rate_cap(self, time_min: float, cgm_mg_dl: float) -> float:
        """Largest rate (U/min) allowed over the next tick: basal plus the room left, spread over
        the tick (basal when the room is gone or there is no accepted reading)."""
        self.forget(time_min)
        if not math.isfinite(cgm_mg_dl):
            return self.basal
        iob, cob = self.on_board(time_min)
        room = max(cgm_mg_dl - self.target, 0.0) / self.drop + cob / self.cr - iob
        return self.basal + max(room, 0.0) / self.ts
