"""Measured figures quoted in the documentation pages, each checked against the generated file it is from.

A page of ``docs/`` never types a measured number as plain text. It quotes it with the role
``quote``, which names where the number comes from::

    {quote}`82.6 % <build/population/REPORT.md | controller=GP-MPC & meals=paper | 70-180 %>`

The text before ``<`` is what the page shows (its first number is the quoted value). Inside
``<...>``, separated by ``|``:

* the source: a file that a ``make`` target writes, under ``build/`` or ``results/``, either a
  CSV table or a Markdown report (every pipe table of the report is read, headers as columns);
* the row: ``column=value`` conditions joined by ``&`` that select exactly one row (over all the
  tables of a report that have those columns and the quoted column); the cells are compared as
  text, with Markdown emphasis and code marks removed;
* the column: the header of the quoted cell;
* optionally the position (1, 2, ...) of the number in the cell, for cells such as
  ``82.6 / 0.9 / 0.6 %``; without it the cell must hold exactly one number.

The quote holds if the source's number, rounded to the quote's decimals, is the quoted number,
and the quote shows no more decimals than a Markdown source (a report's rounding cannot be
undone). ``tests/test_docs_quotes.py`` checks every quote of every page whose source exists (after
``make figures``, ``make population``, ...), and that no page shows a measured-looking number
outside a quote (:func:`unquoted_figures`). ``docs/conf.py`` renders the role as its text, with
the source as the hover title.
"""

from __future__ import annotations

import csv
import io
import re
from dataclasses import dataclass
from pathlib import Path

#: a quote in a page's source text: ``{quote}`TEXT <SOURCE | ROW | COLUMN[ | N]>```
QUOTE = re.compile(r"\{quote\}`(?P<text>[^`<]*?)\s*<(?P<target>[^`>]+)>`")
#: a number as a report prints it (not the digits of a name such as adult#001 or of 1e5's exponent)
NUMBER = re.compile(r"(?<![\w#.])[-+−]?\d+(?:\.\d+)?(?![\w.])")
#: what only a measurement shows: a decimal with a unit, or a duration (``0.9 %``, ``4.2 s``, ``95 s``)
MEASURED = re.compile(
    r"(?<![\w#.\-])\d+\.\d+\s*(?:%|mg/dl|pp|s|ms|us|µs|min|h|U)(?![\w/])"
    r"|(?<![\w#.\-])\d+\s*(?:s|ms|us|µs)(?![\w/])"
)
#: the folders whose files ``make`` writes (a quote's source is one of them)
GENERATED_ROOTS = ("build", "results")


@dataclass(frozen=True)
class Quote:
    """One quote of a page: what it shows, and where that comes from.

    Parameters
    ----------
    text : str
        What the page shows (its first number is the quoted value).
    source : str
        The generated file, relative to the checkout's root.
    row : tuple of (str, str)
        The ``column=value`` conditions that select the row.
    column : str
        The header of the quoted cell.
    position : int or None
        Which number of the cell (1-based); None: the cell's only number.
    line : int
        The line of the page the quote is on.
    """

    text: str
    source: str
    row: tuple[tuple[str, str], ...]
    column: str
    position: int | None
    line: int


class QuoteError(ValueError):
    """A quote that is malformed, or that does not match its source."""


def parse_quotes(page: str) -> list[Quote]:
    """Every quote of a page's text (see the module docstring), malformed ones raising.

    Parameters
    ----------
    page : str
        The text of a Markdown page.

    Returns
    -------
    list of Quote
        In the order of the page.
    """
    quotes = []
    page = _prose(page)
    for m in QUOTE.finditer(page):
        line = page.count("\n", 0, m.start()) + 1
        parts = [p.strip() for p in m.group("target").split("|")]
        if len(parts) not in (3, 4):
            raise QuoteError(f"line {line}: {m.group(0)}: want <source | row | column[ | position]>")
        source, row_text, column = parts[:3]
        conditions = []
        for cond in row_text.split("&"):
            key, eq, value = cond.partition("=")
            if not eq or not key.strip():
                raise QuoteError(f"line {line}: row condition {cond.strip()!r} is not column=value")
            conditions.append((key.strip(), value.strip()))
        position = None
        if len(parts) == 4:
            if not parts[3].isdigit() or int(parts[3]) < 1:
                raise QuoteError(f"line {line}: position {parts[3]!r} is not 1, 2, ...")
            position = int(parts[3])
        if not NUMBER.search(m.group("text")):
            raise QuoteError(f"line {line}: {m.group('text')!r} shows no number")
        if Path(source).parts[:1] not in [(r,) for r in GENERATED_ROOTS]:
            raise QuoteError(f"line {line}: source {source} is not under {' or '.join(GENERATED_ROOTS)}/")
        quotes.append(Quote(m.group("text").strip(), source, tuple(conditions), column, position, line))
    return quotes


def _prose(page: str) -> str:
    """The page with its fenced blocks blanked (line numbers kept): a quote in code is an example."""
    lines, fenced = page.split("\n"), False
    for i, line in enumerate(lines):
        if line.startswith("```"):
            fenced = not fenced
            lines[i] = ""
        elif fenced:
            lines[i] = ""
    return "\n".join(lines)


def _clean(cell: str) -> str:
    return cell.replace("**", "").replace("`", "").strip()


def markdown_tables(text: str) -> list[list[dict[str, str]]]:
    """The pipe tables of a Markdown text, each a list of rows (header -> cleaned cell).

    Parameters
    ----------
    text : str
        A Markdown report.

    Returns
    -------
    list of list of dict
        One list of rows per table.
    """
    tables: list[list[dict[str, str]]] = []
    lines = text.splitlines()
    i = 0
    while i + 1 < len(lines):
        head, rule = lines[i].strip(), lines[i + 1].strip()
        if head.startswith("|") and re.fullmatch(r"\|(\s*:?-+:?\s*\|)+", rule):
            header = [_clean(c) for c in head.strip("|").split("|")]
            rows = []
            i += 2
            while i < len(lines) and lines[i].strip().startswith("|"):
                cells = [_clean(c) for c in lines[i].strip().strip("|").split("|")]
                rows.append(dict(zip(header, cells, strict=False)))
                i += 1
            tables.append(rows)
        else:
            i += 1
    return tables


def _rows(path: Path) -> list[list[dict[str, str]]]:
    text = path.read_text()
    if path.suffix == ".csv":
        return [[{k: v.strip() for k, v in row.items()} for row in csv.DictReader(io.StringIO(text))]]
    if path.suffix == ".md":
        return markdown_tables(text)
    raise QuoteError(f"{path.name}: a source is a .csv table or a .md report")


def _source_cell(quote: Quote, root: Path) -> str:
    """The text of the one cell a quote names in its source (relative to ``root``)."""
    needed = {k for k, _ in quote.row} | {quote.column}
    found = [
        row[quote.column]
        for table in _rows(root / quote.source)
        if table and needed <= set(table[0])
        for row in table
        if all(row.get(k) == v for k, v in quote.row)
    ]
    where = f"{quote.source} | {' & '.join(f'{k}={v}' for k, v in quote.row)} | {quote.column}"
    if len(found) != 1:
        raise QuoteError(f"line {quote.line}: {where}: {len(found)} cells match, want exactly one")
    return found[0]


def _decimals(number: str) -> int:
    return len(number.partition(".")[2])


def _value(number: str) -> float:
    return float(number.replace("−", "-"))


def check_quote(quote: Quote, root: Path) -> None:
    """Raise :class:`QuoteError` unless the quoted number is its source's, as the quote rounds it.

    Parameters
    ----------
    quote : Quote
        The quote.
    root : Path
        The checkout's root (sources are relative to it).
    """
    cell = _source_cell(quote, root)
    numbers = NUMBER.findall(cell)
    if quote.position is None and len(numbers) != 1:
        raise QuoteError(f"line {quote.line}: cell {cell!r} holds {len(numbers)} numbers; give the position")
    index = (quote.position or 1) - 1
    if index >= len(numbers):
        raise QuoteError(f"line {quote.line}: cell {cell!r} has no number {index + 1}")
    got = numbers[index]
    shown = NUMBER.findall(quote.text)[0]
    decimals = _decimals(shown)
    if quote.source.endswith(".md") and decimals > _decimals(got):
        raise QuoteError(f"line {quote.line}: {shown} shows more decimals than the source's {got}")
    if abs(_value(got) - _value(shown)) > 0.5 * 10.0**-decimals + 1e-12 * max(1.0, abs(_value(got))):
        raise QuoteError(f"line {quote.line}: the page quotes {shown}, the source ({quote.source}) has {got}")


def unquoted_figures(page: str) -> list[tuple[int, str]]:
    """Measured-looking numbers of a page outside quotes, code and generated blocks.

    A decimal with a unit (``0.9 %``, ``4.2 s``) or a duration (``95 s``) is what only a
    measurement shows; a design constant belongs in code marks with its name, a measurement in a
    quote. A guard against copied numbers, not a proof that none is left.

    Parameters
    ----------
    page : str
        The text of a Markdown page.

    Returns
    -------
    list of (int, str)
        Line number and the number with its unit.
    """
    found = []
    fenced = generated = False
    for n, line in enumerate(page.splitlines(), start=1):
        if line.startswith("```"):
            fenced = not fenced
            continue
        if line.startswith("<!-- generated"):
            generated = True
        if line.startswith("<!-- /generated"):
            generated = False
            continue
        if fenced or generated:
            continue
        prose = re.sub(r"`[^`]*`", "", QUOTE.sub("", line))
        found += [(n, m.group(0)) for m in MEASURED.finditer(prose)]
    return found
