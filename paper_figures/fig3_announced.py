"""Fig. 3: BG and insulin, MPC and GP-MPC, announced meals, 7 days."""

from paper_figures.cli import parse_args, run_main
from paper_figures.paths import BUILD, run_dir
from paper_figures.plotting import glucose_insulin_figure, load_run, save


def main(argv: list[str] | None = None) -> None:
    """Run the script (see the module docstring); ``argv`` as on the command line."""
    parse_args(
        __doc__,
        __file__,
        argv,
        inputs=[run_dir("paper", "mpc"), run_dir("paper", "gp-mpc")],
        outputs=[BUILD / "fig3_announced.png", BUILD / "fig3_announced.pdf"],
    )
    runs = {c: load_run("paper", c) for c in ("mpc", "gp-mpc")}
    save(
        glucose_insulin_figure(runs, "Fig. 3: GP-MPC and MPC, announced meals", 0, 7 * 1440), "fig3_announced"
    )


if __name__ == "__main__":
    raise SystemExit(run_main(main))
