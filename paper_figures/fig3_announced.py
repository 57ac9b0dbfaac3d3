"""Fig. 3: BG and insulin, MPC and GP-MPC, announced meals, 7 days."""

from paper_figures.plotting import glucose_insulin_figure, load_run, save


def main() -> None:
    runs = {c: load_run("paper", c) for c in ("mpc", "gp-mpc")}
    save(
        glucose_insulin_figure(runs, "Fig. 3: GP-MPC and MPC, announced meals", 0, 7 * 1440), "fig3_announced"
    )


if __name__ == "__main__":
    main()
