"""build/portable/IDENTIFICATION.md: do the stored models reproduce on another machine?

A pure function of two folders of identified records: the stored models (``study/data/models``,
written by ``make models``) and the same 30 patients re-identified under another machine's
floating point (``make identification-portability`` runs ``study identify --patient all`` with
numpy's AVX-512 paths off and OpenBLAS's Haswell kernels, one BLAS thread). Per patient and model
kind (the linear model, its nonlinear variant): the RMSE between the two models' predicted glucose
and the difference of their fits on the validation experiment and on the fixed test, against the
tolerances of :mod:`study.identification.compare`.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pandas as pd

from paper_figures.cli import parse_args, run_main
from study.common.atomic import write_csv, write_text
from study.common.errors import InputError
from study.common.provenance import header_lines
from study.common.report import markdown
from study.identification.compare import SAME_FIT_PTS, SAME_RMSE_MG_DL, compare
from study.identification.store import read_model
from study.patient.patients import Patient, patient_names

ROOT = Path(__file__).resolve().parent.parent
OTHER = ROOT / "build" / "portable" / "models-other-cpu"
OUT = ROOT / "build" / "portable"


def differences(other: Path, stored: Path | None = None) -> pd.DataFrame:
    """One row per patient, model kind and test for every patient re-identified in ``other``."""
    rows = []
    for name in patient_names():
        path = other / f"{name}.json"
        if not path.exists():
            continue
        for d in compare(read_model(name, stored), json.loads(path.read_text()), Patient.named(name)):
            rows.append(
                {
                    "patient": d.patient,
                    "model": d.model,
                    "test": d.test,
                    "prediction_rmse_mg_dl": d.rmse_mg_dl,
                    "fit_stored_pct": d.fit_a_pct,
                    "fit_other_pct": d.fit_b_pct,
                    "fit_diff_pts": d.fit_diff_pts,
                    "same": d.same,
                }
            )
    return pd.DataFrame(rows)


def build_report(frame: pd.DataFrame, machine_note: str) -> str:
    """The Markdown report of :func:`differences`' table."""
    worst = frame.groupby(["model", "test"]).agg(
        patients=("patient", "nunique"),
        same=("same", "sum"),
        worst_rmse_mg_dl=("prediction_rmse_mg_dl", "max"),
        median_rmse_mg_dl=("prediction_rmse_mg_dl", "median"),
        worst_fit_diff_pts=("fit_diff_pts", "max"),
    )
    misses = frame[~frame.same].sort_values("prediction_rmse_mg_dl", ascending=False)
    return "\n".join(
        [
            "# The identified models on another machine's floating point",
            "",
            *header_lines(),
            "",
            f"Re-identified: {machine_note}. The same model means a prediction RMSE <= "
            f"{SAME_RMSE_MG_DL:g} mg/dl and fits within {SAME_FIT_PTS:g} points of the stored model's "
            "(validation experiment and fixed test).",
            "",
            markdown(worst.reset_index().round(3)),
            "",
            f"## Patients whose re-identified model is not the same ({len(misses)} rows)",
            "",
            markdown(misses.round(3)) if len(misses) else "none",
            "",
        ]
    )


def _options(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--other", type=Path, default=OTHER, help="folder of the re-identified records")
    ap.add_argument(
        "--out", type=Path, default=OUT, help="folder for IDENTIFICATION.md and identification.csv"
    )
    ap.add_argument("--note", default="numpy AVX-512 off, OpenBLAS Haswell kernels, one BLAS thread",
                    help="how the records in --other were computed, for the report")  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    """Run the script (see the module docstring); ``argv`` as on the command line."""
    args = parse_args(__doc__, __file__, argv, add=_options)
    frame = differences(args.other)
    if frame.empty:
        raise InputError(
            "other", f"no re-identified records in {args.other} (make identification-portability)"
        )
    write_csv(frame, args.out / "identification.csv")
    write_text(build_report(frame, args.note), args.out / "IDENTIFICATION.md")
    print(f"wrote {args.out / 'IDENTIFICATION.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(run_main(main))
