"""build/prediction/REPORT.md: does the controller's model predict glucose better than persistence?

For every patient, the MPC's and GP-MPC's closed loops as the benchmark runs them (identified model,
native PIQP, safety layer on, meals scaled by body weight), over 7 days of the ``everyday`` scenario
with a seed (:data:`HELD_OUT_SEED`) that neither the identification (open-loop designed experiments)
nor the benchmark and the tuning (seeds 1-5 and 101-105) use. At every tick the model's 2-h
prediction from the filter's state is scored against persistence (the tick's CGM reading), both
against the plant's glucose 2 h later (:mod:`study.experiments.prediction`): as the CFTOC predicts
(its own plan, nothing announced after the tick; the target's figure) and, beside it, with the
inputs the loop really applied (meals and boluses known in advance: how much of the error is the
unknown future). A model is useful over the horizon when its RMSE is at most :data:`RATIO_TARGET` of
persistence's.

The runs write ``results/prediction/rmse.csv`` (one row per patient and controller, with the run's
result key, so a rerun recomputes only what changed); the report is a pure function of that file.
"""

from __future__ import annotations

import argparse
import warnings
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import pandas as pd

from paper_figures.cli import parse_args, run_main
from paper_figures.paths import RESULTS, ROOT
from study.common.atomic import make_folder, write_csv, write_text
from study.common.errors import check_range
from study.common.progress import Progress
from study.common.provenance import header_lines
from study.common.report import markdown
from study.common.tables import read_frame
from study.common.workers import default_jobs
from study.experiments.prediction import horizon_errors_by_inputs
from study.patient.patients import patient_names
from study.safety.config import SafetyConfig
from study.sim.loop import ClosedLoopConfig
from study.sim.results import code_version, result_key

#: the seed of the held-out days: the tuning's are 1-5, the held-out sweeps' (the benchmark's
#: among them) 101-105, the identification's designs are open loop
HELD_OUT_SEED = 11
HORIZON_MIN = 120.0
#: a model worth predicting with: its error at most this share of persistence's
RATIO_TARGET = 0.6
CONTROLLERS = ("mpc", "gp-mpc")
CSV = RESULTS / "prediction" / "rmse.csv"
OUT = ROOT / "build" / "prediction"
#: the per-patient table's columns of each run (each run has its own trajectory, so its own persistence)
PER_RUN = (("model RMSE mg/dl", "model_rmse_mg_dl"), ("persistence RMSE mg/dl", "persistence_rmse_mg_dl"),
           ("ratio", "ratio"), ("ratio, inputs known", "known_ratio"))  # fmt: skip
COLUMNS = ("key", "patient", "controller", "model_rmse_mg_dl", "persistence_rmse_mg_dl", "ticks",
           "known_inputs_rmse_mg_dl")  # fmt: skip


def run_config(patient: str, controller: str, days: int = 7) -> ClosedLoopConfig:
    """The held-out closed loop of ``patient`` under ``controller`` (module docstring)."""
    cfg = ClosedLoopConfig(
        patient=patient, controller=controller, scenario="everyday", days=days, seed=HELD_OUT_SEED,
        meal_size="weight", safety=SafetyConfig(enabled=True),
    )  # fmt: skip
    return cfg.with_cftoc(solver="PIQP", path="native")


def _score(job: tuple[str, str, str, int]) -> dict[str, object]:
    key, patient, controller, days = job
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        errors = horizon_errors_by_inputs(run_config(patient, controller, days), HORIZON_MIN)
    model, persistence, ticks = errors["plan"].rmse()
    return {"key": key, "patient": patient, "controller": controller, "model_rmse_mg_dl": model,
            "persistence_rmse_mg_dl": persistence, "ticks": ticks,
            "known_inputs_rmse_mg_dl": errors["applied"].rmse()[0]}  # fmt: skip


def compute(days: int, jobs: int, csv: Path = CSV) -> pd.DataFrame:
    """Every patient's and controller's RMSEs, reusing the rows of ``csv`` whose key is current."""
    code = code_version()
    # the run's key and the horizon: a row holds for that run scored at that horizon only
    wanted = [(f"{result_key(run_config(p, c, days), code=code)}-{HORIZON_MIN:g}", p, c, days)
              for p in patient_names() for c in CONTROLLERS]  # fmt: skip
    old = read_frame(csv, field="prediction") if csv.is_file() else pd.DataFrame(columns=COLUMNS)
    if set(old.columns) != set(COLUMNS):  # a cache of an older layout: computed anew
        old = pd.DataFrame(columns=COLUMNS)
    have: dict[str, dict[str, object]] = {
        str(row["key"]): {str(k): v for k, v in row.items()} for row in old.to_dict("records")
    }
    todo = [job for job in wanted if job[0] not in have]
    progress = Progress(len(todo), "prediction runs")
    with ProcessPoolExecutor(max(1, jobs)) as pool:
        for row in pool.map(_score, todo):
            have[str(row["key"])] = row
            progress.update(note=f"{row['patient']} {row['controller']}")
    progress.close()
    frame = pd.DataFrame([have[job[0]] for job in wanted], columns=list(COLUMNS))
    make_folder(csv.parent, field="prediction")
    write_csv(frame, csv)
    return frame


def report(frame: pd.DataFrame) -> str:
    """The report's Markdown (module docstring) from the rows of :func:`compute`."""
    f = frame.assign(ratio=frame.model_rmse_mg_dl / frame.persistence_rmse_mg_dl,
                     known_ratio=frame.known_inputs_rmse_mg_dl / frame.persistence_rmse_mg_dl)  # fmt: skip
    f["meets"] = f.ratio <= RATIO_TARGET
    summary = pd.DataFrame([{
        "controller": c, "patients meeting": f"{int(g.meets.sum())} of {len(g)}",
        "median ratio": round(float(g.ratio.median()), 3), "worst ratio": round(float(g.ratio.max()), 3),
        "worst patient": str(g.patient.iloc[int(g.ratio.to_numpy().argmax())]),
        "median model RMSE mg/dl": round(float(g.model_rmse_mg_dl.median()), 1),
        "median persistence RMSE mg/dl": round(float(g.persistence_rmse_mg_dl.median()), 1),
        "median ratio, inputs known": round(float(g.known_ratio.median()), 3),
    } for c, g in f.groupby("controller", sort=False)])  # fmt: skip
    table = pd.DataFrame([
        {"patient": patient}
        | {f"{r.controller} {what}": float(getattr(r, col)) for r in g.itertuples() for what, col in PER_RUN}
        for patient, g in f.groupby("patient", sort=False)
    ])  # fmt: skip
    lines = [
        "# The controller's model against persistence, 2-h predictions on held-out days",
        "",
        *header_lines(),
        "",
        f"Target: model RMSE <= {RATIO_TARGET} x persistence's for every patient, the model predicting as "
        "the CFTOC does (its plan, nothing announced after the tick); 'inputs known' scores it with "
        "the inputs the loop really applied, future meals and boluses included. Days: `everyday`, "
        f"seed {HELD_OUT_SEED}, meals scaled by weight, safety on, identified model, native PIQP; "
        f"horizon {HORIZON_MIN:.0f} min; {int(f.ticks.median())} ticks per run scored.",
        "",
        "## Summary",
        "",
        markdown(summary),
        "",
        "## Per patient",
        "",
        markdown(table.round(3)),
        "",
    ]
    return "\n".join(lines)


def _options(ap: argparse.ArgumentParser) -> None:
    ap.add_argument(
        "--jobs",
        type=int,
        default=default_jobs(),
        metavar="N",
        help="worker processes (>= 1; default: $JOBS, else the number of cores)",
    )
    ap.add_argument("--days", type=int, default=7, metavar="D", help="days per run (default 7)")  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    """Run the script (see the module docstring); ``argv`` as on the command line."""
    args = parse_args(__doc__, __file__, argv, outputs=[CSV, OUT / "REPORT.md"], add=_options)
    check_range("jobs", args.jobs, 1, 256)
    check_range("days", args.days, 1, 60)
    frame = compute(args.days, args.jobs)
    make_folder(OUT, field="out")
    write_text(report(frame), OUT / "REPORT.md")
    print(f"wrote {OUT / 'REPORT.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(run_main(main))
