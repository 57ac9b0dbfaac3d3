"""Fig. 5: BG and insulin with the 60 g breakfast of day 3 unannounced (triangle), 7 days."""

from paper_figures.cli import parse_args, run_main
from paper_figures.paths import BUILD, run_dir
from paper_figures.plotting import glucose_insulin_figure, load_run, save


def main(argv: list[str] | None = None) -> None:
    """Run the script (see the module docstring); ``argv`` as on the command line."""
    parse_args(
        __doc__,
        __file__,
        argv,
        inputs=[run_dir("paper-unannounced", "mpc"), run_dir("paper-unannounced", "gp-mpc")],
        outputs=[BUILD / "fig5_unannounced.png", BUILD / "fig5_unannounced.pdf"],
    )
    runs = {c: load_run("paper-unannounced", c) for c in ("mpc", "gp-mpc")}
    fig = glucose_insulin_figure(
        runs, "Fig. 5: unannounced breakfast (60 g) on day 3", 0, 7 * 1440, mark_unannounced=True
    )
    save(fig, "fig5_unannounced")


if __name__ == "__main__":
    raise SystemExit(run_main(main))
