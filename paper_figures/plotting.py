"""Shared reading and drawing for the paper artefacts. Every figure is a pure function of result files."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from matplotlib.backend_bases import RendererBase
from matplotlib.backends.backend_agg import FigureCanvasAgg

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

    def metric(self, metric: str, window: str = "day_and_night") -> float:
        """The value of ``metric`` over ``window``, with the arguments of
        :meth:`study.sim.loop.ClosedLoopResult.metric`."""
        m = self.metrics.set_index(["window", "metric"]).value
        return float(m[window, metric])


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


DAY_MIN = 1440.0


def _day_ticks(ax: plt.Axes, t0_min: float, t1_min: float) -> None:
    """Time axis in days: a week gets a label per day ("day N" at noon, gridlines at midnight); a
    close-up gets "HH:MM" ticks every 3 h (6 h beyond a day) and the day under each midnight."""
    span_h = (t1_min - t0_min) / 60.0
    ax.set_xlim(t0_min / DAY_MIN, t1_min / DAY_MIN)
    first, last = int(t0_min // DAY_MIN), int(-(-t1_min // DAY_MIN))
    if span_h > 48:
        ax.set_xticks([d for d in range(first, last + 1)])
        ax.set_xticklabels([])
        ax.set_xticks([d + 0.5 for d in range(first, last)], [f"day {d + 1}" for d in range(first, last)],
                      minor=True)  # fmt: skip
        ax.tick_params(axis="x", which="minor", length=0)
        ax.set_xlabel("time [days]")
        return
    step_h = 3 if span_h <= 24 else 6
    start = math.ceil(t0_min / (60 * step_h)) * step_h * 60
    ticks = np.arange(start, t1_min + 1e-9, 60 * step_h)
    labels = []
    for t in ticks:
        hhmm = f"{int(t % DAY_MIN) // 60:02d}:00"
        labels.append(f"{hhmm}\nday {int(t // DAY_MIN) + 1}" if t % DAY_MIN == 0 or t == ticks[0] else hhmm)
    ax.set_xticks(ticks / DAY_MIN, labels)
    ax.set_xlabel("time of day")


def get_renderer(fig: Any) -> RendererBase:
    """The Agg renderer of ``fig`` (text extents measured on it are those of the saved PNG)."""
    canvas = fig.canvas
    if not isinstance(canvas, FigureCanvasAgg):
        canvas = FigureCanvasAgg(fig)
    return canvas.get_renderer()


def _insulin_top(runs: dict[str, Run], sel: dict[str, pd.Series]) -> float:
    """Upper limit of the insulin axis: the largest rate shown plus 15 %, to the next 5 mU/min."""
    peak = max(float(1000 * run.trace.insulin_u_per_min[sel[name]].max()) for name, run in runs.items())
    return max(5.0, 5.0 * math.ceil(1.15 * peak / 5.0))


def place_staggered(
    ax: plt.Axes,
    xs: list[float],
    texts: list[str],
    y0: float = 0.0,
    *,
    pad_px: float = 3.0,
    gid: str = "label",
    **kw: Any,
) -> list[Any]:
    """Write ``texts`` at data ``xs`` in axes-fraction rows from ``y0`` upward, each in the lowest
    row where its rendered box, widened by ``pad_px`` on each side, overlaps no earlier label
    (measured with the figure's renderer), so that no two labels overlap however dense they are.
    Each label gets the artist id ``gid`` (how a test finds them)."""
    renderer = get_renderer(ax.figure)
    placed: list[list[Any]] = []
    out = []
    trans = ax.get_xaxis_transform()
    for x, s in zip(xs, texts, strict=True):
        for row in range(len(placed) + 1):
            if row == len(placed):
                placed.append([])
            t = ax.text(x, y0, s, transform=trans, ha="center", va="bottom", **kw)
            height = t.get_window_extent(renderer).height
            dy = (
                ax.transAxes.inverted().transform((0, height))[1]
                - ax.transAxes.inverted().transform((0, 0))[1]
            )
            t.set_y(y0 + row * 1.15 * dy)
            box = t.get_window_extent(renderer).expanded(1.0, 1.0).padded(pad_px)
            if not any(box.overlaps(b) for b in placed[row]):
                t.set_gid(gid)
                placed[row].append(box)
                out.append(t)
                break
            t.remove()
    return out


def _boluses(ax: plt.Axes, runs: dict[str, Run], sel: dict[str, pd.Series]) -> list[Any]:
    """Meal boluses on their own strip: a tick at each bolus time and its size (U) above it, in
    staggered rows so that no two labels overlap. Drawn once if both controllers gave the same."""
    frames = {name: run.trace[sel[name] & (run.trace.bolus_u > 0)] for name, run in runs.items()}
    series = [f[["time_min", "bolus_u"]].to_numpy() for f in frames.values()]
    same = all(s.shape == series[0].shape and np.allclose(s, series[0]) for s in series)
    groups = {"both": next(iter(frames.values()))} if same else frames
    ax.set_ylim(0, 1)
    ax.set_yticks([])
    ax.grid(False)
    for side in ("left", "bottom"):
        ax.spines[side].set_visible(False)
    ax.tick_params(axis="x", which="both", bottom=False)
    ax.set_ylabel("meal bolus [U]", rotation=0, ha="right", va="center")
    for i, (name, b) in enumerate(groups.items()):
        color = "0.3" if name == "both" else COLORS[name]
        ax.plot(b.time_min / DAY_MIN, np.full(len(b), 0.12 + 0.16 * i), "v", color=color, ms=3.5)
    first = next(iter(groups.values()))
    ax.figure.canvas.draw()
    y0 = 0.22 + 0.16 * (len(groups) - 1)
    return place_staggered(ax, list(first.time_min / DAY_MIN), [f"{v:g}" for v in first.bolus_u], y0=y0,
                           gid="bolus-label", fontsize=6.5, color="0.2")  # fmt: skip


def glucose_insulin_figure(
    runs: dict[str, Run], title: str, t0_min: float, t1_min: float, *, mark_unannounced: bool = False
) -> plt.Figure:
    """BG (70-180 band, reference) over the meal boluses and the basal-rate insulin, MPC and
    GP-MPC, in ``[t0, t1)``; time in days, insulin axis scaled to the data, legend above the axes."""
    fig, (ax_g, ax_b, ax_i) = plt.subplots(
        3, 1, sharex=True, figsize=(7.0, 5.0), height_ratios=[2.4, 0.42, 1]
    )
    ref = next(iter(runs.values())).meta["config"]["controller_settings"]["reference_mg_dl"]
    ax_g.axhspan(70, 180, color="0.93", zorder=0, label="70-180 mg/dl")
    if ref is not None:
        ax_g.axhline(ref, color="0.4", lw=0.8, ls="--", label=f"reference {ref:g} mg/dl")
    sel = {n: (r.trace.time_min >= t0_min) & (r.trace.time_min < t1_min) for n, r in runs.items()}
    for name, run in runs.items():
        tr = run.trace[sel[name]]
        days = tr.time_min / DAY_MIN
        ax_g.plot(days, tr.bg_mg_dl, color=COLORS[name], label=LABELS[name])
        ax_i.step(days, 1000 * tr.insulin_u_per_min, where="post", color=COLORS[name], label=LABELS[name])
    if mark_unannounced:
        tr = next(iter(runs.values())).trace
        un = tr[(tr.unannounced_g > 0) & sel[next(iter(runs))]]
        label = f"unannounced meal ({un.unannounced_g.iloc[0]:g} g)" if len(un) else "unannounced meal"
        ax_g.plot(un.time_min / DAY_MIN, [45] * len(un), "^", color="tab:orange", ms=8, label=label)
    ax_g.set_ylabel("BG [mg/dl]")
    ax_g.set_ylim(40, max(300, ax_g.get_ylim()[1]))
    ax_g.set_title(title, pad=22)
    handles, labels = ax_g.get_legend_handles_labels()
    ax_g.legend(handles, labels, loc="lower center", bbox_to_anchor=(0.5, 1.0), ncol=len(labels),
                frameon=False, borderaxespad=0.2, columnspacing=1.2)  # fmt: skip
    ax_i.set_ylabel("basal-rate insulin\n[mU/min]")
    ax_i.set_ylim(0, _insulin_top(runs, sel))
    _day_ticks(ax_i, t0_min, t1_min)
    fig.align_ylabels([ax_g, ax_i])
    fig.tight_layout(h_pad=0.4)
    _boluses(ax_b, runs, sel)
    return fig
