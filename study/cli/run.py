"""Closed-loop subcommand ``study run``, registered by :mod:`study.cli.main`."""

from __future__ import annotations

import argparse
import shutil
import tempfile
import warnings
from pathlib import Path

from study.cli.main import parse_number
from study.common.errors import InputError


def _reference(text: str) -> float | None:
    value = parse_number(text, "reference", 40.0, 300.0, words=("gb",))
    return None if value is None else float(value)


def _fraction(text: str) -> float:
    return float(parse_number(text, "split-bolus", 0.01, 1.0))  # type: ignore[arg-type]


def _bolus_floor(text: str) -> float:
    value = parse_number(text, "bolus-floor", 40.0, 300.0, words=("off",))
    return 0.0 if value is None else float(value)


def _int_arg(text: str, field: str, lo: int, hi: int) -> int:
    return int(parse_number(text, field, lo, hi, integer=True))  # type: ignore[arg-type]


def _cmd_run(args: argparse.Namespace) -> int:
    from study.control.cftoc import CFTOCConfig
    from study.control.mpc import ControllerConfig
    from study.patient.patients import load_patient
    from study.patient.sensitivity import load_profile
    from study.safety.layer import SafetyConfig
    from study.sim.faults import FaultSpec
    from study.sim.loop import ClosedLoopConfig
    from study.sim.results import write_run

    load_patient(args.patient)
    load_profile(args.sensitivity)
    fraction, floor = _fraction(args.split_bolus), _bolus_floor(args.bolus_floor)
    safety = SafetyConfig(
        enabled=args.safety == "on", bolus_upfront_fraction=fraction, bolus_fasting_floor_mg_dl=floor
    )
    cftoc = CFTOCConfig(solver=args.solver.upper(), terminal=args.terminal, path=args.path)
    cfg = ClosedLoopConfig(
        patient=args.patient,
        controller=args.controller,
        scenario=args.scenario,
        seed=_int_arg(args.seed, "seed", 0, 2**63 - 1),
        days=_int_arg(args.days, "days", 1, 365),
        sensitivity=args.sensitivity,
        cgm_noise=args.cgm_noise == "on",
        faults=FaultSpec.parse(args.faults),
        controller_settings=ControllerConfig(
            reference_mg_dl=_reference(args.reference), model=args.model, cftoc=cftoc
        ),
        safety=safety,
    )
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise InputError("out", f"{out} exists and is not a folder")
    parent = out.resolve().parent
    if not parent.is_dir():
        raise InputError("out", f"{out}: parent folder {parent} does not exist")
    from study.sim.loop import run_closed_loop

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        result = run_closed_loop(cfg)
    # write into a temporary sibling folder, then move the files in: never a half-written run
    with tempfile.TemporaryDirectory(dir=parent, prefix=f".{out.name}.") as tmp:
        write_run(result, cfg, Path(tmp))
        out.mkdir(exist_ok=True)
        for f in Path(tmp).iterdir():
            shutil.move(str(f), out / f.name)
    m = result.metrics.set_index(["window", "metric"]).value
    print(
        f"{cfg.controller} {cfg.scenario} {cfg.patient}: <70 {m['day_and_night', 'pct_lt_70']:.1f} %, "
        f"70-180 {m['day_and_night', 'pct_70_180']:.1f} %, mean {m['day_and_night', 'mean']:.1f}, "
        f"SD {m['day_and_night', 'sd']:.1f} mg/dl; overnight <70 {m['overnight', 'pct_lt_70']:.1f} % "
        f"({result.wall_time_s:.1f} s) -> {out}"
    )
    return 0


def _cmd_sweep(args: argparse.Namespace) -> int:
    from study.experiments.sweep import load_sweep, run_sweep

    spec = load_sweep(args.config)
    jobs = _int_arg(args.jobs, "jobs", 1, 256) if args.jobs is not None else None
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise InputError("out", f"{out} exists and is not a folder")
    if not out.resolve().parent.is_dir():
        raise InputError("out", f"{out}: parent folder does not exist")
    if args.dask and not (args.dask.startswith(("tcp://", "tls://")) or args.dask.startswith("local:")):
        raise InputError("dask", f"{args.dask!r}: use tcp://HOST:PORT or local:N")
    res = run_sweep(spec, out, jobs=jobs, dask=args.dask)
    print(
        f"sweep: {res['total']} runs ({res['ran']} ran, {len(res['failed'])} failed) in {res['wall_s']:.1f} s"
        f" (median {res['median_run_s']:.2f} s per run) -> {out}"
    )
    for key, err in res["failed"].items():
        print(f"  failed {key}: {err}")
    return 1 if res["failed"] else 0


def add_run_commands(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Register ``study run`` and ``study sweep``."""
    sw = sub.add_parser("sweep", help="run a sweep (TOML) locally in processes or on a Dask cluster")
    sw.add_argument("config", help="sweep file, e.g. experiments/population.toml")
    sw.add_argument("--jobs", default=None, help="local worker processes (default: the number of cores)")
    sw.add_argument(
        "--dask", default=None, metavar="ADDRESS", help="tcp://host:8786, or local:N for a LocalCluster"
    )
    sw.add_argument("--out", required=True, metavar="DIR", help="results folder (resumable)")
    sw.set_defaults(func=_cmd_sweep)
    run = sub.add_parser("run", help="closed-loop MPC / GP-MPC run (paper section V)")
    run.add_argument("--patient", default="adult#001", help="virtual patient (default adult#001)")
    run.add_argument("--controller", choices=["mpc", "gp-mpc", "basal-bolus"], required=True)
    run.add_argument("--scenario", choices=["paper", "paper-unannounced", "random"], default="paper")
    run.add_argument("--seed", default="1", help="seed of the CGM noise and random meals (default 1)")
    run.add_argument("--days", default="7", help="length in days (paper scenarios: at most 7)")
    run.add_argument("--solver", default="CLARABEL", help="any installed cvxpy QP solver (default CLARABEL)")
    run.add_argument(
        "--terminal",
        choices=["soft", "hard"],
        default="soft",
        help="terminal condition: soft exact-L1 penalty (default) or the paper's hard y_N = 0",
    )
    run.add_argument(
        "--reference",
        default="122",
        help="glucose set point in mg/dl, or 'gb' for the patient's fasting glucose (default 122)",
    )
    run.add_argument("--sensitivity", default="paper", help="k_IS profile name or CSV (default paper)")
    run.add_argument("--cgm-noise", choices=["on", "off"], default="on")
    run.add_argument(
        "--safety",
        choices=["on", "off"],
        default="on",
        help="safety layer (low-glucose suspend, hourly limit, sensor guard); off = the paper's controller",
    )
    run.add_argument(
        "--model",
        choices=["paper", "per-patient"],
        default="paper",
        help="controller model: the paper's (fitted to adult#001) or B scaled to the patient's gain",
    )
    run.add_argument(
        "--split-bolus",
        default="1",
        metavar="FRACTION",
        help="give this fraction of each meal bolus now, the rest after a confirmed rise (default 1)",
    )
    run.add_argument(
        "--bolus-floor",
        default="off",
        metavar="MG_DL",
        help="gate meal boluses so that without food glucose stays above this (e.g. 70; default off)",
    )
    run.add_argument(
        "--path",
        choices=["cvxpy", "native"],
        default="cvxpy",
        help="QP path: through cvxpy (default) or the native fast path compiled from it",
    )
    run.add_argument(
        "--faults",
        default="none",
        metavar="SPEC",
        help="fault injection, KIND=COUNT,... or all=COUNT (kinds: see study.sim.faults)",
    )
    run.add_argument(
        "--out", required=True, metavar="DIR", help="output folder (trace.csv, metrics.csv, run.json)"
    )
    run.set_defaults(func=_cmd_run)
