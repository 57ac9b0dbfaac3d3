"""The paper figures as pure functions of stored runs: each script writes its PNG from the four
stored runs; bolus labels never overlap; Fig. 1's boxes and arrow labels do not collide; Fig. 2's
recomputed 2.5-h prediction starts at the prediction the controller used; legends cover no data;
the CVGA draws every run at its true values; the benchmark ECDF gives every curve its own look."""

from __future__ import annotations

import importlib
import inspect
import itertools
from pathlib import Path
from typing import Any

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import pytest

import paper_figures.paths as paths
from paper_figures import plotting
from paper_figures.captions import CAPTIONS, caption
from paper_figures.fig1_block_diagram import block_diagram
from paper_figures.fig2_training_data import CHOSEN_MIN, horizon_prediction, training_figure
from paper_figures.population_report import cvga_figure
from solvers_bench.bench_solvers import ecdf_figure, ecdf_plot
from study.common.errors import InputError
from study.experiments.paper import experiment_config
from study.sim.results import write_run

FIGURES = ("fig1_block_diagram", "fig2_training_data", "fig3_announced", "fig4_announced_closeup",
           "fig5_unannounced", "fig6_unannounced_closeup")  # fmt: skip
#: the figures drawn by glucose_insulin_figure: (experiment, t0, t1, mark_unannounced)
GLUCOSE = {
    "fig3_announced": ("paper", 0, 7 * 1440, False),
    "fig4_announced_closeup": ("paper", 4 * 1440, 5 * 1440, False),
    "fig5_unannounced": ("paper-unannounced", 0, 7 * 1440, True),
    "fig6_unannounced_closeup": ("paper-unannounced", 2 * 1440 + 360, 4 * 1440, True),
}


@pytest.fixture(scope="module")
def stored(paper_results: dict[tuple[str, str], Any], tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The four paper runs written as result files, as `make figures` stores them."""
    root = tmp_path_factory.mktemp("results")
    for (e, c), result in paper_results.items():
        folder = root / e / c
        folder.mkdir(parents=True)
        write_run(result, experiment_config(e, c), folder)
    return root


@pytest.fixture
def runs_from(stored: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.setattr(paths, "RESULTS", stored)
    return stored


def _runs(experiment: str) -> dict[str, plotting.Run]:
    return {c: plotting.load_run(experiment, c) for c in ("mpc", "gp-mpc")}


@pytest.mark.parametrize("name", FIGURES)
def test_each_script_writes_its_png(
    name: str, runs_from: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    module = importlib.import_module(f"paper_figures.{name}")
    monkeypatch.setattr(module, "save", lambda fig, stem: plotting.save(fig, stem, tmp_path))
    main = module.main
    main(*([[]] if inspect.signature(main).parameters else []))
    png = tmp_path / f"{name}.png"
    assert png.is_file() and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (tmp_path / f"{name}.pdf").is_file()


def _overlaps(boxes: list[Any]) -> list[tuple[int, int]]:
    return [(i, j) for (i, a), (j, b) in itertools.combinations(enumerate(boxes), 2) if a.overlaps(b)]


@pytest.mark.parametrize("name", list(GLUCOSE))
def test_bolus_labels_never_overlap(name: str, runs_from: Path) -> None:
    experiment, t0, t1, mark = GLUCOSE[name]
    runs = _runs(experiment)
    fig = plotting.glucose_insulin_figure(runs, name, t0, t1, mark_unannounced=mark)
    fig.canvas.draw()
    renderer = plotting.get_renderer(fig)
    labels = [t for t in fig.axes[1].texts if t.get_gid() == "bolus-label"]
    tr = runs["mpc"].trace
    shown = tr[(tr.time_min >= t0) & (tr.time_min < t1) & (tr.bolus_u > 0)]
    assert len(labels) == len(shown) > 0
    assert [t.get_text() for t in labels] == [f"{v:g}" for v in shown.bolus_u]
    boxes = [t.get_window_extent(renderer) for t in labels]
    assert _overlaps(boxes) == []
    strip = fig.axes[1].get_window_extent(renderer)
    assert all(strip.y0 <= b.y0 and b.y1 <= strip.y1 + 1 for b in boxes), "labels stay on the bolus strip"
    plt.close(fig)


@pytest.mark.parametrize("name", list(GLUCOSE))
def test_insulin_axis_fits_the_data_and_legend_covers_none(name: str, runs_from: Path) -> None:
    experiment, t0, t1, mark = GLUCOSE[name]
    runs = _runs(experiment)
    fig = plotting.glucose_insulin_figure(runs, name, t0, t1, mark_unannounced=mark)
    fig.canvas.draw()
    ax_g, _, ax_i = fig.axes
    peak = max(
        1000 * r.trace.insulin_u_per_min[(r.trace.time_min >= t0) & (r.trace.time_min < t1)].max()
        for r in runs.values()
    )
    top = ax_i.get_ylim()[1]
    assert peak < top <= 1.15 * peak + 5
    renderer = plotting.get_renderer(fig)
    legend = ax_g.get_legend()
    assert legend is not None
    box = legend.get_window_extent(renderer)
    assert box.y0 >= ax_g.get_window_extent(renderer).y1 - 1, "legend sits above the data"
    plt.close(fig)


def test_block_diagram_boxes_and_labels_do_not_collide() -> None:
    fig = block_diagram()
    fig.canvas.draw()
    renderer = plotting.get_renderer(fig)
    ax = fig.axes[0]
    blocks = [t for t in ax.texts if t.get_bbox_patch() is not None]
    others = [t for t in ax.texts if t.get_bbox_patch() is None and t.get_text()]
    frames = [p.get_window_extent(renderer) for t in blocks if (p := t.get_bbox_patch()) is not None]
    assert len(blocks) >= 10 and _overlaps(frames) == []
    for t, frame in zip(blocks, frames, strict=True):
        inner = t.get_window_extent(renderer)
        assert frame.x0 <= inner.x0 and inner.x1 <= frame.x1 and frame.y0 <= inner.y0 and inner.y1 <= frame.y1
    for t in others:
        box = t.get_window_extent(renderer)
        assert not any(box.overlaps(f) for f in frames), t.get_text()
    names = " ".join(t.get_text() for t in blocks)
    for word in ("meals", "UKF", "GP", "MPC", "sensor guard", "rate guard", "pump", "CGM"):
        assert word in names
    plt.close(fig)


def test_fig2_horizon_prediction_starts_where_the_controller_did(runs_from: Path) -> None:
    run = plotting.load_run("paper", "gp-mpc")
    n = run.meta["config"]["controller_settings"]["cftoc"]["N"]
    for t in CHOSEN_MIN:
        pred = horizon_prediction(run, t)
        row = run.trace[run.trace.time_min == t].iloc[0]
        assert len(pred.mean) == n and pred.times[0] == t and pred.times[-1] == t + 5 * (n - 1)
        assert pred.mean[0] == pytest.approx(row.gp_mean_mg_dl_per_min, abs=1e-8)
        assert pred.std[0] == pytest.approx(row.gp_std_mg_dl_per_min, abs=1e-8)
    fig = training_figure(run)
    fig.canvas.draw()
    renderer = plotting.get_renderer(fig)
    top = fig.axes[0]
    legend = top.get_legend()
    assert legend is not None
    assert legend.get_window_extent(renderer).y0 >= top.get_window_extent(renderer).y1 - 1
    plt.close(fig)


def test_cvga_draws_every_run_at_its_true_values() -> None:
    rows = [("p1", "mpc", 130.0, 150.0, "A"), ("p1", "gp-mpc", 120.0, 160.0, "A"),
            ("p2", "mpc", 30.0, 450.0, "E"), ("p2", "gp-mpc", 45.0, 390.0, "E"),
            ("p3", "mpc", 80.0, 250.0, "B"), ("p3", "gp-mpc", 85.0, 240.0, "B")]  # fmt: skip
    df = pd.DataFrame(rows, columns=["patient", "controller", "min_bg", "max_bg", "zone"])
    fig = cvga_figure(df)
    ax = fig.axes[0]
    x_hi, x_lo = ax.get_xlim()
    y_lo, y_hi = ax.get_ylim()
    points = [ln for ln in ax.lines if ln.get_marker() in ("o", "^")]
    xs = np.concatenate([ln.get_xdata() for ln in points])
    ys = np.concatenate([ln.get_ydata() for ln in points])
    assert sorted(xs) == sorted(df.min_bg) and sorted(ys) == sorted(df.max_bg)
    assert np.all((xs > x_lo) & (xs < x_hi) & (ys > y_lo) & (ys < y_hi))
    zone_labels = {t.get_text() for t in ax.texts}
    assert {"A", "B", "E", "Upper B", "Lower B", "Upper C", "Lower C", "Upper D", "Lower D"} <= zone_labels
    assert len(ax.patches) == 9
    plt.close(fig)


@pytest.mark.slow
def test_ecdf_one_panel_per_solver_and_distinct_curves(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    frames = [pd.DataFrame({"solver": s, "path": p, "profile": q, "wall_s": rng.lognormal(-9, 0.3, 50)})
              for s in ("A", "B", "C", "D", "E") for p in ("cvxpy", "native") for q in ("default", "high", "tuned")]  # fmt: skip
    soft = pd.concat(frames, ignore_index=True)
    ecdf_plot(soft, tmp_path)
    assert (tmp_path / "ecdf.png").is_file()
    fig = ecdf_figure(soft)
    panels = [ax for ax in fig.axes if ax.get_visible()]
    assert sorted(ax.get_title() for ax in panels) == ["A", "B", "C", "D", "E"]
    for ax in panels:
        looks = {(ln.get_color(), ln.get_linestyle()) for ln in ax.lines}
        assert len(ax.lines) == 6 == len(looks)
    plt.close(fig)


def test_captions_cover_every_figure() -> None:
    for name in FIGURES:
        text = caption(name)
        assert text.startswith("*Paper:* ") and " *Ours:* " in text
        assert CAPTIONS[name].paper is not None
    for name in ("cvga", "paired", "agp"):
        assert "The paper has no such figure." in caption(name)
    with pytest.raises(InputError, match="figure"):
        caption("fig9")


def test_a_stored_runs_metric_reads_as_a_results_does() -> None:
    """``Run.metric`` (a stored run, as the figures read it) takes its arguments in the order of
    ``ClosedLoopResult.metric`` and gives the value of the same window and metric."""
    from study.sim.loop import ClosedLoopConfig, run_closed_loop

    result = run_closed_loop(ClosedLoopConfig(controller="basal-bolus", days=1))
    run = plotting.Run(trace=result.trace, metrics=result.metrics, meta={})
    for window in ("day_and_night", "overnight"):
        assert run.metric("pct_70_180", window) == result.metric("pct_70_180", window)
    assert run.metric("mean") == result.metric("mean") != run.metric("mean", "overnight")
