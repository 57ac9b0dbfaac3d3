"""Run the paper's four closed-loop experiments into results/ (skipping those already up to date).

The runs are paper/mpc, paper/gp-mpc, paper-unannounced/mpc and paper-unannounced/gp-mpc (7 days
each, adult#001, study.experiments.paper). A run whose run.json carries the current key
(configuration + code version) is not rerun; its files are only touched, so that Make sees them
as up to date. Progress goes to stderr: control steps (one process) or runs (several) done of the
total, elapsed and remaining time, live on a terminal and as a plain line every 30 s otherwise;
then one line per run.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import warnings
from concurrent.futures import ProcessPoolExecutor

from paper_figures.cli import parse_args, run_main
from paper_figures.paths import RESULTS, run_dir
from study.common.errors import InputError
from study.common.progress import Progress
from study.experiments.paper import RUNS, experiment_config, result_key
from study.sim.loop import run_closed_loop
from study.sim.results import RUN_FILES, stored_key, write_run


def is_current(experiment: str, controller: str) -> bool:
    """Whether the stored run exists and carries the current key."""
    return stored_key(run_dir(experiment, controller)) == result_key(
        experiment_config(experiment, controller)
    )


def run_one(job: tuple[str, str], progress: Progress | None = None) -> tuple[str, float, bool]:
    """Run (or skip) one experiment; returns its label, wall time and whether it ran. ``progress``
    (one process only) is advanced by every control step."""
    experiment, controller = job
    label = f"{experiment}/{controller}"
    folder = run_dir(experiment, controller)
    if is_current(experiment, controller):
        now = time.time()
        for f in RUN_FILES:
            os.utime(folder / f, (now, now))
        return label, 0.0, False
    cfg = experiment_config(experiment, controller)
    t0 = time.perf_counter()
    last = [0]

    def show(step: int, total: int) -> None:
        if progress is not None and (step % 48 == 0 or step == total):
            progress.update(step - last[0], note=label)
            last[0] = step

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        result = run_closed_loop(cfg, show if progress is not None else None)
    write_run(result, cfg, folder, replace=True)  # the one writer: atomic, key in run.json
    return label, time.perf_counter() - t0, True


def _options(ap: argparse.ArgumentParser) -> None:
    labels = [f"{e}/{c}" for e, c in RUNS]
    ap.add_argument(
        "--only",
        nargs="+",
        default=None,
        metavar="EXPERIMENT/CONTROLLER",
        help=f"run only these (default: all four); allowed: {', '.join(labels)}",
    )
    ap.add_argument("--jobs", type=int, default=1, metavar="N",
                    help="runs in parallel processes (>= 1; the results do not depend on it)")  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    """Run the script (see the module docstring); ``argv`` as on the command line."""
    args = parse_args(__doc__, __file__, argv, outputs=[RESULTS], add=_options)
    if args.jobs < 1:
        raise InputError("jobs", f"{args.jobs}: a whole number >= 1")
    jobs = list(RUNS)
    if args.only:
        wanted = set(args.only)
        unknown = wanted - {f"{e}/{c}" for e, c in RUNS}
        if unknown:
            raise InputError(
                "only", f"unknown runs {sorted(unknown)}; allowed: {', '.join(f'{e}/{c}' for e, c in RUNS)}"
            )
        jobs = [j for j in jobs if f"{j[0]}/{j[1]}" in wanted]
    t0 = time.perf_counter()
    todo = [j for j in jobs if not is_current(*j)]
    if args.jobs > 1:
        progress = Progress(len(todo), "experiments")
        done = []
        with ProcessPoolExecutor(args.jobs) as pool:
            for result in pool.map(run_one, jobs):
                done.append(result)
                if result[2]:
                    progress.update(note=result[0])
    else:
        steps = sum(experiment_config(*j).days * 288 for j in todo)
        progress = Progress(steps, "experiments: control steps")
        done = [run_one(j, progress) for j in jobs]
    progress.close()
    for i, (label, wall, ran) in enumerate(done, 1):
        state = f"ran in {wall:.1f} s" if ran else "up to date"
        sys.stderr.write(f"[{i}/{len(done)}] {label}: {state}\n")
    sys.stderr.write(f"experiments: {time.perf_counter() - t0:.1f} s\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(run_main(main))
