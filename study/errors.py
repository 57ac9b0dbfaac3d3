"""The one error type for bad user input.

The CLI turns a :class:`InputError` into a one-line message on stderr and exit status 2, so every
validation anywhere in the package raises this with the field name and what is allowed.
"""


class InputError(ValueError):
    """Bad user input: ``field`` names what was wrong, the message says what is allowed."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}")
        self.field = field
