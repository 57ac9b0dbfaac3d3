"""Shared reading and drawing for the paper artefacts. Every figure is a pure function of result files."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd

from paper_figures.paths import BUILD, run_dir
from study.common.plotstyle import COLORS, LABELS, save_figure, use_style
from study.common.tables import read_frame, read_json
from study.sim.results import read_trace

use_style()
import matplotlib.pyplot as plt  # noqa: E402  (after the backend is chosen)

__all__ = ["COLORS", "LABELS", "Run", "glucose_insulin_figure", "load_run", "save"]


@dataclass(frozen=True)
class Run:
    """One stored run: trace, metrics and metadata."""

    trace: pd.DataFrame
    metrics: pd.DataFrame
    meta: dict[str, Any]

    def metric(self, window: str, name: str) -> float:
        m = self.metrics.set_index(["window", "metric"]).value
        return float(m[window, name])


def load_run(experiment: str, controller: str) -> Run:
    """Read ``results/<experiment>/<controller>``."""
    folder = run_dir(experiment, controller)
    return Run(
        read_trace(folder / "trace.csv"),
        read_frame(folder / "metrics.csv", ("window", "metric", "value")),
        read_json(folder / "run.json", ("config", "meals")),
    )


def save(fig: plt.Figure, name: str, out: Path = BUILD) -> None:
    """Write ``name.png`` and ``name.pdf``."""
    save_figure(fig, name, out)


def glucose_insulin_figure(
    runs: dict[str, Run], title: str, t0_min: float, t1_min: float, mark_unannounced: bool = False
) -> plt.Figure:
    """BG (with 70/180 band and the reference) over insulin, MPC and GP-MPC, in ``[t0, t1)``."""
    fig, (ax_g, ax_i) = plt.subplots(2, 1, sharex=True, figsize=(7.0, 4.4), height_ratios=[2.2, 1])
    ref = next(iter(runs.values())).meta["config"]["controller_settings"]["reference_mg_dl"]
    ax_g.axhspan(70, 180, color="0.93", zorder=0, label="70-180 mg/dl")
    if ref is not None:
        ax_g.axhline(ref, color="0.4", lw=0.8, ls="--", label=f"reference {ref:g} mg/dl")
    for name, run in runs.items():
        tr = run.trace
        sel = (tr.time_min >= t0_min) & (tr.time_min < t1_min)
        hours = tr.time_min[sel] / 60.0
        ax_g.plot(hours, tr.bg[sel], color=COLORS[name], label=LABELS[name])
        ax_i.step(hours, 1000 * tr.insulin[sel], where="post", color=COLORS[name], label=LABELS[name])
        boluses = tr[sel & (tr.bolus > 0)]
        if name == "mpc":
            for _, row in boluses.iterrows():
                ax_i.annotate(f"{row.bolus:.1f} U", (row.time_min / 60, 100), fontsize=6, ha="center",
                              va="bottom", color="0.3")  # fmt: skip
    if mark_unannounced:
        tr = next(iter(runs.values())).trace
        un = tr[(tr.unannounced > 0) & (tr.time_min >= t0_min) & (tr.time_min < t1_min)]
        ax_g.plot(un.time_min / 60, [45] * len(un), "^", color="tab:orange", ms=8, label="unannounced meal")
    ax_g.set_ylabel("BG [mg/dl]")
    ax_g.set_ylim(40, max(300, ax_g.get_ylim()[1]))
    ax_g.legend(loc="upper right", ncol=3)
    ax_i.set_ylabel("basal-rate insulin\n[mU/min]")
    ax_i.set_ylim(0, 112)
    ax_i.set_xlabel("time since 00:00 of day 1 [h]")
    ax_g.set_title(title)
    return fig
