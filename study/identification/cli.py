"""``study identify``: identify the controller model of one or all patients.

Usage: ``python -m study.identification --patient NAME|all --out DIR [--jobs N] [--cgm-noise SEED]``.
Writes ``DIR/<patient>.json`` per patient (atomically) and prints one summary line per patient.
"""

from __future__ import annotations

import argparse
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

from study.common.atomic import make_folder
from study.common.errors import InputError
from study.common.provenance import git_commit
from study.control.models import model_path
from study.patient.patients import load_patient, patient_names

if TYPE_CHECKING:
    from study.identification.identify import IdentifyConfig

DESCRIPTION = (
    "Identify the controller model of one or all patients from designed open-loop experiments, "
    "one <patient>.json per patient."
)


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="study identify", description=DESCRIPTION)
    ap.add_argument("--patient", required=True, help="a patient name (e.g. adult#001) or 'all'")
    ap.add_argument("--out", required=True, help="folder for the <patient>.json models")
    ap.add_argument("--jobs", type=int, default=1, help="parallel processes (1-256, default 1)")
    ap.add_argument("--cgm-noise", type=int, default=None, metavar="SEED",
                    help="fit on the noisy CGM reading drawn with SEED instead of noise-free BG")  # fmt: skip
    return ap


def _one(patient: str, out: str, cfg: IdentifyConfig) -> str:
    # the fit's modules (scipy.optimize and the plant) are imported here, not for --help
    from study.identification.identify import identify
    from study.identification.store import write_model

    t0 = time.perf_counter()
    rec = identify(load_patient(patient), cfg)  # the command line: a name becomes the patient here
    write_model(rec, out)
    v, f = rec["scores"]["validation"], rec["scores"]["fixed"]
    dc = rec["dc_gain"]
    return (
        f"{patient}: validation fit {v['identified']['fit_pct']:.1f} % "
        f"(printed {v['printed']['fit_pct']:.1f}, "
        f"jacobian {v['jacobian']['fit_pct']:.1f}); fixed test {f['identified']['fit_pct']:.1f} % "
        f"(printed {f['printed']['fit_pct']:.1f}, jacobian {f['jacobian']['fit_pct']:.1f}); "
        f"DC {dc['identified']:.2f} vs plant {dc['plant']:.2f}; {time.perf_counter() - t0:.0f} s"
    )


def _refuse_dirty_store(out: Path) -> None:
    """The package's own models are committed data: a record names the commit that wrote it, so
    it is written only from a checkout without uncommitted changes (anywhere else, a record of a
    dirty tree names the diff's hash, see :func:`study.common.provenance.git_commit`)."""
    store = model_path("x").parent.resolve()
    if out.resolve() == store and "-dirty" in git_commit(outputs=store):
        raise InputError(
            "out", f"{out} holds the committed models and the checkout has uncommitted changes: commit them "
            "first, so that the records name a commit that reproduces them",
        )  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    """Run the command; returns the exit code (2 for bad input)."""
    args = _parser().parse_args(argv)
    from study.identification.identify import IdentifyConfig

    try:
        names = patient_names() if args.patient == "all" else [load_patient(args.patient).name]
        if not (1 <= args.jobs <= 256):
            raise InputError("jobs", f"{args.jobs}: must be in [1, 256]")
        cfg = (
            IdentifyConfig() if args.cgm_noise is None else replace(IdentifyConfig(), cgm_seed=args.cgm_noise)
        )
        out = Path(args.out)
        if out.exists() and not out.is_dir():
            raise InputError("out", f"{out} exists and is not a folder")
        _refuse_dirty_store(out)
        make_folder(out)
    except InputError as exc:
        print(f"study identify: error: {exc}", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    if args.jobs == 1:
        for n in names:
            print(_one(n, str(out), cfg), flush=True)
    else:
        with ProcessPoolExecutor(max_workers=args.jobs) as pool:
            for line in pool.map(_one, names, [str(out)] * len(names), [cfg] * len(names)):
                print(line, flush=True)
    print(f"identified {len(names)} patient(s) in {time.perf_counter() - t0:.1f} s -> {out}")
    return 0
