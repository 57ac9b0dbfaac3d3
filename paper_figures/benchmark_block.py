"""The benchmark block of docs/benchmark.md, generated from the benchmark's report so that no number in it is
typed by hand: per cohort and controller, every scenario pooled (the report's
``build/benchmark/pooled.csv``, :func:`paper_figures.benchmark_report.pooled_stats`). ``make
benchmark`` rewrites the part of docs/benchmark.md between the two marker lines; ``tests/test_benchmark.py``
checks that the committed block is what the report gives, where the report exists.
"""

from __future__ import annotations

import pandas as pd

from paper_figures.benchmark_report import pooled_markdown
from paper_figures.blocks import Block
from paper_figures.cli import parse_args, run_main
from paper_figures.paths import ROOT
from study.common.report import markdown
from study.common.tables import read_frame

PAGE = ROOT / "docs" / "benchmark.md"
BLOCK = Block(PAGE, "benchmark", "make benchmark (paper_figures/benchmark_block.py)")
POOLED = ROOT / "build" / "benchmark" / "pooled.csv"


def block(pooled: pd.DataFrame) -> str:
    """The Markdown between the markers, from the report's pooled table."""
    return markdown(pooled_markdown(pooled))


def block_from_report() -> str:
    """The block as the report gives it (see :func:`block`)."""
    return block(read_frame(POOLED, ("cohort", "controller", "rank", "runs_meeting_all", "runs")))


def main(argv: list[str] | None = None) -> int:
    """Rewrite docs/benchmark.md's generated benchmark block (see the module docstring)."""
    parse_args(__doc__, __file__, argv, inputs=[POOLED], outputs=[PAGE])
    BLOCK.current()  # the markers are there, before the report is read
    BLOCK.write(block_from_report())
    return 0


if __name__ == "__main__":
    raise SystemExit(run_main(main))
