"""Run the paper study over its configurations and CGM-noise seeds into ``results/study/``
(skipping runs already up to date), after the first runs that configurations with the paper's
hyperparameter rule are fitted on.

Usage: ``python -m paper_figures.run_study [--jobs N] [--configurations NAME ...]``. Each run is
stored as ``results/study/<configuration>/<experiment>/<controller>/seed<k>`` by the one
run-folder writer; ``results/study/gp_fits.json`` holds the fitted hyperparameters with the key
of the run they came from; ``results/study/done.stamp`` is touched when all runs are current.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
import warnings
from concurrent.futures import ProcessPoolExecutor

from paper_figures.cli import parse_args, run_main
from paper_figures.paths import RESULTS
from study.common.atomic import write_json
from study.common.errors import InputError
from study.common.progress import Progress
from study.common.workers import default_jobs
from study.control.gp import GPHyperparameters
from study.experiments.hyperparameters import fit_by_paper_rule
from study.experiments.paper import CONFIGURATIONS, StudyRun, experiment_config, fit_run_config, study_runs
from study.sim.loop import ClosedLoopConfig, run_closed_loop
from study.sim.results import read_trace, result_key, stored_key, write_run

STUDY = RESULTS / "study"


def _run(job: tuple[str, ClosedLoopConfig]) -> tuple[str, float]:
    """Run one configuration into ``STUDY/<label>`` unless it is current; its label and wall time."""
    label, cfg = job
    folder = STUDY / label
    if stored_key(folder) == result_key(cfg):
        return label, 0.0
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        result = run_closed_loop(cfg)
    write_run(result, cfg, folder, replace=True)
    return label, time.perf_counter() - t0


def _execute(jobs: list[tuple[str, ClosedLoopConfig]], workers: int, what: str) -> None:
    progress = Progress(len(jobs), what)
    with ProcessPoolExecutor(max(1, workers)) as pool:
        for label, _wall in pool.map(_run, jobs):
            progress.update(note=label)
    progress.close()


def fitted_hyperparameters(configurations: list[str], workers: int) -> dict[str, GPHyperparameters]:
    """The first run of each configuration with the ``ml`` rule, and the hyperparameters fitted on
    it (cached in ``gp_fits.json`` under the run's key)."""
    wanted = [c for c in configurations if CONFIGURATIONS[c].gp_rule == "ml"]
    jobs = [(f"{c}/fit-run", fit_run_config(c)) for c in wanted]
    _execute(jobs, workers, "first runs")
    cache_file = STUDY / "gp_fits.json"
    cache = json.loads(cache_file.read_text()) if cache_file.is_file() else {}
    out = {}
    for (label, cfg), conf in zip(jobs, wanted, strict=True):
        key = result_key(cfg)
        if cache.get(conf, {}).get("key") != key:
            hp = fit_by_paper_rule(read_trace(STUDY / label / "trace.csv"), cfg.controller_settings.gp)
            cache[conf] = {"key": key, "gp": dataclasses.asdict(hp)}
        out[conf] = GPHyperparameters(**cache[conf]["gp"])
    write_json(cache, cache_file)
    return out


def _options(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--jobs", type=int, default=default_jobs(), metavar="N",
                    help="worker processes (>= 1; default: $JOBS, else the number of cores)")  # fmt: skip
    ap.add_argument("--configurations", nargs="+", default=list(CONFIGURATIONS), metavar="NAME",
                    help=f"configurations to run; allowed: {', '.join(CONFIGURATIONS)}")  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    """Run the study (module docstring)."""
    args = parse_args(__doc__, __file__, argv, outputs=[STUDY], add=_options)
    if args.jobs < 1:
        raise InputError("jobs", f"{args.jobs}: a whole number >= 1")
    unknown = set(args.configurations) - set(CONFIGURATIONS)
    if unknown:
        raise InputError("configurations", f"unknown {sorted(unknown)}; allowed: {', '.join(CONFIGURATIONS)}")
    t0 = time.perf_counter()
    gp = fitted_hyperparameters(args.configurations, args.jobs)
    runs: list[StudyRun] = list(study_runs(tuple(args.configurations)))
    jobs = [(r.label, experiment_config(r.experiment, r.controller, r.configuration, r.seed,
                                       gp=gp.get(r.configuration))) for r in runs]  # fmt: skip
    _execute(jobs, args.jobs, "study runs")
    (STUDY / "done.stamp").write_text(f"{len(jobs)} runs\n")
    sys.stderr.write(f"study: {len(jobs)} runs current in {time.perf_counter() - t0:.1f} s\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(run_main(main))
