"""Atomic file output: write to a temporary file in the target folder, then rename.

An interrupted run therefore never leaves a half-written file that a later step would read.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

from study.common.errors import InputError

if TYPE_CHECKING:
    import pandas as pd


def umask() -> int:
    """The process's file-creation mask (read without changing it for longer than the call)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def file_mode() -> int:
    """The permissions ``open()`` gives a new file under the current umask (``0o666 & ~umask``).
    ``tempfile.mkstemp`` creates 0600 whatever the umask; a result file must not be more private
    than any other file the user writes."""
    return 0o666 & ~umask()


def folder_mode() -> int:
    """The permissions ``mkdir`` gives a new folder under the current umask (``0o777 & ~umask``);
    ``tempfile.mkdtemp`` would give 0700."""
    return 0o777 & ~umask()


def make_folder(folder: str | Path, field: str = "out") -> Path:
    """Create ``folder`` (and its parents) for a command's output, or raise :class:`InputError`
    naming ``field`` with the system's reason (a parent that is a file, a read-only or virtual file
    system such as ``/proc``), before anything is computed or written."""
    path = Path(folder)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(field, f"{folder}: cannot create this folder ({exc.strerror or exc})") from None
    if not os.access(path, os.W_OK | os.X_OK):
        raise InputError(field, f"{folder}: this folder is not writable")
    return path


def _atomic(
    path: Path, write: Callable[[IO[Any]], None], replace: bool = True, *, binary: bool = False
) -> None:
    """Write through ``write`` into a temporary file beside ``path`` (opened for text, or for
    bytes if ``binary``), then put it in place: renamed over an existing file if ``replace``, else
    hard-linked, which fails with ``FileExistsError`` if ``path`` exists by then (two writers: the
    second is refused, never the first overwritten)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.fchmod(fd, file_mode())
        with os.fdopen(fd, "wb") if binary else os.fdopen(fd, "w", newline="") as fh:
            write(fh)
        if replace:
            os.replace(tmp, path)
        else:
            os.link(tmp, path)
    finally:
        Path(tmp).unlink(missing_ok=True)


def write_csv(frame: pd.DataFrame, path: str | Path, replace: bool = True) -> None:
    """Write ``frame`` as CSV (no index, full float precision) atomically; ``replace`` False
    raises ``FileExistsError`` instead of replacing an existing file."""
    _atomic(Path(path), lambda fh: frame.to_csv(fh, index=False, float_format="%.10g"), replace)


def write_text(text: str, path: str | Path) -> None:
    """Write ``text`` atomically."""

    def put(fh: IO[str]) -> None:
        fh.write(text)

    _atomic(Path(path), put)


def write_bytes(data: bytes, path: str | Path) -> None:
    """Write ``data`` atomically."""

    def put(fh: IO[bytes]) -> None:
        fh.write(data)

    _atomic(Path(path), put, binary=True)


def append_section(text: str, report: str | Path | None) -> None:
    """Append ``text`` to ``report`` (after a blank line), rewriting the whole file atomically;
    nothing if ``report`` is None or does not exist (the step that writes it has not run)."""
    if report is not None and Path(report).exists():
        write_text(Path(report).read_text() + "\n" + text, report)


def write_json(obj: Any, path: str | Path) -> None:
    """Write ``obj`` as indented, key-sorted JSON atomically."""
    write_text(json.dumps(obj, indent=2, sort_keys=True) + "\n", path)
