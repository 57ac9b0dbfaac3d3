"""Provenance of a result: package and solver versions, git commit, machine, and the header every
report carries."""

from __future__ import annotations

import datetime as dt
import functools
import hashlib
import os
import platform
import re
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path

PACKAGES = (
    "gpmpc-study",
    "numpy",
    "scipy",
    "pandas",
    "cvxpy",
    "clarabel",
    "piqp",
    "proxsuite",
    "osqp",
    "daqp",
)


def package_versions() -> dict[str, str]:
    """Installed versions of the suite and its numerical dependencies (absent ones omitted)."""
    return dict(_package_versions())


@functools.cache
def _package_versions() -> tuple[tuple[str, str], ...]:
    # once per process: each lookup scans the installed distributions (about 5 ms), and a run asks
    # for them in its key, its metadata and its compiled QP's key
    out = [("python", platform.python_version())]
    folders = _dist_info_versions()
    for name in PACKAGES:
        version = folders.get(_normalise(name))
        if version is None:  # not installed, or not only as one dist-info folder (an egg, two)
            from importlib import metadata

            try:
                version = metadata.version(name)
            except metadata.PackageNotFoundError:
                continue
        out.append((name, version))
    return tuple(out)


def _normalise(name: str) -> str:
    """A distribution's name as the packaging specs compare names (PEP 503)."""
    return re.sub(r"[-_.]+", "-", name).lower()


def _metadata_version(folder: Path) -> str | None:
    """The ``Version`` field of an install's metadata folder (``METADATA`` of a ``.dist-info``,
    ``PKG-INFO`` of an ``.egg-info``; its header lines come first), or None."""
    for name in ("METADATA", "PKG-INFO"):
        try:
            with open(folder / name, encoding="utf-8") as fh:
                for line in fh:
                    if line.startswith("Version:"):
                        return line.removeprefix("Version:").strip()
                    if not line.strip():  # the headers end at the first empty line
                        break
        except OSError:
            continue
    return None


def _dist_info_versions(wanted: Sequence[str] = PACKAGES) -> dict[str, str | None]:
    """Normalised name -> version of each distribution installed on ``sys.path``, from the first
    ``sys.path`` folder that holds its ``.dist-info`` or ``.egg-info`` folder, as
    :mod:`importlib.metadata` finds them, read from that folder's metadata; None where that
    ``sys.path`` folder holds the name twice, which the caller then asks :mod:`importlib.metadata`
    about; only the names ``wanted`` are read. Why not that module always: importing it (and the
    email parser it reads every metadata file with) is about a twentieth of a one-day
    ``study run``; the versions are the same (tested)."""
    seen: dict[str, Path | None] = {}
    for entry in sys.path:
        if not isinstance(entry, str):
            continue
        try:
            names = os.listdir(entry or ".")
        except OSError:
            continue
        here: dict[str, list[str]] = {}
        for folder in names:
            stem, dot, kind = folder.rpartition(".")
            if dot and kind in ("dist-info", "egg-info"):
                name = stem.rpartition("-")[0] if kind == "dist-info" else stem.split("-")[0]
                here.setdefault(_normalise(name or stem), []).append(folder)
        for name, folders in here.items():
            if name not in seen:
                seen[name] = Path(entry or ".") / folders[0] if len(folders) == 1 else None
    keep = {_normalise(n) for n in wanted}
    return {
        name: None if folder is None else _metadata_version(folder)
        for name, folder in seen.items()
        if name in keep
    }


def git_commit(outputs: Path | None = None) -> str:
    """The checkout's commit, or ``unknown``. With uncommitted changes to tracked files:
    ``SHA-dirty-DIFF``, where ``DIFF`` is the first 12 hex digits of the SHA-256 of ``git diff
    HEAD``, so that a result written from a dirty tree still names the exact change it ran.

    ``outputs``: a folder of tracked files that the job being recorded writes itself (the stored
    models): its changes are the job's output, not a change to what produced it, so they are left
    out (else every record after a job's first would name the job's own earlier records).
    """
    root = Path(__file__).resolve().parent.parent
    exclude = [] if outputs is None else ["--", ".", f":(exclude){Path(outputs).resolve()}"]
    try:
        sha = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, check=True, timeout=10
        ).stdout.strip()
        argv = ["git", "diff", "HEAD", "--binary", *exclude]
        diff = subprocess.run(argv, cwd=root, capture_output=True, check=True, timeout=30).stdout
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return sha + (f"-dirty-{hashlib.sha256(diff).hexdigest()[:12]}" if diff else "")


def machine() -> dict[str, str]:
    """CPU and OS description."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"cpu": cpu, "cores": str(os.cpu_count()), "system": platform.platform()}


def header_lines(results_commit: str | None = None, now: dt.datetime | None = None) -> list[str]:
    """The provenance block every generated report starts with, as Markdown list lines.

    Generation time (UTC), the commit of the code writing the report, the commit that produced the
    results it reads if known and different, the machine (CPU, cores, OS) and the package and solver
    versions. ``now`` fixes the time (tests).
    """
    stamp = (now or dt.datetime.now(dt.UTC)).strftime("%Y-%m-%d %H:%M UTC")
    commit = git_commit()
    mach = machine()
    lines = [f"- generated: {stamp}", f"- commit: `{commit}`"]
    if results_commit is not None and results_commit != commit:
        lines.append(f"- commit of the results: `{results_commit}`")
    lines += [
        f"- machine: {mach['cpu']}, {mach['cores']} cores, {mach['system']}",
        "- versions: " + ", ".join(f"{k} {v}" for k, v in package_versions().items()),
    ]
    return lines
