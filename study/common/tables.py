"""Reading tables: the shipped data tables (CSV with ``#`` comment lines) and the result files.

One reader for every comment-annotated CSV of the package (``study/data/*.csv``) and of the user
(sensitivity profiles), and one for the result files (``trace.csv``, ``metrics.csv``,
``summary.csv``, ``run.json``), so that a malformed file fails the same way everywhere: an
:class:`~study.common.errors.InputError` naming the file and what is wrong.
"""

from __future__ import annotations

import csv
import io
import json
from collections.abc import Sequence
from dataclasses import dataclass
from importlib import resources
from importlib.resources.abc import Traversable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from study.common.errors import InputError

if TYPE_CHECKING:
    import pandas as pd


@dataclass(frozen=True)
class CsvTable:
    """A parsed CSV table: ``rows`` (column -> text) and ``lines``, the 1-based line of each row in
    the file (comment and blank lines counted), for error messages."""

    name: str
    columns: tuple[str, ...]
    rows: tuple[dict[str, str], ...]
    lines: tuple[int, ...]


def data_file(name: str) -> Traversable:
    """A file shipped in ``study/data``."""
    return resources.files("study.data").joinpath(name)


def read_csv_table(
    source: str | Path | Traversable, *, field: str = "table", required: Sequence[str] = ()
) -> CsvTable:
    """Read a CSV whose lines starting with ``#`` (after leading blanks) and blank lines are comments.

    ``source`` is a filesystem path or a :func:`data_file`. The first non-comment line is the header.
    Raises :class:`InputError` (with ``field``) if the file cannot be read, a column of ``required``
    is missing, or a row has a different number of fields than the header.
    """
    name = str(source)
    try:
        text = (Path(source) if isinstance(source, str) else source).read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(field, f"{name}: cannot read ({exc.__class__.__name__}: {exc})") from None
    numbered = [(i, ln) for i, ln in enumerate(text.splitlines(), start=1)]
    kept = [(i, ln) for i, ln in numbered if ln.strip() and not ln.lstrip().startswith("#")]
    if not kept:
        raise InputError(field, f"{name}: no header line (the file is empty or all comments)")
    parsed = list(csv.reader(io.StringIO("\n".join(ln for _, ln in kept))))
    if len(parsed) != len(kept):
        raise InputError(field, f"{name}: a quoted field spans lines (not supported in data tables)")
    header = tuple(c.strip() for c in parsed[0])
    missing = [c for c in required if c not in header]
    if missing:
        raise InputError(field, f"{name}: missing columns {', '.join(missing)} (has {', '.join(header)})")
    rows, lines = [], []
    for (lineno, _), values in zip(kept[1:], parsed[1:], strict=True):
        if len(values) != len(header):
            got = f"{len(values)} fields, the header has {len(header)}"
            raise InputError(field, f"{name} line {lineno}: {got}")
        rows.append(dict(zip(header, (v.strip() for v in values), strict=True)))
        lines.append(lineno)
    return CsvTable(name, header, tuple(rows), tuple(lines))


def read_frame(
    path: str | Path,
    required: Sequence[str] = (),
    *,
    field: str = "results",
    text_columns: Sequence[str] = (),
) -> pd.DataFrame:
    """Read a result CSV (``trace.csv``, ``metrics.csv``, ``summary.csv``...) as a data frame.

    ``text_columns`` are read as text, not inferred (a run key of 16 hex digits can look like a
    number, e.g. ``12e4...``). Raises :class:`InputError` naming the file if it is missing, not
    parseable as CSV, empty, or lacks a column of ``required``.
    """
    import pandas as pd  # here, not with the module: the data tables are read without it (start-up)

    p = Path(path)
    try:
        frame = pd.read_csv(p, dtype=dict.fromkeys(text_columns, str) or None)
    except FileNotFoundError:
        raise InputError(field, f"{p}: no such file") from None
    except (OSError, UnicodeDecodeError, pd.errors.ParserError, pd.errors.EmptyDataError) as exc:
        raise InputError(field, f"{p}: not a readable CSV table ({exc.__class__.__name__}: {exc})") from None
    missing = [c for c in required if c not in frame.columns]
    if missing:
        raise InputError(field, f"{p}: missing columns {', '.join(missing)}")
    return frame


def load_json(path: str | Path, *, field: str = "results") -> Any:
    """Read any JSON value; :class:`InputError` naming the file if it is missing or not JSON."""
    p = Path(path)
    try:
        return json.loads(p.read_text())
    except FileNotFoundError:
        raise InputError(field, f"{p}: no such file") from None
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise InputError(field, f"{p}: not valid JSON ({exc})") from None


def read_json(path: str | Path, required: Sequence[str] = (), *, field: str = "results") -> dict[str, Any]:
    """Read a JSON object (``run.json``); :class:`InputError` naming the file if it is missing, not
    JSON, not an object, or lacks a key of ``required``."""
    obj = load_json(path, field=field)
    if not isinstance(obj, dict):
        raise InputError(field, f"{path}: expected a JSON object, got {type(obj).__name__}")
    missing = [k for k in required if k not in obj]
    if missing:
        raise InputError(field, f"{path}: missing keys {', '.join(missing)}")
    return obj
