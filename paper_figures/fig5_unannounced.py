"""Fig. 5: BG and insulin with the 60 g breakfast of day 3 unannounced (triangle), 7 days."""

from paper_figures.plotting import glucose_insulin_figure, load_run, save


def main() -> None:
    runs = {c: load_run("paper-unannounced", c) for c in ("mpc", "gp-mpc")}
    fig = glucose_insulin_figure(
        runs, "Fig. 5: unannounced breakfast (60 g) on day 3", 0, 7 * 1440, mark_unannounced=True
    )
    save(fig, "fig5_unannounced")


if __name__ == "__main__":
    main()
