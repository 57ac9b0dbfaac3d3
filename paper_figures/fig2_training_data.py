"""Fig. 2: training data (kept, and discarded by reason), the GP's prediction with its 2-sigma band,
and k_IS(t), over the 7 days of the GP-MPC run with announced meals.

The prediction drawn is the one the controller used: at each tick, the GP's mean and standard
deviation for that tick's first horizon point (``gp_mean``, ``gp_std`` in the trace).
"""

import matplotlib.pyplot as plt

from paper_figures.cli import parse_args, run_main
from paper_figures.paths import BUILD, run_dir
from paper_figures.plotting import load_run, save


def main(argv: list[str] | None = None) -> None:
    parse_args(
        __doc__,
        __file__,
        argv,
        inputs=[run_dir("paper", "gp-mpc")],
        outputs=[BUILD / "fig2_training_data.png", BUILD / "fig2_training_data.pdf"],
    )
    tr = load_run("paper", "gp-mpc").trace
    fig, (ax, ax_k) = plt.subplots(2, 1, sharex=True, figsize=(7.0, 4.2), height_ratios=[2.2, 1])
    pts = tr[tr.train_reason != "none"]
    style = {
        "kept": ("k", "kept"),
        "meal": ("tab:orange", "discarded: meal"),
        "range": ("tab:purple", "discarded: |u| > 2"),
    }
    for reason, (color, label) in style.items():
        sel = pts[pts.train_reason == reason]
        ax.plot(sel.train_time_min / 60, sel.train_value.clip(-6, 6), ".", ms=2.2, color=color, label=label)
    hours = tr.time_min / 60
    ax.fill_between(hours, tr.gp_mean - 2 * tr.gp_std, tr.gp_mean + 2 * tr.gp_std, color="tab:red", alpha=0.2,
                    label="GP mean +- 2 sigma")  # fmt: skip
    ax.plot(hours, tr.gp_mean, color="tab:red", lw=1.2)
    ax.axhline(2, color="0.5", lw=0.6, ls=":")
    ax.axhline(-2, color="0.5", lw=0.6, ls=":")
    ax.set_ylim(-6.2, 6.2)
    ax.set_ylabel("u_kIS [mg/dl/min]")
    ax.legend(loc="upper right", ncol=2, markerscale=3)
    ax.set_title("Fig. 2: training data, GP prediction and insulin sensitivity (values clipped to +-6)")
    ax_k.plot(hours, tr.k_is, color="tab:green")
    ax_k.set_ylabel("k_IS [1]")
    ax_k.set_xlabel("time since 00:00 of day 1 [h]")
    save(fig, "fig2_training_data")


if __name__ == "__main__":
    raise SystemExit(run_main(main))
