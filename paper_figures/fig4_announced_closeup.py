"""Fig. 4: close-up of day 5, announced meals."""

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
        outputs=[BUILD / "fig4_announced_closeup.png", BUILD / "fig4_announced_closeup.pdf"],
    )
    runs = {c: load_run("paper", c) for c in ("mpc", "gp-mpc")}
    fig = glucose_insulin_figure(runs, "Fig. 4: close-up of day 5, announced meals", 4 * 1440, 5 * 1440)
    save(fig, "fig4_announced_closeup")


if __name__ == "__main__":
    raise SystemExit(run_main(main))
