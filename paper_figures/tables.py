"""Writing a table as Markdown and CSV side by side."""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from paper_figures.paths import BUILD
from study.atomic import write_csv, write_text


def markdown(frame: pd.DataFrame) -> str:
    """A GitHub-flavoured Markdown table of ``frame`` (all cells as text)."""
    cols = [str(c) for c in frame.columns]
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(str(v) for v in row) + " |" for row in frame.itertuples(index=False)]
    return "\n".join(lines) + "\n"


def write_table(frame: pd.DataFrame, name: str, title: str, out: Path = BUILD) -> None:
    """Write ``name.md`` (with a title line) and ``name.csv``."""
    write_csv(frame, out / f"{name}.csv")
    write_text(f"**{title}**\n\n" + markdown(frame), out / f"{name}.md")
