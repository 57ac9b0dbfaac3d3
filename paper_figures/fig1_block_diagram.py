"""Fig. 1: block diagram of the controller (UKF, training-data postprocessing, GP, MPC) in the loop
with the virtual patient, the CGM and the pump; drawn by code."""

import matplotlib.pyplot as plt
from matplotlib.patches import FancyArrowPatch, FancyBboxPatch

from paper_figures.cli import parse_args, run_main
from paper_figures.paths import BUILD
from paper_figures.plotting import save

BLOCKS = {
    "patient": (0.40, 0.80, "virtual patient\nUVA/Padova, k_IS(t)"),
    "cgm": (0.80, 0.80, "CGM\n(Johnson SU + AR noise)"),
    "ukf": (0.80, 0.45, "UKF\nLunze model + d"),
    "train": (0.55, 0.20, "training data\neq. 4 + postprocessing"),
    "gp": (0.25, 0.20, "Gaussian process\nk_E k_P + noise"),
    "mpc": (0.25, 0.45, "MPC (CFTOC, cvxpy)\nClarabel / PIQP / ProxQP"),
    "pump": (0.05, 0.80, "pump\n(basal + bolus)"),
}
ARROWS = [
    ("patient", "cgm", "Gs"),
    ("cgm", "ukf", "CGM"),
    ("ukf", "mpc", "x(t)"),
    ("ukf", "train", "x_k, x_k-1"),
    ("train", "gp", "kept points"),
    ("gp", "mpc", "u_kIS over N"),
    ("mpc", "pump", "u"),
    ("pump", "patient", "insulin"),
]


def main(argv: list[str] | None = None) -> None:
    parse_args(
        __doc__,
        __file__,
        argv,
        inputs=(),
        outputs=[BUILD / "fig1_block_diagram.png", BUILD / "fig1_block_diagram.pdf"],
    )
    fig, ax = plt.subplots(figsize=(7.0, 3.6))
    ax.set_axis_off()
    w, h = 0.2, 0.13
    for x, y, text in BLOCKS.values():
        ax.add_patch(FancyBboxPatch((x - w / 2 + 0.1, y - h / 2), w, h, boxstyle="round,pad=0.01",
                                    fc="#eef3fb", ec="0.2", lw=1.0))  # fmt: skip
        ax.text(x + 0.1, y, text, ha="center", va="center", fontsize=7.5)
    for a, b, label in ARROWS:
        (xa, ya, _), (xb, yb, _) = BLOCKS[a], BLOCKS[b]
        arrow = FancyArrowPatch((xa + 0.1, ya), (xb + 0.1, yb), arrowstyle="-|>", mutation_scale=10,
                                shrinkA=28, shrinkB=28, lw=1.0, color="0.25")  # fmt: skip
        ax.add_patch(arrow)
        ax.text((xa + xb) / 2 + 0.1, (ya + yb) / 2 + 0.025, label, ha="center", fontsize=6.5, color="0.25")
    ax.text(0.15, 0.98, "meals (announced: bolus G/CR and gut impulse)", fontsize=7, color="tab:orange")
    ax.set_xlim(0, 1.1)
    ax.set_ylim(0.05, 1.0)
    ax.set_title("Fig. 1: block diagram of the GP-MPC")
    save(fig, "fig1_block_diagram")


if __name__ == "__main__":
    raise SystemExit(run_main(main))
