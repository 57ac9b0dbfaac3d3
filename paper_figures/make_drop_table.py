"""Write ``study/data/bolus_drops.csv`` (``make gains``, its only writer): the plant's glucose drop per
unit of bolus insulin from its basal state and at 250 mg/dl, for each of the 30 table patients,
measured by :func:`study.patient.gain.measure_bolus_drop_per_unit` and
:func:`~study.patient.gain.measure_bolus_drop_per_unit_high` and written as exact floats (``repr``),
so that reading them gives what measuring gives, to the last bit, on the machine that wrote them.
"""

from __future__ import annotations

from pathlib import Path

from paper_figures.cli import parse_args, run_main
from paper_figures.paths import ROOT
from study.common.atomic import write_text
from study.patient.gain import (
    DROP_COLUMNS,
    DROP_TABLE,
    HIGH_MG_DL,
    measure_bolus_drop_per_unit,
    measure_bolus_drop_per_unit_high,
)
from study.patient.patients import load_patient, patient_names

OUT = ROOT / "study" / "data" / DROP_TABLE


def table_text() -> str:
    """The file's text (module docstring)."""
    lines = [
        "# The plant's glucose drop per unit of bolus insulin (mg/dl/U), from its basal state and at",
        f"# {HIGH_MG_DL:g} mg/dl, per table patient: written by `make gains`",
        "# (paper_figures/make_drop_table.py) with study.patient.gain's measure_* functions, read by its",
        "# bolus_drop_per_unit(_high).",
        ",".join(DROP_COLUMNS),
    ]
    for name in patient_names():
        p = load_patient(name)
        lines.append(f"{name},{measure_bolus_drop_per_unit(p)!r},{measure_bolus_drop_per_unit_high(p)!r}")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    """Run the script (see the module docstring); ``argv`` as on the command line."""
    parse_args(__doc__, __file__, argv, outputs=[OUT])
    write_text(table_text(), Path(OUT))
    print(f"wrote {OUT.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(run_main(main))
