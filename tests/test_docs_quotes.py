"""Every measured figure a documentation page shows comes from a generated report.

A page quotes a number with the role ``{quote}`TEXT <SOURCE | ROW | COLUMN>``` (syntax:
``paper_figures/quotes.py``). Each quote is checked against its source when the source exists
(after the ``make`` target that writes it); its source must be a file of a folder that the
Makefile writes. No page shows a measured-looking number outside a quote or code, and the
generated claims block of docs/reproduction.md is what the study's results give. The checker
itself is tested on small files made here, right and deliberately wrong.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from paper_figures.quotes import Quote, QuoteError, check_quote, parse_quotes, unquoted_figures

ROOT = Path(__file__).resolve().parent.parent
#: the pages a reader sees: README.md and the site's Markdown pages (columns.md is generated)
PAGES = [ROOT / "README.md", *sorted(p for p in (ROOT / "docs").glob("*.md") if p.name != "columns.md")]
MAKEFILE = (ROOT / "Makefile").read_text()


def _all_quotes() -> list[tuple[str, Quote]]:
    return [(page.name, q) for page in PAGES for q in parse_quotes(page.read_text())]


QUOTES = _all_quotes()


def test_pages_quote_some_figures() -> None:
    """The mechanism is in use (a page that must show a measured number quotes it)."""
    assert QUOTES


@pytest.mark.parametrize(("page", "quote"), QUOTES, ids=[f"{p}:{q.line}" for p, q in QUOTES])
def test_quote_names_a_generated_file(page: str, quote: Quote) -> None:
    folder = str(Path(quote.source).parent)
    assert folder in MAKEFILE or Path(quote.source).parts[0] == "results", (page, quote.source)


@pytest.mark.parametrize(("page", "quote"), QUOTES, ids=[f"{p}:{q.line}" for p, q in QUOTES])
def test_quote_matches_its_source(page: str, quote: Quote) -> None:
    if not (ROOT / quote.source).exists():
        pytest.skip(f"{quote.source} not generated here (its make target has not run)")
    check_quote(quote, ROOT)


@pytest.mark.parametrize("page", PAGES, ids=[p.name for p in PAGES])
def test_no_measured_figure_outside_a_quote(page: Path) -> None:
    assert unquoted_figures(page.read_text()) == []


def test_the_claims_block_is_what_the_results_give() -> None:
    from paper_figures import claims_block

    if not claims_block.sources_exist():
        pytest.skip("the paper study's results are not generated here (make figures)")
    assert claims_block.current_block() == claims_block.block_from_results()


# --- the checker itself, on small files ---------------------------------------------------------

REPORT = """# A report

| controller | meals | 70-180 % | < 54 % |
|---|---|---|---|
| **GP-MPC** | paper | 83.61 | 0.6 / 0.7 % |
| MPC | paper | 82.8 | 0.7 / 0.9 % |

Another table:

| patient | worst |
|---|---|
| child#008 | 18.5 % (child#008) |
"""

CSV = "controller,meals,pct_70_180\ngp-mpc,paper,83.6149\nmpc,paper,82.8\nmpc,weight,89.2\n"


@pytest.fixture
def sources(tmp_path: Path) -> Path:
    (tmp_path / "build" / "x").mkdir(parents=True)
    (tmp_path / "build" / "x" / "REPORT.md").write_text(REPORT)
    (tmp_path / "build" / "x" / "table.csv").write_text(CSV)
    return tmp_path


def _one(text: str) -> Quote:
    (quote,) = parse_quotes(text)
    return quote


def test_right_quotes_hold(sources: Path) -> None:
    for text in (
        "mean {quote}`83.6 % <build/x/REPORT.md | controller=GP-MPC | 70-180 %>` in range",
        "{quote}`83.61 <build/x/REPORT.md | controller=GP-MPC & meals=paper | 70-180 %>`",
        "{quote}`0.7 % <build/x/REPORT.md | controller=GP-MPC | < 54 % | 2>`",
        "{quote}`18.5 % <build/x/REPORT.md | patient=child#008 | worst | 1>`",
        "{quote}`83.615 <build/x/table.csv | controller=gp-mpc & meals=paper | pct_70_180>`",
        "{quote}`89 % <build/x/table.csv | controller=mpc & meals=weight | pct_70_180>`",
    ):
        check_quote(_one(text), sources)


@pytest.mark.parametrize(
    ("text", "why"),
    [
        # a wrong number, in a report and in a CSV
        ("{quote}`83.7 % <build/x/REPORT.md | controller=GP-MPC | 70-180 %>`", "the source"),
        ("{quote}`82.9 <build/x/table.csv | controller=mpc & meals=paper | pct_70_180>`", "the source"),
        # more decimals than the report printed
        ("{quote}`82.80 <build/x/REPORT.md | controller=MPC | 70-180 %>`", "more decimals"),
        # a row that selects two cells, and one that selects none
        ("{quote}`82.8 <build/x/table.csv | controller=mpc | pct_70_180>`", "2 cells"),
        ("{quote}`82.8 <build/x/REPORT.md | controller=oref0 | 70-180 %>`", "0 cells"),
        # a cell of several numbers needs the position; a position beyond the cell's numbers
        ("{quote}`0.6 <build/x/REPORT.md | controller=GP-MPC | < 54 %>`", "give the position"),
        ("{quote}`0.6 <build/x/REPORT.md | controller=GP-MPC | < 54 % | 3>`", "no number 3"),
    ],
)
def test_wrong_quotes_fail(sources: Path, text: str, why: str) -> None:
    with pytest.raises(QuoteError, match=why):
        check_quote(_one(text), sources)


@pytest.mark.parametrize(
    "text",
    [
        "{quote}`83.6 <build/x/REPORT.md | 70-180 %>`",  # no row
        "{quote}`83.6 <build/x/REPORT.md | GP-MPC | 70-180 %>`",  # a row without column=
        "{quote}`83.6 <docs/x.md | controller=GP-MPC | 70-180 %>`",  # not a generated file
        "{quote}`many <build/x/REPORT.md | controller=GP-MPC | 70-180 %>`",  # no number shown
        "{quote}`83.6 <build/x/REPORT.md | controller=GP-MPC | 70-180 % | 0>`",  # positions from 1
    ],
)
def test_malformed_quotes_are_refused(text: str) -> None:
    with pytest.raises(QuoteError):
        parse_quotes(text)


def test_a_quote_in_code_is_an_example() -> None:
    page = "```text\n{quote}`1.0 <build/x/REPORT.md | a=b | c>`\n```\n"
    assert parse_quotes(page) == []


def test_unquoted_measurements_are_found() -> None:
    page = (
        "GP-MPC had 83.6 % in range and took 4.2 s, or 95 s in all.\n"
        "A quote {quote}`83.6 % <build/x/REPORT.md | controller=GP-MPC | 70-180 %>` and code `0.5 s`.\n"
        "Design: 70-180 mg/dl, 30 patients, 5-min ticks, adult#001, 1e5.\n"
        "```text\n12.5 s in a code block\n```\n"
        "<!-- generated: x -->\n| 1.5 % |\n<!-- /generated: x -->\n"
    )
    assert unquoted_figures(page) == [(1, "83.6 %"), (1, "4.2 s"), (1, "95 s")]


#: the wording of a lab notebook's history, which a user's page has no use for
HISTORY = re.compile(r"\b(this|previous|last|next) round\b|\bround before\b|\bprototyp", re.I)


@pytest.mark.parametrize("page", PAGES, ids=[p.name for p in PAGES])
def test_no_measurement_history_wording(page: Path) -> None:
    found = [(n, line) for n, line in enumerate(page.read_text().splitlines(), 1) if HISTORY.search(line)]
    assert found == []
