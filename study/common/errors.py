"""The one error type for bad user input.

The CLI turns a :class:`InputError` into a one-line message on stderr and exit status 2, so every
validation anywhere in the package raises this with the field name and what is allowed.
"""


class InputError(ValueError):
    """Bad user input: ``field`` names what was wrong, the message says what is allowed."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}")
        self.field = field


def require_positive(config: object, *names: str) -> None:
    """Raise ``ValueError`` naming the first of ``names`` whose value on ``config`` is not a finite
    number > 0 (the shared check of the configuration dataclasses)."""
    import math

    for name in names:
        value = getattr(config, name)
        if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
            raise ValueError(f"{type(config).__name__}.{name} must be a positive number, got {value!r}")
