"""Sweeps: every combination of patients x controllers x scenarios x seeds x solvers x profiles,
run in local processes or on a Dask cluster, each stored at once under its configuration hash.

A sweep is a TOML file with one ``[sweep]`` table (see ``experiments/population.toml``). Unknown
keys and bad values are an :class:`~study.common.errors.InputError` naming the key. ``run_sweep`` skips
runs whose folder already holds a complete result with the same key, so an interrupted sweep
resumes where it stopped and a rerun recomputes nothing; results are the same whichever executor
ran them, because each run is a deterministic function of its configuration.
"""

from __future__ import annotations

import itertools
import json
import os
import sys
import tempfile
import time
import tomllib
import warnings
from collections.abc import Callable, Iterable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from study.common.errors import InputError
from study.control.mpc import ControllerConfig
from study.patient.patients import patient_names
from study.patient.sensitivity import load_profile
from study.safety.layer import SafetyConfig
from study.sim.faults import FaultSpec
from study.sim.loop import ClosedLoopConfig, run_closed_loop
from study.sim.results import result_key, write_run
from study.sim.scenario import SCENARIOS

KEYS = {
    "patients", "controllers", "scenarios", "seeds", "solvers", "days", "sensitivity", "reference",
    "model", "path", "safety", "faults", "bolus_floor", "bolus_split",
}  # fmt: skip
GROUPS = ("adolescent", "adult", "child")
FILES = ("trace.csv", "metrics.csv", "run.json")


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


def parse_sweep(text: str, source: str = "sweep") -> SweepSpec:
    """Parse a sweep TOML document (see module docstring)."""
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(source, f"not valid TOML: {exc}") from None
    if set(doc) != {"sweep"}:
        raise InputError(source, f"expected exactly one [sweep] table, found {sorted(doc) or 'none'}")
    table = doc["sweep"]
    unknown = set(table) - KEYS
    if unknown:
        raise InputError(f"sweep.{sorted(unknown)[0]}", f"unknown key; allowed: {', '.join(sorted(KEYS))}")
    patients = _patients(table.get("patients", "all"))
    controllers = _list(table, "controllers", ["mpc", "gp-mpc"], str)
    for c in controllers:
        if c not in ("mpc", "gp-mpc"):
            raise InputError("sweep.controllers", f"{c!r}: allowed are mpc, gp-mpc")
    scenarios = _list(table, "scenarios", ["paper"], str)
    for s in scenarios:
        if s not in SCENARIOS:
            raise InputError("sweep.scenarios", f"{s!r}: allowed are {', '.join(SCENARIOS)}")
    seeds = _list(table, "seeds", [1], int)
    if any(s < 0 for s in seeds):
        raise InputError("sweep.seeds", "seeds must be >= 0")
    solvers = [s.upper() for s in _list(table, "solvers", ["CLARABEL"], str)]
    days = table.get("days", 7)
    if not (isinstance(days, int) and not isinstance(days, bool) and 1 <= days <= 365):
        raise InputError("sweep.days", f"{days!r}: a whole number of days in [1, 365]")
    profiles = _list(table, "sensitivity", ["paper"], str)
    for p in profiles:
        load_profile(p)
    reference = table.get("reference", "gb")
    if reference == "gb":
        ref: float | None = None
    elif isinstance(reference, int | float) and not isinstance(reference, bool) and 40 <= reference <= 300:
        ref = float(reference)
    else:
        raise InputError("sweep.reference", f"{reference!r}: 'gb' or a glucose in [40, 300] mg/dl")
    model = table.get("model", "paper")
    if model not in ("paper", "per-patient"):
        raise InputError("sweep.model", f"{model!r}: allowed are paper, per-patient")
    path = table.get("path", "cvxpy")
    if path not in ("cvxpy", "native"):
        raise InputError("sweep.path", f"{path!r}: allowed are cvxpy, native")
    safety = table.get("safety", False)
    if not isinstance(safety, bool):
        raise InputError("sweep.safety", f"{safety!r}: true or false")
    floor = table.get("bolus_floor", "off")
    if floor == "off":
        floor = 0.0
    elif not (isinstance(floor, int | float) and not isinstance(floor, bool) and 40 <= floor <= 300):
        raise InputError("sweep.bolus_floor", f"{floor!r}: 'off' or a glucose in [40, 300] mg/dl")
    elif not safety:
        raise InputError("sweep.bolus_floor", "the bolus gate is part of the safety layer: set safety = true")
    split = table.get("bolus_split", 1.0)
    if not (isinstance(split, int | float) and not isinstance(split, bool) and 0.01 <= split <= 1.0):
        raise InputError("sweep.bolus_split", f"{split!r}: the fraction given at once, in [0.01, 1]")
    if split < 1.0 and not safety:
        raise InputError("sweep.bolus_split", "the split is part of the safety layer: set safety = true")
    fault_specs = [FaultSpec.parse(f) for f in _list(table, "faults", ["none"], str)]
    import cvxpy as cp

    for s in solvers:
        if s not in cp.installed_solvers():
            raise InputError("sweep.solvers", f"{s!r}: installed are {', '.join(cp.installed_solvers())}")
    safety_cfg = SafetyConfig(
        enabled=safety, bolus_fasting_floor_mg_dl=float(floor), bolus_upfront_fraction=float(split)
    )
    settings = ControllerConfig(reference_mg_dl=ref, model=model)
    configs = []
    for patient, controller, scenario, seed, solver, profile, faults in itertools.product(
        patients, controllers, scenarios, seeds, solvers, profiles, fault_specs
    ):
        if scenario != "random" and days > 7:
            raise InputError("sweep.days", f"{days}: the {scenario} scenario has at most 7 days")
        configs.append(
            ClosedLoopConfig(
                patient=patient,
                controller=controller,
                scenario=scenario,
                seed=seed,
                days=days,
                sensitivity=profile,
                controller_settings=replace(
                    settings, cftoc=replace(settings.cftoc, solver=solver, path=path)
                ),
                safety=safety_cfg,
                faults=faults,
            )
        )
    return SweepSpec(tuple(configs))


def load_sweep(path: str | Path) -> SweepSpec:
    """Read and parse a sweep file."""
    p = Path(path)
    try:
        text = p.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError("config", f"cannot read {p}: {exc}") from None
    return parse_sweep(text, str(p))


def is_done(folder: Path, key: str) -> bool:
    """Whether ``folder`` holds a complete result with ``key``."""
    try:
        return json.loads((folder / "run.json").read_text()).get("key") == key and all(
            (folder / f).is_file() for f in FILES
        )
    except (OSError, ValueError):
        return False


def execute(cfg: ClosedLoopConfig, out: str) -> tuple[str, str, float]:
    """Run one configuration and store it under ``out/runs/<key>`` (atomically: a temporary folder
    renamed into place). Returns ``(key, error or "", wall seconds)``. Runs in a worker process."""
    key = result_key(cfg)
    runs = Path(out) / "runs"
    folder = runs / key
    if is_done(folder, key):
        return key, "", 0.0
    t0 = time.perf_counter()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            result = run_closed_loop(cfg)
        runs.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{key}.", dir=runs))
        write_run(result, cfg, tmp)
        meta = json.loads((tmp / "run.json").read_text())
        meta["key"] = key
        (tmp / "run.json").write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n")
        if folder.exists():  # an incomplete earlier attempt
            for f in folder.iterdir():
                f.unlink()
            folder.rmdir()
        os.replace(tmp, folder)
    except Exception as exc:
        return key, f"{type(exc).__name__}: {exc}", time.perf_counter() - t0
    return key, "", time.perf_counter() - t0


class Progress:
    """One line for the whole sweep: done/total, failures, ETA. Silent when not on a terminal or in CI."""

    def __init__(self, total: int, stream: Any = sys.stderr) -> None:
        self.total, self.done, self.failed = total, 0, 0
        self.t0 = time.perf_counter()
        self.stream = stream
        self.live = stream.isatty() and not os.environ.get("CI")

    def update(self, failed: bool) -> None:
        self.done += 1
        self.failed += int(failed)
        if self.live:
            el = time.perf_counter() - self.t0
            eta = el / self.done * (self.total - self.done)
            self.stream.write(f"\r[sweep] {self.done}/{self.total} done, {self.failed} failed, "
                              f"{el:5.0f} s elapsed, ETA {eta:4.0f} s")  # fmt: skip
            self.stream.flush()

    def close(self) -> None:
        if self.live:
            self.stream.write("\n")


Report = Callable[[str, str, float], None]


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


def run_sweep(
    spec: SweepSpec, out: str | Path, jobs: int | None = None, dask: str | None = None
) -> dict[str, Any]:
    """Run every configuration of ``spec`` not yet stored in ``out``; write ``out/sweep.json`` and
    ``out/summary.csv``. Returns counts and the failures."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    keys = [result_key(c) for c in spec.configs]
    todo = [c for c, k in zip(spec.configs, keys, strict=True) if not is_done(out / "runs" / k, k)]
    progress = Progress(len(todo))
    failures: dict[str, str] = {}
    walls: dict[str, float] = {}

    def report(key: str, err: str, wall: float) -> None:
        if err:
            failures[key] = err
        walls[key] = wall
        progress.update(bool(err))

    t0 = time.perf_counter()
    if todo:
        if dask:
            _dask(todo, str(out), dask, report)
        else:
            _local(todo, str(out), jobs or os.cpu_count() or 1, report)
    progress.close()
    wall = time.perf_counter() - t0
    index = [{"key": k, **_labels(c)} for c, k in zip(spec.configs, keys, strict=True)]
    (out / "sweep.json").write_text(json.dumps(index, indent=1) + "\n")
    write_summary(out, index)
    ran = sorted(v for v in walls.values() if v > 0)
    median = ran[len(ran) // 2] if ran else 0.0
    return {
        "total": len(spec.configs),
        "ran": len(todo),
        "failed": failures,
        "wall_s": wall,
        "median_run_s": median,
    }


def _labels(cfg: ClosedLoopConfig) -> dict[str, Any]:
    faults = ",".join(f"{k}={n}" for k, n in cfg.faults.counts) or "none"
    return {
        "patient": cfg.patient, "controller": cfg.controller, "scenario": cfg.scenario, "seed": cfg.seed,
        "solver": cfg.controller_settings.cftoc.solver, "sensitivity": cfg.sensitivity, "days": cfg.days,
        "faults": faults,
    }  # fmt: skip


def write_summary(out: Path, index: list[dict[str, Any]]) -> None:
    """``summary.csv``: one row per stored run with its labels and every metric (window:metric)."""
    import pandas as pd

    from study.common.atomic import write_csv

    rows = []
    for entry in index:
        folder = out / "runs" / entry["key"]
        if not (folder / "metrics.csv").is_file():
            continue
        m = pd.read_csv(folder / "metrics.csv")
        rows.append(entry | {f"{w}:{k}": v for w, k, v in zip(m.window, m.metric, m.value, strict=True)})
    write_csv(pd.DataFrame(rows), out / "summary.csv")
