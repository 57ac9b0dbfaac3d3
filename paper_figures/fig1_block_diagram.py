"""Fig. 1: block diagram of the controller (UKF, training-data postprocessing, GP, MPC) in the loop
with the meals, the virtual patient, the CGM, the safety layer and the pump; drawn by code.

Every box is the frame of its own label (a text box), so a label can never leave its box; the
arrows are drawn between the box edges measured with the renderer.
"""

from __future__ import annotations

from typing import Any

import matplotlib.pyplot as plt
from matplotlib.patches import FancyArrowPatch, Rectangle
from matplotlib.transforms import Bbox

from paper_figures.cli import parse_args, run_main
from paper_figures.paths import BUILD
from paper_figures.plotting import save

PLANT, CTRL, SAFE = "#eef3fb", "#fdeede", "#fff6d5"
#: name -> (x, y centre in axes units, label, fill)
BLOCKS: dict[str, tuple[float, float, str, str]] = {
    "meals": (0.08, 0.90, "meals\ng CHO", PLANT),
    "patient": (0.43, 0.90, "virtual patient\nUVA/Padova, k_IS(t)", PLANT),
    "cgm": (0.86, 0.90, "CGM\nJohnson SU + AR noise", PLANT),
    "bolus": (0.08, 0.62, "bolus guard\n(opt-in)", SAFE),
    "pump": (0.43, 0.62, "pump\nbasal rate + bolus", PLANT),
    "sensor": (0.86, 0.62, "sensor guard\nmissing, range,\njump, stuck", SAFE),
    "rate": (0.43, 0.40, "rate guard\nlow-glucose suspend,\nhourly limit", SAFE),
    "mpc": (0.08, 0.15, "MPC\nCFTOC, eq. 6", CTRL),
    "gp": (0.345, 0.15, "GP\nk_E k_P + noise", CTRL),
    "train": (0.61, 0.15, "training data\neq. 4 + rules", CTRL),
    "ukf": (0.86, 0.15, "UKF\nLunze + d", CTRL),
}
#: (from, side, offset along it, to, side, offset, label, orthogonal waypoints)
ARROWS: list[tuple[str, str, float, str, str, float, str, Any]] = [
    ("meals", "right", 0, "patient", "left", 0, "eaten", None),
    ("patient", "right", 0, "cgm", "left", 0, "G(t)", None),
    ("cgm", "bottom", 0, "sensor", "top", 0, "reading", None),
    ("sensor", "bottom", 0, "ukf", "top", 0, "screened CGM", None),
    ("ukf", "left", 0, "train", "right", 0, "x_k-1, x_k", None),
    ("train", "left", 0, "gp", "right", 0, "kept", None),
    ("gp", "left", 0, "mpc", "right", 0, "u_kIS, 2.5 h", None),
    ("mpc", "top", 0.03, "rate", "left", 0, "request u", [(0.0, 0.40)]),
    ("rate", "top", 0, "pump", "bottom", 0, "u", None),
    ("pump", "top", 0, "patient", "bottom", 0, "insulin", None),
    ("meals", "bottom", 0, "bolus", "top", 0, "announced: G/CR", None),
    ("bolus", "right", 0, "pump", "left", 0, "bolus", None),
    ("bolus", "bottom", -0.03, "mpc", "top", -0.03, "announced meal\nand bolus", None),
]


def _boxes(ax: plt.Axes) -> dict[str, Bbox]:
    """Draw each block as a text with a rounded frame; its frame's extent in axes units."""
    texts = {}
    for name, (x, y, label, fill) in BLOCKS.items():
        texts[name] = ax.text(
            x,
            y,
            label,
            ha="center",
            va="center",
            fontsize=7,
            linespacing=1.25,
            bbox={"boxstyle": "round,pad=0.45", "fc": fill, "ec": "0.25", "lw": 0.9},
        )
    ax.figure.canvas.draw()
    inv = ax.transData.inverted()
    frames = {n: t.get_bbox_patch() for n, t in texts.items()}
    return {n: f.get_window_extent().transformed(inv) for n, f in frames.items() if f is not None}


def _point(box: Bbox, side: str, offset: float) -> tuple[float, float]:
    cx, cy = (box.x0 + box.x1) / 2, (box.y0 + box.y1) / 2
    return {
        "left": (box.x0, cy + offset),
        "right": (box.x1, cy + offset),
        "top": (cx + offset, box.y1),
        "bottom": (cx + offset, box.y0),
    }[side]


def _arrow(ax: plt.Axes, pts: list[tuple[float, float]], label: str, at: float = 0.5) -> None:
    """A polyline ending in an arrowhead, labelled beside its first (or only) segment, at the
    fraction ``at`` of it."""
    if len(pts) > 2:
        xs, ys = zip(*pts[:-1], strict=True)
        ax.plot(xs, ys, color="0.25", lw=0.9)
    ax.add_patch(
        FancyArrowPatch(
            pts[-2], pts[-1], arrowstyle="-|>", mutation_scale=9, lw=0.9, color="0.25", shrinkA=0, shrinkB=1
        )
    )
    if not label:
        return
    (x0, y0), (x1, y1) = pts[0], pts[1]
    horizontal = abs(y1 - y0) < 1e-9
    mx, my = x0 + at * (x1 - x0), y0 + at * (y1 - y0)
    ax.text(
        mx + (0 if horizontal else 0.01),
        my + (0.02 if horizontal else 0),
        label,
        fontsize=6.3,
        color="0.15",
        ha="center" if horizontal else "left",
        va="bottom" if horizontal else "center",
    )


def block_diagram() -> plt.Figure:
    """Meals, patient and CGM (blue), safety layer (yellow; off in the paper's runs), and the GP-MPC
    controller (orange, framed): the loop of one control tick."""
    fig, ax = plt.subplots(figsize=(7.0, 4.0))
    ax.set_axis_off()
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.set_autoscale_on(False)
    boxes = _boxes(ax)
    for a, side_a, off_a, b, side_b, off_b, label, via in ARROWS:
        start = _point(boxes[a], side_a, off_a)
        end = _point(boxes[b], side_b, off_b)
        pts = [start, *(via or []), end]
        if via:  # orthogonal routing: snap the first and last waypoints onto the end points' lines
            pts[1] = (start[0], pts[1][1]) if side_a in ("top", "bottom") else (pts[1][0], start[1])
            pts[-1] = (pts[-2][0], end[1]) if side_b in ("top", "bottom") else end
        _arrow(ax, pts, label, 0.3 if b == "mpc" and a == "bolus" else 0.5)
    ctrl = [boxes[n] for n in ("mpc", "gp", "train", "ukf")]
    x0, y0 = min(b.x0 for b in ctrl) - 0.015, min(b.y0 for b in ctrl) - 0.075
    x1, y1 = max(b.x1 for b in ctrl) + 0.015, max(b.y1 for b in ctrl) + 0.03
    ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, ls="--", lw=0.8, ec="tab:orange"))
    ax.text(
        x1 - 0.005,
        y0 + 0.008,
        "GP-MPC controller (the MPC: the same without the GP)",
        ha="right",
        va="bottom",
        fontsize=6.5,
        color="tab:orange",
    )
    ax.text(
        0.70,
        0.44,
        "safety layer (yellow):\noff in the paper's runs",
        ha="center",
        va="center",
        fontsize=6.5,
        color="0.3",
    )
    ax.set_title("Fig. 1: block diagram of the GP-MPC in the closed loop")
    return fig


def main(argv: list[str] | None = None) -> None:
    """Write ``fig1_block_diagram.png`` and ``.pdf``."""
    parse_args(
        __doc__,
        __file__,
        argv,
        inputs=(),
        outputs=[BUILD / "fig1_block_diagram.png", BUILD / "fig1_block_diagram.pdf"],
    )
    save(block_diagram(), "fig1_block_diagram")


if __name__ == "__main__":
    raise SystemExit(run_main(main))
