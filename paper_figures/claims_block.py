"""The claims block of docs/reproduction.md, generated from the study's results so that no number in
it is typed by hand: per configuration, each claim's verdict over the ten seeds (with the mean paired
difference), time 70-180 of both controllers, the zero-insulin minutes after boluses, the
hard terminal's unsolved steps and the unannounced meal's effect. ``make figures`` rewrites the
part of docs/reproduction.md between the two marker lines; ``tests/test_docs_quotes.py`` checks
that the committed block is what the results give.
"""

from __future__ import annotations

import pandas as pd

from paper_figures.blocks import Block
from paper_figures.cli import parse_args, run_main
from paper_figures.paths import BUILD, ROOT
from paper_figures.table2_seeds import STUDY, claims_table
from study.common.report import markdown
from study.common.tables import read_frame
from study.experiments.analysis import infeasible_steps, unannounced_effect, zero_insulin_after_boluses
from study.experiments.paper import CONFIGURATIONS, FIGURE_SEED, SEEDS
from study.sim.results import read_trace

PAGE = ROOT / "docs" / "reproduction.md"
BLOCK = Block(PAGE, "paper-claims", "make figures (paper_figures/claims_block.py)")
LONG = BUILD / "table2_seeds_long.csv"


def _facts(conf: str) -> dict[str, str]:
    runs = {c: [read_trace(STUDY / conf / "paper" / c / f"seed{s}" / "trace.csv") for s in SEEDS]
            for c in ("mpc", "gp-mpc")}  # fmt: skip
    zero = {c: sum(map(zero_insulin_after_boluses, t)) / len(t) for c, t in runs.items()}
    hard = read_trace(STUDY / conf / "paper-hard" / "mpc" / f"seed{FIGURE_SEED}" / "trace.csv")
    a, u = runs["gp-mpc"][SEEDS.index(FIGURE_SEED)], read_trace(
        STUDY / conf / "paper-unannounced" / "gp-mpc" / f"seed{FIGURE_SEED}" / "trace.csv")  # fmt: skip
    meal = float(u.time_min[u.unannounced_g > 0].iloc[0])
    day, morning = unannounced_effect(a, u, meal), unannounced_effect(a, u, meal, (6.0, 12.0))
    return {
        "zero-insulin min within 3 h of a bolus, MPC / GP-MPC": f"{zero['mpc']:.0f} / {zero['gp-mpc']:.0f}",
        "hard terminal y_N = 0: steps not solved (MPC, seed 1)": f"{infeasible_steps(hard)} of {len(hard)}",
        "unannounced meal: next day's controller insulin (06:00-12:00)":
            f"{day['controller_insulin_change_pct']:+.1f} % ({morning['controller_insulin_change_pct']:+.1f} %)",
        "unannounced meal: corrupted points kept": f"{day['corrupted_points_kept']:.0f}",
    }  # fmt: skip


def block(long: pd.DataFrame) -> str:
    """The Markdown between the markers, from ``table2_seeds_long.csv``.

    Parameters
    ----------
    long : pandas.DataFrame
        The ten-seed study's long table (``build/paper/table2_seeds_long.csv``).

    Returns
    -------
    str
        The block's text.
    """
    columns: dict[str, list[str]] = {}
    rows: list[str] = []
    for conf in CONFIGURATIONS:
        m = long[long.configuration == conf]
        table = claims_table(m)
        rows = [*table.claim, "time 70-180, MPC / GP-MPC (mean of the seeds)", *_facts(conf)]
        tir = m[(m.window == "day_and_night") & (m.metric == "pct_70_180")].groupby("controller").value.mean()
        columns[conf] = [
            f"{h} ({d})" for h, d in zip(table["holds on seeds"], table["mean difference"], strict=True)
        ]
        columns[conf] += [f"{tir['mpc']:.1f} / {tir['gp-mpc']:.1f} %", *_facts(conf).values()]
    frame = pd.DataFrame({"claim or measurement": rows, **{f"`{c}`": v for c, v in columns.items()}})
    return markdown(frame)


def sources_exist() -> bool:
    """Whether the study's results that the block is made from are here (after ``make figures``)."""
    return LONG.exists() and STUDY.exists()


def block_from_results() -> str:
    """The block as the study's results give it (see :func:`block`)."""
    return block(read_frame(LONG, ("configuration", "controller", "seed", "window", "metric", "value")))


def current_block() -> str:
    """The block as docs/reproduction.md has it."""
    return BLOCK.current()


def main(argv: list[str] | None = None) -> int:
    """Rewrite docs/reproduction.md's generated claims block (see the module docstring)."""
    parse_args(__doc__, __file__, argv, inputs=[LONG, STUDY], outputs=[PAGE])
    current_block()  # the markers are there, before the results are read
    BLOCK.write(block_from_results())
    return 0


if __name__ == "__main__":
    raise SystemExit(run_main(main))
