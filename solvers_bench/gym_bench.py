"""Benchmark: steps per second of the gymnasium environment (study.envs) over a 7-day episode.

A basal-only policy (the patient's basal, U/h, every 5-min step) on the ``random`` scenario with
the ``paper`` k_IS profile and a noisy CGM: the median over several runs of the episode's wall
time (reset and 2016 steps), beside the open-loop simulator's (``study simulate``) wall time for the
same 7 days, meals, basal and CGM seed, whose minute loop the environment steps. Timings mean
something only on a quiet machine. Needs the extra ``gym`` (gymnasium).
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np
import pandas as pd

from study.common.atomic import make_folder, write_csv
from study.patient.patients import load_patient
from study.sim.open_loop import OpenLoopConfig, simulate_open_loop

DAYS = 7


def episode_s(patient: str, seed: int) -> tuple[float, int, OpenLoopConfig]:
    """Wall time (s) and steps of one basal-only episode, and the open-loop run it equals."""
    from study.envs import GlucoseEnv  # here, so that --help works without gymnasium

    basal_u_per_h = load_patient(patient).basal_u_per_min * 60.0
    action = np.array([basal_u_per_h])
    t0 = time.perf_counter()
    env = GlucoseEnv(patient=patient, scenario="random", seed=seed, days=DAYS, sensitivity="paper")
    _, info = env.reset()
    steps, done = 0, False
    while not done:
        _, _, terminated, truncated, _ = env.step(action)
        steps, done = steps + 1, terminated or truncated
    wall = time.perf_counter() - t0
    cfg = OpenLoopConfig(
        patient=patient, days=DAYS, meals=env.meals, basal_u_per_min=basal_u_per_h / 60.0,
        sensitivity="paper", cgm_seed=info["cgm_seed"],
    )  # fmt: skip
    return wall, steps, cfg


def main(argv: list[str] | None = None) -> None:
    """Run the script (see the module docstring); ``argv`` as on the command line."""
    ap = argparse.ArgumentParser(
        prog="python -m solvers_bench.gym_bench", description=__doc__,
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )  # fmt: skip
    ap.add_argument("--repeats", type=int, default=5, metavar="N", help="runs to take the median of (>= 1)")
    ap.add_argument("--patient", default="adult#001", help="virtual patient (see study patients)")
    ap.add_argument("--seed", type=int, default=1, help="the environment's seed (meals and CGM noise)")
    ap.add_argument("--out", type=Path, default=None, metavar="FOLDER", help="write FOLDER/gym_bench.csv too")
    args = ap.parse_args(argv)
    if args.repeats < 1:
        ap.error(f"argument --repeats: {args.repeats}: a whole number >= 1")
    env_s, open_s = [], []
    for _ in range(args.repeats):
        wall, steps, cfg = episode_s(args.patient, args.seed)
        env_s.append(wall)
        t0 = time.perf_counter()
        simulate_open_loop(cfg)
        open_s.append(time.perf_counter() - t0)
    env_med, open_med = statistics.median(env_s), statistics.median(open_s)
    print(f"gymnasium environment, {DAYS}-day basal-only {args.patient} episode ({steps} steps of 5 min): "
          f"median {env_med:.3f} s over {args.repeats} runs = {steps / env_med:,.0f} steps/s "
          f"(min {min(env_s):.3f}, max {max(env_s):.3f})")  # fmt: skip
    print(f"open-loop simulator, the same {DAYS} days ({cfg.minutes} minutes): median {open_med:.3f} s "
          f"= {steps / open_med:,.0f} periods/s (min {min(open_s):.3f}, max {max(open_s):.3f})")  # fmt: skip
    if args.out is not None:
        make_folder(args.out)
        row = {"patient": args.patient, "days": DAYS, "steps": steps, "repeats": args.repeats,
               "env_median_s": env_med, "env_steps_per_s": round(steps / env_med),
               "open_loop_median_s": open_med}  # fmt: skip
        write_csv(pd.DataFrame([row]), args.out / "gym_bench.csv")


if __name__ == "__main__":
    main()
