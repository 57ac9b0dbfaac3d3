"""The one error type for bad user input, and the checks every configuration dataclass uses.

The CLI turns a :class:`InputError` into a one-line message on stderr and exit status 2, so every
validation anywhere in the package raises this with the field name, the value and what is allowed.
"""

from __future__ import annotations

import math
from collections.abc import Iterable


class InputError(ValueError):
    """Bad user input: ``field`` names what was wrong, the message says what is allowed."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}")
        self.field = field


def check_positive(config: object, section: str, names: tuple[str, ...]) -> None:
    """Raise :class:`InputError` for the first of ``names`` whose value on ``config`` is not a
    finite number > 0; the field is reported as ``section.name``."""
    for name in names:
        value = getattr(config, name)
        if isinstance(value, bool) or not (
            isinstance(value, int | float) and math.isfinite(value) and value > 0
        ):
            raise InputError(f"{section}.{name}", f"{value!r}: must be a finite number > 0")


def check_range(field: str, value: object, lo: float, hi: float) -> None:
    """Raise :class:`InputError` unless ``value`` is a finite number in ``[lo, hi]``."""
    if isinstance(value, bool) or not isinstance(value, int | float) or not (lo <= value <= hi):
        raise InputError(field, f"{value!r}: must be a number in [{lo:g}, {hi:g}]")


def check_choice(field: str, value: object, allowed: Iterable[str]) -> None:
    """Raise :class:`InputError` unless ``value`` is one of ``allowed``."""
    options = tuple(allowed)
    if value not in options:
        raise InputError(field, f"{value!r}: allowed are {', '.join(options)}")
