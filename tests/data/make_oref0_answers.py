"""Regenerate ``tests/data/oref0_answers.json``: oref1's answers to a scripted 2.5-hour morning, recorded
from the live Node bridge, for the test of the Python side that needs no Node.

The morning (adult#001's profile, oref1): CGM readings from 120 mg/dl, a 50 g breakfast announced at
minute 60 with its CR bolus, glucose rising after it; an ideal pump delivers exactly what the
controller asks (so the ticks follow from the answers). The file holds the ticks, every request the
controller sent and every answer, and the commands it returned.

Usage: ``python tests/data/make_oref0_answers.py`` (needs Node and oref0: ``make node_modules/.installed``).
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Any

from study.control.interface import Command, PatientContext, Tick
from study.control.oref0.bridge import NodeBridge
from study.control.oref0.controller import OrefController
from study.patient.patients import load_patient
from study.sim.loop import ClosedLoopConfig, patient_context

OUT = Path(__file__).with_name("oref0_answers.json")
TICKS = 30
MEAL_MIN, MEAL_G = 60, 50.0


def context() -> PatientContext:
    """adult#001's context as the loop builds it."""
    p = load_patient("adult#001")
    return patient_context(p, ClosedLoopConfig(patient=p.name))


def glucose(minute: float) -> float:
    """The scripted CGM reading (mg/dl): 120 with a slow wobble (oref0 distrusts a CGM whose readings
    do not change), then a rise of up to 70 mg/dl after the meal."""
    after = max(minute - MEAL_MIN - 10, 0.0)
    wobble = 3.0 * math.sin(minute / 25.0)
    return 120.0 + wobble + 70.0 * (1 - math.exp(-after / 40.0)) * math.exp(-after / 150.0)


class Recorder:
    """A bridge that passes calls to the live one and keeps every step request and answer."""

    def __init__(self, timeout_s: float) -> None:
        self.live = NodeBridge(timeout_s)
        self.exchanges: list[dict[str, Any]] = []

    def call(self, request: dict[str, Any]) -> dict[str, Any]:
        answer = self.live.call(request)
        self.exchanges.append({"request": request, "answer": answer})
        return answer

    def close(self) -> None:
        self.live.close()


def _recorded(c: Command) -> dict[str, object]:
    diagnostics = {k: v for k, v in c.diagnostics.items() if k != "solve_time_s"}
    return {
        "rate_u_per_min": c.rate_u_per_min,
        "source": c.source,
        "bolus_u": c.bolus_u,
        "diagnostics": diagnostics,
    }


def main() -> None:
    ctx = context()
    bridges: list[Recorder] = []

    def factory(timeout_s: float) -> Recorder:
        bridges.append(Recorder(timeout_s))
        return bridges[-1]

    ticks: list[Tick] = []
    commands: list[Command] = []
    with OrefController(ctx, smb=True, bridge_factory=factory) as ctl:
        delivered, last_bolus = 0.0, 0.0
        for k in range(TICKS):
            t = 5.0 * k
            grams = MEAL_G if t == MEAL_MIN else 0.0
            tick = Tick(t, round(glucose(t), 1), "ok", announced_g=grams, bolus_u=grams / ctx.carb_ratio_g_per_u,
                        delivered_u_per_min=delivered, last_bolus_delivered_u=last_bolus)  # fmt: skip
            cmd = ctl.step(tick)
            ticks.append(tick)
            commands.append(cmd)
            delivered, last_bolus = cmd.rate_u_per_min, tick.bolus_u + cmd.bolus_u
    exchanges = [e for b in bridges for e in b.exchanges]
    for e in exchanges:  # timings are the machine's, not oref0's answer
        e["answer"] = {k: v for k, v in e["answer"].items() if k not in ("server_ms", "ms", "glucose_status")}
    doc = {
        "about": "oref1 answers to a scripted morning; written by tests/data/make_oref0_answers.py",
        "ticks": [dataclasses.asdict(t) for t in ticks],
        "exchanges": exchanges,
        # the diagnostics without the call's wall time (the machine's)
        "commands": [_recorded(c) for c in commands],
    }
    OUT.write_text(json.dumps(doc, allow_nan=True) + "\n")
    print(f"wrote {OUT} ({len(exchanges)} answers)")


if __name__ == "__main__":
    main()
