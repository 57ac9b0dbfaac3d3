"""Fig. 2: training data (kept, and discarded by reason), the GP's prediction with its 2-sigma band,
and k_IS(t), over the 7 days of the GP-MPC run with announced meals.

Two predictions are drawn. Over the week, the one the controller applied first at each tick: the
GP's mean and standard deviation for that tick's first horizon point
(``gp_mean_mg_dl_per_min``, ``gp_std_mg_dl_per_min`` in the trace). In the close-ups, the whole
2.5-h prediction (N = 30 points, 5 min apart) that the CFTOC used at a few chosen ticks,
recomputed from the stored trace: the points the controller kept up to that tick, added in order
to an :class:`~study.control.gp.IncrementalGP` with the run's hyperparameters (its first point
reproduces the trace's ``gp_mean_mg_dl_per_min``). The chosen ticks are 03:00
on days 2, 4 and 6: the hour before the dawn drop of k_IS, so that the horizon spans a change of
the sensitivity, at three stages of the data collection (chosen from k_IS(t), not the results).
"""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from paper_figures.cli import parse_args, run_main
from paper_figures.paths import BUILD, run_dir
from paper_figures.plotting import DAY_MIN, Run, load_run, save
from study.control.gp import GPHyperparameters, GPPrediction, IncrementalGP
from study.sim.loop import TS_MIN

#: ticks whose 2.5-h prediction is drawn (minutes since 00:00 of day 1): 03:00 on days 2, 4, 6
CHOSEN_MIN = (1 * 1440 + 180, 3 * 1440 + 180, 5 * 1440 + 180)
CLIP = 6.0
STYLE = {
    "kept": ("k", "kept training point"),
    "meal": ("tab:orange", "discarded: meal"),
    "range": ("tab:purple", "discarded: |u_kIS| > 2"),
}
PRED = "tab:red"
HORIZON = "tab:cyan"


def horizon_prediction(run: Run, t_min: float) -> GPPrediction:
    """The GP's prediction over the CFTOC's horizon at the tick ``t_min``, from the kept points
    recorded up to that tick (the point of the step ending at a tick is added at that tick)."""
    cfg = run.meta["config"]["controller_settings"]
    gp = IncrementalGP(GPHyperparameters(**cfg["gp"]))
    tr = run.trace
    kept = tr[(tr.train_reason == "kept") & (tr.time_min <= t_min)]
    for t, y in zip(kept.train_time_min, kept.train_value_mg_dl_per_min, strict=True):
        gp.add(float(t), float(y))
    times = t_min + TS_MIN * np.arange(int(cfg["cftoc"]["N"]), dtype=float)
    return gp.predict(times)


def _training_points(ax: plt.Axes, tr: pd.DataFrame, ms: float) -> None:
    pts = tr[tr.train_reason.isin(list(STYLE))]
    for reason, (color, label) in STYLE.items():
        sel = pts[pts.train_reason == reason]
        ax.plot(
            sel.train_time_min / DAY_MIN,
            sel.train_value_mg_dl_per_min.clip(-CLIP, CLIP),
            ".",
            ms=ms,
            color=color,
            label=label,
        )


def _first_step(ax: plt.Axes, tr: pd.DataFrame, label: bool) -> None:
    days = tr.time_min / DAY_MIN
    ax.fill_between(
        days,
        tr.gp_mean_mg_dl_per_min - 2 * tr.gp_std_mg_dl_per_min,
        tr.gp_mean_mg_dl_per_min + 2 * tr.gp_std_mg_dl_per_min,
        color=PRED,
        alpha=0.18,
        lw=0,
        label="first-step prediction, mean +- 2 sigma" if label else None,
    )
    ax.plot(days, tr.gp_mean_mg_dl_per_min, color=PRED, lw=1.0)


def _closeup(ax: plt.Axes, run: Run, t_min: float, letter: str) -> None:
    tr = run.trace
    window = tr[(tr.time_min >= t_min - 360) & (tr.time_min <= t_min + 360)]
    _training_points(ax, window, 3.0)
    _first_step(ax, window, False)
    pred = horizon_prediction(run, t_min)
    days = pred.times / DAY_MIN
    ax.fill_between(days, pred.mean - 2 * pred.std, pred.mean + 2 * pred.std, color=HORIZON, alpha=0.35, lw=0)
    ax.plot(days, pred.mean, color=HORIZON, lw=1.8)
    ax.axvline(t_min / DAY_MIN, color="0.3", lw=0.7, ls="--")
    hours = np.arange(t_min - 360, t_min + 361, 180)
    ax.set_xticks(hours / DAY_MIN, [f"{int(h % DAY_MIN) // 60:02d}" for h in hours])
    ax.set_xlabel("time of day [h]")
    ax.set_xlim((t_min - 360) / DAY_MIN, (t_min + 360) / DAY_MIN)
    ax.set_title(
        f"{letter}: day {int(t_min // DAY_MIN) + 1}, at {int(t_min % DAY_MIN) // 60:02d}:00", fontsize=8
    )
    for bound in (2, -2):
        ax.axhline(bound, color="0.5", lw=0.6, ls=":")
    ax.set_ylim(-2.3, 2.3)  # every kept point (|u_kIS| <= 2) and the predictions


def training_figure(run: Run) -> plt.Figure:
    """The week (training data, first-step prediction, k_IS) above close-ups of the 2.5-h
    prediction at :data:`CHOSEN_MIN`."""
    tr = run.trace
    fig = plt.figure(figsize=(7.0, 6.4))
    outer = fig.add_gridspec(2, 1, height_ratios=[3.2, 1.7], hspace=0.3)
    week = outer[0].subgridspec(2, 1, height_ratios=[2.3, 0.8], hspace=0.12)
    ax = fig.add_subplot(week[0])
    ax_k = fig.add_subplot(week[1], sharex=ax)
    close = outer[1].subgridspec(1, 3, wspace=0.28)
    _training_points(ax, tr, 2.2)
    _first_step(ax, tr, True)
    ax.plot([], [], color=HORIZON, lw=1.8, label="2.5-h prediction used by the CFTOC (close-ups)")
    for bound in (2, -2):
        ax.axhline(bound, color="0.5", lw=0.6, ls=":")
    letters = "ABC"
    for letter, t in zip(letters, CHOSEN_MIN, strict=True):
        ax.axvline(t / DAY_MIN, color="0.3", lw=0.7, ls="--")
        ax.text(t / DAY_MIN, CLIP + 0.3, letter, ha="center", va="bottom", fontsize=8)
    ax.set_ylim(-CLIP - 0.2, CLIP + 0.2)
    ax.set_ylabel("u_kIS [mg/dl/min]")
    ax.legend(
        loc="lower center", bbox_to_anchor=(0.5, 1.07), ncol=3, markerscale=3, frameon=False, fontsize=7
    )
    ax.set_title(
        "Fig. 2: training data, GP prediction and insulin sensitivity (|values| > 6 drawn at 6)", pad=44
    )
    ax_k.plot(tr.time_min / DAY_MIN, tr.k_is, color="tab:green")
    ax_k.set_ylabel("k_IS [1]")
    days = int(np.ceil(tr.time_min.max() / DAY_MIN))
    ax_k.set_xlim(0, days)
    ax_k.set_xticks(range(days + 1), [])
    ax_k.set_xticks([d + 0.5 for d in range(days)], [f"day {d + 1}" for d in range(days)], minor=True)
    ax_k.tick_params(axis="x", which="minor", length=0)
    ax.tick_params(axis="x", which="both", labelbottom=False)
    for i, (letter, t) in enumerate(zip(letters, CHOSEN_MIN, strict=True)):
        c = fig.add_subplot(close[i], sharey=None)
        _closeup(c, run, t, letter)
        if i == 0:
            c.set_ylabel("u_kIS [mg/dl/min]")
    return fig


def main(argv: list[str] | None = None) -> None:
    """Write ``fig2_training_data.png`` and ``.pdf`` from the GP-MPC run with announced meals."""
    parse_args(
        __doc__,
        __file__,
        argv,
        inputs=[run_dir("paper", "gp-mpc")],
        outputs=[BUILD / "fig2_training_data.png", BUILD / "fig2_training_data.pdf"],
    )
    save(training_figure(load_run("paper", "gp-mpc")), "fig2_training_data")


if __name__ == "__main__":
    raise SystemExit(run_main(main))
