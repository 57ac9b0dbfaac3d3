"""oref0 / oref1 as a controller: the profile rules, oref0's own determine-basal test cases replayed
through the bridge, the Python side against recorded answers (no Node), one closed-loop day of each,
and the controller faults (a killed and a hung Node process, malformed answers).

The live tests need Node >= 18 and oref0 in node_modules/ (``make node_modules/.installed``, which
``make test`` runs first); they skip with one line where neither can be found.
"""

from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import time
import warnings
from pathlib import Path
from typing import Any

import pandas as pd
import pytest

from paper_figures.make_golden_oref import golden_config, golden_rows
from paper_figures.paths import GOLDEN_OREF, ROOT
from study.common.errors import InputError
from study.control.interface import Command, PatientContext, Tick
from study.control.oref0 import (
    BridgeFault,
    NodeBridge,
    OrefConfig,
    OrefController,
    find_node,
    find_oref0,
    oref_profile,
    unavailable_reason,
)
from study.control.oref0.controller import sim_ms
from study.experiments.sweep import parse_sweep
from study.patient.patients import load_patient
from study.sim.loop import (
    ClosedLoopConfig,
    ClosedLoopResult,
    build_controller,
    patient_context,
    run_closed_loop,
)
from study.sim.profiles import with_settings

HERE = Path(__file__).parent
ANSWERS = HERE / "data" / "oref0_answers.json"
REPLAY_JS = HERE / "oref0_replay.js"
WHY_NOT = unavailable_reason()
live = pytest.mark.skipif(WHY_NOT is not None, reason=f"oref0 bridge unavailable: {WHY_NOT}")


def _context(name: str = "adult#001") -> PatientContext:
    p = load_patient(name)
    return patient_context(p, ClosedLoopConfig(patient=p.name))


# -- the profile ---------------------------------------------------------------------------------


def test_profile_follows_the_written_rules() -> None:
    p = load_patient("adult#001")
    prof = oref_profile(
        p.name, p.basal_u_per_min, p.CR, p.CF, total_daily_insulin_u=p.TDI, cfg=OrefConfig(), smb=False
    )
    assert prof.isf_mg_dl_per_u == pytest.approx(1800.0 / p.TDI)
    assert prof.carb_ratio_g_per_u == p.CR
    assert prof.basal_u_per_h == pytest.approx(p.basal_u_per_min * 60.0, abs=5e-4)
    assert (prof.dia_h, prof.curve, prof.target_mg_dl) == (5.0, "rapid-acting", 100.0)
    assert (prof.max_daily_safety_multiplier, prof.current_basal_safety_multiplier) == (3.0, 4.0)
    assert prof.max_basal_u_per_h == pytest.approx(min(4 * prof.basal_u_per_h, 10.0))
    assert prof.max_iob_u == pytest.approx(min(0.5 * p.TDI / 3 + 3 * prof.basal_u_per_h, 7.0))
    smb = oref_profile(
        p.name, p.basal_u_per_min, p.CR, p.CF, total_daily_insulin_u=p.TDI, cfg=OrefConfig(), smb=True
    )
    assert smb.max_iob_u == pytest.approx(min(0.5 * p.TDI / 3 + 3 * prof.basal_u_per_h, 22.0))
    table = oref_profile(
        p.name,
        p.basal_u_per_min,
        p.CR,
        p.CF,
        total_daily_insulin_u=p.TDI,
        cfg=OrefConfig(isf_rule="table"),
        smb=False,
    )
    assert table.isf_mg_dl_per_u == p.CF
    record = prof.record()
    assert set(record["rules"]) >= {"isf_mg_dl_per_u", "max_iob_u", "max_basal_u_per_h", "carb_ratio_g_per_u"}
    assert "1800 / TDI" in record["rules"]["isf_mg_dl_per_u"]
    inputs = prof.profile_inputs()
    assert inputs["isf"]["sensitivities"][0]["sensitivity"] == prof.isf_mg_dl_per_u
    assert inputs["enableUAM"] is False and smb.profile_inputs()["enableSMB_with_COB"] is True


def test_profile_age_groups_cap_by_androidaps_hard_limits() -> None:
    for name, group, basal_cap in (("child#001", "child", 2.0), ("adolescent#001", "teenage", 5.0)):
        p = load_patient(name)
        prof = oref_profile(
            name, p.basal_u_per_min, p.CR, p.CF, total_daily_insulin_u=p.TDI, cfg=OrefConfig(), smb=False
        )
        assert prof.age_group == group and prof.max_basal_u_per_h <= basal_cap
        assert prof.max_iob_u <= {"child": 3.0, "teenage": 5.0}[group]


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"isf_rule": "2000"}, "oref.isf_rule"),
        ({"dia_h": 3.0}, "oref.dia_h"),
        ({"timeout_s": 0.0}, "oref.timeout_s"),
    ],
)
def test_bad_oref_settings_are_one_line_input_errors(kwargs: dict[str, Any], field: str) -> None:
    with pytest.raises(InputError) as err:
        OrefConfig(**kwargs)
    assert err.value.field == field and "\n" not in str(err.value)


def test_a_patient_without_a_positive_tdi_is_refused() -> None:
    p = load_patient("adult#001")
    with pytest.raises(InputError, match="TDI"):
        oref_profile(
            p.name, p.basal_u_per_min, p.CR, p.CF, total_daily_insulin_u=math.nan, cfg=OrefConfig(), smb=False
        )
    with pytest.raises(InputError, match="age group"):
        oref_profile(
            "dog#001", p.basal_u_per_min, p.CR, p.CF, total_daily_insulin_u=p.TDI, cfg=OrefConfig(), smb=False
        )


# -- the Python side against recorded answers (no Node) ----------------------------------------


class RecordedBridge:
    """Answers each request with the recorded answer, after checking it is the recorded request."""

    def __init__(self, exchanges: list[dict[str, Any]]) -> None:
        self.exchanges = list(exchanges)
        self.closed = False

    def call(self, request: dict[str, Any]) -> dict[str, Any]:
        expected = self.exchanges.pop(0)
        assert json.loads(json.dumps(request)) == expected["request"]
        return dict(expected["answer"])

    def close(self) -> None:
        self.closed = True


def _recorded() -> dict[str, Any]:
    doc: dict[str, Any] = json.loads(ANSWERS.read_text())
    return doc


def test_python_side_sends_the_recorded_requests_and_applies_the_recorded_answers() -> None:
    doc = _recorded()
    bridge = RecordedBridge(doc["exchanges"])
    ctl = OrefController(_context(), smb=True, bridge_factory=lambda timeout_s: bridge)
    for tick, want in zip(doc["ticks"], doc["commands"], strict=True):
        cmd = ctl.step(Tick(**tick))
        assert cmd.source == want["source"]
        assert cmd.rate_u_per_min == pytest.approx(want["rate_u_per_min"], abs=1e-12)
        assert cmd.bolus_u == pytest.approx(want["bolus_u"], abs=1e-12)
        got = {k: v for k, v in cmd.diagnostics.items() if k != "solve_time_s"}
        assert got == pytest.approx(want["diagnostics"], nan_ok=True)
    assert not bridge.exchanges
    ctl.close()
    assert bridge.closed
    sources = {c["source"] for c in doc["commands"]}
    assert sources == {"oref"} and any(c["bolus_u"] > 0 for c in doc["commands"])  # SMBs in the record


def test_temp_basals_run_their_duration_then_expire_to_basal() -> None:
    ctx = _context()

    class OneTemp(RecordedBridge):
        def call(self, request: dict[str, Any]) -> dict[str, Any]:
            if request["op"] == "init":
                return {"profile": {}}
            first = request["now_ms"] == 1_767_225_600_000
            return {"rate": 2.0, "duration": 30} if first else {"reason": "no change"}

    ctl = OrefController(ctx, bridge_factory=lambda timeout_s: OneTemp([]))
    rates = [ctl.step(Tick(5.0 * k, 120.0)).rate_u_per_min for k in range(8)]
    assert rates[:6] == [pytest.approx(2.0 / 60)] * 6  # minutes 0-25: the 30-min temp runs
    assert rates[6:] == [ctx.basal_u_per_min] * 2  # minute 30 on: expired, scheduled basal


@pytest.mark.parametrize(
    "answer",
    [{"rate": float("nan"), "duration": 30}, {"rate": -1.0, "duration": 30}, {"rate": 50.0, "duration": 30},
     {"rate": 1.0}, {"rate": 1.0, "duration": 30, "units": "2"}, {"rate": True, "duration": 30}],
)  # fmt: skip
def test_malformed_answers_are_controller_faults_on_basal(answer: dict[str, Any]) -> None:
    ctx = _context()

    class Bad(RecordedBridge):
        def call(self, request: dict[str, Any]) -> dict[str, Any]:
            return {"profile": {}} if request["op"] == "init" else dict(answer)

    ctl = OrefController(ctx, bridge_factory=lambda timeout_s: Bad([]))
    cmd = ctl.step(Tick(0.0, 150.0))
    assert cmd.source == "oref_fault" and str(cmd.diagnostics["solver_status"]).startswith("fault: invalid")
    assert cmd.rate_u_per_min == ctx.basal_u_per_min and cmd.bolus_u == 0.0
    assert ctl.restarts == 0 and ctl._bridge is not None  # in step: kept, not restarted


def test_delivered_insulin_not_the_request_goes_into_the_history() -> None:
    ctx = _context()
    seen: list[dict[str, Any]] = []

    class Spy(RecordedBridge):
        def call(self, request: dict[str, Any]) -> dict[str, Any]:
            seen.append(request)
            return {"profile": {}} if request["op"] == "init" else {"rate": 3.0, "duration": 30, "units": 0.5}

    ctl = OrefController(ctx, smb=True, bridge_factory=lambda timeout_s: Spy([]))
    ctl.step(Tick(0.0, 150.0, announced_g=40.0, bolus_u=4.0))
    # the safety layer held the rate at basal and the pump gave 4.2 U of the 4.5 U asked
    ctl.step(Tick(5.0, 152.0, delivered_u_per_min=ctx.basal_u_per_min, last_bolus_delivered_u=4.2))
    history = seen[-1]["history"]
    temps = [h for h in history if h.get("eventType") == "Temp Basal"]
    boluses = [h for h in history if h.get("_type") == "Bolus"]
    assert [(t["rate"], t["duration"]) for t in temps] == [(round(ctx.basal_u_per_min * 60, 6), 5.0)]
    assert [b["amount"] for b in boluses] == [4.2]
    assert seen[-1]["carbs"] == [{"carbs": 40.0, "created_at": 1_767_225_600_000}]
    assert seen[-1]["currenttemp"]["rate"] == 3.0 and seen[-1]["currenttemp"]["duration"] == 25.0


def test_the_pinned_node_comes_before_the_one_on_path(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """find_node: STUDY_NODE, then the Node make pins into .tools/node, then PATH's (any >= 18);
    a Node older than 18 is passed over, and a STUDY_NODE older than 18 means none."""
    import study.control.oref0.bridge as bridge_mod

    def fake(name: str, major: int) -> Path:
        exe = tmp_path / name / "node"
        exe.parent.mkdir()
        exe.write_text(f"#!/bin/sh\necho v{major}.1.0\n")
        exe.chmod(0o755)
        return exe

    pinned, on_path, old, given = fake("pinned", 24), fake("path", 20), fake("old", 16), fake("given", 22)
    monkeypatch.delenv("STUDY_NODE", raising=False)
    monkeypatch.setenv("PATH", str(on_path.parent))
    try:
        for local, want in ((pinned, pinned), (tmp_path / "absent" / "node", on_path), (old, on_path)):
            monkeypatch.setattr(bridge_mod, "LOCAL_NODE", local)
            find_node.cache_clear()
            assert find_node() == str(want)
        monkeypatch.setattr(bridge_mod, "LOCAL_NODE", pinned)
        monkeypatch.setenv("STUDY_NODE", str(given))  # named: it wins over the pinned one
        find_node.cache_clear()
        assert find_node() == str(given)
        monkeypatch.setenv("STUDY_NODE", str(old))  # named, but too old: no Node
        find_node.cache_clear()
        assert find_node() is None
    finally:
        find_node.cache_clear()  # the live tests look again, in the real environment


# -- live: oref0's own test cases through the bridge -------------------------------------------


def _replay_cases() -> list[dict[str, Any]]:
    node, oref0 = find_node(), find_oref0()
    assert node is not None and oref0 is not None
    out = subprocess.run([node, str(REPLAY_JS), str(oref0)], capture_output=True, text=True, timeout=120,
                         check=True, env={**os.environ, "TZ": "UTC"})  # fmt: skip
    cases: list[dict[str, Any]] = json.loads(out.stdout)["cases"]
    return cases


@live
def test_oref0_own_determine_basal_cases_give_the_same_answers_through_the_bridge() -> None:
    cases = _replay_cases()
    failed = [f"{c['name']}: {c['error']}" for c in cases if not c["passed"]]
    assert failed == [], "oref0's own assertions fail in this Node"
    calls = [(c["name"], call) for c in cases for call in c["calls"]]
    assert len(calls) >= 40, "determine-basal.test.js should have about 42 determine_basal cases"
    with NodeBridge(timeout_s=30.0) as bridge:
        for name, call in calls:
            answer = bridge.call({"op": "determine", "args": call["args"], "now_ms": call["now_ms"]}) \
                if not call["output"].get("error") else None  # fmt: skip
            if answer is None:  # an error case: the bridge reports it as an error answer
                with pytest.raises(BridgeFault, match="error"):
                    bridge.call({"op": "determine", "args": call["args"], "now_ms": call["now_ms"]})
                continue
            got = {k: answer.get(k) for k in ("rate", "duration", "units")}
            want = {k: call["output"].get(k) for k in ("rate", "duration", "units")}
            assert got == want, name


@live
def test_lib_profile_reads_the_simulated_clock_not_the_machines() -> None:
    p = load_patient("adult#001")
    inputs = oref_profile(
        p.name, p.basal_u_per_min, p.CR, p.CF, total_daily_insulin_u=p.TDI, cfg=OrefConfig(), smb=False
    ).profile_inputs()
    inputs["basals"] = [{"i": 0, "start": "00:00:00", "minutes": 0, "rate": 1.0},
                        {"i": 1, "start": "12:00:00", "minutes": 720, "rate": 2.0}]  # fmt: skip
    # simulated hours on both sides of the schedule's noon change: whatever the machine's clock
    # says, half of them would get the other rate if lib/profile read it
    with NodeBridge(timeout_s=30.0) as bridge:
        for hour, rate in ((1, 1.0), (13, 2.0), (25, 1.0), (36, 2.0)):
            answer = bridge.call({"op": "init", "inputs": inputs, "now_ms": sim_ms(60.0 * hour)})
            assert answer["profile"]["current_basal"] == rate, hour


@live
def test_recorded_answers_are_what_oref0_answers_now() -> None:
    doc = _recorded()
    with NodeBridge(timeout_s=30.0) as bridge:
        for e in doc["exchanges"]:
            answer = bridge.call(e["request"])
            for key in ("rate", "duration", "units", "reason", "eventualBG", "IOB", "COB"):
                assert answer.get(key) == e["answer"].get(key), key


@live
def test_an_error_of_oref0_names_its_file_inside_oref0_not_the_checkout() -> None:
    """An answer (and so a trace's fault text) must not depend on where the checkout is: an error
    thrown inside oref0 (no CGM reading at all: lib/glucose-get-last reads the first) names
    ``oref0/lib/...``, not the absolute folder."""
    doc = _recorded()
    step = next(e["request"] for e in doc["exchanges"] if e["request"]["op"] == "step")
    with NodeBridge(timeout_s=30.0) as bridge:
        for e in doc["exchanges"]:
            if e["request"]["op"] == "init":
                bridge.call(e["request"])
                break
        with pytest.raises(BridgeFault) as fault:
            bridge.call({**step, "glucose": []})
    message = str(fault.value)
    assert "oref0/lib/glucose-get-last.js" in message and str(ROOT) not in message, message


@live
def test_times_as_numbers_give_the_answers_of_iso_strings() -> None:
    doc = _recorded()

    def iso(ms: int) -> str:
        return time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(ms // 1000)) + f".{ms % 1000:03d}Z"

    with NodeBridge(timeout_s=30.0) as bridge:
        for e in doc["exchanges"]:
            request = json.loads(json.dumps(e["request"]))
            for h in request.get("history", []):
                h["timestamp"] = iso(h["timestamp"])
            for c in request.get("carbs", []):
                c["created_at"] = iso(c["created_at"])
            answer = bridge.call(request)
            for key in ("rate", "duration", "units", "reason", "eventualBG", "IOB", "COB"):
                assert answer.get(key) == e["answer"].get(key), key


# -- live: closed loops and faults --------------------------------------------------------------


def _run(controller: str, factory: Any = None) -> ClosedLoopResult:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        cfg = ClosedLoopConfig(patient="adult#001", controller=controller, scenario="paper", seed=1, days=1)  # type: ignore[arg-type]
        return run_closed_loop(cfg, controller_factory=factory)


def _sane(result: ClosedLoopResult) -> None:
    tr = result.trace
    assert len(tr) == 288
    assert (
        tr.insulin_u_per_min.notna().all()
        and (tr.insulin_u_per_min >= 0).all()
        and (tr.insulin_u_per_min <= 0.1 + 1e-12).all()
    )
    assert tr.bolus_u.notna().all() and (tr.bolus_u >= 0).all() and tr.bg_mg_dl.notna().all()


@pytest.fixture(scope="module")
def golden_runs() -> dict[str, ClosedLoopResult]:
    """The golden day of oref0 and of oref1, run once for the tests that read them."""
    if WHY_NOT is not None:
        pytest.skip(f"oref0 bridge unavailable: {WHY_NOT}")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return {c: run_closed_loop(golden_config(c)) for c in ("oref0", "oref1")}


@pytest.mark.slow
@live
@pytest.mark.parametrize("controller", ["oref0", "oref1"])
def test_one_day_closed_loop_is_sane(controller: str, golden_runs: dict[str, ClosedLoopResult]) -> None:
    result = golden_runs[controller]
    _sane(result)
    m = result.metrics.set_index(["window", "metric"]).value
    assert 70.0 <= m["day_and_night", "pct_70_180"] <= 100.0  # basal-bolus: 84 % on this day
    assert m["day_and_night", "pct_lt_54"] <= 1.0 and 90.0 <= m["day_and_night", "mean"] <= 180.0
    tr = result.trace
    assert result.command_shares == {"oref": 100.0}
    # oref0 leaves eventualBG out when it stops early (a CGM reading unchanged, a low-glucose rule)
    assert tr.iob_u.notna().all() and tr.eventual_bg_mg_dl.notna().mean() > 0.8
    assert (tr.controller_reason.str.len() > 0).all()
    assert result.controller_record["profile"]["smb"] is (controller == "oref1")
    # the record names the Node that ran oref0, as its process reported it
    assert re.fullmatch(r"\d+\.\d+\.\d+", result.controller_record["node"])
    if controller == "oref1":
        assert (tr.bolus_asked_u > 0).sum() > 0  # SMBs were given
    else:
        assert (tr.bolus_asked_u == 0).all()


@pytest.mark.slow
@live
def test_golden_day_within_tolerance(golden_runs: dict[str, ClosedLoopResult]) -> None:
    golden = pd.read_csv(GOLDEN_OREF)
    assert set(golden.controller) == {"oref0", "oref1"} and golden.why.str.len().min() > 10
    got = {(r["controller"], r["metric"]): float(r["value"])
           for c, res in golden_runs.items() for r in golden_rows(c, res)}  # fmt: skip
    off = [f"{r.controller} {r.metric}: {got[r.controller, r.metric]:.4g} vs golden {r.value:.4g} +- {r.atol:g}"
           for r in golden.itertuples() if abs(got[r.controller, r.metric] - r.value) > r.atol]  # fmt: skip
    assert not off, "; ".join(off) + " (regenerate with make golden if the change is meant)"


class _Sabotaged(OrefController):
    """Kills (``sig`` SIGKILL) or freezes (SIGSTOP) its Node process at minute ``at``."""

    def __init__(self, ctx: PatientContext, cfg: ClosedLoopConfig, sig: int, at: float) -> None:
        oref = OrefConfig(timeout_s=3.0)  # a hang costs this once; well above a slow call on a busy machine
        super().__init__(ctx, oref, smb=cfg.controller == "oref1")
        self.sig, self.at = sig, at
        self.processes: list[subprocess.Popen[bytes]] = []

    def step(self, tick: Tick) -> Command:
        if self._bridge is not None and self._bridge.process not in self.processes:
            self.processes.append(self._bridge.process)
        if tick.time_min == self.at and self._bridge is not None:
            os.kill(self._bridge.process.pid, self.sig)
        return super().step(tick)


@pytest.mark.slow
@live
@pytest.mark.parametrize(("sig", "kind"), [(signal.SIGKILL, "crash"), (signal.SIGSTOP, "timeout")])
def test_a_killed_or_hung_node_process_is_a_fault_in_the_trace_not_a_crashed_run(sig: int, kind: str) -> None:
    made: list[_Sabotaged] = []

    def factory(ctx: PatientContext, cfg: ClosedLoopConfig, backend: Any) -> _Sabotaged:
        made.append(_Sabotaged(ctx, cfg, sig, at=600.0))
        return made[0]

    result = _run("oref1", factory)
    _sane(result)
    tr = result.trace.set_index("time_min")
    assert tr.loc[600, "command_source"] == "oref_fault"
    assert tr.loc[600, "solver_status"].startswith(f"fault: {kind}")
    assert tr.loc[600, "insulin_u_per_min"] == pytest.approx(load_patient("adult#001").basal_u_per_min)
    assert (tr.command_source == "oref_fault").sum() == 1  # restarted at the next tick
    assert tr.loc[605, "command_source"] == "oref"
    assert result.controller_record["restarts"] == 1
    assert len(made[0].processes) == 2 and all(p.poll() is not None for p in made[0].processes)


@pytest.mark.slow
@live
def test_sending_only_the_needed_history_gives_the_answers_of_24_hours_of_it() -> None:
    needed = _run("oref1").trace
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        cfg = with_settings(ClosedLoopConfig(controller="oref1", days=1), {"oref.history": "24h"})
        full = run_closed_loop(cfg).trace
    cols = [
        "insulin_u_per_min",
        "bolus_u",
        "bolus_asked_u",
        "iob_u",
        "cob_g",
        "eventual_bg_mg_dl",
        "controller_reason",
    ]
    assert needed[cols].fillna(-1).equals(full[cols].fillna(-1))


@pytest.mark.slow
@live
def test_study_run_and_sweep_accept_oref(tmp_path: Path) -> None:
    from study.cli.main import main

    assert main(["run", "--controller", "oref0", "--days", "1", "--out", str(tmp_path / "run")]) == 0
    meta = json.loads((tmp_path / "run" / "run.json").read_text())
    assert meta["config"]["controller"] == "oref0"
    assert meta["config"]["controller_settings"]["oref"]["isf_rule"] == "1800"
    assert meta["controller"]["profile"]["rules"]["isf_mg_dl_per_u"].startswith("1800 / TDI")
    spec = parse_sweep('[sweep]\npatients = ["adult#001"]\ncontrollers = ["oref0", "oref1"]\n'
                       'scenarios = ["paper"]\ndays = 1\n[oref]\nisf_rule = "table"\n')  # fmt: skip
    assert [c.controller for c in spec.configs] == ["oref0", "oref1"]
    assert {c.controller_settings.oref.isf_rule for c in spec.configs} == {"table"}


def test_bad_oref_setting_on_the_command_line_is_one_line_and_exit_2(
    capsys: pytest.CaptureFixture[str],
) -> None:
    from study.cli.main import main

    assert main(["run", "--controller", "oref0", "--set", "oref.isf_rule=2000", "--out", "unused"]) == 2
    err = capsys.readouterr().err.strip()
    assert "oref.isf_rule" in err and "\n" not in err


FAULTS = (
    "cgm_gap=2,cgm_jump=2,cgm_range=1,cgm_stuck=1,solver_exception=1,solver_status=1,solver_timeout=1,"
    "solver_nan=1,meal_forgot=1,meal_phantom=1,meal_size=1"
)


@pytest.mark.slow
@live
@pytest.mark.parametrize("patient", ["adolescent#001", "adult#001", "child#001"])
def test_every_fault_kind_on_oref1_is_in_the_trace_and_the_run_completes(patient: str) -> None:
    from study.sim.faults import FaultSpec

    cfg = ClosedLoopConfig(patient=patient, controller="oref1", days=1, faults=FaultSpec.parse(FAULTS))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        result = run_closed_loop(cfg)
    _sane(result)
    tr = result.trace
    kinds = set(tr.fault) - {""}
    assert {
        "cgm_gap",
        "cgm_jump",
        "cgm_range",
        "cgm_stuck",
        "meal_forgot",
        "meal_phantom",
        "meal_size",
    } <= kinds
    solver = tr[tr.fault.str.startswith("solver_")]
    assert sorted(solver.fault) == ["solver_exception", "solver_nan", "solver_status", "solver_timeout"]
    assert (solver.command_source == "oref_fault").all()
    by_kind = dict(zip(solver.fault, solver.solver_status, strict=True))
    assert by_kind["solver_exception"].startswith("fault: crash")
    assert by_kind["solver_timeout"].startswith("fault: timeout")
    assert by_kind["solver_status"].startswith("fault: error")
    assert by_kind["solver_nan"].startswith("fault: invalid")
    assert result.controller_record["restarts"] == 2  # after the crash and the hang only


def test_build_controller_makes_oref_controllers_from_the_configuration() -> None:
    p = load_patient("adult#001")
    if WHY_NOT is not None:
        cfg = ClosedLoopConfig(controller="oref0", days=1)
        with pytest.raises(InputError, match="oref0"):
            build_controller(patient_context(p, cfg), cfg, backend=None)  # type: ignore[arg-type]
        return
    for name in ("oref0", "oref1"):
        cfg = ClosedLoopConfig(controller=name, days=1)  # type: ignore[arg-type]
        ctl = build_controller(patient_context(p, cfg), cfg, backend=None)  # type: ignore[arg-type]
        assert isinstance(ctl, OrefController) and ctl.smb is (name == "oref1")
        assert ctl.profile.isf_mg_dl_per_u == pytest.approx(1800.0 / p.TDI)
        ctl.close()  # nothing started yet: the process starts at the first tick


@pytest.mark.slow
@live
def test_bench_report_section_gives_call_latency_beside_basal_bolus() -> None:
    """The benchmark's report section (``make bench``): oref0's per-call latency and loop time in
    one table with basal-bolus, whose row has no call columns."""
    from solvers_bench.oref0_bench import latency_row, report_section, run

    rows = [latency_row(c, 1, *run(c, 1)) for c in ("basal-bolus", "oref0")]
    assert "calls" not in rows[0] and rows[1]["calls"] == 288
    assert rows[1]["call_max_ms"] >= rows[1]["call_p95_ms"] >= rows[1]["call_median_ms"] > 0.0
    assert rows[1]["call_median_ms"] >= rows[1]["determine_basal_median_ms"] > 0.0
    text = report_section(rows, startup_ms=100.0, node="24.19.0")
    assert text.startswith("## oref0 and oref1") and "call_p95_ms" in text and "basal-bolus" in text
    assert "Node 24.19.0" in text
