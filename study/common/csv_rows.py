"""Rows of plain values written as CSV without pandas, byte for byte as pandas writes them.

A closed loop's trace and metrics are lists of rows (dicts of Python and numpy scalars) that the
loop builds anyway. :func:`csv_text` writes such rows exactly as
``pandas.DataFrame(rows).to_csv(index=False, float_format="%.10g")`` does (what
:func:`study.common.atomic.write_csv` does with a frame), so that ``study run`` writes its files
without importing pandas: the import is about a quarter of a second, a fifth of a one-day run's
whole process. The files are the same either way (``tests/test_csv_rows.py`` compares the two on
every controller's trace and on generated tables).

What pandas does, and this module repeats: each column gets the dtype pandas infers from its
values (:func:`column_kind`), and a value is written by its column's dtype:

- ``float``: numbers, at least one of them a float, NaN or None (ints among floats become floats):
  ``"%.10g" % v``, NaN and None as the empty field;
- ``int``: whole numbers only (not flags): ``str(v)``;
- ``bool``: flags only (``bool`` or ``numpy.bool_``): ``True`` / ``False``;
- ``object``: anything else (text, or a mix of kinds): ``str(v)``, with None and NaN as the empty
  field; a float here is written by ``str`` (pandas' ``float_format`` applies to float columns only).

Quoting is the ``csv`` module's minimal quoting with ``\\n`` line ends, which pandas uses too.

Only the cells a trace or metrics table holds are taken: None, flags, whole numbers within int64,
real floats (Python's and numpy's) and text; anything else (complex numbers, larger integers,
pandas' own missing markers, dates) raises ``TypeError`` naming the column, as pandas would write
those differently.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any, Literal

import numpy as np

Kind = Literal["float", "int", "bool", "object"]
Row = Mapping[str, Any]


INT64 = (-(2**63), 2**63 - 1)


def _is_nan(v: object) -> bool:
    return isinstance(v, (float, np.floating)) and math.isnan(v)


def column_kind(values: Sequence[Any], name: str = "") -> Kind:
    """The dtype pandas gives a column built from ``values`` (module docstring); ``TypeError``
    naming column ``name`` for a cell of any other type."""
    seen_float = seen_int = seen_bool = seen_null = seen_other = False
    for v in values:
        if v is None:
            seen_null = True
        elif isinstance(v, (bool, np.bool_)):
            seen_bool = True
        elif isinstance(v, (int, np.integer)) and INT64[0] <= v <= INT64[1]:
            seen_int = True
        elif isinstance(v, (float, np.floating)):
            seen_float = True
        elif isinstance(v, str):
            seen_other = True
        else:
            raise TypeError(f"column {name}: {v!r} ({type(v).__name__}) is not a cell csv_text writes")
    if seen_other or (seen_bool and (seen_int or seen_float or seen_null)):
        return "object"
    if seen_bool:
        return "bool"
    if seen_float or (seen_int and seen_null):
        return "float"
    if seen_int:
        return "int"
    return "object"  # no values, or None only


def _float_cell(v: Any) -> str:
    if v is None or v != v:
        return ""
    return "%.10g" % float(v)  # noqa: UP031 -- pandas applies float_format with %, so the same here


def _object_cell(v: Any) -> str:
    return "" if v is None or _is_nan(v) else str(v)


_CELL: dict[Kind, Callable[[Any], str]] = {
    "float": _float_cell,
    "int": lambda v: str(int(v)),
    "bool": lambda v: "True" if v else "False",
    "object": _object_cell,
}


def csv_text(rows: Sequence[Row], columns: Sequence[str]) -> str:
    """``rows`` as the CSV text pandas writes for ``DataFrame(rows)[columns]`` (module docstring).

    Parameters
    ----------
    rows : sequence of mapping
        One mapping per row, each with every name of ``columns``.
    columns : sequence of str
        The columns, in the order written.

    Returns
    -------
    str
        The header line and one line per row, each ended by ``\\n``.
    """
    cells = []
    for name in columns:
        values = [row[name] for row in rows]
        cell = _CELL[column_kind(values, name)]
        cells.append([cell(v) for v in values])
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(columns)
    writer.writerows(zip(*cells, strict=True))
    return out.getvalue()
