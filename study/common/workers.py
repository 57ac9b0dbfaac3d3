"""How many worker processes a command starts by default: one setting for the Makefile, the CLI
and the tests.

``JOBS`` in the environment (the Makefile exports it; ``make test JOBS=4``) wins; otherwise the
machine's cores. Runs are parallel by process, each with one BLAS thread, so the cores are the
useful number of workers.
"""

from __future__ import annotations

import os

from study.common.errors import InputError


def default_jobs() -> int:
    """Worker processes: ``$JOBS`` if set (a whole number in [1, 256]), else ``os.cpu_count()``.

    Raises
    ------
    InputError
        ``JOBS`` set to anything but a whole number in [1, 256].
    """
    text = os.environ.get("JOBS", "").strip()
    if not text:
        return os.cpu_count() or 1
    if not text.isdigit() or not 1 <= int(text) <= 256:
        raise InputError("JOBS", f"{text!r}: must be a whole number of worker processes in [1, 256]")
    return int(text)
