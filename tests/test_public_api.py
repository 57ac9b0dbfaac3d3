"""``import study`` is the public API: every name of ``study.__all__`` resolves to the object its
module defines, is documented, is listed by ``dir``; the import itself stays cheap (lazy, PEP 562);
and the three lists in ``study/__init__.py`` (type-checking imports, lazy table, ``__all__``) agree."""

from __future__ import annotations

import ast
import importlib
import inspect
import re
import subprocess
import sys
from pathlib import Path

import pytest

import study

INIT = Path(study.__file__)


def _type_checking_imports() -> dict[str, str]:
    """Name -> module of the imports under ``if TYPE_CHECKING:`` in study/__init__.py."""
    tree = ast.parse(INIT.read_text())
    out: dict[str, str] = {}
    for node in tree.body:
        if isinstance(node, ast.If) and isinstance(node.test, ast.Name) and node.test.id == "TYPE_CHECKING":
            for imp in node.body:
                assert isinstance(imp, ast.ImportFrom) and imp.module
                if imp.module.startswith("study."):  # not typing's own names used in annotations
                    out.update({a.asname or a.name: imp.module for a in imp.names})
    return out


def test_the_three_lists_agree() -> None:
    lazy = study._LAZY
    assert list(lazy) == study.__all__
    assert _type_checking_imports() == lazy
    assert len(set(study.__all__)) == len(study.__all__)


@pytest.mark.parametrize("name", study.__all__)
def test_each_name_is_its_modules_object_and_documented(name: str) -> None:
    obj = getattr(study, name)
    assert obj is getattr(importlib.import_module(study._LAZY[name]), name)
    assert inspect.getdoc(obj), f"study.{name} has no docstring"
    assert name in dir(study)


def test_unknown_name_is_an_attribute_error() -> None:
    with pytest.raises(AttributeError, match="no attribute 'not_a_name'"):
        _ = study.not_a_name  # type: ignore[attr-defined]


def test_import_study_loads_no_submodule() -> None:
    """The CLI's start-up and ``import study`` pay for numpy, pandas or cvxpy only when a name is used."""
    code = "import sys, study; print(sorted(m for m in sys.modules if m.startswith(('study.', 'numpy', 'pandas'))))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_star_import_gives_the_public_names() -> None:
    namespace: dict[str, object] = {}
    exec("from study import *", namespace)
    assert set(study.__all__) <= set(namespace)


def test_every_public_name_has_its_entry_on_an_api_page() -> None:
    """A name added to ``study.__all__`` is documented on the site (docs/api/*.rst), once."""
    pages = sorted((INIT.parent.parent / "docs" / "api").glob("*.rst"))
    entries = [
        m.group(1)
        for page in pages
        for m in re.finditer(r"^\.\. auto(?:function|class):: (\w+)$", page.read_text(), re.M)
    ]
    assert sorted(entries) == sorted(study.__all__)


@pytest.mark.slow
def test_the_sites_python_example_runs() -> None:
    """The example on the site's index page (docs/index.md) runs as written."""
    text = (INIT.parent.parent / "docs" / "index.md").read_text()
    blocks = re.findall(r"^```python\n(.*?)^```$", text, re.S | re.M)
    assert blocks
    for block in blocks:
        exec(compile(block, "docs/index.md", "exec"), {})
