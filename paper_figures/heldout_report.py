"""Held-out report of the controller profiles: does the GP-MPC earn its place on days it was not tuned on?

A pure function of results folders of held-out sweeps (``study sweep experiments/heldout.toml``;
folders of the same sweep run in parts, such as the baselines and the MPCs, may be given together)
and of the tuning record (``study.experiments.tuning``'s ``tuning.json``, or without it the table
committed from it, ``experiments/tuning_record.csv``). It refuses runs on a
tuning seed: the figures here are of the held-out seeds only (``HELD_OUT_SEEDS``), and the tuning
figures, which were seen while the clinical profile was chosen, are shown apart and marked so.

Each MPC is labelled with its profile (``gp-mpc clinical``, ``mpc paper``...); the baselines keep
their names. A patient is judged on the mean of its held-out seeds. Every check is one of the
targets the profile is meant to reach, per scenario, and says met or not with the figures:

1. GP-MPC clinical's time in 70-180 mg/dl >= each baseline's, in every cohort and pooled, on every
   scenario but ``fasting``;
2. pooled >= 95 % on ``random`` and ``everyday`` with every patient >= 85 %; pooled >= 85 % on
   ``carb-errors``, ``missed-bolus`` and ``late-bolus`` with every patient >= 70 %;
3. every patient <= 1 % below 54 and <= 4 % below 70 in every scenario;
4. at least 29 of 30 patients meet all six consensus targets on ``everyday``, 25 on
   ``missed-bolus``;
5. GP-MPC minus MPC, same profile, every scenario pooled: the mean over patients and its bootstrap
   95 % CI, at least ``GP_GAIN_PP`` with the interval above 0 (the GP's contribution is measured,
   not assumed), beside how well the GP predicts the
   residual it is trained on (:func:`gp_fit_table`: one step ahead and at the horizon's end);
6. the ablation: each departure of ``clinical`` alone (:func:`ablation_table`; its runs, of
   ``experiments/heldout_ablation.toml``, are one more results folder).

A check whose data are missing (a baseline not run yet) says so instead of passing.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from paper_figures.benchmark_report import bootstrap_ci, long_table, per_patient
from paper_figures.cli import parse_args, run_main
from paper_figures.paths import ROOT, TUNING_RECORD
from paper_figures.provenance import results_commit
from study.common.atomic import write_csv, write_text
from study.common.errors import InputError
from study.common.provenance import header_lines
from study.common.report import markdown
from study.common.tables import load_json, read_frame
from study.experiments.tuning import HELD_OUT_SEEDS, TUNING_SCENARIOS
from study.sim.profiles import ABLATIONS, PROFILED_CONTROLLERS, ablation_name, get_profile

TREATED = "gp-mpc clinical"
BASELINES = ("basal-bolus", "oref0", "oref1")
COHORTS = ("adolescent", "adult", "child")
#: scenario -> (pooled time in range at least, every patient at least), %
TIR_TARGETS = {
    "random": (95.0, 85.0), "everyday": (95.0, 85.0), "carb-errors": (85.0, 70.0),
    "missed-bolus": (85.0, 70.0), "late-bolus": (85.0, 70.0),
}  # fmt: skip
#: scenario -> patients of 30 meeting all six consensus targets, at least (so at most 30 minus that miss)
ALL_TARGETS = {"everyday": 29, "missed-bolus": 25}
POPULATION = 30
MAX_LT_54, MAX_LT_70 = 1.0, 4.0
#: the GP's contribution asked of the GP-MPC: its time in range minus the MPC's (same profile), pooled
#: over every scenario (each of which follows the 24-h sensitivity rhythm), pp, with the bootstrap
#: interval above 0
GP_GAIN_PP = 1.0
#: Held-out seeds whose figures were seen while tuning, refused here: stage 3 of the tuning
#: (``study.experiments.tuning.STAGE_3``) was declared after seed 101's figures of stages 1-2's
#: choice had been looked at, and the tuning scenarios ``late-bolus`` and ``fasting``
#: (``study.experiments.tuning.TUNING_SCENARIOS``) after seed 102's of the choice before them, so
#: those days are no longer held out from the profile's choice.
SEEN_SEEDS = (101, 102)
#: the folders of ``make heldout``: the held-out sweep's and the ablation's
DEFAULT_RESULTS = (Path("results/heldout"), Path("results/heldout-ablation"))


def labelled_runs(folders: Sequence[Path]) -> pd.DataFrame:
    """The long table of every folder (:func:`~paper_figures.benchmark_report.long_table`), each MPC's
    controller labelled with its profile, one row per run (a run stored in two folders counts once).
    Raises :class:`InputError` (field ``results``) for a run on a seed that is not held out."""
    frames = []
    held = ", ".join(map(str, HELD_OUT_SEEDS))
    for folder in folders:
        summary = read_frame(folder / "summary.csv", ("key", "seed"), text_columns=("key",))
        tuned = sorted(set(summary.seed.astype(int)) - set(HELD_OUT_SEEDS))
        if tuned:
            raise InputError(
                "results",
                f"{folder}: seeds {tuned} are not held out ({held}): this report is of held-out data",
            )
        seen = sorted(set(summary.seed.astype(int)) & set(SEEN_SEEDS))
        if seen:
            raise InputError(
                "results",
                f"{folder}: seeds {seen} were seen while tuning (a stage or scenario of it was declared"
                f" after their figures): this report is of held-out seeds no one has looked at",
            )
        runs = long_table(folder)
        # a sweep written before the profiles has no profile column: its runs are the paper's
        profile = dict(zip(summary.key, summary.profile, strict=True)) if "profile" in summary else {}
        runs["profile"] = [str(profile.get(k, "paper")) for k in runs.key]
        runs["commit"] = results_commit(folder, runs) or "unknown"
        runs["folder"] = str(folder)
        frames.append(runs)
    runs = pd.concat(frames, ignore_index=True)
    mpc = runs.controller.isin(PROFILED_CONTROLLERS)
    runs.loc[mpc, "controller"] = runs.loc[mpc, "controller"] + " " + runs.loc[mpc, "profile"]
    return runs.drop_duplicates(["patient", "controller", "scenario", "sensitivity", "seed"]).reset_index(
        drop=True
    )


def cohort_table(patients: pd.DataFrame) -> pd.DataFrame:
    """Mean time in 70-180 (%) per scenario x cohort (and ``all``) x controller, over patients."""
    everyone = pd.concat([patients, patients.assign(cohort="all")])
    table = everyone.pivot_table(index=["scenario", "cohort"], columns="controller", values="time_70_180_pct")
    return table.round(2)


def _verdict(ok: bool | None) -> str:
    return "not run" if ok is None else ("met" if ok else "NOT met")


def _beats_baselines(patients: pd.DataFrame) -> list[dict[str, Any]]:
    """Item 1: the treated controller's time in range against each baseline, per scenario."""
    rows: list[dict[str, Any]] = []
    everyone = pd.concat([patients, patients.assign(cohort="all")])
    for scenario in sorted(set(patients.scenario) - {"fasting"}):
        cell = everyone[everyone.scenario == scenario]
        means = cell.groupby(["cohort", "controller"]).time_70_180_pct.mean()
        for base in BASELINES:
            row = {"item": 1, "scenario": scenario, "what": f"{TREATED} >= {base} in every cohort"}
            if TREATED not in cell.controller.values or base not in cell.controller.values:
                rows.append(row | {"figure": "", "verdict": _verdict(None)})
                continue
            gaps = {
                c: means[(c, TREATED)] - means[(c, base)] for c in (*COHORTS, "all") if (c, base) in means
            }
            worst = min(gaps, key=lambda c: gaps[c])
            rows.append(row | {"figure": f"smallest margin {gaps[worst]:+.2f} pp ({worst})",
                               "verdict": _verdict(gaps[worst] >= 0)})  # fmt: skip
    return rows


def _targets(mine: pd.DataFrame) -> list[dict[str, Any]]:
    """Items 2-4: the treated controller's own targets per scenario (``mine``: its patients)."""
    rows: list[dict[str, Any]] = []
    for scenario, (pooled_min, each_min) in TIR_TARGETS.items():
        cell = mine[mine.scenario == scenario]
        row = {
            "item": 2,
            "scenario": scenario,
            "what": f"pooled >= {pooled_min:g} %, every patient >= {each_min:g} %",
        }
        if cell.empty:
            rows.append(row | {"figure": "", "verdict": _verdict(None)})
            continue
        pooled, low = cell.time_70_180_pct.mean(), cell.time_70_180_pct.min()
        worst = cell.patient.iloc[int(np.argmin(cell.time_70_180_pct.to_numpy()))]
        rows.append(row | {"figure": f"pooled {pooled:.2f} %, worst {low:.2f} % ({worst})",
                           "verdict": _verdict(pooled >= pooled_min and low >= each_min)})  # fmt: skip
    for scenario in sorted(mine.scenario.unique()):
        cell = mine[mine.scenario == scenario]
        rows.append({"item": 3, "scenario": scenario,
                     "what": f"every patient <= {MAX_LT_54:g} % below 54, <= {MAX_LT_70:g} % below 70",
                     **_lows(cell)})  # fmt: skip
    for scenario, need in ALL_TARGETS.items():
        cell = mine[mine.scenario == scenario]
        met = int(cell.meets_all_targets.sum())
        ok = None if cell.empty else len(cell) - met <= POPULATION - need
        rows.append({"item": 4, "scenario": scenario,
                     "what": f">= {need} of {POPULATION} patients meet all six targets",
                     "figure": f"{met} of {len(cell)}", "verdict": _verdict(ok)})  # fmt: skip
    return rows


def _lows(cell: pd.DataFrame) -> dict[str, str]:
    """Item 3's figure and verdict for one scenario's patients: the worst time below 54 and 70
    mg/dl, each with its patient, and the patients over either limit."""
    at54 = cell.iloc[int(np.argmax(cell.time_lt_54_pct.to_numpy()))]
    at70 = cell.iloc[int(np.argmax(cell.time_lt_70_pct.to_numpy()))]
    over = cell[(cell.time_lt_54_pct > MAX_LT_54) | (cell.time_lt_70_pct > MAX_LT_70)]
    names = f": {', '.join(sorted(over.patient))}" if len(over) else ""
    who54 = at54.patient if at54.time_lt_54_pct > 0 else "none"
    who70 = at70.patient if at70.time_lt_70_pct > 0 else "none"
    figure = (f"worst {at54.time_lt_54_pct:.2f} % below 54 ({who54}), {at70.time_lt_70_pct:.2f} %"
              f" below 70 ({who70}); {len(over)} of {len(cell)} patients over{names}")  # fmt: skip
    return {"figure": figure, "verdict": _verdict(over.empty)}


def _paired(patients: pd.DataFrame, treated: str, control: str, values: Sequence[str]) -> pd.DataFrame | None:
    """``treated`` minus ``control`` per patient and scenario (columns ``patient``, ``scenario`` and
    ``values``), the cells both ran; None if either has no run."""
    both = patients[patients.controller.isin((treated, control))]
    wide = both.pivot_table(index=["patient", "scenario"], columns="controller", values=list(values))
    if wide.empty or (values[0], treated) not in wide or (values[0], control) not in wide:
        return None
    diff = (wide.xs(treated, axis=1, level=1) - wide.xs(control, axis=1, level=1)).dropna()
    return None if diff.empty else diff.reset_index()


def _gp_contribution(patients: pd.DataFrame, seed: int) -> list[dict[str, Any]]:
    """Item 5: GP-MPC minus MPC under each profile, every scenario pooled, over patients."""
    rows: list[dict[str, Any]] = []
    for profile in ("paper", "clinical"):
        gp, mpc = f"gp-mpc {profile}", f"mpc {profile}"
        what = f"{gp} minus {mpc}, every scenario pooled: >= {GP_GAIN_PP:+g} pp, CI above 0"
        row = {"item": 5, "scenario": "all", "what": what}
        diff = _paired(patients, gp, mpc, ["time_70_180_pct"])
        if diff is None:
            rows.append(row | {"figure": "", "verdict": _verdict(None)})
            continue
        per = diff.groupby("patient")["time_70_180_pct"].mean().to_numpy()
        mean, lo, hi = bootstrap_ci(per, seed)
        rows.append(row | {"figure": f"{mean:+.2f} pp (95 % CI {lo:+.2f} to {hi:+.2f}, {len(per)} patients)",
                           "verdict": _verdict(mean >= GP_GAIN_PP and lo > 0)})  # fmt: skip
    return rows


def checks(patients: pd.DataFrame, seed: int = 0) -> list[dict[str, Any]]:
    """The checks of the module docstring, one row each: item, scenario, what, figure, verdict
    (``seed``: of the bootstrap of item 5)."""
    mine = patients[patients.controller == TREATED]
    return [*_beats_baselines(patients), *_targets(mine), *_gp_contribution(patients, seed)]


def gp_points(
    trace: pd.DataFrame, column: str = "gp_mean_mg_dl_per_min", lead_min: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """The GP's prediction of each kept training point ``lead_min`` ahead, and the point's value
    (mg/dl/min).

    At the tick of time ``t`` the GP predicts ``u_kIS`` over the horizon from the points formed
    before it: ``gp_mean_mg_dl_per_min`` is its first step (time ``t``, ``lead_min = 0``: one step
    ahead, since the point of time ``t`` is formed at the next tick, eq. 4 over the step that
    starts at ``t``), ``gp_mean_end_mg_dl_per_min`` its last (time ``t + Ts (N - 1)``, ``lead_min =
    Ts (N - 1)``). Only kept points: the residual the GP is trained on."""
    pred = pd.Series(trace[column].to_numpy(dtype=float), index=trace.time_min.to_numpy() + lead_min)
    pts = trace.dropna(subset=["train_time_min"])
    pts = pts[pts.train_kept.astype(str) == "True"]
    mean = pred.reindex(pts.train_time_min.to_numpy()).to_numpy(dtype=float)
    value = pts.train_value_mg_dl_per_min.to_numpy(dtype=float)
    ok = np.isfinite(mean) & np.isfinite(value)
    return mean[ok], value[ok]


def _r2(pairs: list[tuple[np.ndarray, np.ndarray]]) -> tuple[float, np.ndarray, np.ndarray]:
    """R^2 = 1 - sum (v - m)^2 / sum (v - mean v)^2 of pooled (prediction, value) pairs, and both."""
    mean = np.concatenate([m for m, _ in pairs])
    value = np.concatenate([v for _, v in pairs])
    if len(value) < 2:
        return float("nan"), mean, value
    return 1.0 - float(np.sum((value - mean) ** 2)) / float(np.sum((value - value.mean()) ** 2)), mean, value


def _horizon_end_pairs(run: Path, trace: pd.DataFrame) -> tuple[np.ndarray, np.ndarray] | None:
    """The horizon-end pairs of one run (``Ts`` from the trace, ``N`` from ``run.json``), or None
    for a run written before the trace held the horizon-end prediction."""
    if "gp_mean_end_mg_dl_per_min" not in trace:
        return None
    horizon = int(load_json(run / "run.json")["config"]["controller_settings"]["cftoc"]["N"])
    ts_min = float(trace.time_min.iloc[1] - trace.time_min.iloc[0])
    return gp_points(trace, "gp_mean_end_mg_dl_per_min", ts_min * (horizon - 1))


def gp_fit_table(runs: pd.DataFrame) -> pd.DataFrame:
    """Per GP-MPC profile and patient: R^2 (0 is no better than the points' own mean, below 0
    worse) of the GP's prediction against the realised residual, every held-out run of the patient
    pooled: one step ahead and at the horizon's end (:func:`gp_points`; NaN where the runs predate
    the horizon-end column), and the points' count."""
    rows = []
    gp = runs[runs.controller.str.startswith("gp-mpc ")]
    for (ctrl, patient), group in gp.groupby(["controller", "patient"], sort=True):
        one, end = [], []
        for folder, key in zip(group.folder, group.key, strict=True):
            run = Path(folder) / "runs" / key
            trace = pd.read_csv(run / "trace.csv")
            one.append(gp_points(trace))
            end.append(_horizon_end_pairs(run, trace))
        r2, mean, value = _r2(one)
        r2_end = (
            _r2([e for e in end if e is not None])[0] if all(e is not None for e in end) else float("nan")
        )
        rows.append({"controller": ctrl, "patient": patient, "points": len(value),
                     "r2_one_step": round(r2, 3), "r2_horizon_end": round(r2_end, 3),
                     "residual_sd_mg_dl_per_min": round(float(value.std()), 3),
                     "prediction_sd_mg_dl_per_min": round(float(mean.std()), 3)})  # fmt: skip
    return pd.DataFrame(rows)


def tuning_table(tuning: dict[str, Any]) -> pd.DataFrame:
    """Every candidate of the tuning record, one row each, with its figures on the tuning data."""
    rows = []
    for step in tuning["steps"]:
        for c in step["candidates"]:
            rows.append({
                "lever": c["lever"], "value": "gb" if c["value"] is None else c["value"],
                "chosen": "yes" if c["value"] == step["chosen"] else "",
                "time_70_180_pct": round(c["pct_70_180"], 2),
                "worst_cell_70_180_pct": round(c["worst_cell_pct_70_180"], 2),
                "worst_cell_lt_54_pct": round(c["max_cell_pct_lt_54"], 2),
                "worst_cell_lt_70_pct": round(c["max_cell_pct_lt_70"], 2),
                "cells_over_limits": len(c["inadmissible_cells"]), "runs": c["runs"],
            })  # fmt: skip
    return pd.DataFrame(rows)


def tuning_lines(tuning: dict[str, Any] | None, record: pd.DataFrame | None = None) -> list[str]:
    """The tuning record as a table, marked as seen while tuning: from ``tuning`` (``tuning.json``),
    else the committed table ``record``."""
    if tuning is None:
        if record is None:
            return ["No tuning record was given (`--tuning`), and none is committed."]
        return [
            f"Seen while tuning: the committed record of the tuning that chose the profile"
            f" (`{TUNING_RECORD.relative_to(ROOT)}`, written by `make tuning`; its full record is that"
            f" run's `tuning.json`).", "", markdown(record.fillna("")),
        ]  # fmt: skip
    return [
        f"Seen while tuning: GP-MPC on {tuning['patients']} patients, scenarios"
        f" {', '.join(tuning['tuning_scenarios'])}, seeds {', '.join(map(str, tuning['seeds']))};"
        f" a cell is a patient x scenario (mean over the seeds); limits per cell:"
        f" <= {tuning['limits']['pct_lt_54']:g} % below 54, <= {tuning['limits']['pct_lt_70']:g} % below 70.",
        "", markdown(tuning_table(tuning)), "",
        "Choice: " + ", ".join(f"`{k} = {'gb' if v is None else v}`" for k, v in tuning["choice"].items()),
    ]  # fmt: skip


def gp_summary(gp_fit: pd.DataFrame) -> pd.DataFrame:
    """Per GP-MPC profile and lead (one step, horizon end): patients, the median, lowest and
    highest R^2 and the patients below 0 (patients without the lead's figure left out)."""
    frames = []
    for lead, column in (("one step", "r2_one_step"), ("horizon end", "r2_horizon_end")):
        if column not in gp_fit:
            continue
        grouped = gp_fit.dropna(subset=[column]).groupby("controller")[column]
        frames.append(pd.DataFrame({
            "lead": lead, "patients": grouped.size(), "median_r2": grouped.median(),
            "lowest_r2": grouped.min(), "highest_r2": grouped.max(),
            "patients_below_0": grouped.apply(lambda r: int((r < 0).sum())).astype(int),
        }).reset_index())  # fmt: skip
    return pd.concat(frames, ignore_index=True).round(3)


def is_ablation(label: str) -> bool:
    """Whether a controller label is an ablation profile's (``gp-mpc paper+PATH``)."""
    return label.split(" ", 1)[-1] in ABLATIONS


def ablation_table(runs: pd.DataFrame, seed: int = 0) -> pd.DataFrame:
    """Each departure of the ``clinical`` profile from ``paper``, with its effect alone on the
    held-out days: GP-MPC with it minus GP-MPC without it, per scenario and every scenario pooled,
    time in 70-180 and below 70 mg/dl, mean over patients and the bootstrap 95 % CI of the former.

    "With it" is the GP-MPC under the profile ``paper+PATH`` (``study.sim.profiles.ABLATIONS``:
    the paper's with that departure alone, ``experiments/heldout_ablation.toml``), or, for a
    profile of one departure whose ablation runs are not given, ``clinical`` itself (the same
    settings); a departure with neither is a row "not run alone". Only the days both sides ran
    (patient, scenario and seed) are compared, so a seed added to one sweep and not yet to the
    other does not enter one side's means alone."""
    departures = list(get_profile("clinical").own)
    rows: list[dict[str, Any]] = []
    values = ["time_70_180_pct", "time_lt_70_pct"]
    for setting in departures:
        row: dict[str, Any] = {"departure": f"{setting.path} = {setting.value}"}
        treated = f"gp-mpc {ablation_name(setting)}"
        if treated not in set(runs.controller) and len(departures) == 1:
            treated = TREATED
        both = per_patient(_common_days(runs, treated, "gp-mpc paper"))
        diff = _paired(both, treated, "gp-mpc paper", values)
        if diff is None:
            rows.append(row | {"scenario": "all", "patients": 0, "figure": "not run alone"})
            continue
        cells = [(str(s), d) for s, d in diff.groupby("scenario", sort=True)]
        for scenario, cell in [*cells, ("all", diff.groupby("patient").mean(numeric_only=True))]:
            mean, lo, hi = bootstrap_ci(cell["time_70_180_pct"].to_numpy(dtype=float), seed)
            lt_70 = round(float(cell["time_lt_70_pct"].mean()), 2) + 0.0  # + 0.0: no "-0.0"
            rows.append(row | {"scenario": scenario, "patients": len(cell),
                               "delta_70_180_pp": round(mean, 2), "ci_low_pp": round(lo, 2),
                               "ci_high_pp": round(hi, 2), "delta_lt_70_pp": lt_70})  # fmt: skip
    return pd.DataFrame(rows)


def _common_days(runs: pd.DataFrame, *labels: str) -> pd.DataFrame:
    """The runs of ``labels`` on the days (patient, scenario, sensitivity, seed) every one of them ran."""
    days = ["patient", "scenario", "sensitivity", "seed"]
    mine = runs[runs.controller.isin(labels)]
    counts = mine.groupby(days).controller.nunique()
    shared = counts[counts == len(set(labels))].index
    return mine.set_index(days).loc[lambda f: f.index.isin(shared)].reset_index()


def report_text(
    runs: pd.DataFrame,
    patients: pd.DataFrame,
    tuning: dict[str, Any] | None,
    gp_fit: pd.DataFrame,
    *,
    record: pd.DataFrame | None = None,
    ablation: pd.DataFrame | None = None,
) -> str:
    """REPORT.md's text (every number generated); ``ablation`` is :func:`ablation_table`'s, by
    default of ``runs``."""
    ablation = ablation_table(runs) if ablation is None else ablation
    seeds = ", ".join(str(s) for s in sorted(runs.seed.unique()))
    commits = ", ".join(sorted(runs.commit.unique()))
    held_kinds = sorted(set(runs.scenario) - set(TUNING_SCENARIOS))
    lines = [
        "# Held-out days: the controller profiles against the baselines", "",
        *header_lines(results_commit=commits),
        f"- held-out runs: {len(runs)}, {runs.patient.nunique()} patients, seeds {seeds} (of the held-out"
        f" seeds {', '.join(map(str, HELD_OUT_SEEDS))})",
        f"- controllers: {', '.join(sorted(runs.controller.unique()))}",
        f"- scenarios never tuned on: {', '.join(held_kinds)}",
        "- every figure below but the tuning table was measured after the clinical profile was frozen",
        "", "## The checks", "", markdown(pd.DataFrame(checks(patients))), "",
        "## Time in 70-180 mg/dl per scenario and cohort (mean over patients, %)", "",
        markdown(cohort_table(patients).reset_index()), "",
        "## What the GP predicts (held out)", "",
        "R^2 of the GP's prediction of each kept training point from the points before it, one step"
        " ahead and at the horizon's end (N - 1 steps ahead), against the residual realised; per"
        " patient, every held-out run pooled (`gp_fit.csv`).", "",
        markdown(gp_summary(gp_fit)) if len(gp_fit) else "No GP-MPC run.", "",
        "## What each departure of `clinical` does alone (held out, GP-MPC)", "",
        *[f"- `{s.path} = {s.value}`: {s.reason}" for s in get_profile("clinical").own], "",
        markdown(ablation.fillna("")), "",
        "## The tuning (tuning data, not held out)", "", *tuning_lines(tuning, record), "",
        "Per patient: `patients.csv`; every run: `runs.csv`.", "",
    ]  # fmt: skip
    return "\n".join(lines)


def _options(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--results", type=Path, nargs="+", default=None, metavar="FOLDER",
                    help="held-out sweep results folders (default: results/heldout and, if it"
                         " exists, results/heldout-ablation, the ablation's runs)")  # fmt: skip
    ap.add_argument("--tuning", type=Path, default=None, metavar="JSON",
                    help="the tuning record (tuning.json); default: the table committed from it,"
                         " experiments/tuning_record.csv, if there is one")  # fmt: skip
    ap.add_argument(
        "--out",
        type=Path,
        default=Path("build/heldout"),
        metavar="FOLDER",
        help="where to write REPORT.md and its tables (runs, patients, gp_fit, checks, tuning)",
    )


def build_report(folders: Sequence[Path], tuning_path: Path | None, out: Path) -> pd.DataFrame:
    """Write the report of ``folders`` (and the tuning record) into ``out``; returns the per-patient table."""
    every = labelled_runs(folders)
    ablation = ablation_table(every)
    # the ablation profiles' runs serve the ablation alone: the checks, the cohorts and the GP's
    # fit are of the profiles a user runs
    runs = every[~every.controller.map(is_ablation)].reset_index(drop=True)
    patients = per_patient(runs)
    tuning = load_json(tuning_path) if tuning_path else None
    record = tuning_table(tuning) if tuning is not None else None
    if record is None and TUNING_RECORD.is_file():
        record = read_frame(TUNING_RECORD, ("lever", "value", "chosen"), field="tuning")
    out.mkdir(parents=True, exist_ok=True)
    write_csv(runs, out / "runs.csv")
    write_csv(patients, out / "patients.csv")
    gp_fit = gp_fit_table(runs)
    write_csv(gp_fit, out / "gp_fit.csv")
    write_csv(pd.DataFrame(checks(patients)), out / "checks.csv")
    write_csv(ablation, out / "ablation.csv")
    if record is not None:
        write_csv(record, out / "tuning.csv")
    text = report_text(runs, patients, tuning, gp_fit, record=record, ablation=ablation)
    write_text(text, out / "REPORT.md")
    return patients


def main(argv: list[str] | None = None) -> int:
    """Run the script (see the module docstring); ``argv`` as on the command line."""
    args = parse_args(__doc__, __file__, argv, add=_options)
    held_out, ablation = DEFAULT_RESULTS
    folders = args.results or [held_out, *([ablation] if ablation.is_dir() else [])]
    build_report(folders, args.tuning, args.out)
    print(f"wrote {args.out}/REPORT.md")
    return 0


if __name__ == "__main__":
    raise SystemExit(run_main(main))
