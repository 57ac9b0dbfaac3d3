"""Sweeps: every combination of patients x controllers x scenarios x seeds x solvers x profiles,
run in local processes or on a Dask cluster, each stored at once under its configuration hash.

A sweep is a TOML file with one ``[sweep]`` table (see ``experiments/population.toml``) and,
optionally, tables named after the sections of the controller's configuration (``[cftoc]``,
``[gp]``, ``[filter]``, ``[training]``, ``[safety]``, ``[oref]`` for oref0 / oref1) whose keys are
the fields of those dataclasses, applied to every run
(:func:`study.common.settings.apply_settings`; the same names as ``study run --set``). Unknown
keys and bad values are an :class:`~study.common.errors.InputError` naming the key. ``run_sweep`` skips
runs whose folder already holds a complete result with the same key, so an interrupted sweep
resumes where it stopped and a rerun recomputes nothing; results are the same whichever executor
ran them, because each run is a deterministic function of its configuration.
"""

from __future__ import annotations

import itertools
import json
import os
import shutil
import sys
import time
import tomllib
import warnings
from collections import Counter
from collections.abc import Callable, Iterable, Mapping
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, TextIO

from study.common.atomic import make_folder, write_json
from study.common.errors import InputError
from study.common.progress import Progress
from study.common.settings import flatten
from study.common.workers import default_jobs
from study.control.cftoc import solver_problem
from study.control.mpc import MODELS
from study.patient.patients import patient_names
from study.patient.sensitivity import load_profile
from study.safety.layer import SafetyConfig
from study.sim.faults import FaultSpec
from study.sim.loop import MEAL_SIZES, ClosedLoopConfig, controller_names, run_closed_loop
from study.sim.profiles import DEFAULT_PROFILE, PROFILE_NAMES, apply_profile, with_settings
from study.sim.results import claim, code_version, result_key, stored_key, write_run
from study.sim.scenarios import SCENARIOS, get_scenario

KEYS = {
    "patients", "controllers", "scenarios", "seeds", "solvers", "days", "sensitivity", "reference",
    "model", "path", "safety", "faults", "bolus_floor", "bolus_split", "meal_sizes", "profile",
}  # fmt: skip
GROUPS = ("adolescent", "adult", "child")
#: tables of a sweep file besides [sweep]: the sections of ``ControllerConfig``
SECTIONS = ("cftoc", "gp", "filter", "training", "safety", "oref")
#: what a sweep's folder holds (``timing``: each run's wall time and time per block, ``<key>.json``)
SWEEP_FILES = ("sweep.json", "summary.csv", "runs", "timing")


@dataclass(frozen=True)
class SweepSpec:
    """A parsed sweep: the configurations of all its runs, in a fixed order."""

    configs: tuple[ClosedLoopConfig, ...]


def _list(table: dict[str, Any], key: str, default: list[Any], kind: type | tuple[type, ...]) -> list[Any]:
    value = table.get(key, default)
    if not isinstance(value, list):
        value = [value]
    if not value or not all((isinstance(v, kind) and not isinstance(v, bool)) or kind is bool for v in value):
        raise InputError(
            f"sweep.{key}", f"{value!r}: expected a non-empty list of {getattr(kind, '__name__', kind)}"
        )
    return value


def _choices(table: dict[str, Any], key: str, default: list[str], allowed: Iterable[str]) -> list[str]:
    values = _list(table, key, default, str)
    allowed = tuple(allowed)
    for v in values:
        if v not in allowed:
            raise InputError(f"sweep.{key}", f"{v!r}: allowed are {', '.join(allowed)}")
    return values


def _patients(value: Any) -> list[str]:
    names = patient_names()
    if value == "all":
        return names
    items = value if isinstance(value, list) else [value]
    out: list[str] = []
    for item in items:
        if not isinstance(item, str):
            raise InputError("sweep.patients", f"{item!r}: names, groups or 'all'")
        if item in GROUPS:
            out += [n for n in names if n.startswith(item + "#")]
        elif item in names:
            out.append(item)
        else:
            raise InputError(
                "sweep.patients", f"{item!r}: not a patient name, group ({', '.join(GROUPS)}) or 'all'"
            )
    if not out:
        raise InputError("sweep.patients", "no patients selected")
    return list(dict.fromkeys(out))


def _is_number(value: Any, lo: float, hi: float) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and lo <= value <= hi


def _read(text: str, source: str) -> tuple[dict[str, Any], dict[str, Any]]:
    """The ``[sweep]`` table and the controller settings (dotted paths) of the other tables."""
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(source, f"not valid TOML: {exc}") from None
    if "sweep" not in doc:
        raise InputError(source, f"expected a [sweep] table, found {sorted(doc) or 'none'}")
    for name, value in doc.items():
        if name != "sweep" and (name not in SECTIONS or not isinstance(value, dict)):
            raise InputError(name, f"unknown table; allowed: sweep, {', '.join(SECTIONS)}")
    table = doc["sweep"]
    unknown = set(table) - KEYS
    if unknown:
        raise InputError(f"sweep.{sorted(unknown)[0]}", f"unknown key; allowed: {', '.join(sorted(KEYS))}")
    return table, flatten({k: v for k, v in doc.items() if k != "sweep"})


def _axes(table: dict[str, Any]) -> dict[str, list[Any]]:
    """The sweep's axes, in the order of the product: patients x controllers x scenarios x seeds
    x solvers x profiles x faults."""
    seeds = _list(table, "seeds", [1], int)
    if any(s < 0 for s in seeds):
        raise InputError("sweep.seeds", "seeds must be >= 0")
    solvers = [s.upper() for s in _list(table, "solvers", ["CLARABEL"], str)]
    for s in solvers:
        problem = solver_problem(s)
        if problem is not None:
            raise InputError("sweep.solvers", problem)
    profiles = _list(table, "sensitivity", ["paper"], str)
    for p in profiles:
        load_profile(p)
    return {
        "patient": _patients(table.get("patients", "all")),
        "controller": _choices(table, "controllers", ["mpc", "gp-mpc"], controller_names()),
        "scenario": _choices(table, "scenarios", ["paper"], SCENARIOS),
        "seed": seeds,
        "solver": solvers,
        "sensitivity": profiles,
        "faults": [FaultSpec.parse(f) for f in _list(table, "faults", ["none"], str)],
        "meal_size": _choices(table, "meal_sizes", ["paper"], MEAL_SIZES),
        "profile": _choices(table, "profile", [DEFAULT_PROFILE], PROFILE_NAMES),
    }


def _safety(table: dict[str, Any]) -> SafetyConfig:
    safety = table.get("safety", False)
    if not isinstance(safety, bool):
        raise InputError("sweep.safety", f"{safety!r}: true or false")
    floor = table.get("bolus_floor", "off")
    if floor == "off":
        floor = 0.0
    elif not _is_number(floor, 40, 300):
        raise InputError("sweep.bolus_floor", f"{floor!r}: 'off' or a glucose in [40, 300] mg/dl")
    elif not safety:
        raise InputError("sweep.bolus_floor", "the bolus gate is part of the safety layer: set safety = true")
    split = table.get("bolus_split", 1.0)
    if not _is_number(split, 0.01, 1.0):
        raise InputError("sweep.bolus_split", f"{split!r}: the fraction given at once, in [0.01, 1]")
    if split < 1.0 and not safety:
        raise InputError("sweep.bolus_split", "the split is part of the safety layer: set safety = true")
    return SafetyConfig(
        enabled=safety, bolus_fasting_floor_mg_dl=float(floor), bolus_upfront_fraction=float(split)
    )


def _settings(table: dict[str, Any]) -> dict[str, Any]:
    """The controller settings the ``[sweep]`` table gives explicitly (dotted paths), applied
    after the run's profile."""
    out: dict[str, Any] = {}
    if "reference" in table:
        reference = table["reference"]
        if reference == "gb":
            out["reference_mg_dl"] = None
        elif _is_number(reference, 40, 300):
            out["reference_mg_dl"] = float(reference)
        else:
            raise InputError("sweep.reference", f"{reference!r}: 'gb' or a glucose in [40, 300] mg/dl")
    if "model" in table:
        if table["model"] not in MODELS:
            raise InputError("sweep.model", f"{table['model']!r}: allowed are {', '.join(MODELS)}")
        out["model"] = table["model"]
    return out


def parse_sweep(text: str, source: str = "sweep", overrides: Mapping[str, Any] | None = None) -> SweepSpec:
    """Parse a sweep TOML document (see module docstring); ``overrides`` (dotted paths, e.g. from
    ``study sweep --set``) are applied after the file's tables."""
    table, tables = _read(text, source)
    axes = _axes(table)
    if "cftoc.solver" in {**tables, **(overrides or {})}:
        raise InputError("cftoc.solver", "a sweep's solvers are its sweep.solvers axis")
    days = table.get("days", 7)
    if not (isinstance(days, int) and not isinstance(days, bool) and 1 <= days <= 365):
        raise InputError("sweep.days", f"{days!r}: a whole number of days in [1, 365]")
    path = table.get("path", "cvxpy")
    if path not in ("cvxpy", "native"):
        raise InputError("sweep.path", f"{path!r}: allowed are cvxpy, native")
    for name in axes["scenario"]:
        try:
            get_scenario(name).check_days(days)
        except InputError as exc:
            raise InputError("sweep.days", str(exc).removeprefix("days: ")) from None
    base = ClosedLoopConfig(scenario=axes["scenario"][0], days=days, safety=_safety(table))
    explicit = {**_settings(table), **tables}
    with_settings(with_settings(base, explicit), overrides or {})  # refused here, once, if wrong
    solvers = axes.pop("solver")
    for s in solvers:
        base.with_cftoc(solver=s, path=path)  # each solver checked once
    configs: dict[str, ClosedLoopConfig] = {}
    for solver, combo in itertools.product(solvers, itertools.product(*axes.values())):
        labels = dict(zip(axes, combo, strict=True))
        profile = labels.pop("profile")
        cfg = apply_profile(replace(base, **labels), profile)
        cfg = with_settings(with_settings(cfg, explicit), overrides or {}).with_cftoc(
            solver=solver, path=path
        )
        # a baseline is the same run under every profile (study.sim.profiles): run it once
        configs.setdefault(repr(cfg), cfg)
    return SweepSpec(tuple(configs.values()))


def load_sweep(path: str | Path, overrides: Mapping[str, Any] | None = None) -> SweepSpec:
    """Read and parse a sweep file (``overrides`` as for :func:`parse_sweep`)."""
    p = Path(path)
    try:
        text = p.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError("config", f"cannot read {p}: {exc}") from None
    return parse_sweep(text, str(p), overrides)


def is_done(folder: Path, key: str) -> bool:
    """Whether ``folder`` holds a complete result with ``key``."""
    return stored_key(folder) == key


def check_sweep_out(out: Path, resume: bool) -> None:
    """Refuse ``out`` if it is not a folder, holds anything but a sweep, or holds a sweep and
    ``resume`` is not set (:class:`InputError`, field ``out``)."""
    if out.exists() and not out.is_dir():
        raise InputError("out", f"{out} exists and is not a folder")
    if not out.is_dir():
        return
    names = {p.name for p in out.iterdir()}
    others = sorted(names - set(SWEEP_FILES))
    if others:
        raise InputError(
            "out",
            f"{out} holds files that are not a sweep's ({', '.join(others[:3])}): choose another folder",
        )
    if names and not resume:
        raise InputError(
            "out", f"{out} already holds a sweep: pass --resume to continue it, or choose another folder"
        )


def execute(cfg: ClosedLoopConfig, out: str) -> tuple[str, str, float]:
    """Run one configuration and store it under ``out/runs/<key>`` (:func:`study.sim.results.write_run`:
    atomic, a temporary folder renamed into place, replacing an incomplete earlier attempt).
    Its wall time and time per block (s) go to ``out/timing/<key>.json``, beside the run rather than
    in it, because they measure the machine and the run's files do not.
    Returns ``(key, error or "", wall seconds)``. Runs in a worker process."""
    key = result_key(cfg)
    folder = Path(out) / "runs" / key
    if is_done(folder, key):
        return key, "", 0.0
    t0 = time.perf_counter()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            result = run_closed_loop(cfg)
        write_run(result, cfg, folder, replace=True)
        wall = time.perf_counter() - t0
        timing = {"controller": cfg.controller, "wall_s": wall, "phase_time_s": result.phase_time_s}
        make_folder(Path(out) / "timing")
        write_json(timing, Path(out) / "timing" / f"{key}.json")
    except Exception as exc:
        return key, f"{type(exc).__name__}: {exc}", time.perf_counter() - t0
    return key, "", wall


Report = Callable[[str, str, float], None]


def _link_or_copy(src: str, dst: str) -> None:
    # a hard link where the file system allows it: a week's trace is half a megabyte, and a run's
    # files are never changed in place (write_run replaces the folder), so a link is a copy
    try:
        os.link(src, dst)
    except OSError:
        shutil.copy2(src, dst)


def check_reuse(folders: Iterable[str | Path]) -> list[Path]:
    """The folders of ``--reuse``, each a sweep's folder (with its ``runs``), or
    :class:`InputError` naming the field ``reuse``."""
    out = []
    for folder in map(Path, folders):
        if not (folder / "runs").is_dir():
            raise InputError("reuse", f"{folder}: not a sweep's folder (it has no runs/)")
        out.append(folder)
    return out


def _put_timing(source: Path, out: Path, key: str) -> None:
    """The timing record of run ``key`` from the sweep folder ``source`` into ``out``'s, if it has
    one and ``out`` has not: into a temporary name, then renamed (never half a file, never a
    second link to the same file)."""
    timing, target = source / "timing" / f"{key}.json", out / "timing" / f"{key}.json"
    if not timing.is_file() or target.is_file():
        return
    make_folder(target.parent)
    tmp = target.with_name(f".{key}.json.reuse.tmp")
    tmp.unlink(missing_ok=True)
    _link_or_copy(str(timing), str(tmp))
    os.replace(tmp, target)


def _take(source: Path, out: Path, key: str) -> bool:
    """Copy the complete run ``key`` of the sweep folder ``source`` into ``out`` (module function
    :func:`reuse_stored`); False, with nothing left behind, if the copy fails (the run then runs)."""
    folder = out / "runs" / key
    make_folder(folder.parent)
    tmp = folder.parent / f".{key}.reuse.tmp"
    try:
        shutil.rmtree(tmp, ignore_errors=True)
        shutil.copytree(source / "runs" / key, tmp, copy_function=_link_or_copy)
        _put_timing(source, out, key)  # before the run: a run in place always has its record
        shutil.rmtree(folder, ignore_errors=True)  # an incomplete earlier attempt
        os.rename(tmp, folder)
    except OSError:
        shutil.rmtree(tmp, ignore_errors=True)
        return False
    return True


def reuse_stored(out: Path, keys: Iterable[str], reuse: Iterable[Path]) -> int:
    """Take into ``out/runs`` every run of ``keys`` that ``out`` lacks and a folder of ``reuse``
    holds complete with the same key (the same configuration and code, hence the same files),
    with its timing record; returns how many were taken. Each run arrives as a whole: copied into a
    temporary folder beside its place, its timing record put in place, then the folder renamed
    into place; a copy that fails leaves nothing and the run is run instead. A run ``out`` already
    holds gets the timing record it lacks (a reuse interrupted before it)."""
    folders = list(reuse)
    taken = 0
    for key in keys:
        source = next((r for r in folders if is_done(r / "runs" / key, key)), None)
        if is_done(out / "runs" / key, key):
            if source is not None and source.resolve() != out.resolve():
                _put_timing(source, out, key)
            continue
        if source is not None and _take(source, out, key):
            taken += 1
    return taken


def _local(configs: Iterable[ClosedLoopConfig], out: str, jobs: int, report: Report) -> None:
    with ProcessPoolExecutor(max(1, jobs)) as pool:
        futures = [pool.submit(execute, c, out) for c in configs]
        for f in as_completed(futures):
            report(*f.result())


def _dask(configs: Iterable[ClosedLoopConfig], out: str, address: str, report: Report) -> None:
    from dask.distributed import Client, LocalCluster
    from dask.distributed import as_completed as dask_completed

    cluster = None
    if address.startswith("local:"):
        try:
            n = int(address.split(":", 1)[1])
        except ValueError:
            raise InputError("dask", f"{address!r}: local:N with N workers") from None
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                               dashboard_address=None)  # fmt: skip
        client = Client(cluster)
    else:
        client = Client(address, timeout="20s")
    try:
        futures = client.map(execute, list(configs), out=out, pure=False)
        for f in dask_completed(futures):
            report(*f.result())
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def run_kind(cfg: ClosedLoopConfig) -> str:
    """What a run's time depends on most: its controller and its days (an oref1 week takes several
    times a basal-bolus week); the sweep's progress estimate counts time per kind. The QP path
    and solver are left out: a sweep file has one of each for all its runs."""
    return f"{cfg.controller}/{cfg.days}d"


def interleave(todo: list[tuple[ClosedLoopConfig, str]]) -> list[tuple[ClosedLoopConfig, str]]:
    """The runs in round-robin order over their kinds (:func:`run_kind`), each kind in its own
    order: every kind's time is seen early, so the progress estimate knows it before the kind's
    runs are the ones left. Each run is stored under its own key and ``summary.csv`` keeps the
    sweep file's order, so the order changes no result; only which runs share the machine at a
    time (and so their measured wall times) changes."""
    by_kind: dict[str, list[tuple[ClosedLoopConfig, str]]] = {}
    for item in todo:
        by_kind.setdefault(run_kind(item[0]), []).append(item)
    queues = list(by_kind.values())
    return [q[i] for i in range(max(map(len, queues), default=0)) for q in queues if i < len(q)]


def run_sweep(
    spec: SweepSpec,
    out: str | Path,
    jobs: int | None = None,
    dask: str | None = None,
    *,
    reuse: Iterable[str | Path] = (),
    stream: TextIO = sys.stderr,
) -> dict[str, Any]:
    """Run every configuration of ``spec`` not yet stored in ``out`` (created with its parents;
    held with :func:`study.sim.results.claim` so that two sweeps cannot write into it at once);
    write ``out/sweep.json`` and ``out/summary.csv``; progress goes to ``stream``. Returns counts
    (``reused``: runs taken from the sweep folders ``reuse`` by :func:`reuse_stored`, not run) and
    the failures."""
    out = Path(out)
    folders = check_reuse(reuse)
    with claim(out):
        make_folder(out)
        code = code_version()  # once for every key: the package as it is when the sweep starts
        keys = [result_key(c, code=code) for c in spec.configs]
        reused = reuse_stored(out, keys, folders)
        todo = interleave([(c, k) for c, k in zip(spec.configs, keys, strict=True)
                           if not is_done(out / "runs" / k, k)])  # fmt: skip
        kind_of = {k: run_kind(c) for c, k in todo}
        workers = None if dask else jobs or default_jobs()  # a cluster's size is not known here
        progress = Progress(len(todo), "sweep", stream=stream, kinds=Counter(kind_of[k] for _, k in todo),
                            workers=workers)  # fmt: skip
        failures: dict[str, str] = {}
        walls: dict[str, float] = {}

        def report(key: str, err: str, wall: float) -> None:
            if err:
                failures[key] = err
            walls[key] = wall
            progress.update(failed=bool(err), note=key, kind=kind_of.get(key), item_s=wall)

        t0 = time.perf_counter()
        if todo:
            configs = [c for c, _ in todo]
            if dask:
                _dask(configs, str(out), dask, report)
            else:
                _local(configs, str(out), jobs or default_jobs(), report)
        progress.close()
        wall = time.perf_counter() - t0
        index = [
            {"key": k, **_labels(c), "failure_reason": failures.get(k, "")}
            for c, k in zip(spec.configs, keys, strict=True)
        ]
        write_json(index, out / "sweep.json")
        write_summary(out, index)
    ran = sorted(v for v in walls.values() if v > 0)
    return {
        "total": len(spec.configs),
        "reused": reused,
        "ran": len(todo),
        "failed": failures,
        "wall_s": wall,
        "median_run_s": ran[len(ran) // 2] if ran else float("nan"),
    }


def _labels(cfg: ClosedLoopConfig) -> dict[str, Any]:
    faults = ",".join(f"{k}={n}" for k, n in cfg.faults.counts) or "none"
    return {
        "patient": cfg.patient_name, "controller": cfg.controller, "scenario": cfg.scenario, "seed": cfg.seed,
        "solver": cfg.controller_settings.cftoc.solver, "sensitivity": cfg.sensitivity, "days": cfg.days,
        "faults": faults, "model": cfg.controller_settings.model, "meal_size": cfg.meal_size,
        "profile": cfg.profile,
    }  # fmt: skip


def write_summary(out: Path, index: list[dict[str, Any]]) -> None:
    """``summary.csv``: one row per run with its labels, ``failure_reason`` (empty if it ran) and
    every metric (``window:metric``; empty for a failed run)."""
    import pandas as pd

    from study.common.atomic import write_csv

    rows = []
    for entry in index:
        folder = out / "runs" / entry["key"]
        if not (folder / "metrics.csv").is_file():
            rows.append(entry | {"failure_reason": entry["failure_reason"] or "not stored"})
            continue
        m = pd.read_csv(folder / "metrics.csv")
        shares = json.loads((folder / "run.json").read_text()).get("command_shares", {})
        rows.append(entry | {f"{w}:{k}": v for w, k, v in zip(m.window, m.metric, m.value, strict=True)}
                    | {f"commands:{k}": v for k, v in shares.items()})  # fmt: skip
    write_csv(pd.DataFrame(rows), out / "summary.csv")
