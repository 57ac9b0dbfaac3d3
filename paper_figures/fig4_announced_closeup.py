"""Fig. 4: close-up of day 5, announced meals."""

from paper_figures.plotting import glucose_insulin_figure, load_run, save


def main() -> None:
    runs = {c: load_run("paper", c) for c in ("mpc", "gp-mpc")}
    fig = glucose_insulin_figure(runs, "Fig. 4: close-up of day 5, announced meals", 4 * 1440, 5 * 1440)
    save(fig, "fig4_announced_closeup")


if __name__ == "__main__":
    main()
