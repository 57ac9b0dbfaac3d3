"""Writing and reading the result files of a closed-loop run: the one run-folder writer.

A run folder holds ``trace.csv`` (one row per 5-min tick), ``metrics.csv`` (window, metric, value)
and ``run.json`` (full configuration, its ``key``, meals, seed, versions, commit). The same
configuration gives identical files, except the two timing columns of ``trace.csv``
(``solve_time_s``, ``solver_time_s``), which measure the machine.

:func:`write_run` is used by ``study run``, the sweep and the paper experiments alike. It writes
the three files into a temporary sibling folder and renames that into place, so a reader sees
either no run or a complete one, never a mix of two. A folder that already holds a run is only
replaced when asked (``replace=True``); :func:`claim` keeps a second process from writing into the
same folder while a first one is running.
"""

from __future__ import annotations

import contextlib
import dataclasses
import errno
import fcntl
import hashlib
import json
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

from study.common.atomic import folder_mode, make_folder, write_json, write_text
from study.common.csv_rows import csv_text
from study.common.errors import InputError
from study.common.provenance import git_commit, package_versions
from study.common.tables import read_frame
from study.control.models import STORED_KINDS, model_path, stored_fields
from study.patient.patients import table_name
from study.sim.loop import BASELINE_CONTROLLERS, OREF_CONTROLLERS, ClosedLoopConfig, ClosedLoopResult
from study.sim.metrics import METRICS_COLUMNS
from study.sim.rig import device_record
from study.sim.trace import COLUMNS

if TYPE_CHECKING:
    import pandas as pd

#: Columns that every trace must have (units and meanings: ``study.common.schema``).
TRACE_COLUMNS = (
    "time_min", "bg_mg_dl", "cgm_mg_dl", "insulin_u_per_min", "bolus_u", "cho_g", "announced_g", "k_is",
    "gp_mean_mg_dl_per_min", "gp_std_mg_dl_per_min", "train_value_mg_dl_per_min", "train_kept",
    "solver_status", "solve_time_s",
)  # fmt: skip
TIMING_COLUMNS = ("solve_time_s", "solver_time_s")
#: The files of a complete run folder.
RUN_FILES = ("trace.csv", "metrics.csv", "run.json")


#: Settings added after results were first stored, with the value every earlier run had: left out
#: of :func:`config_dict` at that value, so an earlier configuration keeps its dictionary.
ADDED_DEFAULTS = {
    ("controller_settings", "estimator"): "ukf",
    ("controller_settings", "horizon_disturbance"): "paper",
    (None, "profile"): "paper",
    ("safety", "bolus_subtract_iob"): False,
    ("controller_settings.cftoc", "Q_low"): 0.0,
    ("controller_settings.cftoc", "low_mg_dl"): 100.0,
}


def config_dict(cfg: ClosedLoopConfig) -> dict[str, Any]:
    """The configuration as plain JSON-able data.

    The patient is its name when it is the table's patient unchanged (as configurations have
    always recorded it, whether given by name or as that :class:`~study.patient.patients.Patient`),
    and all its parameters otherwise (a user's patient, or a table patient changed with
    :meth:`~study.patient.patients.Patient.replace`), so that two runs share a key only if they
    ran the same patient. A user's sensor or pump is recorded as in
    :func:`study.sim.rig.device_record` (a name, its parameters, or its class's qualified name);
    settings of :data:`ADDED_DEFAULTS` at their old value are left out.
    """
    fields = {f.name: getattr(cfg, f.name) for f in dataclasses.fields(cfg)}
    patient = cfg.patient
    fields["patient"] = (
        patient if isinstance(patient, str) else table_name(patient) or dataclasses.asdict(patient)
    )
    fields["sensor"], fields["pump"] = device_record(cfg.sensor), device_record(cfg.pump)
    raw = {k: dataclasses.asdict(v) if dataclasses.is_dataclass(v) and not isinstance(v, type) else v
           for k, v in fields.items()}  # fmt: skip
    for (section, name), old in ADDED_DEFAULTS.items():
        where = raw
        for part in [] if section is None else section.split("."):
            where = where[part]
        if where.get(name) == old:
            del where[name]
    out: dict[str, Any] = json.loads(json.dumps(raw, default=str))
    return out


#: The identified models' folder in the package (``study/data/models``), left out of
#: :func:`code_version`: a run's key takes what the run reads of its patient's file
#: (:func:`model_digest`), so that re-identifying the patients re-runs only the MPC runs whose
#: model changed, not the baselines (whose oref0 runs are most of a benchmark's cost).
MODELS_FOLDER = ("data", "models")


def code_version(root: Path | None = None) -> str:
    """SHA-256 (16 hex digits) of every file of the ``study`` package (``root``, by default the
    installed one), code and data, by path, except the identified models (:data:`MODELS_FOLDER`,
    keyed per run by :func:`model_digest`), and of the versions of Python and the numerical
    packages: everything a run executes (a run imports nothing else of the repository). The files
    are read afresh at each call (about 16 ms): a data file may change while a process lives (the
    package versions, which cannot, are read once per process); a caller that keys many runs at
    once computes it once (:func:`result_key`'s ``code``)."""
    root = Path(__file__).resolve().parent.parent if root is None else root
    h = hashlib.sha256()
    for path in sorted(p for p in root.rglob("*") if p.is_file() and "__pycache__" not in p.parts):
        if path.relative_to(root).parts[: len(MODELS_FOLDER)] == MODELS_FOLDER:
            continue
        h.update(str(path.relative_to(root)).encode())
        h.update(path.read_bytes())
    h.update(json.dumps(package_versions(), sort_keys=True).encode())
    return h.hexdigest()[:16]


def model_digest(cfg: ClosedLoopConfig) -> str | None:
    """SHA-256 (16 hex digits) of what run ``cfg`` reads of its stored identified model (a
    controller other than the baselines on the ``identified`` or ``identified-nonlinear`` model:
    the file of the patient's name, ``study.control.models.model_path``, of which
    :func:`~study.control.models.stored_fields` is the part read), ``"absent"`` if there is none
    (the run will refuse), None for a run that reads no model file. A controller registered with
    ``register_controller`` may build an MPC on the configured model, so it is keyed on it too."""
    if cfg.controller in BASELINE_CONTROLLERS or cfg.controller_settings.model not in STORED_KINDS:
        return None
    path = model_path(cfg.patient_name)
    if not path.is_file():
        return "absent"
    read = stored_fields(cfg.controller_settings.model, json.loads(path.read_text()))
    return hashlib.sha256(json.dumps(read, sort_keys=True).encode()).hexdigest()[:16]


def result_key(cfg: ClosedLoopConfig, code: str | None = None) -> str:
    """Hash (16 hex digits) of the run's full configuration and the code version, with the
    digest of the identified model the run reads (:func:`model_digest`) and, for oref0 and oref1,
    the versions of oref0 and Node that would run it
    (:func:`study.control.oref0.bridge.runtime_versions`): the name under which its results are
    stored, so that a rerun of an unchanged configuration recomputes nothing.

    Parameters
    ----------
    cfg : ClosedLoopConfig
        The run's configuration.
    code : str, optional
        :func:`code_version`, when the caller has just computed it for many keys (a sweep's 3600
        keys would otherwise read the package 3600 times, about a minute); by default computed here.

    Returns
    -------
    str
        The key.
    """
    code = code_version() if code is None else code
    content: dict[str, Any] = {"config": config_dict(cfg), "code": code}
    digest = model_digest(cfg)
    if digest is not None:
        content["model"] = digest
    if cfg.controller in OREF_CONTROLLERS:  # oref0's JavaScript and Node compute its answers
        from study.control.oref0.bridge import runtime_versions

        content["oref"] = runtime_versions()
    blob = json.dumps(content, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def stored_key(folder: Path) -> str | None:
    """The ``key`` of the complete run stored in ``folder``, or None (no run, or an incomplete one)."""
    try:
        key = json.loads((folder / "run.json").read_text()).get("key")
    except (OSError, ValueError, AttributeError):
        return None
    if not isinstance(key, str) or not all((folder / f).is_file() for f in RUN_FILES):
        return None
    return key


def holds_run(folder: Path) -> bool:
    """Whether ``folder`` holds (part of) a run: any of :data:`RUN_FILES`."""
    return folder.is_dir() and any((folder / f).exists() for f in RUN_FILES)


def check_out(folder: Path, replace: bool = False, flag: str = "--force") -> None:
    """Refuse ``folder`` as the output of a new run unless it is absent or empty, or holds only a
    run and ``replace`` is set. Raises :class:`InputError` (field ``out``) naming ``flag``."""
    if folder.exists() and not folder.is_dir():
        raise InputError("out", f"{folder} exists and is not a folder")
    if not folder.is_dir() or not any(folder.iterdir()):
        return
    others = sorted(p.name for p in folder.iterdir() if p.name not in RUN_FILES)
    if others:
        raise InputError(
            "out",
            f"{folder} holds files that are not a run's ({', '.join(others[:3])}): choose another folder",
        )
    if not replace:
        raise InputError(
            "out", f"{folder} already holds a run: pass {flag} to replace it, or choose another folder"
        )


@contextlib.contextmanager
def claim(folder: Path) -> Iterator[None]:
    """Hold an exclusive lock on ``folder`` (a lock file ``.NAME.lock`` beside it, removed when the
    claim ends and released by the system however the process ends). A second claim of the same
    folder raises :class:`InputError`; a parent that cannot be created too (field ``out``).

    The lock file is unlinked while still locked, so a claimant that opened it before the unlink
    finds, once it holds the lock, that the path no longer names its file and starts again on a
    new one: two claims never both hold the folder."""
    make_folder(folder.parent)
    lock = folder.parent / f".{folder.name}.lock"
    while True:
        fh = open(lock, "a")
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            fh.close()
            raise InputError("out", f"{folder}: another run is writing into this folder") from None
        try:
            same = os.stat(lock).st_ino == os.fstat(fh.fileno()).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        fh.close()
    try:
        yield
    finally:
        lock.unlink(missing_ok=True)
        fh.close()


def run_metadata(result: ClosedLoopResult, cfg: ClosedLoopConfig) -> dict[str, Any]:
    """The content of ``run.json``."""
    return {
        "config": config_dict(cfg),
        "key": result_key(cfg),
        "seed": cfg.seed,
        "meals": [dataclasses.asdict(m) for m in result.meals],
        "command_shares": result.command_shares,
        "controller": result.controller_record,
        "versions": package_versions(),
        "git_commit": git_commit(),
    }


def write_run(
    result: ClosedLoopResult, cfg: ClosedLoopConfig, folder: str | Path, replace: bool = False
) -> Path:
    """Write ``trace.csv``, ``metrics.csv`` and ``run.json`` as the folder ``folder`` (parents
    created), atomically: into a temporary sibling folder that is then renamed into place.

    ``replace`` False refuses a folder that already holds files (:class:`InputError`, field
    ``out``); True replaces a folder that holds a run (and only a run's files). Files and folder get
    the permissions of the user's umask. Returns the folder.
    """
    folder = Path(folder)
    check_out(folder, replace)
    make_folder(folder.parent)
    tmp = Path(tempfile.mkdtemp(prefix=f".{folder.name}.", suffix=".tmp", dir=folder.parent))
    try:
        os.chmod(tmp, folder_mode())
        # the rows as pandas would write the frames (the same bytes), without importing pandas
        write_text(csv_text(result.trace_rows, COLUMNS), tmp / "trace.csv")
        write_text(csv_text(result.metrics_rows, METRICS_COLUMNS), tmp / "metrics.csv")
        write_json(run_metadata(result, cfg), tmp / "run.json")
        _move_into_place(tmp, folder, replace)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return folder


def _move_into_place(tmp: Path, folder: Path, replace: bool) -> None:
    """Rename ``tmp`` to ``folder``; an existing run in ``folder`` is moved aside first if
    ``replace`` (rename(2) replaces an empty folder, never a non-empty one)."""
    old: Path | None = None
    if replace and holds_run(folder):
        old = folder.parent / f"{tmp.name}.old"
        os.rename(folder, old)
    try:
        os.rename(tmp, folder)
    except OSError as exc:
        if old is not None:
            os.rename(old, folder)
        if exc.errno in (errno.ENOTEMPTY, errno.EEXIST):
            raise InputError(
                "out", f"{folder} was filled by another writer meanwhile; nothing written"
            ) from None
        raise
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def read_trace(path: Path) -> pd.DataFrame:
    """Read a ``trace.csv`` and check its schema (:class:`InputError` naming the file if not)."""
    return read_frame(path, TRACE_COLUMNS, field="trace")
