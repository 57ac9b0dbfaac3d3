"""Run the paper's closed-loop experiments into ``results/`` (skipping those already up to date).

Usage: ``python -m paper_figures.run_experiments [--only EXPERIMENT/CONTROLLER ...] [--jobs N]``.
A run whose ``run.json`` carries the current key (configuration + code version) is not rerun; its
files are only touched, so that Make sees them as up to date. Progress goes to stderr: one line per
run, and a live step counter on a terminal; nothing but the summary lines when ``CI`` is set.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import warnings
from concurrent.futures import ProcessPoolExecutor

from paper_figures.paths import run_dir
from study.experiments.paper import RUNS, experiment_config, result_key
from study.sim.loop import run_closed_loop
from study.sim.results import RUN_FILES, stored_key, write_run


def _interactive() -> bool:
    return sys.stderr.isatty() and not os.environ.get("CI")


def is_current(experiment: str, controller: str) -> bool:
    """Whether the stored run exists and carries the current key."""
    stored = stored_key(run_dir(experiment, controller))
    return stored == result_key(experiment_config(experiment, controller))


def run_one(job: tuple[str, str], live: bool = False) -> tuple[str, float, bool]:
    """Run (or skip) one experiment; returns its label, wall time and whether it ran."""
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

    def show(step: int, total: int) -> None:
        if step % 48 == 0 or step == total:
            sys.stderr.write(f"\r  {label}: step {step}/{total}, {time.perf_counter() - t0:5.1f} s")
            sys.stderr.flush()

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        result = run_closed_loop(cfg, show if live else None)
    if live:
        sys.stderr.write("\n")
    write_run(result, cfg, folder, replace=True)  # the one writer: atomic, key in run.json
    return label, time.perf_counter() - t0, True


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="*", default=None, metavar="EXPERIMENT/CONTROLLER")
    ap.add_argument("--jobs", type=int, default=1)
    args = ap.parse_args(argv)
    jobs = list(RUNS)
    if args.only:
        wanted = set(args.only)
        unknown = wanted - {f"{e}/{c}" for e, c in RUNS}
        if unknown:
            sys.stderr.write(f"run_experiments: error: only: unknown runs {sorted(unknown)}\n")
            return 2
        jobs = [j for j in jobs if f"{j[0]}/{j[1]}" in wanted]
    t0 = time.perf_counter()
    live = _interactive() and args.jobs == 1
    if args.jobs > 1:
        with ProcessPoolExecutor(args.jobs) as pool:
            done = list(pool.map(run_one, jobs))
    else:
        done = [run_one(j, live) for j in jobs]
    for i, (label, wall, ran) in enumerate(done, 1):
        state = f"ran in {wall:.1f} s" if ran else "up to date"
        sys.stderr.write(f"[{i}/{len(done)}] {label}: {state}\n")
    sys.stderr.write(f"experiments: {time.perf_counter() - t0:.1f} s\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
