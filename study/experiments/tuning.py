"""The tuning protocol of the ``clinical`` profile: choices made on tuning data only.

What is tuning data and what is not, fixed before any run and amended only as recorded here:

* tuning: the GP-MPC on all 30 patients, :data:`TUNING_SCENARIOS`, seeds of
  :data:`TUNING_SEEDS`, 7 days, meals scaled by body weight, PIQP native, safety layer on (the
  benchmark's set-up);
* held out: the seeds of :data:`HELD_OUT_SEEDS` on every scenario of the benchmark, among them
  kinds never used for tuning (``carb-errors`` and the paper's two days). Their figures are
  measured once, after the choice is frozen in :data:`study.sim.profiles.CLINICAL`, and are never
  an input of this module.

The search: the levers of :data:`LEVERS`, one after another in that order (coordinate search):
every candidate value of a lever is run with the other levers at their current choice, and the
best one is kept before the next lever is examined; then the pairs of :data:`JOINT` (stage 2),
each from that choice, against it; then the candidates of :data:`STAGE_3` (declared later, as
its comment says), each from stage 2's choice, against it. A candidate is *admissible* when every patient,
in every tuning scenario, has a mean time below 54 mg/dl <= 1 % and below 70 mg/dl <= 4 % over the
tuning seeds (two of the consensus targets, the ones the issue of safety is about); the best is the
admissible candidate of highest pooled time in 70-180 mg/dl, and if none is admissible the one
with the fewest inadmissible patient-scenario cells (then the highest pooled time in range). The
starting point is the ``paper`` profile, so the first candidate of each lever is its paper value.

Why coordinate search and not the full grid: 4 x 2 x 2 x 2 = 32 candidates of 150 runs or more
each against 7 for the search, on a 2-core machine; the levers are examined in the order of their
expected effect (the set point first, then what the CFTOC assumes of the disturbance, then the
GP's training rule and the insulin-on-board limit), which the tuning data, not the held-out data,
then judge.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

from study.common.errors import InputError

#: The scenarios tuned on; the held-out report adds every other scenario of the benchmark.
#: ``late-bolus`` and ``fasting`` were added after the held-out figures of seed 102 had been seen
#: (so the held-out report judges that seed no more, ``SEEN_SEEDS``): the choice made on the first
#: three alone left 12 patient-scenario cells over the hypoglycaemia limits there, 9 of them on
#: kinds it had never been tuned on (``late-bolus`` 6: five children and adult#001; adult#001 on
#: ``fasting`` and on the paper's two days) against 3 on its tuning kinds (adult#001 on ``random``,
#: child#001 and child#004 on ``missed-bolus``), i.e. the tuning data did not hold most of the
#: hazards the limits are about. ``carb-errors`` and the paper's two days stay kinds never tuned on.
TUNING_SCENARIOS = ("random", "everyday", "missed-bolus", "late-bolus", "fasting")
#: seeds of the tuning data; the held-out data are HELD_OUT_SEEDS, never tuned on
TUNING_SEEDS = (1, 2, 3, 4, 5)
HELD_OUT_SEEDS = (101, 102, 103, 104, 105)
#: lever -> candidate values, the paper profile's value first; examined in this order
LEVERS: tuple[tuple[str, tuple[Any, ...]], ...] = (
    ("reference_mg_dl", (None, 120.0, 110.0, 100.0)),
    ("horizon_disturbance", ("paper", "offset")),
    ("training.post_meal_holdoff_min", (0.0, 360.0)),
    ("safety.iob_limit", (True, False)),
)
#: Stage 2, declared after stage 1 had run on the tuning data (what tuning data are for): each set
#: point below the fasting glucose, and the offset form, raised the time in range there but broke
#: the hypoglycaemia limits in a few patient-scenario cells; the safety layer's low-glucose suspend
#: threshold is the guard against exactly those lows, so each is examined together with a
#: threshold of 80 mg/dl (users of Loop and AndroidAPS commonly set 70-85). Stage 1's choice, the
#: incumbent, is the first candidate.
JOINT: tuple[dict[str, Any], ...] = (
    {"reference_mg_dl": 120.0, "safety.suspend_below_mg_dl": 80.0},
    {"reference_mg_dl": 110.0, "safety.suspend_below_mg_dl": 80.0},
    {"horizon_disturbance": "offset", "safety.suspend_below_mg_dl": 80.0},
    {"reference_mg_dl": 120.0, "horizon_disturbance": "offset", "safety.suspend_below_mg_dl": 80.0},
)
#: Stage 3, declared after stages 1-2 had chosen and after that choice's held-out figures (seed
#: 101) had been seen: so stage 3 is judged on held-out seeds other than 101. Stage 2 left every
#: set point below the fasting glucose out for a few patient-scenario cells (at 120 mg/dl, in the
#: record of the models then stored, one: child#001 on ``random``, just over the limit below 70
#: mg/dl, its lows 2.5-3.5 h after its evening meal boluses with the CFTOC already suspending).
#: Two levers aimed at exactly such lows, each new in the suite: the meal bolus less the insulin
#: on board (as bolus calculators dose) and a cost on predicted glucose below 100 mg/dl (zone
#: MPC's asymmetric cost), each with the 120 and 110 mg/dl set points. The incumbent is run again
#: first, at the code that runs the others.
STAGE_3: tuple[dict[str, Any], ...] = (
    {"reference_mg_dl": 120.0, "safety.bolus_subtract_iob": True},
    {"reference_mg_dl": 120.0, "safety.bolus_subtract_iob": True, "cftoc.Q_low": 10.0},
    {"reference_mg_dl": 110.0, "safety.bolus_subtract_iob": True, "cftoc.Q_low": 10.0},
    {"reference_mg_dl": 110.0, "safety.bolus_subtract_iob": True, "cftoc.Q_low": 10.0,
     "safety.suspend_below_mg_dl": 80.0},
)  # fmt: skip
#: the paper profile's value of every setting the search moves
PAPER_VALUES: dict[str, Any] = {path: values[0] for path, values in LEVERS} | {
    "safety.suspend_below_mg_dl": 70.0, "safety.bolus_subtract_iob": False, "cftoc.Q_low": 0.0,
}  # fmt: skip
#: admissibility: the most time (%) below 54 and below 70 mg/dl of any patient's tuning scenario
MAX_PCT_LT_54 = 1.0
MAX_PCT_LT_70 = 4.0


def departures(choice: dict[str, Any]) -> dict[str, Any]:
    """The settings of a choice whose value is not the ``paper`` profile's (:data:`PAPER_VALUES`):
    what :data:`study.sim.profiles.CLINICAL` holds as its departures."""
    return {path: value for path, value in choice.items() if value != PAPER_VALUES[path]}


def candidate_name(settings: dict[str, Any]) -> str:
    """A short stable name of a candidate's settings (the folder its runs are stored in)."""
    text = json.dumps(settings, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:10]


def tuning_configs(
    settings: dict[str, Any], seeds: Sequence[int], patients: Sequence[str] | None = None
) -> list[Any]:
    """The tuning runs of one candidate: the GP-MPC under the ``paper`` profile with ``settings``
    (dotted paths) applied, on every patient, tuning scenario and seed."""
    from study.patient.patients import patient_names
    from study.safety.layer import SafetyConfig
    from study.sim.loop import ClosedLoopConfig
    from study.sim.profiles import apply_profile, with_settings

    base = ClosedLoopConfig(
        controller="gp-mpc", days=7, meal_size="weight", safety=SafetyConfig(enabled=True)
    )
    base = apply_profile(base, "paper").with_cftoc(solver="PIQP", path="native")
    out = []
    for patient in patients or patient_names():
        for scenario in TUNING_SCENARIOS:
            for seed in seeds:
                cfg = replace(base, patient=patient, scenario=scenario, seed=seed)
                out.append(with_settings(cfg, settings))
    return out


def score(summary: Any) -> dict[str, Any]:
    """A candidate's figures on its tuning runs (``summary``: its sweep's ``summary.csv`` as a
    DataFrame): pooled mean time in 70-180, the patient-scenario cells that break the limits,
    and whether it is admissible."""
    reason = summary["failure_reason"]
    if (reason.notna() & (reason.astype(str) != "")).any():
        raise InputError("tuning", "a tuning run failed: see its sweep's summary.csv")
    cells = summary.groupby(["patient", "scenario"])[
        ["day_and_night:pct_lt_54", "day_and_night:pct_lt_70", "day_and_night:pct_70_180"]
    ].mean()
    bad = cells[
        (cells["day_and_night:pct_lt_54"] > MAX_PCT_LT_54)
        | (cells["day_and_night:pct_lt_70"] > MAX_PCT_LT_70)
    ]
    return {
        "runs": len(summary),
        "pct_70_180": float(summary["day_and_night:pct_70_180"].mean()),
        "worst_cell_pct_70_180": float(cells["day_and_night:pct_70_180"].min()),
        "max_cell_pct_lt_54": float(cells["day_and_night:pct_lt_54"].max()),
        "max_cell_pct_lt_70": float(cells["day_and_night:pct_lt_70"].max()),
        "inadmissible_cells": [f"{p} {s}" for p, s in bad.index],
        "admissible": bad.empty,
    }


def best(scored: list[dict[str, Any]]) -> dict[str, Any]:
    """The best candidate by the module's rule (admissible first, then fewest bad cells, then the
    highest pooled time in range; the earlier candidate on a tie)."""
    return min(scored, key=lambda c: (len(c["inadmissible_cells"]), -round(c["pct_70_180"], 6)))


def _evaluator(out: Path, seeds: Sequence[int], jobs: int | None, patients: Sequence[str] | None) -> Any:
    """``evaluate(lever, value, settings)``: run one candidate's tuning sweep and score it."""
    import pandas as pd

    from study.experiments.sweep import SweepSpec, run_sweep

    def evaluate(lever: str, value: Any, settings: dict[str, Any]) -> dict[str, Any]:
        name = candidate_name(settings)
        folder = out / "candidates" / name
        run_sweep(SweepSpec(tuple(tuning_configs(settings, seeds, patients))), folder, jobs)
        figures = score(pd.read_csv(folder / "summary.csv"))
        print(f"{lever} = {value!r}: {figures['pct_70_180']:.2f} % in range, "
              f"{len(figures['inadmissible_cells'])} cells over the limits", file=sys.stderr)  # fmt: skip
        return {"lever": lever, "value": value, "settings": settings, "folder": name, **figures}

    return evaluate


def _stages_1_2(evaluate: Any) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """The coordinate search over :data:`LEVERS`, then :data:`JOINT`: the steps and the choice."""
    current: dict[str, Any] = {path: values[0] for path, values in LEVERS}
    steps: list[dict[str, Any]] = []
    incumbent: dict[str, Any] = {}
    for path, values in LEVERS:
        scored = [evaluate(path, value, {**current, path: value}) for value in values]
        incumbent = best(scored)
        current = incumbent["settings"]
        steps.append({"lever": path, "candidates": scored, "chosen": incumbent["value"]})
    scored = [incumbent | {"lever": "joint", "value": "stage 1's choice"}]
    for extra in JOINT:
        label = ", ".join(f"{k}={v}" for k, v in extra.items())
        scored.append(evaluate("joint", label, {**current, **extra}))
    chosen = best(scored)
    steps.append({"lever": "joint", "candidates": scored, "chosen": chosen["value"]})
    return steps, chosen["settings"]


def _stage_3(evaluate: Any, current: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """:data:`STAGE_3` from ``current`` (run again first): the step and the choice."""
    scored = [evaluate("stage 3", "stages 1-2's choice", current)]
    for extra in STAGE_3:
        label = ", ".join(f"{k}={v}" for k, v in extra.items())
        scored.append(evaluate("stage 3", label, {**current, **extra}))
    chosen = best(scored)
    return {"lever": "stage 3", "candidates": scored, "chosen": chosen["value"]}, chosen["settings"]


def run_tuning(
    out: Path, seeds: Sequence[int], jobs: int | None, patients: Sequence[str] | None = None,
    *, reuse_stages_1_2: bool = False,
) -> dict[str, Any]:  # fmt: skip
    """Run the search (module docstring) into ``out`` (one sweep folder per candidate,
    ``tuning.json`` with every candidate's figures and the choice); returns that record.
    ``reuse_stages_1_2``: take stages 1-2 from ``out/tuning.json`` (same seeds and patients, else
    :class:`InputError`) and run stage 3 only, as when stage 3 was added after they had run."""
    from study.common.atomic import write_json
    from study.common.tables import load_json

    for seed in seeds:
        if seed not in TUNING_SEEDS:
            raise InputError("seeds", f"{seed}: tuning seeds are {', '.join(map(str, TUNING_SEEDS))}")
    evaluate = _evaluator(out, seeds, jobs, patients)
    who = list(patients) if patients else "all"
    if reuse_stages_1_2:
        old = load_json(out / "tuning.json")
        if old["seeds"] != list(seeds) or old["patients"] != who:
            raise InputError("tuning", f"{out / 'tuning.json'} was run on other seeds or patients")
        steps = [s for s in old["steps"] if s["lever"] != "stage 3"]
        current = dict(old.get("choice_stages_1_2", old["choice"]))
    else:
        steps, current = _stages_1_2(evaluate)
    stages_1_2 = current
    step, current = _stage_3(evaluate, current)
    record = {
        "what": "coordinate search of the clinical profile on tuning data (study.experiments.tuning)",
        "tuning_scenarios": list(TUNING_SCENARIOS), "seeds": list(seeds), "patients": who,
        "limits": {"pct_lt_54": MAX_PCT_LT_54, "pct_lt_70": MAX_PCT_LT_70},
        "steps": [*steps, step], "choice_stages_1_2": stages_1_2, "choice": current,
    }  # fmt: skip
    write_json(record, out / "tuning.json")
    return record


def main(argv: list[str] | None = None) -> int:
    """``python -m study.experiments.tuning``: run the search, print the choice; status 2 on bad input."""
    parser = argparse.ArgumentParser(
        prog="python -m study.experiments.tuning", description=__doc__.split("\n")[0]
    )
    parser.add_argument("--out", default="results/tuning", help="results folder (default results/tuning)")
    parser.add_argument("--seeds", default="1", help="comma-separated tuning seeds, of 1-5 (default 1)")
    parser.add_argument("--patients", default="all", help="comma-separated patient names, or all (default)")
    parser.add_argument(
        "--jobs", type=int, default=None, help="worker processes (default: $JOBS or the cores)"
    )
    parser.add_argument(
        "--reuse-stages-1-2", action="store_true",
        help="take stages 1-2 from the folder's tuning.json and run stage 3 only",
    )  # fmt: skip
    args = parser.parse_args(argv)
    try:
        seeds = [int(s) for s in args.seeds.split(",")]
    except ValueError:
        print(f"error: seeds: {args.seeds!r}: comma-separated whole numbers", file=sys.stderr)
        return 2
    patients = None if args.patients == "all" else args.patients.split(",")
    try:
        record = run_tuning(
            Path(args.out), seeds, args.jobs, patients, reuse_stages_1_2=args.reuse_stages_1_2
        )
    except InputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(record["choice"]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
