"""Population report: every controller of a sweep per cohort, and the paper's claims tested across
all virtual patients, MPC against GP-MPC.

Per cohort, each controller's time in range and below, mean glucose and insulin per day (from the
traces) with bootstrap intervals over the patients; per patient and pooled Table II metrics, paired statistics across patients for each claim of
study.experiments.claims (mean difference, bootstrap CI, Wilcoxon test, patients where it fails),
how the paper's controller model fits each patient (insulin gain measured on the plant), and the
standard population plots: ambulatory glucose profile per controller, control variability grid
(CVGA) and paired per-patient plots. A pure function of a sweep's results folder, written by
`study sweep experiments/population.toml --out results/population` (`make population` runs both).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.lines import Line2D
from matplotlib.patches import Rectangle
from scipy.stats import wilcoxon

from paper_figures.captions import caption
from paper_figures.cli import parse_args, run_main
from paper_figures.provenance import results_commit
from study.common.atomic import write_text
from study.common.errors import InputError
from study.common.plotstyle import COLORS, use_style
from study.common.provenance import header_lines
from study.common.report import markdown
from study.common.tables import load_json, read_frame
from study.control.lunze import discretise
from study.experiments.claims import CLAIMS
from study.patient.gain import insulin_gain
from study.patient.patients import Patient
from study.sim.metrics import insulin_per_day

use_style()
import matplotlib.pyplot as plt  # noqa: E402  (after the backend is chosen)

BOOT = 10_000
#: the column :func:`with_insulin` adds to the summary: insulin delivered per day (U/day), from the trace
INSULIN = "day_and_night:insulin_u_per_day"
GAIN = "insulin gain (model {:.2f})"


#: what names a run apart from its seed: a patient's runs with several seeds are one observation
RUN_LABELS = ("patient", "controller", "scenario", "solver", "sensitivity", "faults", "meal_size", "model")


def paired(summary: pd.DataFrame) -> pd.DataFrame:
    """One row per patient (and scenario/seed) with MPC and GP-MPC side by side."""
    keys = [k for k in (*RUN_LABELS, "seed") if k != "controller" and k in summary.columns]
    a = summary[summary.controller == "mpc"]
    b = summary[summary.controller == "gp-mpc"]
    return a.merge(b, on=keys, suffixes=("|mpc", "|gp-mpc"), how="inner")


def seed_means(frame: pd.DataFrame) -> pd.DataFrame:
    """``frame`` with each patient's runs (or pairs) over several seeds replaced by their mean, so
    that the patients, not the patient-seed pairs, are what the intervals and tests count (a
    patient's seeds are correlated). Unchanged when the frame has one seed."""
    if "seed" not in frame.columns or frame.seed.nunique() <= 1:
        return frame
    labels = [c for c in RUN_LABELS if c in frame.columns]
    numeric = [
        c for c in frame.columns if c not in (*labels, "seed") and pd.api.types.is_numeric_dtype(frame[c])
    ]
    return frame.groupby(labels, as_index=False, sort=False)[numeric].mean()


def claim_stats(pairs: pd.DataFrame, seed: int = 0) -> pd.DataFrame:
    """Paired difference GP-MPC - MPC per claim: mean, bootstrap 95 % CI (10 000 resamples of the
    rows, seeded), Wilcoxon signed-rank p (two-sided, Pratt's handling of zero differences), and
    the patients for which the claim's direction fails. A row per patient: give a sweep of several
    seeds through :func:`seed_means` first."""
    rng = np.random.default_rng(seed)
    rows = []
    for claim in CLAIMS:
        col, sign, text = claim.column, claim.sign, claim.text
        d = (pairs[f"{col}|gp-mpc"] - pairs[f"{col}|mpc"]).to_numpy()
        idx = rng.integers(0, len(d), size=(BOOT, len(d)))
        boots = d[idx].mean(axis=1)
        lo, hi = np.percentile(boots, [2.5, 97.5])
        p = float(wilcoxon(d, zero_method="pratt").pvalue) if np.any(d != 0) else 1.0
        fails = pairs.patient[sign * d < 0].tolist()
        ties = int((d == 0).sum())
        # the whole interval on the claim's side: above 0 for a higher claim, below for a lower one
        holds = bool(min(sign * lo, sign * hi) > 0 and p < 0.05)
        rows.append({"claim": text, "mean diff": round(float(d.mean()), 3), "95 % CI": f"[{lo:.3f}, {hi:.3f}]",
                     "Wilcoxon p": f"{p:.3g}", "holds (p < 0.05, CI excludes 0)": "yes" if holds else "no",
                     "ties (no difference)": ties,
                     "patients where it fails": f"{len(fails)}: " + ", ".join(fails) if fails else "none"})  # fmt: skip
    return pd.DataFrame(rows)


def _bg(results: Path, index: list[dict[str, object]], controller: str) -> pd.DataFrame:
    frames = []
    for e in index:
        if e["controller"] != controller:
            continue
        tr = read_frame(results / "runs" / str(e["key"]) / "trace.csv", ("time_min", "bg_mg_dl"))[
            ["time_min", "bg_mg_dl"]
        ]
        frames.append(tr.assign(patient=str(e["patient"])))
    return pd.concat(frames, ignore_index=True)


def agp(results: Path, index: list[dict[str, object]], out: Path) -> None:
    """Ambulatory glucose profile per controller: median and 5/25/75/95 % bands by time of day."""
    fig, axes = plt.subplots(1, 2, sharey=True, figsize=(8, 3.4))
    for ax, ctrl in zip(axes, ("mpc", "gp-mpc"), strict=True):
        bg = _bg(results, index, ctrl)
        bg["tod"] = (bg.time_min % 1440) / 60
        q = bg.groupby("tod").bg_mg_dl.quantile(np.array([0.05, 0.25, 0.5, 0.75, 0.95])).unstack()
        ax.fill_between(q.index, q[0.05], q[0.95], color=COLORS[ctrl], alpha=0.15, label="5-95 %")
        ax.fill_between(q.index, q[0.25], q[0.75], color=COLORS[ctrl], alpha=0.35, label="25-75 %")
        ax.plot(q.index, q[0.5], color=COLORS[ctrl], label="median")
        ax.axhspan(70, 180, color="0.9", zorder=0, label="70-180 mg/dl")
        ax.set_title(f"AGP, {ctrl.upper()} ({bg.patient.nunique()} patients)")
        ax.set_xlabel("time of day [h]")
        ax.set_xticks(range(0, 25, 4))
    axes[0].set_ylabel("BG [mg/dl]")
    fig.tight_layout()
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", bbox_to_anchor=(0.5, 1.0), ncol=4, frameon=False)
    fig.savefig(out / "agp.png", bbox_inches="tight")
    plt.close(fig)


#: CVGA grid (Magni et al. 2008): x bins of the minimum BG, y bins of the maximum BG, zone per cell
CVGA_X = (110.0, 90.0, 70.0, 50.0)
CVGA_Y = (110.0, 180.0, 300.0, 400.0)
CVGA_ZONES = (("A", "Lower B", "Lower D"), ("Upper B", "B", "Lower C"), ("Upper D", "Upper C", "E"))
ZONE_COLORS = {"A": "#cfe8cf", "B": "#e6f2c8", "C": "#fbf0c2", "D": "#f9d9b8", "E": "#f3b9b0"}
MARKERS = {"mpc": "o", "gp-mpc": "^"}


def _zone(lo: float, hi: float) -> str:
    """The CVGA zone of a run with minimum ``lo`` and maximum ``hi`` BG (mg/dl)."""
    col = 0 if lo > 90 else 1 if lo > 70 else 2
    row = 0 if hi < 180 else 1 if hi < 300 else 2
    return CVGA_ZONES[row][col]


def _cvga_axes(ax: plt.Axes, xlim: tuple[float, float], ylim: tuple[float, float]) -> None:
    """Zones shaded and labelled; each outer cell extends to the axes' edge (the zones are open:
    a minimum above 110 is still zone A's column), the grid's usual 110/50/400 edges dotted."""
    xs = (xlim[0], 90.0, 70.0, xlim[1])
    ys = (ylim[0], 180.0, 300.0, ylim[1])
    for r in range(3):
        for c in range(3):
            zone = CVGA_ZONES[r][c]
            ax.add_patch(Rectangle((xs[c + 1], ys[r]), xs[c] - xs[c + 1], ys[r + 1] - ys[r],
                                   fc=ZONE_COLORS[zone[-1]], ec="0.55", lw=0.6, zorder=0))  # fmt: skip
            ax.text(xs[c] - 1.0, ys[r + 1] - 4.0, zone, ha="left", va="top", fontsize=7, color="0.25",
                    fontweight="bold", zorder=1)  # fmt: skip
    for x in (110.0, 50.0):
        if xlim[1] < x < xlim[0]:
            ax.axvline(x, color="0.45", lw=0.6, ls=":", zorder=1)
    if ylim[0] < 400.0 < ylim[1]:
        ax.axhline(400.0, color="0.45", lw=0.6, ls=":", zorder=1)


def cvga_figure(df: pd.DataFrame) -> plt.Figure:
    """CVGA: each run at its true minimum and maximum BG (nothing clipped onto the grid's edges;
    the axes widen to the data), the two runs of a patient joined by a thin line."""
    xlim = (max(115.0, float(df.min_bg.max()) + 5.0), min(45.0, float(df.min_bg.min()) - 5.0))
    ylim = (min(105.0, float(df.max_bg.min()) - 5.0), max(410.0, float(df.max_bg.max()) + 15.0))
    fig, ax = plt.subplots(figsize=(5.2, 4.6))
    _cvga_axes(ax, xlim, ylim)
    wide = df.pivot(index="patient", columns="controller", values=["min_bg", "max_bg"])
    for _, r in wide.iterrows():
        ax.plot([r["min_bg", "mpc"], r["min_bg", "gp-mpc"]], [r["max_bg", "mpc"], r["max_bg", "gp-mpc"]],
                color="0.5", lw=0.5, zorder=2)  # fmt: skip
    for ctrl in ("mpc", "gp-mpc"):
        g = df[df.controller == ctrl]
        counts = g.zone.str[-1].value_counts()
        tally = ", ".join(f"{z} {int(counts.get(z, 0))}" for z in "ABCDE")
        ax.plot(g.min_bg, g.max_bg, MARKERS[ctrl], ms=4.5, color=COLORS[ctrl], mec="white", mew=0.4, zorder=3,
                label=f"{ctrl.upper()} ({tally})")  # fmt: skip
    ax.set_xlim(*xlim)
    ax.set_ylim(*ylim)
    ax.grid(False)
    ax.set_xlabel("minimum BG over the run [mg/dl]")
    ax.set_ylabel("maximum BG over the run [mg/dl]")
    ax.set_title(f"CVGA, {df.patient.nunique()} patients (dotted: the grid's usual 110/50/400 mg/dl edges)",
                 fontsize=8)  # fmt: skip
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=1, frameon=False, title="runs per zone")
    fig.tight_layout()
    return fig


def cvga(results: Path, index: list[dict[str, object]], out: Path) -> pd.DataFrame:
    """Control variability grid analysis (Magni et al. 2008): one point per patient-run, x = minimum
    BG, y = maximum BG; zones A-E (a minimum above 110 counts as 110, below 50 as 50, a maximum
    above 400 as 400, as in the grid)."""
    rows = []
    for ctrl in ("mpc", "gp-mpc"):
        bg = _bg(results, index, ctrl)
        for patient, g in bg.groupby("patient"):
            lo, hi = float(g.bg_mg_dl.min()), float(g.bg_mg_dl.max())
            rows.append(
                {"controller": ctrl, "patient": patient, "min_bg": lo, "max_bg": hi, "zone": _zone(lo, hi)}
            )
    df = pd.DataFrame(rows)
    fig = cvga_figure(df)
    fig.savefig(out / "cvga.png")
    plt.close(fig)
    return df


GROUP_COLORS = {"adolescent": "tab:green", "adult": "tab:purple", "child": "tab:orange"}


def paired_plot(pairs: pd.DataFrame, out: Path) -> None:
    """Per-patient paired plot of time < 70 and time 70-180 mg/dl (day and night, % of the run),
    one line per patient coloured by group, with the median of each controller."""
    fig, axes = plt.subplots(1, 2, figsize=(7, 3.6))
    panels = (
        ("day_and_night:pct_lt_70", "time < 70 mg/dl"),
        ("day_and_night:pct_70_180", "time 70-180 mg/dl"),
    )
    for ax, (col, title) in zip(axes, panels, strict=True):
        for _, r in pairs.iterrows():
            color = GROUP_COLORS[str(r.patient).split("#")[0]]
            ax.plot([0, 1], [r[f"{col}|mpc"], r[f"{col}|gp-mpc"]], "-o", color=color, ms=3, lw=0.8, alpha=0.8)
        med = [float(pairs[f"{col}|mpc"].median()), float(pairs[f"{col}|gp-mpc"].median())]
        ax.plot([0, 1], med, "-D", color="k", ms=5, lw=2.0, zorder=5)
        ax.set_xticks([0, 1], ["MPC", "GP-MPC"])
        ax.set_xlim(-0.25, 1.25)
        ax.set_title(title)
        ax.set_ylabel(f"{title} [% of the 7 days]")
    handles = [Line2D([], [], color=c, marker="o", ms=3, lw=0.8, label=f"{g} ({int(pairs.patient.str.startswith(g).sum())})")
               for g, c in GROUP_COLORS.items()]  # fmt: skip
    handles.append(Line2D([], [], color="k", marker="D", ms=5, lw=2.0, label="median"))
    fig.legend(handles=handles, loc="lower center", bbox_to_anchor=(0.5, 1.0), ncol=4, frameon=False,
               title="one line per patient (group, count)")  # fmt: skip
    fig.tight_layout()
    fig.savefig(out / "paired.png", bbox_inches="tight")
    plt.close(fig)


#: the per-patient and pooled columns
COLUMNS = (
    "day_and_night:pct_lt_70", "overnight:pct_lt_70", "day_and_night:pct_70_180", "day_and_night:sd",
    "day_and_night:mean",
)  # fmt: skip


COHORT_COLUMNS = (
    "day_and_night:pct_70_180", "day_and_night:pct_lt_70", "day_and_night:pct_lt_54", "day_and_night:mean",
    INSULIN,
)  # fmt: skip
#: the cohort table's names of the columns whose summary name does not give the unit
COHORT_LABELS = {"day_and_night:mean": "glucose mg/dl", INSULIN: "insulin U/day"}


def failure_reasons(summary: pd.DataFrame) -> pd.Series:
    """Each run's ``failure_reason`` as text, '' for a run that completed (also when the summary
    has no such column; a column of no failures is read as all-NaN floats, hence as text)."""
    return summary.get("failure_reason", pd.Series("", index=summary.index)).astype("string").fillna("")


def with_insulin(summary: pd.DataFrame, results: Path) -> pd.DataFrame:
    """``summary`` with the insulin delivered per day (U/day, column :data:`INSULIN`) of each
    completed run, read from its trace (NaN for a failed run, which has none)."""
    reason = failure_reasons(summary)
    units = [
        insulin_per_day(read_frame(results / "runs" / str(k) / "trace.csv", ("insulin_u_per_min", "bolus_u")))
        if r == "" else float("nan")
        for k, r in zip(summary.key, reason, strict=True)
    ]  # fmt: skip
    return summary.assign(**{INSULIN: units})


#: the trace columns the GP section reads
GP_COLUMNS = ("time_min", "k_is", "gp_mean_mg_dl_per_min", "train_time_min", "train_value_mg_dl_per_min",
              "train_kept")  # fmt: skip


def gp_run_stats(trace: pd.DataFrame) -> dict[str, float]:
    """What one GP-MPC run's GP saw and predicted, from day 2 on (the periodic kernel needs a day).

    ``kept_per_day``: training points added; ``sd_seen``: SD of their values (the residual
    ``u_kIS`` of eq. 4, mg/dl/min); ``sd_predicted``: SD of the GP's prediction for each tick's first
    horizon step; ``r2``: ``1 - SSE/SST`` of that prediction against the point later formed for the
    same time (the prediction is made before the point is known: out of sample);
    ``r2_time_of_day``: the share of the values' variance that their own mean profile by time of
    day explains (30-min bins over the run's days, in sample, adjusted for the bins' degrees of
    freedom: what the best daily rhythm could explain); ``r2_time_of_day_causal``: the same profile
    from the earlier days only, predicting each day's values (a daily rhythm that knows only the
    past, as the GP does); ``r_k_is``: the correlation of the prediction with the plant's
    ``k_IS(t)`` (the rhythm the GP is there for).
    """
    late = trace[trace.time_min >= 1440]
    kept = late[late.train_kept.astype(bool)]
    predicted = trace.set_index("time_min").gp_mean_mg_dl_per_min
    y = kept.train_value_mg_dl_per_min.to_numpy(dtype=float)
    y_hat = predicted.reindex(kept.train_time_min.to_numpy()).to_numpy(dtype=float)
    ok = np.isfinite(y) & np.isfinite(y_hat)
    y, y_hat = y[ok], y_hat[ok]
    seen = kept[np.isfinite(kept.train_value_mg_dl_per_min.to_numpy(dtype=float))]
    bins = (seen.train_time_min % 1440 // 30).to_numpy()
    values = seen.train_value_mg_dl_per_min
    profile = values.groupby(bins).transform("mean").to_numpy(dtype=float)
    in_sample = _explained(values.to_numpy(dtype=float), profile)
    gp = late.gp_mean_mg_dl_per_min.to_numpy(dtype=float)
    k = late.k_is.to_numpy(dtype=float)
    moving = len(gp) > 1 and np.std(gp) > 0 and np.std(k) > 0
    return {
        "kept_per_day": len(kept) / max((trace.time_min.max() + 5 - 1440) / 1440, 1e-9),
        "sd_seen": float(np.std(y)) if len(y) else float("nan"),
        "sd_predicted": float(np.std(gp)),
        "r2": _explained(y, y_hat),
        "r2_time_of_day": _adjusted(in_sample, len(values), len(set(bins))),
        "r2_time_of_day_causal": _explained(*_earlier_days_profile(trace)),
        "r_k_is": float(np.corrcoef(gp, k)[0, 1]) if moving else float("nan"),
    }


def _earlier_days_profile(trace: pd.DataFrame) -> tuple[np.ndarray, np.ndarray]:
    """The kept training values from day 2 on and, for each, the mean of the values of its 30-min
    bin on the earlier days (day 1 included): a daily-rhythm predictor that, like the GP, knows
    only the past. Points whose bin has no earlier value are left out."""
    kept = trace[trace.train_kept.astype(bool)]
    kept = kept[np.isfinite(kept.train_value_mg_dl_per_min.to_numpy(dtype=float))]
    df = pd.DataFrame({"bin": (kept.train_time_min % 1440 // 30).to_numpy(),
                       "day": (kept.train_time_min // 1440).to_numpy(),
                       "y": kept.train_value_mg_dl_per_min.to_numpy(dtype=float)})  # fmt: skip
    per_day = df.groupby(["bin", "day"]).y.agg(["sum", "count"]).reset_index().sort_values(["bin", "day"])
    # the sums and counts of the days before each day, within its bin
    before = per_day.groupby("bin")[["sum", "count"]].cumsum() - per_day[["sum", "count"]]
    per_day["earlier"] = before["sum"] / before["count"].where(before["count"] > 0)
    df = df.merge(per_day[["bin", "day", "earlier"]], on=["bin", "day"])
    df = df[(df.day >= 1) & df.earlier.notna()]
    return df.y.to_numpy(dtype=float), df.earlier.to_numpy(dtype=float)


def _adjusted(r2: float, n: int, k: int) -> float:
    """``r2`` of an in-sample fit with ``k`` free means to ``n`` values, adjusted for the share a fit
    to pure noise would explain: ``1 - (1 - r2) (n - 1) / (n - k)``."""
    return 1.0 - (1.0 - r2) * (n - 1) / (n - k) if n > k else float("nan")


def _explained(y: np.ndarray, fit: np.ndarray) -> float:
    sst = float(np.sum((y - y.mean()) ** 2)) if len(y) else 0.0
    return 1.0 - float(np.sum((y - fit) ** 2)) / sst if sst > 0 else float("nan")


def gp_table(summary: pd.DataFrame, results: Path) -> pd.DataFrame:
    """Per meal-size rule, sensitivity profile and cohort (and all patients): the medians over the
    GP-MPC runs of :func:`gp_run_stats`."""
    ok = summary[(failure_reasons(summary) == "") & (summary.controller == "gp-mpc")]
    stats = pd.DataFrame(
        [gp_run_stats(read_frame(results / "runs" / str(k) / "trace.csv", GP_COLUMNS)) for k in ok.key],
        index=ok.index,
    )
    runs = pd.concat([ok, stats], axis=1)
    rows = []
    groups = [c for c in ("meal_size", "sensitivity") if c in runs.columns]
    for labels, g in runs.groupby(groups, sort=True) if groups else [((), runs)]:
        for cohort in ("adolescent", "adult", "child", "all"):
            c = g if cohort == "all" else g[g.patient.str.startswith(cohort + "#")]
            if c.empty:
                continue
            head = dict(zip(groups, labels if isinstance(labels, tuple) else (labels,), strict=True))
            rows.append(head | {"cohort": cohort, "runs": len(c)} | {
                f"median {name}": round(float(c[name].median()), 3) for name in stats.columns
            })  # fmt: skip
    return pd.DataFrame(rows)


def _boot_ci(x: np.ndarray, rng: np.random.Generator) -> str:
    boots = x[rng.integers(0, len(x), size=(BOOT, len(x)))].mean(axis=1)
    lo, hi = np.percentile(boots, [2.5, 97.5])
    return f"{x.mean():.1f} [{lo:.1f}, {hi:.1f}]"


#: the controllers of the cohort table, in its order (those of a sweep that has them)
CONTROLLER_ORDER = ("basal-bolus", "mpc", "gp-mpc", "oref0", "oref1")


def cohort_table(summary: pd.DataFrame, seed: int = 0) -> pd.DataFrame:
    """Per meal-size rule, controller and cohort (and all patients): mean of time 70-180, < 70 and
    < 54 mg/dl (%), mean glucose (mg/dl) and, where the summary has it (:func:`with_insulin`),
    insulin per day (U/day), each with a bootstrap 95 % CI over the patients (seeded), and the
    worst patient's < 54."""
    ok = seed_means(summary[failure_reasons(summary) == ""])
    meal_rules = sorted(ok.meal_size.unique()) if "meal_size" in ok.columns else ["paper"]
    rows: list[dict[str, object]] = []
    for rule in meal_rules:
        by_rule = ok[ok.meal_size == rule] if "meal_size" in ok.columns else ok
        for ctrl in [c for c in CONTROLLER_ORDER if c in set(by_rule.controller)]:
            runs = by_rule[by_rule.controller == ctrl]
            for cohort in ("adolescent", "adult", "child", "all"):
                g = runs if cohort == "all" else runs[runs.patient.str.startswith(cohort + "#")]
                if g.empty:
                    continue
                row: dict[str, object] = {"meals": rule, "controller": ctrl, "cohort": cohort, "n": len(g)}
                for i, c in enumerate(COHORT_COLUMNS):
                    if c not in g.columns:
                        continue
                    # a generator per cell: a cell's interval does not depend on the cells before it
                    rng = np.random.default_rng([seed, len(rows), i])
                    row[COHORT_LABELS.get(c, _short(c)) + " mean [95 % CI]"] = _boot_ci(
                        g[c].to_numpy(dtype=float), rng
                    )
                lt54 = g["day_and_night:pct_lt_54"].to_numpy(dtype=float)
                i = int(np.argmax(lt54))
                row["worst < 54"] = f"{lt54[i]:.2f} ({g.patient.iloc[i]})"
                rows.append(row)
    return pd.DataFrame(rows)


#: how the report's title names a controller (others by their own name)
TITLE_NAMES = {"mpc": "MPC", "gp-mpc": "GP-MPC"}


def controller_names(summary: pd.DataFrame) -> list[str]:
    """The sweep's controllers in the cohort table's order, as the title names them."""
    return [TITLE_NAMES.get(c, c) for c in CONTROLLER_ORDER if c in set(summary.controller)]


def _short(column: str) -> str:
    return column.split(":")[1] + (" (night)" if column.startswith("overnight") else "")


def tables(
    summary: pd.DataFrame, pairs: pd.DataFrame, model_gain: float
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The per-patient table (plant-measured insulin gain, MPC and GP-MPC side by side) and the
    pooled means per controller."""
    per = pd.DataFrame({"patient": pairs.patient})
    if "seed" in pairs.columns and pairs.seed.nunique() > 1:  # a row per patient and seed
        per["seed"] = pairs.seed
    per[GAIN.format(model_gain)] = [round(insulin_gain(Patient.named(p)), 2) for p in pairs.patient]
    for c in COLUMNS:
        per[f"{_short(c)} MPC"] = pairs[f"{c}|mpc"].round(1)
        per[f"{_short(c)} GP-MPC"] = pairs[f"{c}|gp-mpc"].round(1)
    pooled = pd.DataFrame(
        [
            {"controller": ctrl, **{_short(c): round(float(summary[summary.controller == ctrl][c].mean()), 2)
                                    for c in COLUMNS}}
            for ctrl in [c for c in CONTROLLER_ORDER if c in set(summary.controller)]
        ]
    )  # fmt: skip
    return per, pooled


def gp_section(summary: pd.DataFrame, results: Path) -> list[str]:
    """The report's section on the GP (:func:`gp_table` with what its columns mean), as lines."""
    return [
        "## The GP: what it sees and what it predicts (GP-MPC runs, day 2 on, medians)",
        "",
        "sd_seen: SD of the training values u_kIS (mg/dl/min); sd_predicted: SD of the GP's prediction "
        "for the next step; r2: that prediction against the value later observed for the same time "
        "(out of sample); r2_time_of_day: what the values' own mean profile by time of day explains "
        "(30-min bins, in sample, adjusted R^2: the ceiling of a daily rhythm); r2_time_of_day_causal: "
        "that profile from the earlier days only, predicting each day; r_k_is: the prediction's "
        "correlation with the plant's k_IS(t).",
        "",
        markdown(gp_table(summary, results)),
        "",
    ]


def _options(ap: argparse.ArgumentParser) -> None:
    ap.add_argument(
        "--results",
        type=Path,
        default=Path("results/population"),
        metavar="FOLDER",
        help="results folder of the population sweep (holds summary.csv, sweep.json, runs/)",
    )
    ap.add_argument("--out", type=Path, default=Path("build/population"), metavar="FOLDER",
                    help="where to write REPORT.md, agp.png, cvga.png and paired.png")  # fmt: skip


def read_json_list(path: Path) -> list[dict[str, object]]:
    """The sweep's index (``sweep.json``: one object per run with its key and labels)."""
    obj = load_json(path)
    if not isinstance(obj, list) or not all(isinstance(e, dict) and "key" in e for e in obj):
        raise InputError("results", f"{path}: expected a list of runs, each with a key")
    return obj


def main(argv: list[str] | None = None) -> int:
    """Run the script (see the module docstring); ``argv`` as on the command line."""
    args = parse_args(__doc__, __file__, argv, add=_options)
    summary = read_frame(args.results / "summary.csv", ("patient", "controller"), text_columns=("key",))
    summary = with_insulin(summary, args.results)
    index = read_json_list(args.results / "sweep.json")
    args.out.mkdir(parents=True, exist_ok=True)
    pairs = paired(summary)
    rules = sorted(pairs.meal_size.unique()) if "meal_size" in pairs.columns else [None]
    stats = pd.concat(
        [
            claim_stats(seed_means(pairs if r is None else pairs[pairs.meal_size == r])).assign(
                meals=r or "paper"
            )
            for r in rules
        ],
        ignore_index=True,
    )
    cohorts = cohort_table(summary)
    if "meal_size" in pairs.columns:  # the per-patient table and plot: the paper's meals if run
        pairs = pairs[pairs.meal_size == ("paper" if "paper" in rules else rules[0])]
    agp(args.results, index, args.out)
    zones = cvga(args.results, index, args.out)
    paired_plot(pairs, args.out)
    model_gain = discretise().dc_gain
    per, pooled = tables(summary, pairs, model_gain)
    zone_counts = zones.groupby(["controller", "zone"]).size().unstack(fill_value=0).reset_index()
    one = per.drop_duplicates("patient")  # a patient's gain once, whatever its seeds
    gains = one[GAIN.format(model_gain)]
    child = gains[one.patient.str.startswith("child")]
    if child.empty:
        child = gains
    lines = [
        f"# Population study: all virtual patients, {', '.join(controller_names(summary))}", "",
        *header_lines(results_commit=results_commit(args.results, summary)),
        f"- {pairs.patient.nunique()} patients, {len(summary)} runs (results: `{args.results}`)",
        f"- each patient's own fasting glucose as reference, own basal and carbohydrate ratio; controller model: {', '.join(sorted(set(summary.get('model', pd.Series(['paper'])))))}",
        "- meals: `paper` (the paper's sizes, an adult's) and, where run, `weight` (scaled by body weight over the mean adult weight)",
        "",
        "## Per cohort: time in range and below, mean glucose and insulin per day (mean over patients, bootstrap 95 % CI)", "", markdown(cohorts), "",
        "## Do the paper's claims hold across patients?", "", markdown(stats), "",
        "## Pooled means", "", markdown(pooled), "",
        *gp_section(summary, args.results),
        "## How the paper's model fits the patients", "",
        f"The model's steady-state insulin gain is {model_gain:.2f} mg/dl per mU/min. Measured on the plant (2 mU/min step,"
        f" 4 days): median {gains.median():.2f}, range {gains.min():.2f} to {gains.max():.2f}; within +-25 % of the model for"
        f" {int(((gains / model_gain).between(0.75, 1.25)).sum())} of {len(gains)} patients. The children's gains are"
        f" {(child / model_gain).min():.1f}-{(child / model_gain).max():.1f} times the model's: the same insulin lowers their"
        " glucose far more than the controller predicts.", "",
        "## Per patient", "", markdown(per), "",
        "## Figures", "", "![](agp.png)", "", caption("agp"), "", "![](cvga.png)", "", caption("cvga"), "",
        markdown(zone_counts), "", "![](paired.png)", "", caption("paired"), "",
    ]  # fmt: skip
    write_text("\n".join(lines), args.out / "REPORT.md")
    print(f"wrote {args.out}/REPORT.md")
    return 0


if __name__ == "__main__":
    raise SystemExit(run_main(main))
