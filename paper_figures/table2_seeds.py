"""Table II over the ten CGM-noise seeds, per configuration: mean +- SD (min-max) beside the
paper; the same on the CGM readings; the direction of every row, the paper's beside ours; the
per-seed verdict of every named claim; and the measured effect of the unannounced meal.

Definitions (stated beside every table): windows day-and-night (all of the 7 days) and overnight
(00:00 <= time of day < 06:00); the signal is the patient's true blood glucose at the 5-min
control ticks (2016 samples, 504 overnight), or the CGM reading at the same ticks for the CGM
variant; seeds 1-10 of the CGM noise (the meals are the paper's Table III in every run).
"""

from __future__ import annotations

import pandas as pd

from paper_figures.cli import parse_args, run_main
from paper_figures.paper_values import TABLE_II
from paper_figures.paths import BUILD, RESULTS
from study.common.atomic import write_csv, write_text
from study.common.report import markdown
from study.common.tables import read_frame
from study.experiments.analysis import (
    infeasible_steps,
    seed_spread,
    unannounced_effect,
    zero_insulin_after_boluses,
)
from study.experiments.claims import CLAIMS
from study.experiments.directions import direction_table
from study.experiments.paper import CONFIGURATIONS, CONTROLLERS, FIGURE_SEED, SEEDS
from study.sim.metrics import METRICS, metrics_table
from study.sim.results import read_trace

STUDY = RESULTS / "study"
WINDOWS = (("day_and_night", "Day and night"), ("overnight", "Overnight"))
DEFINITIONS = (
    "Windows: day and night = all 7 days; overnight = 00:00 <= time of day < 06:00. Signal: {signal} "
    "at the 5-min control ticks (2016 samples, 504 overnight). Seeds: CGM-noise seeds {seeds} "
    "(meals: the paper's Table III in every run); cells are mean +- SD (min-max) over the seeds, the "
    "paper's value in brackets. Configuration: {conf}."
)


def _metrics(conf: str, signal: str) -> pd.DataFrame:
    """Per-seed metrics of the announced-meal runs of ``conf`` (``bg`` or ``cgm``)."""
    frames = []
    for controller in CONTROLLERS:
        for seed in SEEDS:
            folder = STUDY / conf / "paper" / controller / f"seed{seed}"
            if signal == "bg":
                m = read_frame(folder / "metrics.csv", ("window", "metric", "value"))
            else:
                tr = read_trace(folder / "trace.csv")
                m = metrics_table(tr.time_min.to_numpy(), tr.cgm_mg_dl.to_numpy())
            frames.append(m.assign(controller=controller, seed=seed, configuration=conf))
    return pd.concat(frames, ignore_index=True)


def _cell(row: pd.Series | pd.DataFrame, digits: int) -> str:
    return f"{row['mean']:.{digits}f} +- {row['sd']:.{digits}f} ({row['min']:.{digits}f}-{row['max']:.{digits}f})"


def spread_table(metrics: pd.DataFrame) -> pd.DataFrame:
    """Table II's layout: one row per metric, MPC and GP-MPC per window, "mean +- SD (min-max) [paper]"."""
    spread = seed_spread(metrics).set_index(["controller", "window", "metric"])
    labels = dict(METRICS)
    rows = []
    for metric, paper in TABLE_II.items():
        digits = 2 if metric == "cv" else 1
        row = {"Metric": labels[metric]}
        for i, (window, wlabel) in enumerate(WINDOWS):
            for j, ctrl in enumerate(CONTROLLERS):
                ref = paper[2 * i + j]
                head = f"{wlabel} {'MPC' if ctrl == 'mpc' else 'GP-MPC'}"
                cell = spread.xs((ctrl, window, metric))
                row[head] = "---" if ref is None else f"{_cell(cell, digits)} [{ref:g}]"
        rows.append(row)
    return pd.DataFrame(rows)


def claims_table(metrics: pd.DataFrame) -> pd.DataFrame:
    """Each named claim: on how many seeds it holds, and on which it fails."""
    wide = metrics.pivot_table(index=["window", "metric", "seed"], columns="controller", values="value")
    rows = []
    for c in CLAIMS:
        per = wide.xs((c.window, c.metric), level=("window", "metric"))
        seeds = [int(str(s)) for s in per.index]
        held = [
            s for s, m, g in zip(seeds, per["mpc"], per["gp-mpc"], strict=True) if c.holds(float(m), float(g))
        ]
        fails = [s for s in seeds if s not in held]
        diff = (per["gp-mpc"] - per["mpc"]).mean()
        rows.append({"claim": c.text, "mean difference": f"{diff:+.2f} {c.unit}",
                     "holds on seeds": f"{len(held)} of {len(per)}", "fails on": ", ".join(map(str, fails)) or "none"})  # fmt: skip
    return pd.DataFrame(rows)


def paper_directions() -> dict[tuple[str, str], tuple[float, float]]:
    """The paper's (MPC, GP-MPC) per (window, metric), where it prints both."""
    out = {}
    for metric, v in TABLE_II.items():
        for i, (window, _) in enumerate(WINDOWS):
            if v[2 * i] is not None and v[2 * i + 1] is not None:
                out[window, metric] = (float(v[2 * i]), float(v[2 * i + 1]))  # type: ignore[arg-type]
    return out


def _run_folder(conf: str, experiment: str, controller: str, seed: int = FIGURE_SEED) -> str:
    return str(STUDY / conf / experiment / controller / f"seed{seed}")


def measurements(conf: str) -> pd.DataFrame:
    """Zero-insulin minutes after boluses (mean over seeds) and hard-terminal infeasible steps."""
    rows = []
    for ctrl in CONTROLLERS:
        zero = [zero_insulin_after_boluses(read_trace(STUDY / conf / "paper" / ctrl / f"seed{s}" / "trace.csv"))
                for s in SEEDS]  # fmt: skip
        rows.append({"measurement": f"{ctrl}: zero-insulin minutes within 3 h after a bolus (mean over seeds)",
                     "value": f"{sum(zero) / len(zero):.1f} min per bolus"})  # fmt: skip
    hard = read_trace(STUDY / conf / "paper-hard" / "mpc" / f"seed{FIGURE_SEED}" / "trace.csv")
    rows.append({"measurement": f"MPC with the paper's hard terminal y_N = 0 (seed {FIGURE_SEED}): steps not solved",
                 "value": f"{infeasible_steps(hard)} of {len(hard)}"})  # fmt: skip
    return pd.DataFrame(rows)


def unannounced_section(conf: str) -> str:
    """The unannounced breakfast's effect on day 4 (controller's own insulin, GP mean, corrupted
    points kept), GP-MPC, seed 1."""
    a = read_trace(STUDY / conf / "paper" / "gp-mpc" / f"seed{FIGURE_SEED}" / "trace.csv")
    u = read_trace(STUDY / conf / "paper-unannounced" / "gp-mpc" / f"seed{FIGURE_SEED}" / "trace.csv")
    meal = float(u.time_min[u.unannounced_g > 0].iloc[0])
    lines = []
    for hours, name in (((0.0, 24.0), "day 4"), ((6.0, 12.0), "day 4, 06:00-12:00")):
        e = unannounced_effect(a, u, meal, hours)
        lines.append(
            f"- {name}: controller's own insulin (boluses excluded) {e['controller_insulin_u_announced']:.2f} U announced, "
            f"{e['controller_insulin_u_unannounced']:.2f} U unannounced ({e['controller_insulin_change_pct']:+.1f} %); "
            f"GP mean {e['gp_mean_announced']:.2f} vs {e['gp_mean_unannounced']:.2f} mg/dl/min"
        )
    e = unannounced_effect(a, u, meal)
    values = ", ".join(f"{v:.2f}" for v in e["corrupted_values_kept"]) or "none"  # type: ignore[union-attr]
    lines.append(
        f"- training points in the 6 h after the unannounced meal: {e['points_after_meal']:.0f}, of which "
        f"{e['points_discarded_range']:.0f} discarded by |u_kIS| > 2 and {e['corrupted_points_kept']:.0f} kept "
        f"(values {values} mg/dl/min)"
    )
    return "\n".join(lines)


def section(conf: str) -> tuple[str, pd.DataFrame]:
    """The Markdown section of one configuration and its long table of per-seed metrics."""
    c = CONFIGURATIONS[conf]
    bg, cgm = _metrics(conf, "bg"), _metrics(conf, "cgm")
    seeds = f"{SEEDS[0]}-{SEEDS[-1]}"
    dirs = direction_table(bg, paper_directions())
    bad = dirs[~dirs.agree]
    disagree = "; ".join(f"{r.window} {r.metric} (paper {r.paper}, ours {r.ours}, "
                         f"{r.seeds_agreeing} of {r.seeds} seeds as the paper)" for r in bad.itertuples()) or "none"  # fmt: skip
    text = [
        f"### Configuration `{conf}`: {c.description}", "",
        DEFINITIONS.format(signal="true blood glucose", seeds=seeds, conf=conf), "",
        markdown(spread_table(bg)), "",
        "**Claims** (GP-MPC against MPC, per seed):", "", markdown(claims_table(bg)), "",
        f"**Directions** of every row (GP-MPC higher, lower or equal to MPC at the paper's precision); "
        f"rows where ours differ from the paper's: {disagree}.", "", markdown(dirs), "",
        "**CGM variant**: " + DEFINITIONS.format(signal="the CGM reading", seeds=seeds, conf=conf), "",
        markdown(spread_table(cgm)), "",
        "**Measured**:", "", markdown(measurements(conf)), "",
        "**Unannounced 60 g breakfast on day 3** (GP-MPC, seed 1; the paper: the corrupted points are "
        "discarded and the next day's insulin is not altered):", "", unannounced_section(conf), "",
    ]  # fmt: skip
    return "\n".join(text), bg


def main(argv: list[str] | None = None) -> int:
    """Write ``build/paper/table2_seeds.md`` and ``table2_seeds_long.csv``."""
    parse_args(__doc__, __file__, argv, inputs=[STUDY],
               outputs=[BUILD / "table2_seeds.md", BUILD / "table2_seeds_long.csv"])  # fmt: skip
    parts, frames = [], []
    for conf in CONFIGURATIONS:
        text, bg = section(conf)
        parts.append(text)
        frames.append(bg)
    write_text("\n".join(parts), BUILD / "table2_seeds.md")
    write_csv(pd.concat(frames, ignore_index=True), BUILD / "table2_seeds_long.csv")
    return 0


if __name__ == "__main__":
    raise SystemExit(run_main(main))
