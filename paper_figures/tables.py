"""Writing a table as Markdown and CSV side by side."""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from paper_figures.paths import BUILD
from study.common.atomic import write_csv, write_text
from study.common.report import markdown


def write_table(frame: pd.DataFrame, name: str, title: str, out: Path = BUILD) -> None:
    """Write ``name.md`` (with a title line) and ``name.csv``."""
    write_csv(frame, out / f"{name}.csv")
    write_text(f"**{title}**\n\n" + markdown(frame), out / f"{name}.md")
