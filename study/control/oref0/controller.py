"""OpenAPS's oref0 (temp basals) and oref1 (plus super micro-boluses and unannounced-meal
detection) as a controller of the loop, computed by oref0's own JavaScript in a Node process.

At every tick the controller does what an OpenAPS rig does, in simulated time:

1. it writes what the pump **delivered** since the last tick into the pump history oref0 reads:
   the basal channel's delivered rate over the last period as a 5-min temp basal (consecutive
   periods at the same rate merged into one), and the bolus the pump delivered at the last tick
   (meal bolus and oref1's SMB, after the safety layer and the pump's limits). The meal bolus of
   the current tick is in the history at once (as the user's pump reports it); it is replaced by
   the delivered amount at the next tick. What oref0 asked for never enters the history;
2. it sends the CGM readings, the history and the announced carbohydrate to the bridge, which
   runs oref0's ``lib/glucose-get-last`` (delta, short and long average delta), ``lib/iob``,
   ``lib/meal`` (carbs on board) and ``determine-basal`` with ``currentTime`` = the tick;
3. it applies the answer like a pump: a new temp basal runs for its duration (30 min as oref0
   sets them) and then expires back to the scheduled basal; no rate in the answer keeps the
   running temp; a duration of 0 cancels it; an SMB (``units``) is a bolus now.

Only the history the answer depends on is sent: the CGM readings of the last hour (``lib/meal``'s
45-min deviation window and the three readings before it; glucose-get-last needs 45 min), or
since the oldest carb entry of oref0's 6-h carbohydrate window if that is longer (``lib/meal``
reconstructs each meal's absorption from the readings since it), and the insulin of the DIA hours
before the first of those readings (the insulin activity at each of them), of which ``lib/iob``
reads only the last DIA hours (the bridge's ``iob_from_ms``). ``OrefConfig.history``
``"24h"`` sends 24 h of everything instead; the answers are the same (checked by the tests).

A crash of the Node process, a hang (no answer within ``OrefConfig.timeout_s``), a malformed
answer, an error answer or an answer whose numbers are out of range is a controller fault: the
tick's command is the patient's basal, the running temp is cancelled (the pump falls back to
basal), the fault is the command's ``source`` (``oref_fault``) and its ``solver_status``
(``fault: KIND: message``). After a crash, a hang or a malformed answer the process is killed and
a new one started at the next tick (at most ``OrefConfig.max_restarts`` times a run); after the
others it is in step and kept.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from study.control.interface import Command, PatientContext, Tick
from study.control.oref0.bridge import BridgeFault, NodeBridge
from study.control.oref0.profile import OrefConfig, OrefProfile, oref_profile

#: simulated time 0 (00:00 of day 1) as a Unix time, ms: 2026-01-01T00:00:00Z
EPOCH_MS = 1_767_225_600_000
CARB_WINDOW_MIN = 360.0  # oref0's carbohydrate window (lib/meal: carbs of the last 6 h)
DEVIATION_WINDOW_MIN = 60.0  # lib/meal's deviation window (45 min) and its 3 older readings
TICK_MIN = 5.0
FULL_HISTORY_MIN = 1440.0  # OrefConfig.history "24h": what an OpenAPS rig reads from its pump


def sim_ms(time_min: float) -> int:
    """Simulated minute ``time_min`` as the Unix time (ms) oref0 sees."""
    return EPOCH_MS + round(time_min * 60_000)


@dataclass
class _Temp:
    """A temp basal oref0 set: rate (U/h) from ``start_min`` for ``duration_min`` (min)."""

    rate_u_per_h: float
    start_min: float
    duration_min: float


class OrefController:
    """oref0 (``smb`` False) or oref1 (``smb`` True) behind the :class:`Controller` protocol.

    Call :meth:`close` (or use it as a context manager) to kill the Node process.

    Parameters
    ----------
    patient : PatientContext
        The patient's context: basal rate (U/min), carbohydrate ratio (g/U), correction factor
        (mg/dl/U), total daily insulin (U) and name, from which the oref0 profile is written.
    cfg : OrefConfig, optional
        The profile rules and the bridge's limits (default :class:`OrefConfig`).
    smb : bool
        False is oref0 (temporary basals only), True oref1 (with super-micro-boluses and
        unannounced-meal detection).
    bridge_factory : callable
        ``bridge_factory(timeout_s)`` starts the Node process (default :class:`NodeBridge`);
        tests pass their own.
    """

    def __init__(self, patient: PatientContext, cfg: OrefConfig | None = None, *, smb: bool = False,
                 bridge_factory: Any = NodeBridge) -> None:  # fmt: skip
        cfg = OrefConfig() if cfg is None else cfg
        self.patient = patient
        self.cfg = cfg
        self.smb = smb
        self.profile: OrefProfile = oref_profile(
            patient.name, patient.basal_u_per_min, patient.carb_ratio_g_per_u,
            patient.correction_factor_mg_dl_per_u, total_daily_insulin_u=patient.total_daily_insulin_u,
            cfg=cfg, smb=smb,
        )  # fmt: skip
        self._factory = bridge_factory
        self._bridge: Any = None
        self.restarts = 0
        self._started = False
        #: the version of the Node process that answered (None before the first start)
        self.node_version: str | None = None
        self.faults: list[tuple[float, str]] = []
        # (minute, the reading's record as lib/glucose-get-last reads it), oldest first: each record
        # is made once, when its reading arrives, and sent as it is for every tick that needs it
        self._glucose: list[tuple[float, dict[str, Any]]] = []
        self._temps: list[list[float]] = []  # [start_min, duration_min, rate_u_per_h], oldest first
        self._boluses: dict[float, float] = {}  # minute -> U delivered
        self._carbs: dict[float, float] = {}  # minute -> g announced
        self._temp: _Temp | None = None
        self._last_tick = -math.inf
        self._times: dict[str, float] = {"oref0_call": 0.0, "oref0_server": 0.0}
        self.latencies_s: list[float] = []
        self.server_ms: list[dict[str, float]] = []

    @property
    def phase_time_s(self) -> Mapping[str, float]:
        """Wall time of the calls to Node (round trip) and of oref0's own code in them (s)."""
        return dict(self._times)

    def record(self) -> dict[str, Any]:
        """The profile with its rules, the Node version, the restarts and the faults, for the
        run's record."""
        return {"profile": self.profile.record(), "node": self.node_version, "restarts": self.restarts,
                "faults": [f"{t:g}: {k}" for t, k in self.faults]}  # fmt: skip

    # -- the Node process ------------------------------------------------------------------

    def _start(self) -> Any:
        bridge = self._factory(self.cfg.timeout_s)
        try:
            bridge.call({"op": "init", "inputs": self.profile.profile_inputs(), "now_ms": EPOCH_MS})
        except BridgeFault:
            bridge.close()
            raise
        self.node_version = getattr(bridge, "node_version", None)
        return bridge

    def _ensure_bridge(self) -> Any:
        if self._bridge is None:
            if self._started and self.restarts >= self.cfg.max_restarts:
                raise BridgeFault("crash", f"not restarted: {self.restarts} restarts already")
            if self._started:
                self.restarts += 1
            self._started = True
            self._bridge = self._start()
        return self._bridge

    def close(self) -> None:
        """Kill the Node process (safe to call twice)."""
        if self._bridge is not None:
            self._bridge.close()
            self._bridge = None

    def __enter__(self) -> OrefController:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- history of what was delivered ------------------------------------------------------

    def _record_delivery(self, tick: Tick) -> None:
        t = tick.time_min
        if math.isfinite(self._last_tick):
            start = self._last_tick
            rate = round(max(tick.delivered_u_per_min, 0.0) * 60.0, 6)
            last = self._temps[-1] if self._temps else None
            if last is not None and last[2] == rate and abs(last[0] + last[1] - start) < 1e-9:
                last[1] += t - start
            else:
                self._temps.append([start, t - start, rate])
            delivered = max(tick.last_bolus_delivered_u, 0.0)
            if delivered > 0:
                self._boluses[start] = delivered
            else:
                self._boluses.pop(start, None)
        if tick.bolus_u > 0:
            self._boluses[t] = tick.bolus_u  # the pump's report of this tick's bolus; corrected next tick
        if tick.announced_g > 0:
            self._carbs[t] = self._carbs.get(t, 0.0) + tick.announced_g
        if tick.not_eaten_g > 0:
            self._carbs.pop(tick.not_eaten_announced_min, None)  # the user deletes the entry
        if math.isfinite(tick.cgm_mg_dl):
            self._glucose.append((t, {"glucose": tick.cgm_mg_dl, "date": sim_ms(t), "dateString": _iso(t)}))
        self._last_tick = t

    def _request(self, t: float) -> dict[str, Any]:
        """The step request for minute ``t``, with only the history the answer depends on."""
        carbs = {m: g for m, g in self._carbs.items() if t - CARB_WINDOW_MIN < m <= t}
        # lib/meal's deviations need the last hour whatever the carbs; each meal's absorption needs
        # the readings since the meal and one before it
        back = max(DEVIATION_WINDOW_MIN, (t - min(carbs) + 2 * TICK_MIN) if carbs else 0.0)
        g_from, h_from = t - back, t - back - 60.0 * self.profile.dia_h
        if self.cfg.history == "24h":
            g_from = h_from = t - FULL_HISTORY_MIN
        keep = min(h_from, t - CARB_WINDOW_MIN - 60.0 * self.profile.dia_h)
        self._glucose = [g for g in self._glucose if g[0] >= min(g_from, t - CARB_WINDOW_MIN - 3 * TICK_MIN)]
        self._temps = [x for x in self._temps if x[0] + x[1] >= keep]
        history: list[dict[str, Any]] = [
            {"eventType": "Temp Basal", "rate": r, "duration": d, "timestamp": sim_ms(s)}
            for s, d, r in self._temps if s + d >= h_from
        ]  # fmt: skip
        history += [{"_type": "Bolus", "amount": u, "timestamp": sim_ms(m)} for m, u in self._boluses.items()
                    if h_from <= m <= t]  # fmt: skip
        # oref0 reads pump history newest first and skips records out of that order
        history.sort(key=lambda r: -int(r["timestamp"]))
        glucose = [record for m, record in reversed(self._glucose) if m >= g_from]
        temp = self._temp
        current = {"duration": 0, "rate": 0, "temp": "absolute"}
        if temp is not None:
            current = {"duration": temp.start_min + temp.duration_min - t, "rate": temp.rate_u_per_h,
                       "temp": "absolute"}  # fmt: skip
        request = {"op": "step", "now_ms": sim_ms(t), "glucose": glucose, "history": history,
                   "carbs": [{"carbs": g, "created_at": sim_ms(m)} for m, g in sorted(carbs.items())[::-1]],
                   "currenttemp": current, "microBolusAllowed": self.smb}  # fmt: skip
        if self.cfg.history == "needed":
            request["iob_from_ms"] = sim_ms(t - 60.0 * self.profile.dia_h)
        return request

    # -- the tick ----------------------------------------------------------------------------

    def step(self, tick: Tick) -> Command:
        """Record the delivery, ask oref0, apply its answer like a pump (module docstring).

        Parameters
        ----------
        tick : Tick
            This tick's screened CGM reading (mg/dl), announcement (g), meal bolus (U) and the
            rate the pump delivered over the last period (U/min).

        Returns
        -------
        Command
            The rate to hold (U/min), any super-micro-bolus (U), and oref0's reason, eventual
            glucose, insulin and carbohydrate on board for the trace.
        """
        t = tick.time_min
        self._record_delivery(tick)
        if self._temp is not None and t >= self._temp.start_min + self._temp.duration_min - 1e-9:
            self._temp = None  # expired: the pump is back on the scheduled basal
        if not self._glucose:
            return self._command("oref_no_cgm", "no CGM reading yet", {})
        t0 = time.perf_counter()
        try:
            answer = _checked(self._ensure_bridge().call(self._request(t)), self.profile)
        except BridgeFault as exc:
            return self._fault(t, exc)
        finally:
            elapsed = time.perf_counter() - t0
            self._times["oref0_call"] += elapsed
        self.latencies_s.append(elapsed)
        self._times["oref0_server"] += float(answer.get("server_ms", 0.0)) / 1000.0
        self.server_ms.append(dict(answer.get("ms", {})))
        if answer["rate"] is not None and answer["duration"] is not None:
            duration = answer["duration"]
            self._temp = _Temp(answer["rate"], t, duration) if duration > 0 else None
        return self._command("oref", "ok", answer, elapsed)

    def _command(
        self, source: str, status: str, answer: Mapping[str, Any], elapsed: float = math.nan
    ) -> Command:
        rate = self._temp.rate_u_per_h / 60.0 if self._temp is not None else self.patient.basal_u_per_min
        return Command(rate, source, bolus_u=float(answer.get("units") or 0.0), diagnostics={
            "solver_status": status, "solve_time_s": elapsed,
            "controller_reason": str(answer.get("reason") or ""),
            "eventual_bg_mg_dl": _num(answer.get("eventualBG")), "iob_u": _num(answer.get("IOB")),
            "cob_g": _num(answer.get("COB")),
        })  # fmt: skip

    def _fault(self, t: float, exc: BridgeFault) -> Command:
        """A controller fault: basal, the temp cancelled, the process closed for a restart if it
        is out of step."""
        self.faults.append((t, exc.kind))
        if exc.restart:
            self.close()
        self._temp = None
        status = f"fault: {exc}"[:200]
        return Command(self.patient.basal_u_per_min, "oref_fault",
                       diagnostics={"solver_status": status, "controller_reason": status})  # fmt: skip


def _num(value: object) -> float:
    return float(value) if isinstance(value, int | float) and not isinstance(value, bool) else math.nan


def _iso(time_min: float) -> str:
    ms = sim_ms(time_min)
    return time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(ms // 1000)) + f".{ms % 1000:03d}Z"


def _checked(answer: dict[str, Any], profile: OrefProfile) -> dict[str, Any]:
    """The answer with ``rate`` (U/h), ``duration`` (min) and ``units`` (U) checked: each absent
    (None) or a finite number in range (the rate up to max_basal plus oref0's rounding step);
    else :class:`BridgeFault` (``invalid``)."""
    limits = {"rate": profile.max_basal_u_per_h + 0.1, "duration": 24 * 60.0, "units": 30.0}
    out = dict(answer)
    for key, hi in limits.items():
        value = answer.get(key)
        if value is None:
            out[key] = None
            continue
        if isinstance(value, bool) or not isinstance(value, int | float) or not (0.0 <= value <= hi):
            raise BridgeFault("invalid", f"{key} = {value!r} is not a number in [0, {hi:g}]")
        out[key] = float(value)
    if (out["rate"] is None) != (out["duration"] is None):
        raise BridgeFault("invalid", "a rate without a duration or a duration without a rate")
    return out
