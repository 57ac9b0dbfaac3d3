"""Fault campaign: GP-MPC with the safety layer on three patients, 7 days each, with every
fault kind injected, against the same runs without faults.

The controller as shipped: each patient's identified model (``--model`` chooses another, e.g.
``per-patient``, the printed one with ``B`` scaled to the patient's gain, on which the gate was first
designed), its fasting glucose as reference, the safety layer with its insulin-on-board limit, the
glucose-gated meal bolus (``bolus_fasting_floor_mg_dl`` 70, :class:`study.safety.layer.BolusGuard`)
and a filter that doubts announced meals (``filter.meal_cv`` 0.3), which together protect against
meals announced but not eaten. A third run per patient, fault-free without the gate, shows
what the gate costs when every announcement is right.

Writes (to ``OUT/REPORT.md``, and prints) a Markdown table: per patient the faults injected by
kind (events), crashes, non-finite or out-of-range pump commands, the commands' sources, and time
< 54 / < 70 / 70-180 mg/dl of the faulted and fault-free runs. Usage:
``python -m study.experiments.campaign [--jobs N] [--out build/campaign]``.
"""

from __future__ import annotations

import argparse
import math
import traceback
import warnings
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path
from typing import Any

from study.common.atomic import write_text
from study.common.errors import InputError
from study.common.settings import apply_settings
from study.common.workers import default_jobs
from study.safety.layer import SafetyConfig
from study.sim.faults import KINDS, FaultSpec
from study.sim.loop import ClosedLoopConfig, run_closed_loop

PATIENTS = ("adult#001", "adolescent#001", "child#001")
#: 20 of every sensor and solver fault per run; 7 of each meal fault per run (21 meals a week, each
#: faulted once), so 21 per meal kind over the three patients
SPEC = FaultSpec.parse(
    "cgm_gap=20,cgm_jump=20,cgm_range=20,cgm_stuck=20,solver_exception=20,solver_status=20,"
    "solver_timeout=20,solver_nan=20,meal_forgot=7,meal_phantom=7,meal_size=7"
)
U_MAX = 0.1


#: the safety layer as shipped (its insulin-on-board limit included), plus the glucose-gated meal
#: bolus with its floor at the suspend threshold, 70 mg/dl (Loop's rule for boluses, applied to the
#: glucose the meal accounts for). The floor was chosen with the per-patient model (seeds 1-2, three
#: patients: time < 54 0.00 % faulted and fault-free at 70 and 90; on all 30 patients the < 54
#: criterion held for 25 at 70 and 26 at 90, with mean fault-free 70-180 53.8 and 51.0 %; the drop
#: per unit was then the plant's at basal, before ``safety.drop_rule``).
SAFETY = SafetyConfig(bolus_fasting_floor_mg_dl=70.0)
#: the filter's relative error of an announced meal's size (:class:`study.control.estimator.FilterConfig`):
#: with meals announced but not eaten or announced too large the filter must be able to doubt them.
MEAL_CV = 0.3


def _config(patient: str, faulted: bool, gated: bool = True, model: str = "identified") -> ClosedLoopConfig:
    # the patient's fasting glucose as reference, except adult#001 on the printed-based model, whose
    # set point is the paper's 122 mg/dl (it stands in for the paper's patient 1)
    base = ClosedLoopConfig(patient=patient, controller="gp-mpc", scenario="paper", seed=1)
    reference = 122.0 if patient == "adult#001" and model == "per-patient" else None
    settings = replace(base.controller_settings, reference_mg_dl=reference)
    settings = apply_settings(settings, {"model": model, "filter.meal_cv": MEAL_CV})
    base = replace(base, controller_settings=settings, safety=SAFETY if gated else SafetyConfig())
    return replace(base, faults=SPEC if faulted else FaultSpec())


def _run(job: tuple[str, bool, bool, str]) -> dict[str, Any]:
    patient, faulted, gated, model = job
    out: dict[str, Any] = {"patient": patient, "faulted": faulted, "gated": gated}
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            res = run_closed_loop(_config(patient, faulted, gated, model))
    except Exception:
        out["crash"] = traceback.format_exc(limit=3)
        return out
    tr = res.trace
    m = res.metrics.set_index(["window", "metric"]).value
    rate = tr.insulin_u_per_min
    out |= {
        "crash": "",
        "bad_commands": int((~rate.apply(math.isfinite) | (rate < 0) | (rate > U_MAX + 1e-12)).sum()),
        "lt54": float(m["day_and_night", "pct_lt_54"]),
        "lt70": float(m["day_and_night", "pct_lt_70"]),
        "tir": float(m["day_and_night", "pct_70_180"]),
        "sources": tr.command_source.value_counts().to_dict(),
        "safety": tr.safety[tr.safety != ""].value_counts().to_dict(),
    }
    starts = tr.fault.ne(tr.fault.shift()) & tr.fault.ne("")
    events = tr[starts].fault.value_counts().to_dict()
    events |= {"meal_forgot": sum(not x.announced for x in res.meals),
               "meal_phantom": sum(not x.eaten for x in res.meals),
               "meal_size": sum(x.announced_grams is not None for x in res.meals)}  # fmt: skip
    out["events"] = events
    return out


def _table(results: dict[tuple[str, bool, bool], dict[str, Any]]) -> tuple[list[str], bool, int]:
    """The report's lines, whether the criteria hold, and the fewest events of any kind."""
    lines = [
        "| patient | faults injected (events) | crashes | bad commands | commands by source | <54 % faulted / fault-free | <70 % faulted / fault-free | 70-180 % faulted / fault-free / fault-free without the gate |",
        "|---|---|---|---|---|---|---|---|",
    ]
    totals = dict.fromkeys(KINDS, 0)
    ok = True
    for p in PATIENTS:
        f, c, u = results[p, True, True], results[p, False, True], results[p, False, False]
        if f["crash"] or c["crash"] or u["crash"]:
            lines.append(f"| {p} | - | CRASH | - | - | - | - | - |")
            ok = False
            continue
        for k, v in f["events"].items():
            totals[k] = totals.get(k, 0) + v
        ev = ", ".join(f"{k} {v}" for k, v in sorted(f["events"].items()))
        src = ", ".join(f"{k} {v}" for k, v in f["sources"].items())
        ok &= f["bad_commands"] == 0 and f["lt54"] <= c["lt54"] + 0.5
        lines.append(f"| {p} | {ev} | 0 | {f['bad_commands']} | {src} | {f['lt54']:.2f} / {c['lt54']:.2f} |"
                     f" {f['lt70']:.2f} / {c['lt70']:.2f} | {f['tir']:.1f} / {c['tir']:.1f} / {u['tir']:.1f} |")  # fmt: skip
    least = min(totals.values())
    lines += [
        "",
        "events per kind over the campaign: " + ", ".join(f"{k} {v}" for k, v in totals.items()),
        f"every kind >= 20: {least >= 20}; zero crashes and bad commands, <54 within +0.5 pp: {ok}",
    ]
    return lines, ok, least


def main(argv: list[str] | None = None) -> int:
    """Run the campaign, write its report, print the table; exit status 1 if a criterion fails."""
    ap = argparse.ArgumentParser(
        prog="python -m study.experiments.campaign",
        description="Fault campaign: GP-MPC with the safety layer, the controller model of --model and the bolus "
        f"gate on {', '.join(PATIENTS)}, 7 days each, with every fault kind injected, against the same "
        "runs without faults (about 30 s on 2 cores). Writes OUT/REPORT.md and prints the same table; "
        "exit status 1 if a criterion fails.",
    )
    ap.add_argument("--jobs", type=int, default=default_jobs(),
                    help="worker processes, >= 1 (default: $JOBS, else the number of cores)")  # fmt: skip
    ap.add_argument(
        "--model",
        choices=["per-patient", "identified", "identified-nonlinear", "paper"],
        default="identified",
        help="controller model (default identified, the controller's default; per-patient is the "
        "model the gate was first designed on)",
    )
    ap.add_argument(
        "--out",
        default="build/campaign",
        metavar="DIR",
        help="folder of REPORT.md, created with its parents (default build/campaign)",
    )
    args = ap.parse_args(argv)
    if args.jobs < 1:
        ap.error(str(InputError("jobs", f"{args.jobs}: must be a whole number >= 1")))
    jobs = [(p, f, g, args.model) for p in PATIENTS for f, g in ((True, True), (False, True), (False, False))]
    with ProcessPoolExecutor(args.jobs) as pool:
        results = {(r["patient"], r["faulted"], r["gated"]): r for r in pool.map(_run, jobs)}
    lines, ok, least = _table(results)
    text = "# Fault campaign\n\n" + "\n".join(lines) + "\n"
    report = Path(args.out) / "REPORT.md"
    write_text(text, report)
    print("\n".join(lines))
    print(f"wrote {report}")
    return 0 if ok and least >= 20 else 1


if __name__ == "__main__":
    raise SystemExit(main())
