"""Benchmark report: every controller on the scenario library's days, judged by the consensus targets.

A pure function of a benchmark sweep's results folder (``study sweep experiments/benchmark.toml
--out results/benchmark``; ``make benchmark`` runs both). It writes ``REPORT.md``, the long table of
every run (``runs.csv``: one row per patient x scenario x controller x seed, units in the column
names), the per-patient table (``patients.csv``), the per-cohort table (``cohorts.csv``), the
per-cohort table with every scenario pooled (``pooled.csv``, :func:`pooled_stats`; README.md's
generated block) and the figures (``heatmap_tir.png``, ``consensus.png``, ``agp.png``, ``cvga.png``).

The consensus targets are those of Battelino et al., "Clinical Targets for Continuous Glucose
Monitoring Data Interpretation: Recommendations From the International Consensus on Time in Range",
Diabetes Care 42 (2019) 1593-1603: > 70 % of the time in 70-180 mg/dl, < 4 % below 70, < 1 % below
54, < 25 % above 180, < 5 % above 250, coefficient of variation <= 36 %. A patient is judged on
the mean of its seeds' metrics. Per cohort and scenario: means over patients with bootstrap 95 %
CIs (resamples of patients, seeded), the number of patients meeting every target, the worst
patient's time below 54 mg/dl, paired differences against basal-bolus with the Wilcoxon
signed-rank test (two-sided, Pratt's handling of zero differences), and a rank per controller:
first by the patients meeting every target (more is better), then by the mean time in 70-180 mg/dl.
"""

from __future__ import annotations

import argparse
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from scipy.stats import wilcoxon

from paper_figures.cli import parse_args, run_main
from paper_figures.population_report import _cvga_axes as cvga_axes
from paper_figures.population_report import _zone as cvga_zone
from paper_figures.population_report import failure_reasons
from paper_figures.provenance import results_commit
from study.common.atomic import write_csv, write_text
from study.common.errors import InputError
from study.common.plotstyle import use_style
from study.common.provenance import header_lines
from study.common.report import markdown
from study.common.tables import load_json, read_frame
from study.sim.metrics import insulin_per_day

use_style()
import matplotlib.pyplot as plt  # noqa: E402  (after the backend is chosen)

BOOT = 10_000
BASELINE = "basal-bolus"
COHORTS = ("adolescent", "adult", "child")
#: the built-in controllers in the report's order; registered ones follow, sorted
CONTROLLER_ORDER = ("basal-bolus", "mpc", "gp-mpc", "oref0", "oref1")
#: the run labels of the long table
LABELS = ("patient", "cohort", "controller", "scenario", "sensitivity", "meal_size", "seed", "days", "key")
#: long-table column -> summary.csv column (day and night)
METRIC_COLUMNS = {
    "time_70_180_pct": "day_and_night:pct_70_180",
    "time_lt_70_pct": "day_and_night:pct_lt_70",
    "time_lt_54_pct": "day_and_night:pct_lt_54",
    "time_gt_180_pct": "day_and_night:pct_gt_180",
    "time_gt_250_pct": "day_and_night:pct_gt_250",
    "cv_pct": "day_and_night:cv",
    "mean_glucose_mg_dl": "day_and_night:mean",
    "lbgi": "day_and_night:lbgi",
    "hbgi": "day_and_night:hbgi",
}
METRICS = (*METRIC_COLUMNS, "insulin_u_per_day")
#: read from each trace beside the insulin: the run's lowest and highest glucose (CVGA)
EXTREMES = ("min_glucose_mg_dl", "max_glucose_mg_dl")


@dataclass(frozen=True)
class Target:
    """One consensus target: ``column`` of the long table, ``limit`` (its unit), ``above`` True if
    the value must exceed the limit, ``strict`` False if equality meets it, ``label`` for people."""

    column: str
    limit: float
    above: bool
    strict: bool
    label: str

    def met(self, values: pd.Series) -> pd.Series:
        """Whether each value meets the target."""
        if self.above:
            return values > self.limit if self.strict else values >= self.limit
        return values < self.limit if self.strict else values <= self.limit


#: Battelino et al. 2019 (module docstring)
TARGETS = (
    Target("time_70_180_pct", 70.0, True, True, "> 70 % in 70-180"),
    Target("time_lt_70_pct", 4.0, False, True, "< 4 % below 70"),
    Target("time_lt_54_pct", 1.0, False, True, "< 1 % below 54"),
    Target("time_gt_180_pct", 25.0, False, True, "< 25 % above 180"),
    Target("time_gt_250_pct", 5.0, False, True, "< 5 % above 250"),
    Target("cv_pct", 36.0, False, False, "CV <= 36 %"),
)


def cohort_of(patient: str) -> str:
    """The cohort of a patient name (``adult#001`` -> ``adult``)."""
    return patient.split("#", 1)[0]


def controller_order(names: Iterable[object]) -> list[str]:
    """The controllers present, built-in first in their order, then registered ones sorted."""
    present = {str(n) for n in names}
    return [c for c in CONTROLLER_ORDER if c in present] + sorted(present - set(CONTROLLER_ORDER))


def trace_values(trace: pd.DataFrame) -> dict[str, float]:
    """What the long table reads from a trace: insulin per day (U/day) and the lowest and
    highest plasma glucose (mg/dl)."""
    return {"insulin_u_per_day": insulin_per_day(trace), "min_glucose_mg_dl": float(trace.bg_mg_dl.min()),
            "max_glucose_mg_dl": float(trace.bg_mg_dl.max())}  # fmt: skip


def long_table(results: Path) -> pd.DataFrame:
    """One row per stored run of the sweep in ``results``: its labels, the consensus metrics (CV in
    %) and the insulin per day read from its trace. Failed runs are left out (counted by
    :func:`failures`). Raises :class:`InputError` (field ``results``) if the sweep is missing."""
    summary = read_frame(
        results / "summary.csv", ("patient", "controller", "scenario"), text_columns=("key",)
    )
    reason = failure_reasons(summary)
    ok = summary[reason == ""].copy()
    if ok.empty:
        raise InputError("results", f"{results}: no completed run in summary.csv")
    ok["cohort"] = ok.patient.map(cohort_of)
    for col in ("sensitivity", "meal_size"):
        if col not in ok.columns:
            ok[col] = "paper"
    out = ok[list(LABELS)].reset_index(drop=True)
    for name, src in METRIC_COLUMNS.items():
        out[name] = ok[src].to_numpy(dtype=float) * (100.0 if name == "cv_pct" else 1.0)
    traces = pd.DataFrame(
        [
            trace_values(
                read_frame(results / "runs" / k / "trace.csv", ("insulin_u_per_min", "bolus_u", "bg_mg_dl"))
            )
            for k in out.key
        ]
    )
    return pd.concat([out, traces], axis=1)


def failures(results: Path) -> int:
    """How many runs of the sweep failed or were not stored."""
    summary = read_frame(results / "summary.csv", ("patient",), text_columns=("key",))
    reason = failure_reasons(summary)
    return int((reason != "").sum())


def consensus(frame: pd.DataFrame) -> pd.DataFrame:
    """``frame`` with one boolean column per target (``meets <label>``) and ``meets_all_targets``."""
    out = frame.copy()
    flags = []
    for t in TARGETS:
        out[f"meets {t.label}"] = t.met(out[t.column])
        flags.append(f"meets {t.label}")
    out["meets_all_targets"] = out[flags].all(axis=1)
    return out


def per_patient(runs: pd.DataFrame) -> pd.DataFrame:
    """Per patient x scenario x sensitivity x controller: each metric's mean over the seeds, the
    number of seeds, and the consensus flags judged on those means."""
    keys = ["cohort", "patient", "scenario", "sensitivity", "controller"]
    grouped = runs.groupby(keys, sort=True)
    means = grouped[[*METRICS, *EXTREMES]].mean()
    means.insert(0, "seeds", grouped.size())
    return consensus(means.reset_index())


def bootstrap_ci(
    values: np.ndarray, seed: int = 0, n_boot: int = BOOT, level: float = 0.95
) -> tuple[float, float, float]:
    """The mean of ``values`` and its percentile bootstrap CI (resamples of the values, seeded).

    Parameters
    ----------
    values : numpy.ndarray
        One value per patient (any unit; the result has the same).
    seed : int
        Seed of the resampling (the same seed gives the same interval).
    n_boot : int
        Number of resamples.
    level : float
        Coverage of the interval (0.95: the 2.5 and 97.5 percentiles).

    Returns
    -------
    tuple of float
        Mean, lower and upper bound.
    """
    x = np.asarray(values, dtype=float)
    rng = np.random.default_rng(seed)
    boots = x[rng.integers(0, len(x), size=(n_boot, len(x)))].mean(axis=1)
    tail = 100.0 * (1.0 - level) / 2.0
    lo, hi = np.percentile(boots, [tail, 100.0 - tail])
    return float(x.mean()), float(lo), float(hi)


def paired_test(treated: np.ndarray, baseline: np.ndarray) -> tuple[float, float]:
    """Mean paired difference ``treated - baseline`` (same unit as the inputs) and the two-sided
    Wilcoxon signed-rank p (Pratt's handling of zeros); p = 1 when every difference is 0, NaN with
    fewer than two pairs (no test)."""
    d = np.asarray(treated, dtype=float) - np.asarray(baseline, dtype=float)
    if len(d) == 0:
        return float("nan"), float("nan")
    if not np.any(d != 0):
        return 0.0, 1.0
    if len(d) < 2:
        return float(d.mean()), float("nan")
    return float(d.mean()), float(wilcoxon(d, zero_method="pratt").pvalue)


def rank_controllers(stats: pd.DataFrame, count: str = "patients_meeting_all") -> pd.Series:
    """Rank (1 = best) of each row of one cohort x scenario: by ``count`` (the patients meeting every
    target; more is better), then ``time_70_180_pct`` (higher), then ``time_lt_54_pct`` (lower);
    rows equal on all three share a rank."""
    order = stats.sort_values([count, "time_70_180_pct", "time_lt_54_pct"], ascending=[False, False, True])
    keys = list(zip(order[count], order.time_70_180_pct, order.time_lt_54_pct, strict=True))
    ranks, rank = [], 0
    for i, k in enumerate(keys):
        if i == 0 or k != keys[i - 1]:
            rank = i + 1
        ranks.append(rank)
    return pd.Series(ranks, index=order.index).reindex(stats.index)


def _cell_stats(group: pd.DataFrame, base: pd.DataFrame | None, seed: int) -> dict[str, object]:
    """The statistics of one cohort x scenario x controller (``base``: basal-bolus's patients)."""
    row: dict[str, object] = {"patients": len(group)}
    for col in ("time_70_180_pct", "time_lt_54_pct", "mean_glucose_mg_dl", "insulin_u_per_day"):
        mean, lo, hi = bootstrap_ci(group[col].to_numpy(), seed)
        row[col], row[f"{col} ci_lo"], row[f"{col} ci_hi"] = mean, lo, hi
    row["patients_meeting_all"] = int(group.meets_all_targets.sum())
    worst = group.iloc[int(np.argmax(group.time_lt_54_pct.to_numpy()))]
    row["worst_time_lt_54_pct"] = float(worst.time_lt_54_pct)
    # no patient is "worst" when none spends any time below 54
    row["worst_patient"] = str(worst.patient) if worst.time_lt_54_pct > 0 else "none"
    for col in ("time_70_180_pct", "time_lt_54_pct"):
        diff, p = float("nan"), float("nan")
        if base is not None:
            both = group.merge(base, on="patient", suffixes=("", "|base"))
            diff, p = paired_test(both[col].to_numpy(), both[f"{col}|base"].to_numpy())
        row[f"diff {col} vs {BASELINE}"], row[f"wilcoxon_p {col}"] = diff, p
    return row


def cohort_stats(patients: pd.DataFrame, seed: int = 0) -> pd.DataFrame:
    """Per cohort (and ``all``) x scenario x sensitivity x controller: the statistics of the module
    docstring, with the rank of each controller within its cohort x scenario x sensitivity."""
    rows = []
    everyone = patients.assign(cohort="all")
    for (cohort, scenario, sens), cell in pd.concat([patients, everyone]).groupby(
        ["cohort", "scenario", "sensitivity"], sort=True
    ):
        base = cell[cell.controller == BASELINE]
        for ctrl in controller_order(cell.controller.unique()):
            stats = _cell_stats(cell[cell.controller == ctrl], base if len(base) else None, seed)
            rows.append(
                {"cohort": cohort, "scenario": scenario, "sensitivity": sens, "controller": ctrl, **stats}
            )
    out = pd.DataFrame(rows)
    out["rank"] = 0
    for _, idx in out.groupby(["cohort", "scenario", "sensitivity"]).groups.items():
        out.loc[idx, "rank"] = rank_controllers(out.loc[idx])
    return out


def pooled_stats(patients: pd.DataFrame, seed: int = 0) -> pd.DataFrame:
    """Per cohort (and ``all``) x controller, every scenario and sensitivity of the sweep pooled.

    A run here is one patient x scenario x sensitivity cell (the mean over its seeds). Each
    patient's runs are averaged into one value per patient, so that the bootstrap CI and the paired
    Wilcoxon test against basal-bolus are over patients, the independent unit; the paired test uses
    only the cells both controllers have (a failed run of either drops the cell from that pair, so
    both averages cover the same days). ``runs_meeting_all`` counts the runs meeting every
    consensus target, of ``runs``; the worst run is the one with the most time below 54 mg/dl.
    Ranked as :func:`rank_controllers`, by the runs meeting every target first.

    Parameters
    ----------
    patients : pandas.DataFrame
        The per-patient table (:func:`per_patient`).
    seed : int
        Seed of the bootstrap resampling.

    Returns
    -------
    pandas.DataFrame
        One row per cohort x controller: ``patients``, ``runs``, ``runs_meeting_all``, the worst
        run, the means with their CIs (``<metric>``, ``<metric> ci_lo``, ``<metric> ci_hi``), the
        paired differences and Wilcoxon p against basal-bolus (NaN without it) and ``rank``.
    """
    cols = ["time_70_180_pct", "time_lt_54_pct", "mean_glucose_mg_dl", "insulin_u_per_day"]
    cell_keys = ["patient", "scenario", "sensitivity"]
    everyone = pd.concat([patients, patients.assign(cohort="all")])
    rows = []
    for cohort, cell in everyone.groupby("cohort", sort=True):
        base = cell[cell.controller == BASELINE]
        for ctrl in controller_order(cell.controller.unique()):
            runs = cell[cell.controller == ctrl]
            mine = runs.groupby("patient")[cols].mean()
            worst = runs.iloc[int(np.argmax(runs.time_lt_54_pct.to_numpy()))]
            label = f"{worst.patient}, {worst.scenario}"
            label += "" if worst.sensitivity == "paper" else f" / {worst.sensitivity}"
            row: dict[str, object] = {
                "cohort": cohort, "controller": ctrl, "patients": len(mine), "runs": len(runs),
                "runs_meeting_all": int(runs.meets_all_targets.sum()),
                "worst_time_lt_54_pct": float(worst.time_lt_54_pct),
                # no run is "worst" when none spends any time below 54
                "worst_run": label if worst.time_lt_54_pct > 0 else "none",
            }  # fmt: skip
            for col in cols:
                row[col], row[f"{col} ci_lo"], row[f"{col} ci_hi"] = bootstrap_ci(mine[col].to_numpy(), seed)
            # paired over patients, each averaged over the cells both controllers ran
            both = runs.merge(base, on=cell_keys, suffixes=("", "|base")).groupby("patient")
            for col in ("time_70_180_pct", "time_lt_54_pct"):
                pair = both[[col, f"{col}|base"]].mean()
                diff, pval = paired_test(pair[col].to_numpy(), pair[f"{col}|base"].to_numpy())
                row[f"diff {col} vs {BASELINE}"], row[f"wilcoxon_p {col}"] = diff, pval
            rows.append(row)
    out = pd.DataFrame(rows)
    out["rank"] = 0
    for _, idx in out.groupby("cohort").groups.items():
        out.loc[idx, "rank"] = rank_controllers(out.loc[idx], count="runs_meeting_all")
    return out


def pooled_markdown(pooled: pd.DataFrame) -> pd.DataFrame:
    """:func:`pooled_stats` as people read it (units in the column names)."""
    base = f"vs {BASELINE}"
    rows = list(pooled.iterrows())
    return pd.DataFrame(
        {
            "cohort": pooled.cohort,
            "controller": pooled.controller,
            "rank": pooled["rank"],
            "runs meeting every target": [f"{r.runs_meeting_all} of {r.runs}" for _, r in rows],
            "70-180 [%] mean [95 % CI]": [_fmt_ci(r, "time_70_180_pct") for _, r in rows],
            "<54 [%] mean [95 % CI]": [_fmt_ci(r, "time_lt_54_pct", 2) for _, r in rows],
            "worst run <54 [%] (patient, scenario)": [
                f"{r.worst_time_lt_54_pct:.2f} ({r.worst_run})" for _, r in rows
            ],
            "mean [mg/dl]": pooled.mean_glucose_mg_dl.round(0).astype(int),
            "insulin [U/day]": pooled.insulin_u_per_day.round(1),
            f"70-180 {base} [pp]": pooled[f"diff time_70_180_pct {base}"].round(1),
            "Wilcoxon p (70-180)": [f"{p:.3g}" for p in pooled["wilcoxon_p time_70_180_pct"]],
        }
    )


def _fmt_ci(row: pd.Series, col: str, digits: int = 1) -> str:
    return f"{row[col]:.{digits}f} [{row[f'{col} ci_lo']:.{digits}f}, {row[f'{col} ci_hi']:.{digits}f}]"


def cohort_markdown(stats: pd.DataFrame) -> pd.DataFrame:
    """The per-cohort table as people read it (units in the column names)."""
    base = f"vs {BASELINE}"
    return pd.DataFrame(
        {
            "cohort": stats.cohort,
            "scenario": stats.scenario
            + np.where(stats.sensitivity == "paper", "", " / " + stats.sensitivity),
            "controller": stats.controller,
            "rank": stats["rank"],
            "patients meeting every target": [
                f"{m} of {n}" for m, n in zip(stats.patients_meeting_all, stats.patients, strict=True)
            ],
            "70-180 [%] mean [95 % CI]": [_fmt_ci(r, "time_70_180_pct") for _, r in stats.iterrows()],
            "<54 [%] mean [95 % CI]": [_fmt_ci(r, "time_lt_54_pct", 2) for _, r in stats.iterrows()],
            "worst <54 [%] (patient)": [
                f"{v:.2f} ({p})" for v, p in zip(stats.worst_time_lt_54_pct, stats.worst_patient, strict=True)
            ],
            "mean [mg/dl]": stats.mean_glucose_mg_dl.round(0).astype(int),
            "insulin [U/day]": stats.insulin_u_per_day.round(1),
            f"70-180 {base} [pp]": stats[f"diff time_70_180_pct {base}"].round(1),
            "Wilcoxon p (70-180)": [f"{p:.3g}" for p in stats["wilcoxon_p time_70_180_pct"]],
        }
    )


def rank_matrix(stats: pd.DataFrame) -> pd.DataFrame:
    """Ranks at a glance: one row per cohort x scenario, one column per controller, each cell its
    rank and, in parentheses, the patients meeting every target of the patients run."""
    cells = stats.assign(
        day=stats.scenario + np.where(stats.sensitivity == "paper", "", " / " + stats.sensitivity),
        cell=[f"{k} ({m} of {n})" for k, m, n in zip(stats["rank"], stats.patients_meeting_all,
                                                     stats.patients, strict=True)],
    )  # fmt: skip
    wide = cells.pivot(index=["cohort", "day"], columns="controller", values="cell")
    wide = wide[controller_order(stats.controller.unique())].fillna("-").reset_index()
    return wide.rename(columns={"day": "scenario"}).rename_axis(columns=None)


def patient_markdown(patients: pd.DataFrame) -> pd.DataFrame:
    """The per-patient table: metrics (mean over seeds) and which targets are met (Y/n per target
    in :data:`TARGETS`' order)."""
    flags = [f"meets {t.label}" for t in TARGETS]
    return pd.DataFrame(
        {
            "patient": patients.patient,
            "scenario": patients.scenario,
            "controller": patients.controller,
            "70-180 [%]": patients.time_70_180_pct.round(1),
            "<70 [%]": patients.time_lt_70_pct.round(2),
            "<54 [%]": patients.time_lt_54_pct.round(2),
            ">180 [%]": patients.time_gt_180_pct.round(1),
            ">250 [%]": patients.time_gt_250_pct.round(1),
            "CV [%]": patients.cv_pct.round(1),
            "mean [mg/dl]": patients.mean_glucose_mg_dl.round(0).astype(int),
            "LBGI": patients.lbgi.round(2),
            "HBGI": patients.hbgi.round(2),
            "insulin [U/day]": patients.insulin_u_per_day.round(1),
            "targets met": ["".join("Y" if r[f] else "n" for f in flags) for _, r in patients.iterrows()],
            "all": np.where(patients.meets_all_targets, "yes", "no"),
        }
    )


def winner_sentences(stats: pd.DataFrame) -> list[str]:
    """One generated sentence per cohort x scenario: who ranks first and by how much."""
    lines = []
    for (cohort, scenario, sens), cell in stats.groupby(["cohort", "scenario", "sensitivity"], sort=True):
        cell = cell.sort_values("rank")
        first = cell.iloc[0]
        tied = cell[cell["rank"] == 1].controller.tolist()
        who = (
            tied[0] + " ranks first"
            if len(tied) == 1
            else f"{', '.join(tied[:-1])} and {tied[-1]} share first place"
        )
        day = scenario if sens == "paper" else f"{scenario} (sensitivity {sens})"
        runner = cell[cell["rank"] > 1]
        after = ""
        if len(runner):
            r = runner.iloc[0]
            after = (
                f"; next {r.controller} ({r.patients_meeting_all} of {r.patients}, {r.time_70_180_pct:.1f} %)"
            )
        lines.append(
            f"- {cohort}, {day}: {who} ({first.patients_meeting_all} of {first.patients} patients meet every"
            f" target, {first.time_70_180_pct:.1f} % in 70-180 mg/dl){after}."
        )
    return lines


def failure_sentences(patients: pd.DataFrame) -> list[str]:
    """One generated sentence per controller: how often it misses each target."""
    lines = []
    for ctrl in controller_order(patients.controller.unique()):
        g = patients[patients.controller == ctrl]
        misses = [(int((~g[f"meets {t.label}"]).sum()), t.label) for t in TARGETS]
        missed = [f"{t} ({n})" for n, t in sorted(misses, key=lambda m: -m[0]) if n > 0]
        text = ", ".join(missed) if missed else "none"
        lines.append(
            f"- {ctrl}: meets every target on {int(g.meets_all_targets.sum())} of {len(g)} patient-scenarios;"
            f" misses (patient-scenarios): {text}."
        )
    return lines


def heatmap_figure(patients: pd.DataFrame) -> plt.Figure:
    """Patient x scenario heat map of the time in 70-180 mg/dl (%), one panel per controller."""
    ctrls = controller_order(patients.controller.unique())
    scen = sorted(patients.scenario.unique())
    names = sorted(patients.patient.unique())
    fig, axes = plt.subplots(1, len(ctrls), figsize=(1.2 + 1.1 * len(ctrls) * max(2, len(scen)) / 3,
                             1.5 + 0.18 * len(names)), sharey=True, squeeze=False)  # fmt: skip
    image = None
    for ax, ctrl in zip(axes[0], ctrls, strict=True):
        grid = (
            patients[patients.controller == ctrl]
            .pivot_table(index="patient", columns="scenario", values="time_70_180_pct")
            .reindex(index=names, columns=scen)
        )
        image = ax.imshow(grid.to_numpy(), vmin=0, vmax=100, cmap="RdYlGn", aspect="auto")
        ax.set_xticks(range(len(scen)), scen, rotation=60, ha="right", fontsize=6)
        ax.set_yticks(range(len(names)), names, fontsize=6)
        ax.set_title(ctrl, fontsize=8)
        ax.grid(False)
    if image is not None:
        fig.colorbar(image, ax=axes[0].tolist(), label="time in 70-180 mg/dl [%]", shrink=0.8)
    return fig


def consensus_figure(patients: pd.DataFrame) -> plt.Figure:
    """Consensus-pass matrix: patients x (scenario, controller), the number of the six targets met
    (green: all six)."""
    ctrls = controller_order(patients.controller.unique())
    flags = [f"meets {t.label}" for t in TARGETS]
    frame = patients.assign(met=patients[flags].sum(axis=1))
    cols = [(s, c) for s in sorted(frame.scenario.unique()) for c in ctrls]
    grid = frame.pivot_table(index="patient", columns=["scenario", "controller"], values="met").reindex(
        columns=pd.MultiIndex.from_tuples(cols)
    )
    fig, ax = plt.subplots(figsize=(2.0 + 0.16 * len(cols), 1.5 + 0.18 * len(grid)))
    image = ax.imshow(grid.to_numpy(), vmin=0, vmax=len(TARGETS), cmap="RdYlGn", aspect="auto")
    ax.set_xticks(range(len(cols)), [f"{s} | {c}" for s, c in cols], rotation=80, ha="right", fontsize=5)
    ax.set_yticks(range(len(grid)), grid.index, fontsize=6)
    ax.set_title("consensus targets met (of 6; Battelino et al. 2019)", fontsize=8)
    ax.grid(False)
    fig.colorbar(image, ax=ax, label="targets met", shrink=0.8)
    return fig


def agp_figure(results: Path, runs: pd.DataFrame) -> plt.Figure:
    """AGP bands per cohort (rows) and controller (columns): median and 5-95 / 25-75 % of the
    glucose by time of day, pooled over every scenario, seed and patient of the cohort."""
    ctrls = controller_order(runs.controller.unique())
    cohorts = [c for c in COHORTS if c in set(runs.cohort)]
    fig, axes = plt.subplots(len(cohorts), len(ctrls), figsize=(2.0 * len(ctrls), 1.8 * len(cohorts)),
                             sharex=True, sharey=True, squeeze=False)  # fmt: skip
    for i, cohort in enumerate(cohorts):
        for j, ctrl in enumerate(ctrls):
            sel = runs[(runs.cohort == cohort) & (runs.controller == ctrl)]
            bg = pd.concat([read_frame(results / "runs" / k / "trace.csv", ("time_min", "bg_mg_dl"))
                            for k in sel.key])  # fmt: skip
            hours = ((bg.time_min % 1440) // 30) / 2
            q = bg.bg_mg_dl.groupby(hours).quantile(np.array([0.05, 0.25, 0.5, 0.75, 0.95])).unstack()
            ax = axes[i][j]
            ax.axhspan(70, 180, color="0.9", zorder=0)
            ax.fill_between(q.index, q[0.05], q[0.95], color="tab:blue", alpha=0.15, lw=0)
            ax.fill_between(q.index, q[0.25], q[0.75], color="tab:blue", alpha=0.35, lw=0)
            ax.plot(q.index, q[0.5], color="tab:blue", lw=1)
            ax.set_title(f"{cohort}, {ctrl}", fontsize=7)
            ax.set_xticks(range(0, 25, 6))
        axes[i][0].set_ylabel("BG [mg/dl]")
    for ax in axes[-1]:
        ax.set_xlabel("time of day [h]")
    fig.tight_layout()
    return fig


def cvga_figure(patients: pd.DataFrame) -> plt.Figure:
    """Control variability grid analysis (Magni et al. 2008), one panel per controller: each
    patient x scenario at its lowest and highest glucose (means over seeds), zones A-E shaded
    (drawn as in the population report), the count per zone in the title."""
    ctrls = controller_order(patients.controller.unique())
    lo, hi = patients.min_glucose_mg_dl, patients.max_glucose_mg_dl
    xlim = (max(115.0, float(lo.max()) + 5.0), min(45.0, float(lo.min()) - 5.0))
    ylim = (min(105.0, float(hi.min()) - 5.0), max(410.0, float(hi.max()) + 15.0))
    fig, axes = plt.subplots(1, len(ctrls), figsize=(2.6 * len(ctrls), 2.9), sharey=True, squeeze=False)
    for ax, ctrl in zip(axes[0], ctrls, strict=True):
        g = patients[patients.controller == ctrl]
        zones = [cvga_zone(a, b)[-1] for a, b in zip(g.min_glucose_mg_dl, g.max_glucose_mg_dl, strict=True)]
        cvga_axes(ax, xlim, ylim)
        ax.plot(
            g.min_glucose_mg_dl, g.max_glucose_mg_dl, "o", ms=3, color="k", mec="white", mew=0.3, zorder=3
        )
        ax.set_xlim(*xlim)
        ax.set_ylim(*ylim)
        ax.grid(False)
        ax.set_title(f"{ctrl}: " + " ".join(f"{z} {zones.count(z)}" for z in "ABCDE"), fontsize=7)
        ax.set_xlabel("lowest BG [mg/dl]")
    axes[0][0].set_ylabel("highest BG [mg/dl]")
    fig.tight_layout()
    return fig


def write_figures(results: Path, runs: pd.DataFrame, patients: pd.DataFrame, out: Path) -> None:
    """The report's figures into ``out`` (each a pure function of the tables and traces)."""
    for name, fig in (
        ("heatmap_tir.png", heatmap_figure(patients)),
        ("consensus.png", consensus_figure(patients)),
        ("agp.png", agp_figure(results, runs)),
        ("cvga.png", cvga_figure(patients)),
    ):
        fig.savefig(out / name, bbox_inches="tight", dpi=150)
        plt.close(fig)


def load_timings(results: Path, runs: pd.DataFrame) -> dict[str, dict[str, Any]]:
    """Each run's ``results/timing/<key>.json`` (its wall time and time per block, s), by key; the
    sweep writes one per run it ran, so runs without one are left out. Read once per report."""
    paths = {key: results / "timing" / f"{key}.json" for key in runs.key}
    return {key: load_json(path) for key, path in paths.items() if path.is_file()}


def timing_table(timings: dict[str, dict[str, Any]], runs: pd.DataFrame) -> pd.DataFrame:
    """Where the time goes, per controller, from :func:`load_timings`: runs timed, median and total
    wall time per run (s), and each block's share of the timed wall time (%; the rest is the loop
    itself)."""
    rows = []
    for ctrl in controller_order(runs.controller.unique()):
        walls: list[float] = []
        blocks: dict[str, float] = {}
        for key in runs[runs.controller == ctrl].key:
            t = timings.get(key)
            if t is None:
                continue
            walls.append(float(t["wall_s"]))
            for name, sec in t["phase_time_s"].items():
                blocks[name] = blocks.get(name, 0.0) + float(sec)
        if not walls:
            continue
        total = sum(walls)
        shares = ", ".join(
            f"{n} {100 * v / total:.0f} %" for n, v in sorted(blocks.items(), key=lambda b: -b[1])
        )
        rows.append({"controller": ctrl, "runs timed": len(walls),
                     "median wall per run [s]": round(float(np.median(walls)), 2),
                     "total wall [s]": round(total, 1), "share of wall time per block": shares})  # fmt: skip
    return pd.DataFrame(rows)


def projected_walls(
    walls: Sequence[float], workers: Sequence[int] = (1, 2, 8, 32), oref0_s: float = 0.0
) -> pd.DataFrame:
    """The sweep's wall time projected on ``n`` workers (local processes or a Dask cluster's), from
    its runs' wall times: the longest-processing-time-first schedule's makespan (runs are
    independent, so a worker free takes the longest run left; within 4/3 of the optimum, Graham
    1969), beside the lower bound ``max(total / n, longest run)``. Why a schedule, not the bound
    alone: with few long runs (oref1's weeks) the bound understates what a large cluster takes.

    ``oref0_s`` (s): the oref bridge's server time summed over the runs (each step's work in Node:
    oref0's libraries, run as published, and the bridge's copies of their inputs); when positive,
    the column ``oref0 server time alone [min]`` is that time shared by the ``n`` workers: a floor
    of the wall time for the Node, the history sent and the bridge the runs had, which no change
    to the Python side lowers."""
    ordered = sorted(walls, reverse=True)
    rows = []
    for n in workers:
        loads = [0.0] * n
        for w in ordered:
            i = min(range(n), key=loads.__getitem__)
            loads[i] += w
        bound = max(sum(ordered) / n, ordered[0]) if ordered else 0.0
        row = {"workers": n, "projected wall [min]": round(max(loads) / 60.0, 1),
               "lower bound [min]": round(bound / 60.0, 1)}  # fmt: skip
        if oref0_s > 0.0:
            row["oref0 server time alone [min]"] = round(oref0_s / n / 60.0, 1)
        rows.append(row)
    return pd.DataFrame(rows)


def projection_lines(walls: Sequence[float], oref0_s: float = 0.0) -> list[str]:
    """The projection of :func:`projected_walls` (``walls``: the runs' wall times, s; ``oref0_s``:
    their oref bridge's server time, s) as a paragraph and a table (none without timings)."""
    if not walls:
        return []
    floor = (
        f"; the last column: the oref bridge's time in Node ({oref0_s / 3600.0:.2f} h in all, oref0's"
        " libraries and the bridge's copies of their inputs) shared by the workers, a floor that no"
        " change to the Python side lowers"
        if oref0_s > 0.0
        else ""
    )
    return [
        f"The {len(walls)} timed runs took {sum(walls) / 3600.0:.2f} h of wall time in all, the longest"
        f" {max(walls):.1f} s. On n workers (processes of one machine, or a Dask cluster's; each run"
        f" as long as it was here{floor}):", "",
        markdown(projected_walls(walls, oref0_s=oref0_s)), "",
    ]  # fmt: skip


def report_text(
    results: Path,
    runs: pd.DataFrame,
    *,
    patients: pd.DataFrame,
    stats: pd.DataFrame,
    pooled: pd.DataFrame,
    failed: int,
) -> str:
    """REPORT.md's text (every number generated from the tables)."""
    ctrls = controller_order(runs.controller.unique())
    targets = "; ".join(t.label for t in TARGETS)
    timings = load_timings(results, runs)
    timing = timing_table(timings, runs)
    seeds = ", ".join(str(s) for s in sorted(runs.seed.unique()))
    days = ", ".join(str(d) for d in sorted(runs.days.unique()))
    lines = [
        "# Benchmark: every controller on the scenario library's days", "",
        *header_lines(results_commit=results_commit(results, runs)),
        f"- results: `{results}`; {len(runs)} runs ({failed} failed or missing), {runs.patient.nunique()}"
        f" patients, scenarios {', '.join(sorted(runs.scenario.unique()))}, controllers {', '.join(ctrls)},"
        f" seeds {seeds}, {days} day(s) each, meal sizes {', '.join(sorted(runs.meal_size.unique()))}",
        f"- consensus targets (Battelino et al., Diabetes Care 2019): {targets}; a patient is judged on the"
        " mean of its seeds",
        "- rank: patients meeting every target, then mean time in 70-180; paired differences against"
        f" {BASELINE} (Wilcoxon signed-rank, two-sided); 95 % CIs: bootstrap over patients, {BOOT} resamples,"
        " seed 0",
        "", "## Per cohort, every scenario pooled", "",
        "A run is one patient x scenario (the mean over its seeds); each patient's runs are averaged"
        f" first, so the CIs (bootstrap) and the paired test against {BASELINE} are over patients.", "",
        markdown(pooled_markdown(pooled)), "",
        "## Who wins where", "", *winner_sentences(stats), "",
        "## Which targets each controller misses", "", *failure_sentences(patients), "",
        "## Ranks at a glance (rank, and patients meeting every target)", "",
        markdown(rank_matrix(stats)), "",
        "## Per cohort and scenario", "", markdown(cohort_markdown(stats)), "",
        "## Where the time goes (summed over worker processes; a resumed run counts when it ran)", "",
        "Blocks may nest (oref0's server time is inside its call time); the rest is the loop itself.", "",
        markdown(timing) if len(timing) else "No timing stored (runs written before timings were kept).", "",
        *projection_lines([float(t["wall_s"]) for t in timings.values()],
                          sum(float(t["phase_time_s"].get("oref0_server", 0.0)) for t in timings.values())),
        "## Figures", "",
        "![](heatmap_tir.png)", "",
        "Time in 70-180 mg/dl per patient and scenario, one panel per controller.", "",
        "![](consensus.png)", "", "How many of the six consensus targets each patient meets, per scenario and"
        " controller (6 = all).", "",
        "![](agp.png)", "", "Ambulatory glucose profile per cohort and controller: median, 25-75 % and 5-95 %"
        " of the glucose by time of day, every scenario and seed pooled; grey: 70-180 mg/dl.", "",
        "![](cvga.png)", "",
        "Control variability grid (Magni et al. 2008): each patient and scenario at its lowest"
        " and highest glucose (mean over seeds); zone counts in each panel's title.", "",
        "## Per patient (mean over seeds; targets in the order above, Y met, n missed)", "",
        markdown(patient_markdown(patients)), "",
        "The long table of every run: `runs.csv` (one row per patient x scenario x controller x seed).", "",
    ]  # fmt: skip
    return "\n".join(lines)


def _options(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--results", type=Path, default=Path("results/benchmark"), metavar="FOLDER",
                    help="the benchmark sweep's results folder (summary.csv, sweep.json, runs/)")  # fmt: skip
    ap.add_argument("--out", type=Path, default=Path("build/benchmark"), metavar="FOLDER",
                    help="where to write REPORT.md, the tables (CSV) and the figures (PNG)")  # fmt: skip


def build_report(results: Path, out: Path) -> pd.DataFrame:
    """Write the whole report of ``results`` into ``out``; returns the long table."""
    if not isinstance(load_json(results / "sweep.json"), list):
        raise InputError("results", f"{results / 'sweep.json'}: expected a list of runs")
    runs = long_table(results)
    patients = per_patient(runs)
    stats = cohort_stats(patients)
    pooled = pooled_stats(patients)
    out.mkdir(parents=True, exist_ok=True)
    write_csv(runs, out / "runs.csv")
    write_csv(patients, out / "patients.csv")
    write_csv(stats, out / "cohorts.csv")
    write_csv(pooled, out / "pooled.csv")
    write_figures(results, runs, patients, out)
    write_text(
        report_text(results, runs, patients=patients, stats=stats, pooled=pooled, failed=failures(results)),
        out / "REPORT.md",
    )
    return runs


def main(argv: list[str] | None = None) -> int:
    """Run the script (see the module docstring); ``argv`` as on the command line."""
    args = parse_args(__doc__, __file__, argv, add=_options)
    build_report(args.results, args.out)
    print(f"wrote {args.out}/REPORT.md")
    return 0


if __name__ == "__main__":
    raise SystemExit(run_main(main))
