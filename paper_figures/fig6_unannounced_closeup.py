"""Fig. 6: close-up of the period after the unannounced meal (day 3 09:00 to the end of day 4)."""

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
        outputs=[BUILD / "fig6_unannounced_closeup.png", BUILD / "fig6_unannounced_closeup.pdf"],
    )
    runs = {c: load_run("paper-unannounced", c) for c in ("mpc", "gp-mpc")}
    fig = glucose_insulin_figure(
        runs, "Fig. 6: after the unannounced meal", 2 * 1440 + 6 * 60, 4 * 1440, mark_unannounced=True
    )
    save(fig, "fig6_unannounced_closeup")


if __name__ == "__main__":
    raise SystemExit(run_main(main))
