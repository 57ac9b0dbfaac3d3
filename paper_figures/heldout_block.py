"""The held-out block of docs/profiles.md, generated from the held-out report so that no number in it is
typed by hand: the checks of the clinical GP-MPC on the held-out days (``build/heldout/checks.csv``),
what the GP predicts (``gp_fit.csv``), each clinical departure alone (``ablation.csv``) and the
tuning candidates it was chosen from (``build/heldout/tuning.csv``, figures on tuning data).
``make heldout`` rewrites the part of docs/profiles.md between the two marker lines;
``tests/test_heldout_report.py`` checks that the committed block is what the report gives, where
the report exists.
"""

from __future__ import annotations

from paper_figures.blocks import Block
from paper_figures.cli import parse_args, run_main
from paper_figures.heldout_report import gp_summary
from paper_figures.paths import ROOT
from study.common.report import markdown
from study.common.tables import read_frame

PAGE = ROOT / "docs" / "profiles.md"
BLOCK = Block(PAGE, "heldout", "make heldout (paper_figures/heldout_block.py)")
CHECKS = ROOT / "build" / "heldout" / "checks.csv"
TUNING = ROOT / "build" / "heldout" / "tuning.csv"
GP_FIT = ROOT / "build" / "heldout" / "gp_fit.csv"
ABLATION = ROOT / "build" / "heldout" / "ablation.csv"


def block_from_report() -> str:
    """The Markdown between the markers: the checks, then the tuning candidates (if recorded)."""
    checks = read_frame(CHECKS, ("item", "scenario", "what", "figure", "verdict"))
    text = (
        "Held out (seeds and scenarios of `experiments/heldout.toml`):\n\n"
        + markdown(checks.fillna(""))
        + "\n"
    )
    if GP_FIT.exists():
        fit = read_frame(GP_FIT, ("controller", "patient", "r2_one_step"))
        text += "\nWhat the GP predicts, R^2 per patient (held out):\n\n" + markdown(gp_summary(fit)) + "\n"
    if ABLATION.exists():
        ablation = read_frame(ABLATION, ("departure", "scenario"))
        text += (
            "\nEach departure of `clinical` alone (held out, GP-MPC):\n\n"
            + markdown(ablation.fillna(""))
            + "\n"
        )
    if TUNING.exists():
        tuning = read_frame(TUNING, ("lever", "value", "chosen"))
        text += "\nSeen while tuning (tuning seeds, GP-MPC):\n\n" + markdown(tuning.fillna(""))
    return text


def main(argv: list[str] | None = None) -> int:
    """Rewrite docs/profiles.md's generated held-out block (see the module docstring)."""
    parse_args(__doc__, __file__, argv, inputs=[CHECKS, TUNING, GP_FIT, ABLATION], outputs=[PAGE])
    BLOCK.current()  # the markers are there, before the report is read
    BLOCK.write(block_from_report())
    return 0


if __name__ == "__main__":
    raise SystemExit(run_main(main))
