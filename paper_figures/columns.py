"""Write docs/columns.md, the documentation of every output column, from study.common.schema.

docs/outputs.md shows the file on the site. With --check nothing is written: the exit
status is 1 if docs/columns.md differs from what the schema gives (a test runs this check).
"""

from __future__ import annotations

import argparse
import sys

from paper_figures.cli import parse_args, run_main
from paper_figures.paths import ROOT
from study.common.atomic import write_text
from study.common.schema import render_markdown

OUT = ROOT / "docs" / "columns.md"


def _options(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--check", action="store_true",
                    help="write nothing; exit 1 if docs/columns.md is not what the schema gives")  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    """Run the script (see the module docstring); ``argv`` as on the command line."""
    args = parse_args(__doc__, __file__, argv, outputs=[OUT], add=_options)
    text = render_markdown()
    if args.check:
        current = OUT.read_text() if OUT.is_file() else ""
        if current != text:
            sys.stderr.write(f"{OUT} is out of date: run python -m paper_figures.columns\n")
            return 1
        return 0
    write_text(text, OUT)
    print(f"wrote {OUT}")
    return 0


if __name__ == "__main__":
    raise SystemExit(run_main(main))
