"""``experiments/tuning_record.csv``: the table of every candidate of a tuning run (its figures on
the tuning data and which was chosen), from that run's ``tuning.json``.

``make tuning`` writes it after the search; it is committed with the ``clinical`` profile the
search chose (``study/sim/profiles.py``), so that the held-out report of any checkout shows what was
seen while tuning (``paper_figures.heldout_report``, without a ``tuning.json`` of its own).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from paper_figures.cli import parse_args, run_main
from paper_figures.heldout_report import tuning_table
from paper_figures.paths import ROOT, TUNING_RECORD
from study.common.atomic import write_csv
from study.common.tables import load_json

TUNING_JSON = ROOT / "results" / "tuning" / "tuning.json"


def _options(ap: argparse.ArgumentParser) -> None:
    ap.add_argument(
        "--tuning", type=Path, default=TUNING_JSON, metavar="JSON", help="the tuning run's record"
    )
    ap.add_argument("--out", type=Path, default=TUNING_RECORD, metavar="CSV", help="the table to write")


def main(argv: list[str] | None = None) -> int:
    """Write the table (see the module docstring); ``argv`` as on the command line."""
    args = parse_args(__doc__, __file__, argv, add=_options)
    write_csv(tuning_table(load_json(args.tuning)), args.out)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(run_main(main))
