"""The shape of the source: no function over 60 lines, no call with more than six positional arguments.

Every ``.py`` file of the project's own tree is parsed with :mod:`ast` (not the virtual environment,
``node_modules``, nor the generated ``build``, ``results`` and ``runs`` folders). A function's length
is ``end_lineno - lineno + 1`` of its ``def`` (its decorators not counted, its docstring counted); a
call's positional arguments are the entries of ``ast.Call.args``, a starred ``*xs`` counting as one.
An argument list such as ``run(sys.executable, "-m", ...)`` counts like any other call: pass a list.
"""

from __future__ import annotations

import ast
import os
from collections.abc import Iterator
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

MAX_FUNCTION_LINES = 60
MAX_POSITIONAL = 6
#: folders never read: installed packages, generated output, caches
SKIP_DIRS = {".venv", "node_modules", "build", "results", "runs", ".git", ".tools", "__pycache__"}


def _sources(root: Path = ROOT) -> Iterator[Path]:
    """Every ``.py`` file below ``root`` outside :data:`SKIP_DIRS` and hidden folders (which are not
    even walked: a virtual environment holds tens of thousands of files)."""
    for folder, dirs, files in os.walk(root):
        dirs[:] = sorted(d for d in dirs if d not in SKIP_DIRS and not d.startswith("."))
        yield from (Path(folder) / f for f in sorted(files) if f.endswith(".py"))


def offenders(source: str, name: str) -> list[str]:
    """The functions over the length limit and the calls over the positional limit of ``source``.

    Each as a ``name:line: ...`` line, ``name`` being the file's name to report.
    """
    bad: list[tuple[int, str]] = []
    for node in ast.walk(ast.parse(source, filename=name)):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            assert node.end_lineno is not None
            length = node.end_lineno - node.lineno + 1
            if length > MAX_FUNCTION_LINES:
                bad.append((node.lineno, f"function {node.name} has {length} lines"))
        elif isinstance(node, ast.Call) and len(node.args) > MAX_POSITIONAL:
            bad.append((node.lineno, f"call with {len(node.args)} positional arguments"))
    return [f"{name}:{line}: {what}" for line, what in sorted(bad)]


def tree_offenders(root: Path = ROOT) -> list[str]:
    """:func:`offenders` of every source file below ``root``, its path relative to ``root``."""
    bad = []
    for path in _sources(root):
        bad += offenders(path.read_text(), str(path.relative_to(root)))
    return bad


def test_the_tree_is_read() -> None:
    names = {str(p.relative_to(ROOT)) for p in _sources()}
    assert {"study/__init__.py", "tests/test_source_shape.py", "paper_figures/cli.py"} <= names
    assert not any(n.startswith((".venv/", "node_modules/", "build/")) for n in names)


def test_no_long_function_and_no_call_with_many_positional_arguments() -> None:
    bad = tree_offenders()
    assert not bad, f"{len(bad)} offender(s):\n" + "\n".join(bad)


def test_the_checker_catches_a_bad_snippet() -> None:
    long_body = "\n".join(f"    x{i} = {i}" for i in range(MAX_FUNCTION_LINES))
    snippet = (
        "@decorator\n"
        "def long():\n"  # line 2: 1 + 60 lines
        f"{long_body}\n"
        "def short():\n"  # 60 lines exactly: allowed
        + "\n".join(f"    y{i} = {i}" for i in range(MAX_FUNCTION_LINES - 1))
        + "\n"
        "f(1, 2, 3, 4, 5, 6)\n"  # six: allowed
        "f(1, 2, 3, 4, 5, 6, *rest)\n"  # seven, the starred one counting as one
        "g(a=1, b=2, c=3, d=4, e=5, f=6, g=7, *xs)\n"  # one positional
        'run(sys.executable, "-m", "pkg", "--a", "1", "--b", "2")\n'
    )
    short_end = 2 + MAX_FUNCTION_LINES + MAX_FUNCTION_LINES  # the last line of short()
    assert offenders(snippet, "bad.py") == [
        "bad.py:2: function long has 61 lines",
        f"bad.py:{short_end + 2}: call with 7 positional arguments",
        f"bad.py:{short_end + 4}: call with 7 positional arguments",
    ]


#: A function or constructor with more parameters than this takes the rest by keyword only.
MAX_POSITIONAL_PARAMETERS = 4
PACKAGES = ("study", "paper_figures", "solvers_bench")


def positional_offenders(source: str, name: str) -> list[str]:
    """The public module-level functions, methods and constructors of ``source`` with more than
    :data:`MAX_POSITIONAL_PARAMETERS` parameters (``self`` and ``cls`` not counted) of which more
    than that many may be given by position. Nested functions (closures handed to an integrator,
    which calls them by position) and private names are not part of the interface."""
    tree = ast.parse(source, filename=name)
    functions = [n for n in tree.body if isinstance(n, ast.FunctionDef)]
    for cls in (n for n in tree.body if isinstance(n, ast.ClassDef)):
        functions += [n for n in cls.body if isinstance(n, ast.FunctionDef)]
    bad = []
    for f in functions:
        if f.name.startswith("_") and f.name != "__init__":
            continue
        a = f.args
        positional = [x for x in a.posonlyargs + a.args if x.arg not in ("self", "cls")]
        if len(positional) > MAX_POSITIONAL_PARAMETERS:  # then it has more than four parameters too
            bad.append(f"{name}:{f.lineno}: {f.name} takes {len(positional)} parameters by position")
    return bad


def test_wide_functions_take_keywords() -> None:
    bad = [
        line
        for path in _sources()
        if path.relative_to(ROOT).parts[0] in PACKAGES
        for line in positional_offenders(path.read_text(), str(path.relative_to(ROOT)))
    ]
    assert not bad, f"{len(bad)} offender(s):\n" + "\n".join(bad)


def test_the_keyword_rule_catches_a_wide_function() -> None:
    snippet = (
        "def wide(a, b, c, d, e): ...\n"
        "def fine(a, b, c, d, *, e): ...\n"
        "def _private(a, b, c, d, e): ...\n"
        "class C:\n"
        "    def __init__(self, a, b, c, d, e): ...\n"
        "    def method(self, a, b, c, d): ...\n"
        "def outer(a, *, b, c, d, e):\n"
        "    def inner(x, y, z, u, v): ...\n"
    )
    assert positional_offenders(snippet, "w.py") == [
        "w.py:1: wide takes 5 parameters by position",
        "w.py:5: __init__ takes 5 parameters by position",
    ]
