"""Closed-loop subcommands ``study run``, ``study sweep`` and ``study settings``, registered by
:mod:`study.cli.main`."""

from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path
from typing import TYPE_CHECKING

from study.cli.main import add_patient_options, cli_patient, parse_number
from study.common.errors import InputError

if TYPE_CHECKING:
    from study.sim.loop import ClosedLoopConfig

#: the sections of ``--set`` (fields of the controller's configuration, ``ControllerConfig``)
SECTIONS = (
    "cftoc (CFTOCConfig: N, Q, R, u_max_mU_per_min, terminal, soft_weight, form, solver, "
    "solver_options.KEY), "
    "gp (GPHyperparameters), filter (FilterConfig), training (TrainingConfig), safety (SafetyConfig), "
    "oref (OrefConfig: isf_rule, target_mg_dl, dia_h, timeout_s...), "
    "and the top-level fields reference_mg_dl, model"
)
#: A run whose CFTOC gives its own command on fewer ticks (%) says so in its summary.
OWN_COMMAND_PCT = 99.0
FAULT_KINDS = (
    "cgm_gap, cgm_jump, cgm_range, cgm_stuck, solver_exception, solver_status, solver_timeout, "
    "solver_nan, meal_forgot, meal_phantom, meal_size"
)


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


def _run_config(args: argparse.Namespace) -> ClosedLoopConfig:
    from study.common.settings import parse_assignments
    from study.control.cftoc import CFTOCConfig
    from study.control.mpc import ControllerConfig
    from study.patient.sensitivity import load_profile
    from study.safety.layer import SafetyConfig
    from study.sim.faults import FaultSpec
    from study.sim.loop import ClosedLoopConfig
    from study.sim.profiles import apply_profile, get_profile, with_settings

    patient = cli_patient(args.patient, args.patient_file)
    get_profile(args.profile)
    load_profile(args.sensitivity)
    safety = SafetyConfig(
        enabled=args.safety == "on",
        bolus_upfront_fraction=_fraction(args.split_bolus),
        bolus_fasting_floor_mg_dl=_bolus_floor(args.bolus_floor),
    )
    cfg = ClosedLoopConfig(
        patient=patient,
        controller=args.controller,
        scenario=args.scenario,
        seed=_int_arg(args.seed, "seed", 0, 2**63 - 1),
        days=_int_arg(args.days, "days", 1, 365),
        sensitivity=args.sensitivity,
        meal_size=args.meal_size,
        cgm_noise=args.cgm_noise == "on",
        faults=FaultSpec.parse(args.faults),
        controller_settings=ControllerConfig(
            model=args.model,
            cftoc=CFTOCConfig(solver=args.solver.upper(), terminal=args.terminal, path=args.path or "cvxpy"),
        ),
        safety=safety,
    )
    cfg = apply_profile(cfg, args.profile)
    explicit = {} if args.reference is None else {"reference_mg_dl": _reference(args.reference)}
    assignments = parse_assignments(args.set)
    cfg = with_settings(cfg, explicit | assignments)
    return cfg if args.path is not None or "cftoc.path" in assignments else _default_path(cfg)


def _default_path(cfg: ClosedLoopConfig) -> ClosedLoopConfig:
    """The QP path of a run that names none (neither ``--path`` nor ``--set cftoc.path``): the
    native one for a solver that has an adapter, unless the run names solver options (those are
    the solver's own names, which only the cvxpy path takes); else cvxpy, as built. Chosen after
    every setting, so that ``--set cftoc.solver=...`` is the solver it is chosen for."""
    from study.control.cftoc import NATIVE_SOLVERS

    cftoc = cfg.controller_settings.cftoc
    if cftoc.solver in NATIVE_SOLVERS and not cftoc.solver_options:
        return cfg.with_cftoc(path="native")
    return cfg


def _cmd_run(args: argparse.Namespace) -> int:
    from study.control.cftoc import FIRST_ORDER_SOLVERS
    from study.sim.loop import run_closed_loop
    from study.sim.results import check_out, claim, write_run

    cfg = _run_config(args)
    out = Path(args.out)
    check_out(out, args.force)
    solver = cfg.controller_settings.cftoc.solver
    mpc = cfg.controller in ("mpc", "gp-mpc")
    if mpc and solver in FIRST_ORDER_SOLVERS:
        print(
            f"study run: note: {solver} is a first-order solver: on this CFTOC it can stop at its iteration "
            "limit, and the loop then applies a fallback (make bench-solvers measures how often)",
            file=sys.stderr,
        )
    with claim(out):
        check_out(out, args.force)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            result = run_closed_loop(cfg)
        write_run(result, cfg, out, replace=args.force)
    m = result.metric
    print(
        f"{cfg.controller} {cfg.scenario} {cfg.patient_name}: <70 {m('pct_lt_70'):.1f} %, "
        f"70-180 {m('pct_70_180'):.1f} %, mean {m('mean'):.1f}, "
        f"SD {m('sd'):.1f} mg/dl; overnight <70 {m('pct_lt_70', 'overnight'):.1f} %; "
        f"commands: {', '.join(f'{k} {v:.1f} %' for k, v in result.command_shares.items())} "
        f"({result.wall_time_s:.1f} s) -> {out}"
    )
    own = result.command_shares.get("cftoc", 0.0)
    if mpc and own < OWN_COMMAND_PCT:
        print(
            f"study run: note: the CFTOC's own command on {own:.1f} % of ticks with {solver} (fewer than "
            f"{OWN_COMMAND_PCT:g} %); the rest are fallbacks (command_source in trace.csv)",
            file=sys.stderr,
        )
    return 0


def _cmd_sweep(args: argparse.Namespace) -> int:
    from study.common.settings import parse_assignments
    from study.experiments.sweep import check_reuse, check_sweep_out, is_done, load_sweep, run_sweep
    from study.sim.results import code_version, result_key

    spec = load_sweep(args.config, parse_assignments(args.set))
    jobs = _int_arg(args.jobs, "jobs", 1, 256) if args.jobs is not None else None
    if args.dask and not (args.dask.startswith(("tcp://", "tls://")) or args.dask.startswith("local:")):
        raise InputError("dask", f"{args.dask!r}: use tcp://HOST:PORT or local:N")
    out = Path(args.out)
    check_sweep_out(out, args.resume)
    reuse = check_reuse(args.reuse)
    if args.dry_run:
        code = code_version()
        keys = [result_key(c, code=code) for c in spec.configs]
        stored = [k for k in keys if is_done(out / "runs" / k, k)]
        more = sum(any(is_done(r / "runs" / k, k) for r in reuse) for k in set(keys) - set(stored))
        print(
            f"sweep: {len(spec.configs)} runs, {len(stored)} already stored in {out}"
            + (f", {more} more in the --reuse folders" if reuse else "")
            + "; nothing run (--dry-run)"
        )
        return 0
    res = run_sweep(spec, out, jobs=jobs, dask=args.dask, reuse=reuse)
    if res["ran"]:
        timing = f"in {res['wall_s']:.1f} s (median {res['median_run_s']:.2f} s per run)"
    else:
        timing = "(nothing to run: all stored)"
    print(
        f"sweep: {res['total']} runs, {res['ran']} ran now, {res['reused']} taken from --reuse, "
        f"{res['total'] - res['ran'] - res['reused']} already stored, "
        f"{len(res['failed'])} failed {timing} -> {out}"
    )
    for key, err in res["failed"].items():
        print(f"  failed {key}: {err}")
    return 1 if res["failed"] else 0


def _cmd_settings(args: argparse.Namespace) -> int:
    from study.common.settings import describe_settings
    from study.control.mpc import ControllerConfig
    from study.safety.config import SafetyConfig
    from study.sim.profiles import PROFILES

    for line in describe_settings(ControllerConfig()) + describe_settings(SafetyConfig(), "safety."):
        print(line)
    print("controller profiles (study run --profile NAME, sweep key profile), settings beside the above:")
    for profile in PROFILES.values():
        print(
            f"  {profile.name}: {profile.summary}"
            + (f"; departures from {profile.base}:" if profile.base else "")
        )
        for d in profile.own:
            print(f"    {d.path} = {d.value!r}  ({d.reason})")
    return 0


def _cmd_scenarios(args: argparse.Namespace) -> int:
    from study.patient.sensitivity import SENSITIVITY_VARIANTS
    from study.sim.scenarios import LIBRARY

    width = max(map(len, LIBRARY))
    print("scenarios (study run --scenario NAME, sweep key scenarios):")
    for name, scenario in LIBRARY.items():
        print(f"  {name:<{width}}  {scenario.description}")
    print("sensitivity variants (study run --sensitivity NAME, sweep key sensitivity; study profiles):")
    width = max(map(len, SENSITIVITY_VARIANTS))
    for name, text in SENSITIVITY_VARIANTS.items():
        print(f"  {name:<{width}}  {text}")
    return 0


def _add_stored_run_options(sw: argparse.ArgumentParser) -> None:
    """The options of ``study sweep`` about runs already stored: --resume, --reuse, --dry-run."""
    sw.add_argument(
        "--resume",
        action="store_true",
        help="continue in a folder that already holds this sweep: runs already stored are kept and "
        "skipped (default: such a folder is refused)",
    )
    sw.add_argument(
        "--reuse",
        action="append",
        default=[],
        metavar="DIR",
        help="another sweep's folder: a run it holds with the same key (the same configuration and "
        "code) is taken from it instead of run; repeatable (default: none)",
    )
    sw.add_argument(
        "--dry-run",
        action="store_true",
        help="check the file and --out, count the runs and those already stored, run nothing",
    )


def _add_sweep(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    sw = sub.add_parser(
        "sweep",
        help="run a sweep file (TOML) locally in processes or on a Dask cluster",
        description="Run every configuration of a sweep file; each run is stored under its key as soon "
        "as it ends, so an interrupted sweep resumes (--resume) and a rerun recomputes nothing.",
    )
    sw.add_argument("config", help="sweep file, e.g. experiments/population.toml")
    sw.add_argument(
        "--jobs",
        default=None,
        help="local worker processes, 1-256 (default: $JOBS, else the number of cores)",
    )
    sw.add_argument(
        "--dask",
        default=None,
        metavar="ADDRESS",
        help="run on a Dask cluster: tcp://HOST:PORT, or local:N for a local cluster of N workers "
        "(default: local processes, see --jobs)",
    )
    sw.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="SECTION.FIELD=VALUE",
        help="controller setting for every run, applied after the file's tables; repeatable "
        "(names as for study run --set; default: none)",
    )
    sw.add_argument("--out", required=True, metavar="DIR", help="results folder, created with its parents")
    _add_stored_run_options(sw)
    sw.set_defaults(func=_cmd_sweep)
    st = sub.add_parser(
        "settings",
        help="list every controller setting of --set / sweep tables, with its type and default",
        description="List every field settable with `study run --set SECTION.FIELD=VALUE` or a sweep "
        "file's [SECTION] table, with its type and default value.",
    )
    st.set_defaults(func=_cmd_settings)
    sc = sub.add_parser(
        "scenarios",
        help="list the scenarios of study run --scenario and sweeps, and the sensitivity variants",
        description="List every scenario of the library with its one-line description, then the "
        "insulin-sensitivity variants that can be crossed with any of them.",
    )
    sc.set_defaults(func=_cmd_scenarios)


def add_run_commands(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Register ``study run``, ``study sweep`` and ``study settings``."""
    _add_sweep(sub)
    run = sub.add_parser(
        "run",
        help="closed-loop run (paper section V): MPC, GP-MPC, basal-bolus, oref0 or oref1",
        description="One closed-loop run: writes trace.csv, metrics.csv and run.json into --out.",
    )
    _add_scenario_options(run)
    _add_controller_options(run)
    run.add_argument(
        "--out",
        required=True,
        metavar="DIR",
        help="output folder (trace.csv, metrics.csv, run.json), created with its parents; "
        "a folder that already holds a run is refused unless --force",
    )
    run.add_argument(
        "--force", action="store_true", help="replace the run already in --out (default: refuse)"
    )
    run.set_defaults(func=_cmd_run)


def _add_scenario_options(run: argparse.ArgumentParser) -> None:
    add_patient_options(run, required=False)
    run.add_argument(
        "--controller",
        choices=["mpc", "gp-mpc", "basal-bolus", "oref0", "oref1"],
        required=True,
        help="mpc (the paper's MPC), gp-mpc, basal-bolus (standard therapy: basal, CR meal boluses "
        "and a correction above 150 mg/dl at meals), oref0 (OpenAPS's algorithm, temp basals; needs "
        "Node and oref0: make node_modules/.installed) or oref1 (oref0 with super micro-boluses and "
        "unannounced-meal detection); required",
    )
    run.add_argument(
        "--scenario",
        default="paper",
        help="meals and announcements: paper (the paper's announced meals), paper-unannounced, random, "
        "everyday, carb-errors, missed-bolus, late-bolus or fasting; `study scenarios` describes each "
        "(default paper)",
    )
    run.add_argument(
        "--seed",
        default="1",
        help="seed of the CGM noise, random meals and faults, a whole number >= 0 (default 1)",
    )
    run.add_argument(
        "--days",
        default="7",
        help="length in whole days, 1-365; the paper scenarios have at most 7 (default 7)",
    )
    run.add_argument(
        "--sensitivity",
        default="paper",
        help="k_IS profile: a name from study profiles (the variants of study scenarios: paper, "
        "constant, paper-strong) or a CSV file hour,k_is (default paper)",
    )
    run.add_argument(
        "--cgm-noise",
        choices=["on", "off"],
        default="on",
        help="CGM noise on (seeded by --seed) or off (the true glucose); default on",
    )
    run.add_argument(
        "--faults",
        default="none",
        metavar="SPEC",
        help=f"faults injected at seeded times: KIND=COUNT,... or all=COUNT; kinds: {FAULT_KINDS} "
        "(default none)",
    )


def _add_controller_options(run: argparse.ArgumentParser) -> None:
    _add_cftoc_options(run)
    _add_meal_and_safety_options(run)
    run.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="SECTION.FIELD=VALUE",
        help=f"any controller setting, applied after the options above; repeatable. Sections: {SECTIONS}. "
        "`study settings` lists every field with its type and default, e.g. --set cftoc.N=12",
    )


def _add_cftoc_options(run: argparse.ArgumentParser) -> None:
    from study.sim.profiles import DEFAULT_PROFILE, PROFILES

    run.add_argument(
        "--profile",
        choices=list(PROFILES),
        default=DEFAULT_PROFILE,
        help="controller profile of the MPC and GP-MPC: "
        + "; ".join(f"{p.name} ({p.summary})" for p in PROFILES.values())
        + f"; `study settings` lists each departure (default {DEFAULT_PROFILE}). The options below "
        "and --set are applied after it",
    )
    run.add_argument(
        "--solver",
        default="PIQP",
        help="QP solver: CLARABEL, PIQP, PROXQP, OSQP, DAQP or any cvxpy solver installed (default PIQP, "
        "the study's: the same closed loop as CLARABEL, tested)",
    )
    run.add_argument(
        "--path",
        choices=["cvxpy", "native"],
        default=None,
        help="QP path: the native fast path compiled from the cvxpy problem (the default for the five "
        "solvers above: several times faster, and a run that finds its compiled problem cached never "
        "imports cvxpy) or through cvxpy (the default for any other solver, and where --set names "
        "cftoc.solver_options, which are the solver's own option names)",
    )
    run.add_argument(
        "--terminal",
        choices=["soft", "hard"],
        default="soft",
        help="terminal condition: soft exact-L1 penalty (default) or the paper's hard y_N = 0",
    )
    run.add_argument(
        "--reference",
        default=None,
        help="glucose set point in mg/dl, 40-300, or gb for the patient's fasting glucose (default: "
        "the profile's; gb, the paper's rule, in the paper profile)",
    )
    run.add_argument(
        "--model",
        choices=["identified", "identified-nonlinear", "paper", "per-patient"],
        default="identified",
        help="controller model: identified (the Lunze structure fitted to this patient's input-output "
        "data, as the paper did for its patient; default), paper (the matrices printed in the paper, "
        "which belong to its own simulator's patient 1), per-patient (the printed ones with the "
        "insulin input scaled to this patient's insulin gain) or identified-nonlinear (the identified "
        "reduced nonlinear variant in the filter, its linearisation in the CFTOC, as the paper has "
        "them)",
    )


def _add_meal_and_safety_options(run: argparse.ArgumentParser) -> None:
    run.add_argument(
        "--meal-size",
        choices=["paper", "weight"],
        default="paper",
        help="the scenario's meal sizes as they are (paper, an adult's; default) or scaled by body "
        "weight over the mean adult weight (weight)",
    )
    run.add_argument(
        "--safety",
        choices=["on", "off"],
        default="on",
        help="safety layer (sensor guard, low-glucose and 6-h forecast suspend, insulin-on-board and "
        "hourly limits): on (default) or off (the paper's controller)",
    )
    run.add_argument(
        "--split-bolus",
        default="1",
        metavar="FRACTION",
        help="fraction of each meal bolus given at once, 0.01-1, the rest after a confirmed rise "
        "(default 1: all at once; needs --safety on)",
    )
    run.add_argument(
        "--bolus-floor",
        default="off",
        metavar="MG_DL",
        help="gate meal boluses so that without food glucose stays above this, 40-300 mg/dl, or off "
        "(default off; the campaign uses 70; needs --safety on)",
    )
