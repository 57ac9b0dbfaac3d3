"""Setting fields of nested frozen configuration dataclasses by dotted name.

The command line's ``--set section.field=value`` and a sweep file's ``[section]`` tables both end
here: :func:`apply_settings` takes a mapping from dotted paths (``"cftoc.N"``) to values, either
strings typed by a user (coerced by the field's annotation) or values already typed (a TOML
table's; checked against the annotation), and returns a new configuration built with
:func:`dataclasses.replace`. The configuration's own ``__post_init__`` therefore validates the
result, so a value is refused by the same check whichever way it came in. Every error is an
:class:`~study.common.errors.InputError` naming the dotted field and what is allowed.

A field annotated ``tuple[tuple[str, X], ...]`` (e.g. a solver's options) is a mapping: its keys
are one more path element (``cftoc.solver_options.max_iter=200``); their values are read as a
boolean, an integer, a number or else a string.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Iterable, Mapping
from typing import Any, TypeVar

from study.common.errors import InputError

T = TypeVar("T")
_TRUE = ("true", "on", "yes", "1")
_FALSE = ("false", "off", "no", "0")


def parse_assignments(items: Iterable[str], field: str = "set") -> dict[str, str]:
    """``["cftoc.N=12", ...]`` -> ``{"cftoc.N": "12", ...}`` (a later assignment of the same path
    wins). Raises :class:`InputError` for an item without ``=`` or with an empty name."""
    out: dict[str, str] = {}
    for item in items:
        name, eq, value = item.partition("=")
        name = name.strip()
        if not eq or not name or any(not part for part in name.split(".")):
            raise InputError(field, f"{item!r}: expected SECTION.FIELD=VALUE, e.g. cftoc.N=12")
        out[name] = value.strip()
    return out


def flatten(table: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """A nested mapping (TOML tables) as dotted paths: ``{"cftoc": {"N": 12}}`` -> ``{"cftoc.N": 12}``."""
    out: dict[str, Any] = {}
    for key, value in table.items():
        path = f"{prefix}{key}"
        if isinstance(value, Mapping):
            out |= flatten(value, path + ".")
        else:
            out[path] = value
    return out


def field_names(config: object) -> list[str]:
    """The settable fields of a configuration dataclass (instance or class)."""
    return [f.name for f in dataclasses.fields(config)]  # type: ignore[arg-type]


def apply_settings(config: T, settings: Mapping[str, Any], prefix: str = "") -> T:
    """A copy of the dataclass ``config`` with ``settings`` (dotted path -> value) applied.

    ``prefix`` is prepended to the field names in error messages (e.g. ``"controller."``).

    Raises
    ------
    InputError
        Unknown field (naming the allowed ones), a value that does not fit the field's type, or a
        value the configuration's own validation refuses.
    """
    if not settings:
        return config
    hints = typing.get_type_hints(type(config))
    groups: dict[str, dict[str, Any]] = {}
    changes: dict[str, Any] = {}
    for path, value in settings.items():
        head, _, rest = path.partition(".")
        name = prefix + head
        if head not in hints or head not in field_names(config):
            allowed = ", ".join(field_names(config))
            raise InputError(name, f"unknown field of {type(config).__name__}; allowed: {allowed}")
        current = getattr(config, head)
        if dataclasses.is_dataclass(current) or _is_pairs(hints[head]):
            if not rest:
                raise InputError(name, f"is a section: set its fields ({_describe(current, hints[head])})")
            groups.setdefault(head, {})[rest] = value
        elif rest:
            raise InputError(name, f"is a {_type_name(hints[head])}, not a section")
        else:
            changes[head] = coerce(value, hints[head], name)
    for head, sub in groups.items():
        current = getattr(config, head)
        if _is_pairs(hints[head]):
            changes[head] = _merge_pairs(current, sub, hints[head], prefix + head)
        else:
            changes[head] = apply_settings(current, sub, f"{prefix}{head}.")
    return _replace(config, changes, prefix)


def describe_settings(config: object, prefix: str = "") -> list[str]:
    """One line per settable field of ``config`` and its sections: ``path = default  (type)``."""
    hints = typing.get_type_hints(type(config))
    lines: list[str] = []
    for name in field_names(config):
        value = getattr(config, name)
        if dataclasses.is_dataclass(value):
            lines += describe_settings(value, f"{prefix}{name}.")
        elif _is_pairs(hints[name]):
            lines.append(f"{prefix}{name}.KEY = VALUE  (options passed on; now {dict(value) or 'none'})")
        else:
            lines.append(
                f"{prefix}{name} = {'none' if value is None else value!r}  ({_type_name(hints[name])})"
            )
    return lines


def _replace(config: T, changes: dict[str, Any], prefix: str) -> T:
    try:
        return dataclasses.replace(config, **changes)  # type: ignore[type-var]
    except InputError:
        raise
    except (ValueError, TypeError) as exc:
        raise InputError(prefix.rstrip(".") or type(config).__name__, str(exc)) from None


def _describe(current: object, hint: Any) -> str:
    if dataclasses.is_dataclass(current):
        return ", ".join(field_names(current))
    return "any key, e.g. max_iter"


def _is_pairs(hint: Any) -> bool:
    """Whether ``hint`` is ``tuple[tuple[str, X], ...]`` (a mapping stored as sorted pairs)."""
    if typing.get_origin(hint) is not tuple:
        return False
    args = typing.get_args(hint)
    return len(args) == 2 and args[1] is Ellipsis and typing.get_origin(args[0]) is tuple


def _merge_pairs(current: Any, sub: Mapping[str, Any], hint: Any, name: str) -> tuple[tuple[str, Any], ...]:
    value_type = typing.get_args(typing.get_args(hint)[0])[1]
    merged = dict(current)
    for key, value in sub.items():
        if "." in key:
            raise InputError(f"{name}.{key}", "options are one level deep")
        merged[key] = _literal(value) if value_type is object else coerce(value, value_type, f"{name}.{key}")
    return tuple(sorted(merged.items()))


def _literal(value: Any) -> Any:
    """A typed-in option value: bool, int, float, else the string itself."""
    if not isinstance(value, str):
        return value
    low = value.strip().lower()
    if low in ("true", "false"):
        return low == "true"
    for kind in (int, float):
        try:
            return kind(value)
        except ValueError:
            continue
    return value


def _type_name(hint: Any) -> str:
    if typing.get_origin(hint) is typing.Literal:
        return "one of " + ", ".join(repr(a) for a in typing.get_args(hint))
    if _is_union(hint):
        return " or ".join("none" if a is type(None) else _type_name(a) for a in typing.get_args(hint))
    names = {bool: "true or false", int: "whole number", float: "number", str: "text"}
    return names.get(hint, getattr(hint, "__name__", str(hint)))


def _is_union(hint: Any) -> bool:
    return typing.get_origin(hint) in (typing.Union, types.UnionType)


def coerce(value: Any, hint: Any, name: str) -> Any:
    """``value`` (a string typed by a user, or an already typed value) as the type ``hint``:
    ``bool``, ``int``, ``float``, ``str``, a ``Literal`` or an optional (``X | None``; the string
    ``none`` gives None). Raises :class:`InputError` naming ``name`` and what is allowed."""
    if typing.get_origin(hint) is typing.Literal:
        allowed = typing.get_args(hint)
        for option in allowed:
            if value == option or (isinstance(value, str) and value.strip() == str(option)):
                return option
        raise InputError(name, f"{value!r}: allowed are {', '.join(str(a) for a in allowed)}")
    if _is_union(hint):
        options = [a for a in typing.get_args(hint) if a is not type(None)]
        if value is None or (isinstance(value, str) and value.strip().lower() == "none"):
            if len(options) < len(typing.get_args(hint)):
                return None
        for option in options:
            try:
                return coerce(value, option, name)
            except InputError:
                continue
        raise InputError(name, f"{value!r}: must be {_type_name(hint)}")
    converted = _scalar(value, hint)
    if converted is None:
        raise InputError(name, f"{value!r}: must be a {_type_name(hint)}")
    return converted


def _scalar(value: Any, hint: Any) -> Any:
    """``value`` converted to the scalar type ``hint``, or None if it does not fit."""
    text = value.strip() if isinstance(value, str) else None
    if hint is bool:
        if isinstance(value, bool):
            return value
        return None if text is None or text.lower() not in _TRUE + _FALSE else text.lower() in _TRUE
    if hint is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        return int(text) if text is not None and text.lstrip("+-").isdigit() else None
    if hint is float:
        if isinstance(value, int | float) and not isinstance(value, bool):
            number = float(value)
        else:
            try:
                number = float(text) if text is not None else math.nan
            except ValueError:
                return None
        return None if math.isnan(number) else number
    if hint is str:
        return value if isinstance(value, str) else None
    return None
