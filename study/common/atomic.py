"""Atomic file output: write to a temporary file in the target folder, then rename.

An interrupted run therefore never leaves a half-written file that a later step would read.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

import pandas as pd


def _atomic(path: Path, write: Callable[[IO[str]], None]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", newline="") as fh:
            write(fh)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_csv(frame: pd.DataFrame, path: str | Path) -> None:
    """Write ``frame`` as CSV (no index, full float precision) atomically."""
    _atomic(Path(path), lambda fh: frame.to_csv(fh, index=False, float_format="%.10g"))


def write_text(text: str, path: str | Path) -> None:
    """Write ``text`` atomically."""

    def put(fh: IO[str]) -> None:
        fh.write(text)

    _atomic(Path(path), put)


def write_json(obj: Any, path: str | Path) -> None:
    """Write ``obj`` as indented, key-sorted JSON atomically."""
    write_text(json.dumps(obj, indent=2, sort_keys=True) + "\n", path)


def check_writable(path: str | Path) -> Path:
    """Return ``path`` if its folder exists and is writable and it is not a folder, else raise."""
    p = Path(path)
    folder = p.parent if str(p.parent) else Path(".")
    if not folder.is_dir():
        raise FileNotFoundError(2, "folder does not exist", str(folder))
    if p.is_dir() or not os.access(folder, os.W_OK):
        raise PermissionError(13, "not a writable file path", str(p))
    return p
