"""Sphinx configuration of the API reference site (``make docs`` -> build/docs/index.html).

Sphinx with numpydoc: the suite's docstrings are numpydoc (ruff's pydocstyle checks the numpy
convention), numpydoc renders exactly those sections and reports a malformed one as a warning, and
``make docs`` runs with ``-W``, so a broken docstring fails the build. myst-parser reads the
Markdown pages of ``docs/`` (the generated column reference and the guides).
"""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))  # the package of this work tree, also when it is not installed

import study  # noqa: E402

project = "GP-MPC study suite"
release = version = study.__version__
extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "numpydoc",
    "myst_parser",
]
source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
# columns.md is generated for readers of the repository (its heading starts at level 2); the site
# shows it inside outputs.md, under a page title
exclude_patterns = ["columns.md", "_build"]
root_doc = "index"
html_theme = "alabaster"
html_title = project

# the module pages (api/modules.rst) are generated at build time into api/generated/ (not committed)
autosummary_generate = True
autosummary_imported_members = False
autodoc_member_order = "bysource"
autodoc_typehints = "none"  # the numpydoc sections state types with units; signatures stay short
templates_path = ["_templates"]

# numpydoc renders the sections; the members are listed by autodoc (:members:), so numpydoc's own
# member tables (which expect a page per member) are off
numpydoc_show_class_members = False
numpydoc_class_members_toctree = False
# the types of Parameters / Returns entries link to their pages: the public names by their short
# names, numpy's and pandas' by theirs (unresolved ones stay text: the build is not nitpicky, since
# the internal types of signatures, e.g. DiscreteLunze, have no page)
numpydoc_xref_param_type = True
numpydoc_xref_aliases = {name: f"study.{name}" for name in study.__all__}
# numpydoc's own alias of bool is a label of Python's documentation, which needs intersphinx (a
# download at build time); as a plain class name it stays text
numpydoc_xref_aliases["bool"] = "bool"
numpydoc_xref_ignore = {"optional", "or", "of", "to", "default"}
# the structure checks of numpydoc's validator (each failure is a warning, so an error under -W):
# unknown section (GL06), sections out of order (GL07), no summary (SS01), a parameter whose
# description is missing (PR07); that every parameter is documented is tests/test_docstrings.py's
# check, which also knows the dataclass fields documented in the class docstring
numpydoc_validation_checks = {"GL06", "GL07", "SS01", "PR07"}
myst_heading_anchors = 3


def quote_role(name, rawtext, text, lineno, inliner, options=None, content=None):
    """``{quote}`TEXT <SOURCE | ROW | COLUMN>```: TEXT, with its source as the hover title.

    The quote's syntax and its check against the source are ``paper_figures/quotes.py``'s
    (``tests/test_docs_quotes.py``); a malformed quote is an error of the build.
    """
    from docutils import nodes

    from paper_figures.quotes import QuoteError, parse_quotes

    try:
        (quote,) = parse_quotes(f"{{quote}}`{text}`")
    except (QuoteError, ValueError) as err:
        message = inliner.reporter.error(f"malformed quote {rawtext}: {err}", line=lineno)
        return [inliner.problematic(rawtext, rawtext, message)], [message]
    return [nodes.abbreviation(rawtext, quote.text, explanation=f"from {text.partition('<')[2][:-1]}")], []


def setup(app):
    """The ``quote`` role of the pages (measured figures, each naming its generated source)."""
    app.add_role("quote", quote_role)
    return {"parallel_read_safe": True}
