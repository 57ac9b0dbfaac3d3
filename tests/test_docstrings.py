"""Every parameter of the public API is documented (python-control's rule).

For each function reachable from ``study.__all__``, each public method of each class there, and each
class's constructor: every parameter is an entry of the docstring's numpydoc ``Parameters`` (or
``Other Parameters``) section, and every entry there is a parameter (no stale names). A dataclass's
fields are its constructor's parameters; the suite documents them in the class docstring, either
as numpydoc ``Parameters`` / ``Attributes`` entries or named in the text as ````field````, and
both forms are accepted. The docstrings are parsed with numpydoc, the parser of the API site.
"""

from __future__ import annotations

import dataclasses
import inspect
import re
from collections.abc import Callable, Iterator
from typing import Any

import pytest

import study

docscrape = pytest.importorskip("numpydoc.docscrape", reason="numpydoc is in the docs extra (make docs)")

#: "qualified name": why its parameters cannot be documented in its docstring. Empty: every
#: parameter of the public API is documented; an entry needs a reason here.
EXEMPT: dict[str, str] = {}

_SECTIONS = ("Parameters", "Other Parameters")


def _documented(doc: str, sections: tuple[str, ...] = _SECTIONS) -> set[str]:
    """Parameter names of a docstring's numpydoc sections (``x, y : float`` gives x and y)."""
    parsed = docscrape.NumpyDocString(doc)
    names: set[str] = set()
    for section in sections:
        for entry in parsed[section]:
            names |= {n.strip().lstrip("*") for n in entry.name.split(",") if n.strip()}
    return names


def _parameters(func: Callable[..., Any]) -> list[str]:
    """The parameters a caller passes (not ``self`` / ``cls``)."""
    params = list(inspect.signature(func).parameters.values())
    return [p.name for p in params if p.name not in ("self", "cls")]


def _methods(cls: type) -> Iterator[tuple[str, Callable[..., Any]]]:
    """Public methods defined in the suite (the class or its suite bases), once each."""
    for klass in cls.__mro__:
        if not klass.__module__.startswith("study"):
            continue
        for name, raw in vars(klass).items():
            if name.startswith("_"):
                continue
            func = raw.__func__ if isinstance(raw, classmethod | staticmethod) else raw
            if inspect.isfunction(func):
                yield f"{klass.__module__}.{func.__qualname__}", func


def _callables() -> Iterator[tuple[str, Callable[..., Any], list[str], set[str]]]:
    """(qualified name, object, parameters, documented names) of every function, method and
    constructor reachable from ``study.__all__``."""
    seen: set[str] = set()
    for public in study.__all__:
        obj = getattr(study, public)
        if inspect.isfunction(obj):
            yield (
                f"{obj.__module__}.{obj.__qualname__}",
                obj,
                _parameters(obj),
                _documented(obj.__doc__ or ""),
            )
            continue
        assert inspect.isclass(obj), f"study.{public} is neither a function nor a class"
        doc = inspect.getdoc(obj) or ""
        if dataclasses.is_dataclass(obj):
            fields = [f.name for f in dataclasses.fields(obj) if f.init]
            named = set(re.findall(r"``(\w+)``", doc)) | _documented(doc, (*_SECTIONS, "Attributes"))
            yield f"{obj.__module__}.{obj.__qualname__}", obj, fields, named
        elif "__init__" in vars(obj) and not getattr(
            obj, "_is_protocol", False
        ):  # a protocol has no constructor
            init_doc = _documented(doc) | _documented(inspect.getdoc(obj.__init__) or "")
            yield f"{obj.__module__}.{obj.__qualname__}", obj, _parameters(obj.__init__), init_doc
        for qualname, func in _methods(obj):
            if qualname not in seen:
                seen.add(qualname)
                yield qualname, func, _parameters(func), _documented(inspect.getdoc(func) or "")


CALLABLES = sorted(_callables(), key=lambda c: c[0])


def test_the_public_api_has_callables() -> None:
    assert len(CALLABLES) > 40  # the functions, constructors and methods of study.__all__


@pytest.mark.parametrize(
    ("qualname", "obj", "params", "documented"), CALLABLES, ids=[c[0] for c in CALLABLES]
)
def test_every_parameter_is_documented(
    qualname: str, obj: Callable[..., Any], params: list[str], documented: set[str]
) -> None:
    if qualname in EXEMPT:
        pytest.skip(EXEMPT[qualname])
    missing = [p for p in params if p not in documented]
    assert not missing, f"{qualname}: parameters not in its docstring: {', '.join(missing)}"


@pytest.mark.parametrize(
    ("qualname", "obj", "params", "documented"), CALLABLES, ids=[c[0] for c in CALLABLES]
)
def test_no_stale_parameter_entries(
    qualname: str, obj: Callable[..., Any], params: list[str], documented: set[str]
) -> None:
    """A ``Parameters`` entry that names no parameter is a renamed or removed argument."""
    if inspect.isclass(obj) and dataclasses.is_dataclass(obj):
        doc = inspect.getdoc(obj) or ""
        entries = _documented(doc, (*_SECTIONS, "Attributes"))
    elif inspect.isclass(obj):
        entries = _documented(inspect.getdoc(obj) or "")
    else:
        entries = _documented(inspect.getdoc(obj) or "")
    stale = sorted(entries - set(params))
    assert not stale, f"{qualname}: documented but not parameters: {', '.join(stale)}"


def test_the_exemptions_are_still_needed() -> None:
    known = {c[0] for c in CALLABLES}
    assert set(EXEMPT) <= known, f"exemptions for names that are gone: {set(EXEMPT) - known}"


def _example(cfg: int, scale_g: float = 1.0, *extra: int, **changes: int) -> None:
    """An example.

    Parameters
    ----------
    cfg, scale_g : float
        Two names in one entry.
    *extra : int
        Stars are not part of the name.
    gone : int
        A removed argument.
    """


def test_the_parser_reads_numpydoc_entries() -> None:
    """The check itself: combined entries and starred names count, a missing one and a stale one show."""
    documented = _documented(_example.__doc__ or "")
    assert documented == {"cfg", "scale_g", "extra", "gone"}
    assert [p for p in _parameters(_example) if p not in documented] == ["changes"]
    assert documented - set(_parameters(_example)) == {"gone"}
